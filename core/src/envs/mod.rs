//! Native environments and the registry that builds them from a gymnasium id
//! and keyword options (the `[env]` table of a job file).

pub mod air_purifier;
pub mod cartpole;
pub mod external;
pub mod gridworld;
pub mod learned;
pub mod lunar_lander;
pub mod pendulum;
pub mod uav_camera;
pub mod uav_landing;
pub mod uav_pilot;

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::env::{Env, EnvError, TimeLimit};
use crate::space::Space;

/// What `irl env list` shows about one registered environment.
#[derive(Clone, Debug)]
pub struct EnvInfo {
    /// The gymnasium id `make` takes, e.g. `CartPole-v1`.
    pub id: &'static str,
    /// What `reset` and `step` write, with default options.
    pub observation_space: Space,
    /// What `step` accepts, with default options.
    pub action_space: Space,
    /// The default TimeLimit, in steps (`make` gives every registered environment one).
    pub max_episode_steps: Option<u32>,
    /// Keyword options `make` accepts, besides `max_episode_steps`.
    pub options: &'static [&'static str],
}

/// How an environment's episodes end before their time limit. GAIL's reward
/// sign hangs on it: `-log(1-D)` is positive, a bonus for every step the
/// policy survives, which pays it to put off an end that means success;
/// `log D` is negative, a cost per step, which pays it to reach any end
/// soon, a failure too (docs/ALGORITHMS.md, "GAIL's reward on tasks that
/// end on success"). So does SQIL's absorbing state: on unless episodes
/// end only on failure or never (docs/ALGORITHMS.md, "SQIL's absorbing
/// state").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// Only on success: the goal reached (gymnasium's Acrobot, MountainCar).
    Success,
    /// Only on failure (CartPole's pole falls).
    Failure,
    /// On success or failure (LunarLander lands or crashes).
    Either,
    /// Never: only the time limit ends an episode (Pendulum).
    Never,
}

/// How a registered environment's episodes end; None for an id that is not
/// registered (a learned or an external one).
pub fn termination_of(id: &str) -> Option<Termination> {
    Some(match id {
        "CartPole-v1" => Termination::Failure,
        "LunarLander-v3" | uav_landing::ID => Termination::Either,
        "Pendulum-v1" | "GridWorld-v0" | air_purifier::ID => Termination::Never,
        _ => return None,
    })
}

const IDS: &[&str] = &["CartPole-v1", "Pendulum-v1", "LunarLander-v3", "GridWorld-v0", uav_landing::ID, air_purifier::ID];

/// Every registered environment, as made with default options.
pub fn list() -> Vec<EnvInfo> {
    IDS.iter()
        .map(|id| {
            let env = make(id, &Map::new()).expect("registered envs build with defaults");
            EnvInfo {
                id,
                observation_space: env.observation_space().clone(),
                action_space: env.action_space().clone(),
                max_episode_steps: env.max_episode_steps(),
                options: options_of(id),
            }
        })
        .collect()
}

fn options_of(id: &str) -> &'static [&'static str] {
    match id {
        "CartPole-v1" => &["sutton_barto_reward"],
        "Pendulum-v1" => &["g"],
        "LunarLander-v3" => &["continuous", "gravity", "enable_wind", "wind_power", "turbulence_power"],
        "GridWorld-v0" => &["size", "slip"],
        air_purifier::ID => {
            &["continuous", "comfort_ppb", "power_weight", "sensor_noise", "fan_max_flow", "fan_max_watts", "fan_power_exponent"]
        }
        uav_landing::ID => &[
            "pad_radius",
            "start_region",
            "min_start_height",
            "max_start_height",
            "wind",
            "steady_wind",
            "payload",
            "sensor_noise",
            "clock_speed",
            "max_touchdown_speed",
            "max_touchdown_tilt",
            "camera",
        ],
        _ => &[],
    }
}

/// Builds environment `id` with keyword `options`, wrapped in its TimeLimit
/// (overridable with the `max_episode_steps` option, as in `gymnasium.make`).
pub fn make(id: &str, options: &Map<String, Value>) -> Result<Box<dyn Env>, EnvError> {
    make_with_model(id, options, None)
}

/// [`make`], for ids that include `learned:<model>` ids, stepped by `model`
/// (a fitted dynamics model: what the job file's model path held).
pub fn make_with_model(
    id: &str,
    options: &Map<String, Value>,
    model: Option<&std::sync::Arc<crate::dynamics::DynamicsModel>>,
) -> Result<Box<dyn Env>, EnvError> {
    if id.starts_with(learned::PREFIX) {
        return make_learned(id, options, model);
    }
    let known = options_of(id);
    if !IDS.contains(&id) {
        return Err(EnvError::UnknownEnv { id: id.into(), available: IDS.join(", ") });
    }
    let mut opts = Options { env: id, map: options };
    for key in options.keys() {
        if key != "max_episode_steps" && !known.contains(&key.as_str()) {
            return Err(opts.bad(key, format!("unknown option; accepted: max_episode_steps, {}", known.join(", "))));
        }
    }
    match id {
        "CartPole-v1" => {
            let sutton_barto = opts.bool("sutton_barto_reward", false)?;
            let steps = opts.max_steps(cartpole::MAX_EPISODE_STEPS)?;
            Ok(Box::new(TimeLimit::new(cartpole::CartPole::new(sutton_barto), steps)))
        }
        "Pendulum-v1" => {
            let g = opts.number("g", pendulum::DEFAULT_GRAVITY)?;
            let steps = opts.max_steps(pendulum::MAX_EPISODE_STEPS)?;
            Ok(Box::new(TimeLimit::new(pendulum::Pendulum::new(g), steps)))
        }
        "LunarLander-v3" => make_lunar_lander(&mut opts),
        "GridWorld-v0" => {
            let grid = gridworld_grid(options)?;
            let steps = opts.max_steps(gridworld::MAX_EPISODE_STEPS)?;
            Ok(Box::new(TimeLimit::new(gridworld::GridWorld::new(grid), steps)))
        }
        uav_landing::ID => make_uav_landing(&mut opts),
        air_purifier::ID => make_air_purifier(&mut opts),
        _ => unreachable!("id checked against IDS above"),
    }
}

fn make_lunar_lander(opts: &mut Options<'_>) -> Result<Box<dyn Env>, EnvError> {
    let defaults = lunar_lander::LunarLanderOptions::default();
    let options = lunar_lander::LunarLanderOptions {
        continuous: opts.bool("continuous", defaults.continuous)?,
        gravity: opts.number("gravity", defaults.gravity)?,
        enable_wind: opts.bool("enable_wind", defaults.enable_wind)?,
        wind_power: opts.number("wind_power", defaults.wind_power)?,
        turbulence_power: opts.number("turbulence_power", defaults.turbulence_power)?,
    };
    for warning in options.validate().map_err(|(option, message)| opts.bad(option, message))? {
        tracing::warn!(env = opts.env, "{warning}");
    }
    let steps = opts.max_steps(lunar_lander::MAX_EPISODE_STEPS)?;
    Ok(Box::new(TimeLimit::new(lunar_lander::LunarLander::new(options), steps)))
}

fn make_uav_landing(opts: &mut Options<'_>) -> Result<Box<dyn Env>, EnvError> {
    let d = uav_landing::UavLandingOptions::default();
    let options = uav_landing::UavLandingOptions {
        pad_radius: opts.number("pad_radius", d.pad_radius)?,
        start_region: opts.number("start_region", d.start_region)?,
        min_start_height: opts.number("min_start_height", d.min_start_height)?,
        max_start_height: opts.number("max_start_height", d.max_start_height)?,
        wind: opts.number("wind", d.wind)?,
        steady_wind: opts.pair("steady_wind", d.steady_wind)?,
        payload: opts.number("payload", d.payload)?,
        sensor_noise: opts.number("sensor_noise", d.sensor_noise)?,
        clock_speed: opts.number("clock_speed", d.clock_speed)?,
        max_touchdown_speed: opts.number("max_touchdown_speed", d.max_touchdown_speed)?,
        max_touchdown_tilt: opts.number("max_touchdown_tilt", d.max_touchdown_tilt)?,
        camera: opts.camera("camera")?,
    };
    options.validate().map_err(|(option, message)| opts.bad(option, message))?;
    let steps = opts.max_steps(uav_landing::MAX_EPISODE_STEPS)?;
    Ok(Box::new(TimeLimit::new(uav_landing::UavLanding::new(options), steps)))
}

fn make_air_purifier(opts: &mut Options<'_>) -> Result<Box<dyn Env>, EnvError> {
    let d = air_purifier::AirPurifierOptions::default();
    let options = air_purifier::AirPurifierOptions {
        continuous: opts.bool("continuous", d.continuous)?,
        comfort_ppb: opts.number("comfort_ppb", d.comfort_ppb)?,
        power_weight: opts.number("power_weight", d.power_weight)?,
        sensor_noise: opts.number("sensor_noise", d.sensor_noise)?,
        fan_max_flow: opts.number("fan_max_flow", d.fan_max_flow)?,
        fan_max_watts: opts.number("fan_max_watts", d.fan_max_watts)?,
        fan_power_exponent: opts.number("fan_power_exponent", d.fan_power_exponent)?,
    };
    options.validate().map_err(|(option, message)| opts.bad(option, message))?;
    let steps = opts.max_steps(air_purifier::MAX_EPISODE_STEPS)?;
    Ok(Box::new(TimeLimit::new(air_purifier::AirPurifier::new(options), steps)))
}

const LEARNED_OPTIONS: &[&str] = &["disagreement_penalty", "member", "residual_noise"];

fn make_learned(
    id: &str,
    options: &Map<String, Value>,
    model: Option<&std::sync::Arc<crate::dynamics::DynamicsModel>>,
) -> Result<Box<dyn Env>, EnvError> {
    let mut opts = Options { env: id, map: options };
    let Some(model) = model else {
        return Err(opts
            .bad("id", "a learned environment needs its fitted model: `learned:<path to a dynamics job's dynamics.safetensors>`".into()));
    };
    for key in options.keys() {
        if key != "max_episode_steps" && !LEARNED_OPTIONS.contains(&key.as_str()) {
            return Err(opts.bad(key, format!("unknown option; accepted: max_episode_steps, {}", LEARNED_OPTIONS.join(", "))));
        }
    }
    let d = learned::LearnedOptions::default();
    let penalty = opts.number("disagreement_penalty", d.disagreement_penalty)?;
    if penalty < 0.0 {
        return Err(opts.bad("disagreement_penalty", format!("must be at least 0, got {penalty}")));
    }
    let member = match options.get("member") {
        None => d.member,
        Some(Value::String(s)) if s == "random" => learned::MemberChoice::Random,
        Some(Value::String(s)) if s == "mean" => learned::MemberChoice::Mean,
        Some(other) => return Err(opts.bad("member", format!("expected \"random\" or \"mean\", got {other}"))),
    };
    let residual_noise = opts.bool("residual_noise", d.residual_noise)?;
    let env =
        learned::LearnedEnv::new(id, model.clone(), learned::LearnedOptions { disagreement_penalty: penalty, member, residual_noise });
    let steps = opts.max_steps(env.longest_horizon())?;
    Ok(Box::new(TimeLimit::new(env, steps)))
}

/// Names of an environment's observation numbers, as logs name their
/// columns (s0, s1, ... where the environment has no names for them).
pub fn observation_names(env: &dyn Env) -> Vec<String> {
    let named: &[&str] = match env.id() {
        "CartPole-v1" => &["cart_position", "cart_velocity", "pole_angle", "pole_angular_velocity"],
        "Pendulum-v1" => &["cos_theta", "sin_theta", "theta_dot"],
        air_purifier::ID => &["voc_ppb", "fan_speed", "minutes"],
        uav_landing::ID => &uav_landing::OBSERVATION_NAMES,
        _ => &[],
    };
    names_or_indexed(named, env.observation_space().flat_dim(), "s")
}

/// Names of an environment's action numbers (a0, a1, ... by default).
pub fn action_names(env: &dyn Env) -> Vec<String> {
    let named: &[&str] = match env.id() {
        "Pendulum-v1" => &["torque"],
        air_purifier::ID => &["fan_command"],
        uav_landing::ID => &uav_landing::ACTION_NAMES,
        _ => &[],
    };
    names_or_indexed(named, env.action_space().flat_dim(), "a")
}

/// The simulated seconds one step of an environment stands for (its
/// physics' time step times its frame skip, gymnasium's `1 / render_fps`),
/// for pacing a person's live view of one that has no real-time clock.
pub fn simulated_step_seconds(id: &str) -> Option<f64> {
    match id {
        "CartPole-v1" => Some(0.02),
        "Pendulum-v1" => Some(0.05),
        id if id.starts_with("LunarLander") => Some(0.02),
        "uav-landing" => Some(0.1),
        _ => None,
    }
}

/// Names of an environment's observation numbers as a figure's reader
/// knows them (gymnasium's meanings, spaces and symbols where the log
/// column names have underscores).
pub fn observation_labels(env: &dyn Env) -> Vec<String> {
    let named: &[&str] = match env.id() {
        "CartPole-v1" => &["cart position", "cart velocity", "pole angle", "pole angular velocity"],
        "Pendulum-v1" => &["cos θ", "sin θ", "angular velocity"],
        id if id.starts_with("LunarLander") => {
            &["x position", "y position", "x velocity", "y velocity", "angle", "angular velocity", "left leg contact", "right leg contact"]
        }
        _ => return observation_names(env).iter().map(|n| n.replace('_', " ")).collect(),
    };
    names_or_indexed(named, env.observation_space().flat_dim(), "s")
}

/// Names of an environment's action numbers as a figure's reader knows them.
pub fn action_labels(env: &dyn Env) -> Vec<String> {
    let named: &[&str] = match env.id() {
        "CartPole-v1" => &["action"],
        id if id.starts_with("LunarLander") && matches!(env.action_space(), Space::Discrete { .. }) => &["action"],
        id if id.starts_with("LunarLander") => &["main engine", "lateral engines"],
        _ => return action_names(env).iter().map(|n| n.replace('_', " ")).collect(),
    };
    names_or_indexed(named, env.action_space().flat_dim(), "a")
}

/// What each value of a discrete action does, in gymnasium's words (the
/// bare numbers where the environment has no words for them).
pub fn action_value_labels(env: &dyn Env) -> Vec<String> {
    let Space::Discrete { n } = env.action_space() else { return Vec::new() };
    let named: &[&str] = match env.id() {
        "CartPole-v1" => &["push left", "push right"],
        id if id.starts_with("LunarLander") => &["do nothing", "fire left engine", "fire main engine", "fire right engine"],
        _ => &[],
    };
    (0..*n).map(|k| named.get(k).map_or(format!("{k}"), |w| format!("{k} ({w})"))).collect()
}

fn names_or_indexed(named: &[&str], dim: usize, prefix: &str) -> Vec<String> {
    if named.len() == dim { named.iter().map(|s| s.to_string()).collect() } else { (0..dim).map(|k| format!("{prefix}{k}")).collect() }
}

/// Simulated seconds per step (1 where the environment has no clock).
pub fn step_seconds(id: &str) -> f64 {
    match id {
        "CartPole-v1" => cartpole::TAU,
        "Pendulum-v1" => pendulum::DT,
        air_purifier::ID => air_purifier::STEP_SECONDS,
        uav_landing::ID => uav_landing::ACTION_SECONDS,
        id if id.starts_with("LunarLander") => 1.0 / 50.0,
        _ => 1.0,
    }
}

/// GridWorld-v0's layout from its options (MaxEnt IRL needs it besides the env).
pub fn gridworld_grid(options: &Map<String, Value>) -> Result<gridworld::Grid, EnvError> {
    let mut opts = Options { env: "GridWorld-v0", map: options };
    let size = opts.number("size", gridworld::DEFAULT_SIZE as f64)?;
    if !(size.fract() == 0.0 && (2.0..=30.0).contains(&size)) {
        return Err(opts.bad("size", format!("must be an integer from 2 to 30, got {size}")));
    }
    let slip = opts.number("slip", gridworld::DEFAULT_SLIP)?;
    if !(0.0..=1.0).contains(&slip) {
        return Err(opts.bad("slip", format!("must be in [0, 1], got {slip}")));
    }
    Ok(gridworld::Grid { size: size as usize, slip })
}

struct Options<'a> {
    env: &'a str,
    map: &'a Map<String, Value>,
}

impl Options<'_> {
    fn bad(&mut self, option: &str, message: String) -> EnvError {
        EnvError::BadOption { env: self.env.into(), option: option.into(), message }
    }

    fn bool(&mut self, key: &str, default: bool) -> Result<bool, EnvError> {
        match self.map.get(key) {
            None => Ok(default),
            Some(Value::Bool(b)) => Ok(*b),
            Some(other) => Err(self.bad(key, format!("expected true or false, got {other}"))),
        }
    }

    fn number(&mut self, key: &str, default: f64) -> Result<f64, EnvError> {
        match self.map.get(key) {
            None => Ok(default),
            Some(v) => match v.as_f64() {
                Some(x) if x.is_finite() => Ok(x),
                _ => Err(self.bad(key, format!("expected a finite number, got {v}"))),
            },
        }
    }

    /// Two finite numbers, `[x, y]`.
    fn pair(&mut self, key: &str, default: [f64; 2]) -> Result<[f64; 2], EnvError> {
        match self.map.get(key) {
            None => Ok(default),
            Some(v) => match v.as_array().map(|a| a.iter().map(Value::as_f64).collect::<Vec<_>>()).as_deref() {
                Some(&[Some(x), Some(y)]) if x.is_finite() && y.is_finite() => Ok([x, y]),
                _ => Err(self.bad(key, format!("expected two finite numbers, [x, y], got {v}"))),
            },
        }
    }

    /// A camera: `true` (64 x 64, 90 degrees), or `{ width, height,
    /// field_of_view }` (pixels, degrees; each defaulted), or `false`.
    fn camera(&mut self, key: &str) -> Result<Option<uav_camera::CameraSpec>, EnvError> {
        let mut camera = uav_camera::CameraSpec::default();
        let table = match self.map.get(key) {
            None | Some(Value::Bool(false)) => return Ok(None),
            Some(Value::Bool(true)) => return Ok(Some(camera)),
            Some(Value::Object(table)) => table,
            Some(other) => return Err(self.bad(key, format!("expected true, false or {{ width, height, field_of_view }}, got {other}"))),
        };
        for (name, value) in table {
            let whole = value.as_u64().filter(|n| *n <= uav_camera::MAX_PIXELS as u64).map(|n| n as usize);
            match (name.as_str(), whole, value.as_f64()) {
                ("width", Some(n), _) => camera.width = n,
                ("height", Some(n), _) => camera.height = n,
                ("field_of_view", _, Some(degrees)) => camera.field_of_view = degrees.to_radians(),
                ("width" | "height", None, _) => {
                    return Err(
                        self.bad(key, format!("{name}: {} to {} pixels, got {value}", uav_camera::MIN_PIXELS, uav_camera::MAX_PIXELS))
                    );
                }
                _ => {
                    return Err(self.bad(key, format!("{name} = {value}: a camera has width, height (pixels) and field_of_view (degrees)")));
                }
            }
        }
        Ok(Some(camera))
    }

    fn max_steps(&mut self, default: u32) -> Result<u32, EnvError> {
        match self.map.get("max_episode_steps") {
            None => Ok(default),
            Some(v) => match v.as_u64() {
                Some(n) if n >= 1 && n <= u32::MAX as u64 => Ok(n as u32),
                _ => Err(self.bad("max_episode_steps", format!("expected a positive integer, got {v}"))),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_registered_environment_says_how_its_episodes_end() {
        for id in IDS {
            assert!(termination_of(id).is_some(), "{id}");
        }
        assert_eq!(termination_of("CartPole-v1"), Some(Termination::Failure));
        assert_eq!(termination_of("learned:model.safetensors"), None);
    }

    #[test]
    fn unknown_ids_and_options_are_named() {
        let err = make("CartPole-v9", &Map::new()).err().unwrap().to_string();
        assert!(err.contains("CartPole-v9") && err.contains("CartPole-v1"), "{err}");
        let mut opts = Map::new();
        opts.insert("gravity".into(), Value::from(3.0));
        let err = make("CartPole-v1", &opts).err().unwrap().to_string();
        assert!(err.contains("gravity") && err.contains("sutton_barto_reward"), "{err}");
    }

    #[test]
    fn cartpole_truncates_at_500() {
        let mut env = make("CartPole-v1", &Map::new()).unwrap();
        let mut obs = [0f32; 4];
        env.reset(Some(3), &mut obs);
        let mut steps = 0;
        // Alternating pushes keep the pole up long enough on most seeds; only
        // the truncation at 500, if reached, is checked.
        loop {
            let out = env.step(&[(steps % 2) as f32], &mut obs).unwrap();
            steps += 1;
            if out.done() {
                assert!(out.terminated || steps == 500);
                assert_eq!(out.truncated, steps == 500);
                break;
            }
        }
    }

    #[test]
    fn uav_landings_camera_option_sizes_its_frame_and_names_what_is_wrong() {
        let with = |camera: Value| make(uav_landing::ID, &serde_json::json!({ "camera": camera }).as_object().unwrap().clone());
        let described = |camera: Value| with(camera).unwrap().observation_space().describe();
        assert_eq!(described(serde_json::json!(true)), "Dict(camera: Box(64x64x3, uint8), state: Box(10))");
        assert_eq!(described(serde_json::json!({ "width": 32, "height": 24 })), "Dict(camera: Box(24x32x3, uint8), state: Box(10))");
        assert_eq!(with(serde_json::json!(false)).unwrap().observation_space().describe(), "Box(15)");
        let refused = |camera: Value| match with(camera) {
            Err(EnvError::BadOption { option, message, .. }) => format!("{option}: {message}"),
            other => panic!("not refused: {:?}", other.map(|e| e.observation_space().describe())),
        };
        assert_eq!(refused(serde_json::json!({ "width": 4 })), "camera: width: 8 to 128 pixels, got 4");
        assert_eq!(refused(serde_json::json!({ "width": 100000 })), "camera: width: 8 to 128 pixels, got 100000");
        assert_eq!(refused(serde_json::json!({ "field_of_view": 179 })), "camera: field_of_view: 30 to 150 degrees, got 179");
        assert!(refused(serde_json::json!({ "fps": 30 })).contains("fps = 30: a camera has width, height"));
        assert!(refused(serde_json::json!("yes")).contains("expected true, false or"));
    }
}
