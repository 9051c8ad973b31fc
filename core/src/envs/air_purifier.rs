//! air-purifier: a cooker-hood purifier's "auto sense" mode, the ground
//! truth for learning from logged product data.
//!
//! A well-mixed kitchen: the VOC level V (ppb) rises with the cooking's
//! emission e(t) and falls by the purifier's removal, proportional to fan
//! speed times the excess over the background, and by natural ventilation:
//!     dV/dt = e(t) - (k_fan u/4 + k_vent) (V - V_background).
//! Within each 3 s sub-step e is constant and the update is the exact
//! exponential solution, so the tests check it against the formula. Each
//! episode is one cooking session with an emission profile drawn at reset
//! and never observed: boiling (moderate, long, lid lifts), frying (strong,
//! short, bursty) or oven (slow ramp, door openings), with a random onset.
//!
//! Observation (3): measured VOC (ppb; multiplicative and additive Gaussian
//! sensor noise), the current fan speed (0-4), minutes since cooking began.
//! Action: fan speed, Discrete(5), or with `continuous = true` a Box(1) in
//! [0, 4]. One step is 30 s; an episode 40 minutes (80 steps, truncated).
//! Power P(u) = 1 W + 45 W (u/4)³. True reward per step: minus the exposure
//! above `comfort_ppb` (ppm·minutes) minus `power_weight` times the energy
//! (Wh). Episode metrics: `exposure_ppm_min`, `energy_wh`, `peak_ppb`.
//!
//! `RuleController` is "today's controller": fan level from VOC thresholds,
//! acting on a reading a minute old, with hysteresis and a minimum dwell,
//! the kind of logs a product fleet produces.

use crate::env::{Env, EnvError, StepOutcome};
use crate::np_random::NpRandom;
use crate::space::Space;

/// The gymnasium id this environment is registered under.
pub const ID: &str = "air-purifier";
/// Observation length: measured VOC (ppb), fan speed (0-4), minutes since the session began.
pub const OBS_DIM: usize = 3;
/// Seconds per step; the dynamics are solved in `SUB_STEPS` sub-steps of
/// `STEP_SECONDS / SUB_STEPS` (3 s).
pub const STEP_SECONDS: f64 = 30.0;
const SUB_STEPS: usize = 10;
/// 40 minutes of cooking and clearing.
pub const MAX_EPISODE_STEPS: u32 = 80;
/// The top fan speed: actions are speeds 0-4, and the fan law's removal and
/// power scale with `u / MAX_FAN`.
pub const MAX_FAN: f64 = 4.0;

/// The kitchen and the purifier.
#[derive(Clone, Debug, PartialEq)]
pub struct PurifierParams {
    /// The VOC level (ppb) the kitchen decays to with no cooking; an episode
    /// starts at 0.8-1.5 times it. Default 100.
    pub background_ppb: f64,
    /// Removal rate at full fan, 1/s (a 400 m³/h purifier in a 35 m³ kitchen).
    pub fan_removal_rate: f64,
    /// Natural ventilation, 1/s (about 0.7 air changes an hour).
    pub ventilation_rate: f64,
    /// Power drawn with the fan off, W (default 1).
    pub standby_watts: f64,
    /// Power the fan adds at full speed, W (default 45, so 46 W in all).
    pub max_fan_watts: f64,
    /// The power curve's exponent: the fan adds max_fan_watts (u/4)^exponent
    /// (default 3, the fan affinity law; a motor with other losses bends it).
    pub fan_power_exponent: f64,
}

/// The default purifier's flow at full fan, m³/h, for which
/// `fan_removal_rate` is 0.0035/s.
pub const DEFAULT_FAN_FLOW: f64 = 400.0;

impl Default for PurifierParams {
    fn default() -> Self {
        Self {
            background_ppb: 100.0,
            fan_removal_rate: 0.0035,
            ventilation_rate: 0.0002,
            standby_watts: 1.0,
            max_fan_watts: 45.0,
            fan_power_exponent: 3.0,
        }
    }
}

impl PurifierParams {
    /// The default kitchen with the fan of `options` (its flow, power and
    /// power curve): removal scales with the flow.
    pub fn with_fan(options: &AirPurifierOptions) -> Self {
        let d = Self::default();
        Self {
            fan_removal_rate: d.fan_removal_rate * options.fan_max_flow / DEFAULT_FAN_FLOW,
            max_fan_watts: options.fan_max_watts,
            fan_power_exponent: options.fan_power_exponent,
            ..d
        }
    }

    /// Watts at fan speed u in [0, 4]: the fan law, by default power with
    /// the cube of speed.
    pub fn power(&self, u: f64) -> f64 {
        self.standby_watts + self.max_fan_watts * (u / MAX_FAN).powf(self.fan_power_exponent)
    }

    /// V after `seconds` at fan speed u under constant emission e (ppb/s):
    /// the exact solution of dV/dt = e - k (V - V_bg).
    pub fn advance(&self, voc: f64, u: f64, emission: f64, seconds: f64) -> f64 {
        let k = self.fan_removal_rate * u / MAX_FAN + self.ventilation_rate;
        let steady = self.background_ppb + emission / k;
        steady + (voc - steady) * (-k * seconds).exp()
    }
}

/// The kind of cooking session, drawn uniformly at reset; it sets the ranges
/// the emission profile is drawn from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dish {
    /// Moderate (0.8-1.5 ppb/s) and long (15-25 min), onset 0-3 min; lid lifts
    /// about every 6 min at 1.5 times the rate.
    Boiling,
    /// Strong (2-4 ppb/s) and short (8-15 min), onset 1-4 min; oil spitting about
    /// every 2 min at 3 times the rate.
    Frying,
    /// Weak (0.5-1 ppb/s) and longest (25-32 min), onset 0-2 min, reaching full
    /// rate over a 10 min ramp; door openings about every 8 min at twice the rate.
    Oven,
}

/// One cooking session's emissions (ppb/s over time), drawn at reset.
#[derive(Clone, Debug, PartialEq)]
pub struct EmissionProfile {
    /// Which kind of session this is.
    pub dish: Dish,
    /// When cooking starts, s after the session began; no emission before.
    pub onset_s: f64,
    /// How long cooking emits, s from the onset; no emission after.
    pub duration_s: f64,
    /// Emission during cooking before the ramp and bursts, ppb/s.
    pub base_rate: f64,
    /// (start s, length s, factor) of bursts: lids lifted, oil spitting, doors opened.
    pub bursts: Vec<(f64, f64, f64)>,
    /// The oven's ramp to full emission, s (0 for the others).
    pub ramp_s: f64,
}

impl EmissionProfile {
    /// Draws a session from `rng`: a dish uniformly, then its onset, duration and
    /// rate from the dish's ranges, bursts of 30-60 s as a Poisson process over
    /// the cooking, and the oven's ramp.
    pub fn draw(rng: &mut NpRandom) -> Self {
        let dish = match rng.integers(0, 3) {
            0 => Dish::Boiling,
            1 => Dish::Frying,
            _ => Dish::Oven,
        };
        let minutes = 60.0;
        let (onset, duration, rate, burst_every, burst_factor, ramp) = match dish {
            Dish::Boiling => (rng.uniform(0.0, 3.0), rng.uniform(15.0, 25.0), rng.uniform(0.8, 1.5), 6.0, 1.5, 0.0),
            Dish::Frying => (rng.uniform(1.0, 4.0), rng.uniform(8.0, 15.0), rng.uniform(2.0, 4.0), 2.0, 3.0, 0.0),
            Dish::Oven => (rng.uniform(0.0, 2.0), rng.uniform(25.0, 32.0), rng.uniform(0.5, 1.0), 8.0, 2.0, 10.0),
        };
        let (onset_s, duration_s) = (onset * minutes, duration * minutes);
        // Bursts arrive as a Poisson process during cooking.
        let mut bursts = Vec::new();
        let mut t = onset_s;
        loop {
            t += -(1.0 - rng.random()).ln() * burst_every * minutes;
            if t >= onset_s + duration_s {
                break;
            }
            bursts.push((t, rng.uniform(30.0, 60.0), burst_factor));
        }
        Self { dish, onset_s, duration_s, base_rate: rate, bursts, ramp_s: ramp * minutes }
    }

    /// Emission (ppb/s) at `t` seconds after the session began.
    pub fn rate(&self, t: f64) -> f64 {
        if t < self.onset_s || t >= self.onset_s + self.duration_s {
            return 0.0;
        }
        let ramp = if self.ramp_s > 0.0 { ((t - self.onset_s) / self.ramp_s).min(1.0) } else { 1.0 };
        let burst = self.bursts.iter().filter(|(start, len, _)| t >= *start && t < start + len).map(|b| b.2).fold(1.0, f64::max);
        self.base_rate * ramp * burst
    }
}

/// `[env]` options of air-purifier.
#[derive(Clone, Debug, PartialEq)]
pub struct AirPurifierOptions {
    /// A Box(1) action, the fan speed in [0, 4], instead of Discrete(5)
    /// (default false).
    pub continuous: bool,
    /// Exposure counts above this level, ppb.
    pub comfort_ppb: f64,
    /// Reward per Wh of energy, against one ppm·minute of exposure.
    pub power_weight: f64,
    /// The sensor's relative noise (standard deviation); 10% of it in ppb
    /// is added on top.
    pub sensor_noise: f64,
    /// Another fan, a changed world to transfer a learned reward to: its
    /// flow at full speed, m³/h (default 400; removal scales with it, in
    /// (0, 2000]), ...
    pub fan_max_flow: f64,
    /// ... the power it adds at full speed, W (default 45, in [0, 500]), ...
    pub fan_max_watts: f64,
    /// ... and its power curve's exponent (default 3, in [1, 4]).
    pub fan_power_exponent: f64,
}

impl Default for AirPurifierOptions {
    fn default() -> Self {
        Self {
            continuous: false,
            comfort_ppb: 400.0,
            power_weight: 0.3,
            sensor_noise: 0.05,
            fan_max_flow: DEFAULT_FAN_FLOW,
            fan_max_watts: 45.0,
            fan_power_exponent: 3.0,
        }
    }
}

impl AirPurifierOptions {
    /// Checks the ranges: `comfort_ppb` and `power_weight` at least 0,
    /// `sensor_noise` in [0, 1]. The error names the option and says why.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if self.comfort_ppb < 0.0 {
            return Err(("comfort_ppb", format!("must be >= 0, got {}", self.comfort_ppb)));
        }
        if self.power_weight < 0.0 {
            return Err(("power_weight", format!("must be >= 0, got {}", self.power_weight)));
        }
        if !(0.0..=1.0).contains(&self.sensor_noise) {
            return Err(("sensor_noise", format!("must be in [0, 1], got {}", self.sensor_noise)));
        }
        if !(self.fan_max_flow > 0.0 && self.fan_max_flow <= 2000.0) {
            return Err(("fan_max_flow", format!("must be in (0, 2000] m³/h, got {}", self.fan_max_flow)));
        }
        if !(0.0..=500.0).contains(&self.fan_max_watts) {
            return Err(("fan_max_watts", format!("must be in [0, 500] W, got {}", self.fan_max_watts)));
        }
        if !(1.0..=4.0).contains(&self.fan_power_exponent) {
            return Err(("fan_power_exponent", format!("must be in [1, 4], got {}", self.fan_power_exponent)));
        }
        Ok(())
    }
}

/// The air-purifier environment (see the module doc), without its TimeLimit:
/// `make` adds the 80-step one.
pub struct AirPurifier {
    /// The options it was made with.
    pub options: AirPurifierOptions,
    /// The kitchen and purifier constants: the default kitchen with the
    /// options' fan when built by `new`.
    pub params: PurifierParams,
    /// The true VOC level, ppb, before sensor noise.
    pub voc: f64,
    /// The current fan speed in [0, 4]: the last action, 0 after reset.
    pub fan: f64,
    /// Simulated seconds since the session began (reset).
    pub seconds: f64,
    /// This episode's emissions, drawn at reset and never observed.
    pub profile: EmissionProfile,
    rng: NpRandom,
    exposure_ppm_min: f64,
    energy_wh: f64,
    peak_ppb: f64,
    observation_space: Space,
    action_space: Space,
}

impl AirPurifier {
    /// An environment with `options`, the default kitchen and the options'
    /// fan. Call `reset`
    /// before stepping: until then the VOC level is 0 ppb, below background.
    pub fn new(options: AirPurifierOptions) -> Self {
        let action_space = if options.continuous { Space::uniform_box(1, 0.0, MAX_FAN as f32) } else { Space::Discrete { n: 5 } };
        let mut rng = NpRandom::new(0);
        let profile = EmissionProfile::draw(&mut rng);
        Self {
            params: PurifierParams::with_fan(&options),
            voc: 0.0,
            fan: 0.0,
            seconds: 0.0,
            profile,
            rng,
            exposure_ppm_min: 0.0,
            energy_wh: 0.0,
            peak_ppb: 0.0,
            observation_space: Space::vector(vec![0.0, 0.0, 0.0], vec![f32::MAX, MAX_FAN as f32, 60.0]),
            action_space,
            options,
        }
    }

    fn write_obs(&mut self, obs: &mut [f32]) {
        let noise = self.options.sensor_noise;
        let measured = self.voc * (1.0 + noise * self.rng.box_muller_normal())
            + 0.1 * noise * self.params.background_ppb * self.rng.box_muller_normal();
        obs[0] = measured.max(0.0) as f32;
        obs[1] = self.fan as f32;
        obs[2] = (self.seconds / 60.0) as f32;
    }
}

impl Env for AirPurifier {
    fn id(&self) -> &str {
        ID
    }
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        if let Some(seed) = seed {
            self.rng = NpRandom::new(seed);
        }
        self.profile = EmissionProfile::draw(&mut self.rng);
        self.voc = self.params.background_ppb * self.rng.uniform(0.8, 1.5);
        self.fan = 0.0;
        self.seconds = 0.0;
        self.exposure_ppm_min = 0.0;
        self.energy_wh = 0.0;
        self.peak_ppb = self.voc;
        self.write_obs(obs);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        self.action_space.check_action(action).map_err(|e| EnvError::InvalidAction { env: ID.into(), message: e.0 })?;
        self.fan = (action[0] as f64).clamp(0.0, MAX_FAN);
        let h = STEP_SECONDS / SUB_STEPS as f64;
        let mut exposure = 0.0;
        for _ in 0..SUB_STEPS {
            let emission = self.profile.rate(self.seconds);
            self.voc = self.params.advance(self.voc, self.fan, emission, h);
            self.seconds += h;
            exposure += (self.voc - self.options.comfort_ppb).max(0.0) / 1000.0 * h / 60.0;
            self.peak_ppb = self.peak_ppb.max(self.voc);
        }
        let energy = self.params.power(self.fan) * STEP_SECONDS / 3600.0;
        self.exposure_ppm_min += exposure;
        self.energy_wh += energy;
        self.write_obs(obs);
        Ok(StepOutcome { reward: -exposure - self.options.power_weight * energy, terminated: false, truncated: false })
    }

    fn episode_metrics(&self) -> Vec<(&'static str, f64)> {
        vec![("exposure_ppm_min", self.exposure_ppm_min), ("energy_wh", self.energy_wh), ("peak_ppb", self.peak_ppb)]
    }
}

/// Today's "auto sense": the fan level is the number of VOC thresholds the
/// reading exceeds, read a minute late; it steps down only once the reading
/// is 30% below the current level's threshold, and holds each level for at
/// least a minute.
#[derive(Clone, Debug)]
pub struct RuleController {
    /// Readings (ppb) above which fan levels 1 to 4 switch on, ascending
    /// (default 250, 500, 900, 1400).
    pub thresholds_ppb: [f64; 4],
    /// How many steps old the reading it acts on is (default 2, a minute).
    pub lag_steps: usize,
    /// How far, as a fraction, the reading must fall below the current level's
    /// threshold before stepping down one level (default 0.3).
    pub hysteresis: f64,
    /// Steps each level is held at least (default 2, a minute).
    pub min_dwell_steps: usize,
    readings: std::collections::VecDeque<f64>,
    level: usize,
    dwell: usize,
}

impl Default for RuleController {
    fn default() -> Self {
        Self {
            thresholds_ppb: [250.0, 500.0, 900.0, 1400.0],
            lag_steps: 2,
            hysteresis: 0.3,
            min_dwell_steps: 2,
            readings: Default::default(),
            level: 0,
            dwell: 0,
        }
    }
}

impl RuleController {
    /// Forgets past readings and returns to level 0, for a new episode.
    pub fn reset(&mut self) {
        self.readings.clear();
        self.level = 0;
        self.dwell = 0;
    }

    /// The fan level for the newest observation.
    pub fn act(&mut self, obs: &[f32]) -> usize {
        self.readings.push_back(obs[0] as f64);
        while self.readings.len() > self.lag_steps + 1 {
            self.readings.pop_front();
        }
        let reading = self.readings[0];
        self.dwell += 1;
        if self.dwell < self.min_dwell_steps {
            return self.level;
        }
        let wanted = self.thresholds_ppb.iter().filter(|t| reading > **t).count();
        let next = if wanted > self.level {
            wanted
        } else if self.level > 0 && reading < self.thresholds_ppb[self.level - 1] * (1.0 - self.hysteresis) {
            self.level - 1
        } else {
            self.level
        };
        if next != self.level {
            self.level = next;
            self.dwell = 0;
        }
        self.level
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn removal_follows_the_exponential_solution() {
        let p = PurifierParams::default();
        // No emission, full fan, from 1100 ppb: the excess 1000 decays at k = 0.0037/s.
        let after = p.advance(1100.0, 4.0, 0.0, 30.0);
        let want = 100.0 + 1000.0 * (-0.0037f64 * 30.0).exp();
        assert!((after - want).abs() < 1e-9, "{after} vs {want}");
        // Constant emission with the fan off: the level heads to 100 + e / k_vent.
        let steady = p.advance(100.0, 0.0, 2.0, 1e7);
        assert!((steady - (100.0 + 2.0 / 0.0002)).abs() < 1e-6);
        // Power: the cube law. Full speed 46 W, half speed 1 + 45/8.
        assert_eq!(p.power(4.0), 46.0);
        assert!((p.power(2.0) - (1.0 + 45.0 / 8.0)).abs() < 1e-12);
    }

    fn episode(env: &mut AirPurifier, seed: u64, mut policy: impl FnMut(&[f32]) -> f32) -> (f64, Vec<(&'static str, f64)>) {
        let mut obs = [0f32; OBS_DIM];
        env.reset(Some(seed), &mut obs);
        let mut total = 0.0;
        for _ in 0..MAX_EPISODE_STEPS {
            let out = env.step(&[policy(&obs)], &mut obs).unwrap();
            total += out.reward;
            assert!(obs.iter().all(|x| x.is_finite()));
        }
        (total, env.episode_metrics())
    }

    #[test]
    fn the_rule_controller_beats_fan_off_and_fan_full_on_true_reward() {
        let mut env = AirPurifier::new(AirPurifierOptions::default());
        let (mut off, mut full, mut rule) = (0.0, 0.0, 0.0);
        let (mut off_exposure, mut full_energy, mut rule_energy) = (0.0, 0.0, 0.0);
        let mut controller = RuleController::default();
        for seed in 0..50 {
            let (r, m) = episode(&mut env, seed, |_| 0.0);
            off += r;
            off_exposure += m[0].1;
            let (r, m) = episode(&mut env, seed, |_| 4.0);
            full += r;
            full_energy += m[1].1;
            controller.reset();
            let (r, m) = episode(&mut env, seed, |o| controller.act(o) as f32);
            rule += r;
            rule_energy += m[1].1;
        }
        eprintln!("50 episodes, mean return: fan off {:.2}, full {:.2}, rule {:.2}", off / 50.0, full / 50.0, rule / 50.0);
        assert!(rule > off && rule > full, "rule {rule}, off {off}, full {full}");
        assert!(off_exposure > 0.0 && rule_energy < full_energy);
    }

    #[test]
    fn every_dish_emits_inside_its_session_only() {
        let mut rng = NpRandom::new(5);
        let mut seen = std::collections::HashSet::new();
        for _ in 0..60 {
            let p = EmissionProfile::draw(&mut rng);
            seen.insert(format!("{:?}", p.dish));
            assert_eq!(p.rate(p.onset_s - 1.0), 0.0);
            assert_eq!(p.rate(p.onset_s + p.duration_s + 1.0), 0.0);
            assert!(p.rate(p.onset_s + p.duration_s / 2.0) > 0.0);
        }
        assert_eq!(seen.len(), 3);
    }

    #[test]
    fn options_and_actions_are_checked() {
        assert_eq!(AirPurifierOptions { sensor_noise: 2.0, ..Default::default() }.validate().unwrap_err().0, "sensor_noise");
        let mut env = AirPurifier::new(AirPurifierOptions::default());
        let mut obs = [0f32; OBS_DIM];
        env.reset(Some(0), &mut obs);
        assert!(env.step(&[5.0], &mut obs).is_err());
        assert!(env.step(&[2.0], &mut obs).is_ok());
        let mut continuous = AirPurifier::new(AirPurifierOptions { continuous: true, ..Default::default() });
        continuous.reset(Some(0), &mut obs);
        assert!(continuous.step(&[2.5], &mut obs).is_ok() && obs[1] == 2.5);
        assert!(continuous.step(&[f32::NAN], &mut obs).is_err());
    }

    /// (measured VOC, energy Wh) after each of 80 steps at the fan speeds
    /// `fan(t)`, from seed 3's session.
    fn session(options: AirPurifierOptions, fan: impl Fn(usize) -> f32) -> Vec<(f32, f64)> {
        let mut env = AirPurifier::new(options);
        let mut obs = [0f32; OBS_DIM];
        env.reset(Some(3), &mut obs);
        (0..80)
            .map(|t| {
                env.step(&[fan(t)], &mut obs).unwrap();
                (obs[0], env.energy_wh)
            })
            .collect()
    }

    #[test]
    fn another_fan_changes_the_removal_and_the_power_and_nothing_else() {
        let stronger = AirPurifierOptions { fan_max_flow: 800.0, ..Default::default() };
        let hungrier = AirPurifierOptions { fan_max_watts: 90.0, fan_power_exponent: 2.0, ..Default::default() };
        let off = |_| 0.0;
        // With the fan off, every fan is the same kitchen: same readings, same standby energy.
        let base = session(AirPurifierOptions::default(), off);
        assert_eq!(session(stronger.clone(), off), base);
        assert_eq!(session(hungrier.clone(), off), base);
        // Switched on from step 40: equal until then, then twice the flow removes more...
        let later = |t: usize| if t < 40 { 0.0 } else { 2.0 };
        let (base, strong) = (session(AirPurifierOptions::default(), later), session(stronger, later));
        assert_eq!(base[..40], strong[..40]);
        assert!(strong[60].0 < base[60].0, "VOC 10 minutes on: {} ppb with 800 m³/h, {} with 400", strong[60].0, base[60].0);
        assert_eq!(base[79].1, strong[79].1, "the same fan power");
        // ... and another motor draws what its curve says: 1 W + 90 W (2/4)^2 = 23.5 W at speed 2.
        let hungry = session(hungrier.clone(), later);
        assert_eq!(hungry[..40], base[..40]);
        assert_eq!(hungry[79].0, base[79].0, "the same removal");
        let minutes = 40.0 * STEP_SECONDS / 60.0;
        let extra_wh = (hungry[79].1 - base[79].1) - (23.5 - (1.0 + 45.0 / 8.0)) * minutes / 60.0;
        assert!(extra_wh.abs() < 1e-9, "{extra_wh}");
        assert!((PurifierParams::with_fan(&hungrier).power(2.0) - 23.5).abs() < 1e-12);
        for (option, bad) in [
            ("fan_max_flow", AirPurifierOptions { fan_max_flow: 0.0, ..Default::default() }),
            ("fan_max_watts", AirPurifierOptions { fan_max_watts: -1.0, ..Default::default() }),
            ("fan_power_exponent", AirPurifierOptions { fan_power_exponent: 0.5, ..Default::default() }),
        ] {
            assert_eq!(bad.validate().unwrap_err().0, option);
        }
    }
}
