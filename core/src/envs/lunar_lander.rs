//! LunarLander-v3, discrete and continuous, faithful to gymnasium 1.4
//! `box2d/lunar_lander.py` running on pybox2d 2.3.10.
//!
//! Physics is Box2D 2.3 itself (the C++ library, through the `wrapped2d`
//! crate), built into a fresh world on every reset in the same order as
//! gymnasium builds it (moon, lander, legs, joints), so contacts and islands
//! are solved in the same order. Everything gymnasium computes in Python
//! (terrain, engine impulses, shaping) is computed here in f64 from the f32
//! values Box2D hands out, and rounded to f32 where pybox2d would round it on
//! the way in. Random draws come from numpy's generator in gymnasium's order:
//! 12 terrain heights, 2 initial-force components, (wind: 2 offsets), then 2
//! dispersion numbers on every step, including the step `reset` takes.
//!
//! Engine exhaust particles are not simulated: gymnasium creates them only
//! when rendering, and they never touch the lander.

use std::cell::Cell;
use std::f64::consts::PI;
use std::rc::Rc;

use wrapped2d::b2;
use wrapped2d::dynamics::world::callbacks::ContactAccess;
use wrapped2d::user_data::{UserData, UserDataTypes};

use crate::env::{Env, EnvError, StepOutcome};
use crate::np_random::NpRandom;
use crate::space::Space;

const FPS: f64 = 50.0;
/// Pixels per Box2D metre: every length below is in pixels, divided by it.
const SCALE: f64 = 30.0;
const MAIN_ENGINE_POWER: f64 = 13.0;
const SIDE_ENGINE_POWER: f64 = 0.6;
/// Bound of each component of the random force applied at reset.
const INITIAL_RANDOM: f64 = 1000.0;
const LANDER_POLY: [(f64, f64); 6] = [(-14.0, 17.0), (-17.0, 0.0), (-17.0, -10.0), (17.0, -10.0), (17.0, 0.0), (14.0, 17.0)];
const LEG_AWAY: f64 = 20.0;
const LEG_DOWN: f64 = 18.0;
const LEG_W: f64 = 2.0;
const LEG_H: f64 = 8.0;
const LEG_SPRING_TORQUE: f64 = 40.0;
const SIDE_ENGINE_HEIGHT: f64 = 14.0;
/// gymnasium offsets the side-engine impulse by 17 px along the lander's
/// axis where SIDE_ENGINE_HEIGHT (14) was presumably meant; kept, since it is
/// part of the environment's dynamics (an orientation-dependent torque).
const SIDE_ENGINE_X_OFFSET: f64 = 17.0;
const SIDE_ENGINE_AWAY: f64 = 12.0;
const MAIN_ENGINE_Y_LOCATION: f64 = 4.0;
const VIEWPORT_W: f64 = 600.0;
const VIEWPORT_H: f64 = 400.0;
const TERRAIN_CHUNKS: usize = 11;
/// Box2D solver iterations per step, as gymnasium sets them.
const VELOCITY_ITERATIONS: i32 = 6 * 30;
const POSITION_ITERATIONS: i32 = 2 * 30;

/// gymnasium's TimeLimit for LunarLander-v3, in steps (20 s at 50 steps a second).
pub const MAX_EPISODE_STEPS: u32 = 1000;

/// gymnasium's keyword options for `LunarLander-v3`.
#[derive(Clone, Debug, PartialEq)]
pub struct LunarLanderOptions {
    /// A Box(2) action in [-1, 1], (main, lateral) throttle, instead of
    /// Discrete(4): the main engine is off up to 0 and runs at 50-100% from 0 to 1;
    /// the left (below -0.5) or right (above 0.5) engine fires at 50-100%, none
    /// between. Default false.
    pub continuous: bool,
    /// Must lie in (-12, 0), as gymnasium asserts.
    pub gravity: f64,
    /// Wind and turbulence: while neither leg touches the ground, a horizontal
    /// force up to `wind_power` and a torque up to `turbulence_power` follow a
    /// non-periodic curve from phases drawn at reset. Default false.
    pub enable_wind: bool,
    /// Maximum horizontal wind force; gymnasium recommends [0, 20].
    pub wind_power: f64,
    /// Maximum wind torque; gymnasium recommends [0, 2].
    pub turbulence_power: f64,
}

impl Default for LunarLanderOptions {
    fn default() -> Self {
        Self { continuous: false, gravity: -10.0, enable_wind: false, wind_power: 15.0, turbulence_power: 1.5 }
    }
}

impl LunarLanderOptions {
    /// gymnasium's bounds: gravity outside (-12, 0) is an error, as gymnasium
    /// asserts; wind outside the recommended ranges only draws a warning, as
    /// in gymnasium, and is returned as one.
    pub fn validate(&self) -> Result<Vec<String>, (&'static str, String)> {
        if !(self.gravity > -12.0 && self.gravity < 0.0) {
            return Err(("gravity", format!("must be between -12 and 0 (exclusive), got {}", self.gravity)));
        }
        let mut warnings = vec![];
        if !(0.0..=20.0).contains(&self.wind_power) {
            warnings.push(format!("wind_power {} is outside the recommended range 0 to 20", self.wind_power));
        }
        if !(0.0..=2.0).contains(&self.turbulence_power) {
            warnings.push(format!("turbulence_power {} is outside the recommended range 0 to 2", self.turbulence_power));
        }
        Ok(warnings)
    }
}

/// Which body a Box2D callback is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Part {
    Moon,
    Lander,
    Leg(usize),
}

struct Tags;

impl UserDataTypes for Tags {
    type BodyData = Part;
    type JointData = ();
    type FixtureData = ();
}

/// What the contact listener reports back to the environment, with
/// gymnasium's semantics: any contact of the lander body ends the game; each
/// leg's flag follows the last begin/end event that involved it.
#[derive(Default)]
struct ContactFlags {
    game_over: Cell<bool>,
    leg_contact: [Cell<bool>; 2],
}

struct ContactDetector(Rc<ContactFlags>);

impl b2::ContactListener<Tags> for ContactDetector {
    fn begin_contact(&mut self, contact: ContactAccess<Tags>) {
        let parts = [*contact.body_a.user_data(), *contact.body_b.user_data()];
        if parts.contains(&Part::Lander) {
            self.0.game_over.set(true);
        }
        for (i, flag) in self.0.leg_contact.iter().enumerate() {
            if parts.contains(&Part::Leg(i)) {
                flag.set(true);
            }
        }
    }

    fn end_contact(&mut self, contact: ContactAccess<Tags>) {
        let parts = [*contact.body_a.user_data(), *contact.body_b.user_data()];
        for (i, flag) in self.0.leg_contact.iter().enumerate() {
            if parts.contains(&Part::Leg(i)) {
                flag.set(false);
            }
        }
    }
}

/// One episode's Box2D world.
struct Physics {
    world: b2::World<Tags>,
    lander: b2::BodyHandle,
    contacts: Rc<ContactFlags>,
}

/// Where the lander starts: the top centre of the viewport.
const INITIAL_X: f64 = VIEWPORT_W / SCALE / 2.0;
const INITIAL_Y: f64 = VIEWPORT_H / SCALE;

/// One leg (`side` -1 left, 1 right), sprung to the lander by a motor.
fn add_leg(world: &mut b2::World<Tags>, lander: b2::BodyHandle, index: usize, side: f64) {
    let mut leg_def = b2::BodyDef::new();
    leg_def.body_type = b2::BodyType::Dynamic;
    leg_def.position = vec2(INITIAL_X - side * LEG_AWAY / SCALE, INITIAL_Y);
    leg_def.angle = (side * 0.05) as f32;
    let leg = world.create_body_with(&leg_def, Part::Leg(index));
    {
        let mut body = world.body_mut(leg);
        let mut def = b2::FixtureDef::new();
        def.density = 1.0;
        def.restitution = 0.0;
        def.filter.category_bits = 0x0020;
        def.filter.mask_bits = 0x0001;
        body.create_fixture(&b2::PolygonShape::new_box((LEG_W / SCALE) as f32, (LEG_H / SCALE) as f32), &mut def);
    }
    let mut joint = b2::RevoluteJointDef::new(lander, leg);
    joint.local_anchor_a = vec2(0.0, 0.0);
    joint.local_anchor_b = vec2(side * LEG_AWAY / SCALE, LEG_DOWN / SCALE);
    // pybox2d's revoluteJointDef sets the reference angle to the
    // bodies' relative angle at creation; the lander starts level.
    joint.reference_angle = leg_def.angle;
    joint.enable_motor = true;
    joint.enable_limit = true;
    joint.max_motor_torque = LEG_SPRING_TORQUE as f32;
    joint.motor_speed = (0.3 * side) as f32; // low enough not to jump back into the sky
    // The legs swing within these angles (gymnasium's "esoteric numbers").
    let (lower, upper) = if index == 0 { (0.9 - 0.5, 0.9) } else { (-0.9, -0.9 + 0.5) };
    joint.lower_angle = lower as f32;
    joint.upper_angle = upper as f32;
    world.create_joint(&joint);
}

fn vec2(x: f64, y: f64) -> b2::Vec2 {
    // pybox2d rounds every Python float to float32 on the way into Box2D.
    b2::Vec2 { x: x as f32, y: y as f32 }
}

/// LunarLander-v3 without its TimeLimit (`make` adds it). Observation (8):
/// position relative to the pad in half-viewport units, velocities and angular
/// velocity scaled as gymnasium scales them, angle (rad), and a 0/1 contact
/// flag per leg. Action: Discrete(4) (nothing, left engine, main engine, right
/// engine), or a Box(2) with `continuous`. Terminates with -100 when the body
/// (not a leg) touches the ground or the lander leaves the viewport sideways,
/// with +100 once it comes to rest (Box2D puts it to sleep).
pub struct LunarLander {
    options: LunarLanderOptions,
    rng: NpRandom,
    physics: Option<Physics>,
    helipad_y: f64,
    prev_shaping: Option<f64>,
    wind_idx: i64,
    torque_idx: i64,
    /// The episode has terminated; stepping on is an error (gymnasium
    /// would keep simulating a crashed lander).
    terminated: bool,
    observation_space: Space,
    action_space: Space,
}

// SAFETY: the Box2D world, its listener and the `Rc` shared with it are
// created, used and dropped only through `&mut self`: nothing inside is ever
// reachable from two threads at once, so moving the whole environment to
// another thread is sound. Box2D 2.3 keeps no global mutable state.
unsafe impl Send for LunarLander {}

impl LunarLander {
    /// `options` must have passed [`LunarLanderOptions::validate`].
    pub fn new(options: LunarLanderOptions) -> Self {
        let bound = |v: f64| v as f32;
        let high = [2.5, 2.5, 10.0, 10.0, 2.0 * PI, 10.0, 1.0, 1.0].map(bound).to_vec();
        let low = [-2.5, -2.5, -10.0, -10.0, -2.0 * PI, -10.0, 0.0, 0.0].map(bound).to_vec();
        let action_space = if options.continuous { Space::uniform_box(2, -1.0, 1.0) } else { Space::Discrete { n: 4 } };
        Self {
            options,
            rng: NpRandom::new(0),
            physics: None,
            helipad_y: 0.0,
            prev_shaping: None,
            wind_idx: 0,
            torque_idx: 0,
            terminated: true,
            observation_space: Space::vector(low, high),
            action_space,
        }
    }

    /// Builds the world for a new episode, drawing terrain and the initial
    /// push from the environment's generator (in gymnasium's order: the
    /// terrain, the push, then the wind's phases).
    fn build_world(&mut self) -> Physics {
        let mut world = b2::World::<Tags>::new(&vec2(0.0, self.options.gravity));
        let contacts = Rc::new(ContactFlags::default());
        world.set_contact_listener(Box::new(ContactDetector(contacts.clone())));
        self.add_terrain(&mut world);
        let lander = self.add_lander(&mut world);
        if self.options.enable_wind {
            self.wind_idx = self.rng.integers(-9999, 9999);
            self.torque_idx = self.rng.integers(-9999, 9999);
        }
        for (index, side) in [-1.0f64, 1.0].into_iter().enumerate() {
            add_leg(&mut world, lander, index, side);
        }
        Physics { world, lander, contacts }
    }

    /// The moon: 12 random heights, flattened around the helipad, smoothed
    /// over neighbours (index -1 wraps to the last height, as in Python).
    fn add_terrain(&mut self, world: &mut b2::World<Tags>) {
        let w = VIEWPORT_W / SCALE;
        let h = VIEWPORT_H / SCALE;
        let mut height: Vec<f64> = (0..=TERRAIN_CHUNKS).map(|_| self.rng.uniform(0.0, h / 2.0)).collect();
        let chunk_x: Vec<f64> = (0..TERRAIN_CHUNKS).map(|i| w / (TERRAIN_CHUNKS - 1) as f64 * i as f64).collect();
        self.helipad_y = h / 4.0;
        let mid = TERRAIN_CHUNKS / 2;
        height[mid - 2..=mid + 2].fill(self.helipad_y);
        let at = |i: isize| height[i.rem_euclid(height.len() as isize) as usize];
        let smooth_y: Vec<f64> = (0..TERRAIN_CHUNKS as isize).map(|i| 0.33 * (at(i - 1) + at(i) + at(i + 1))).collect();

        let moon = world.create_body_with(&b2::BodyDef::new(), Part::Moon);
        let mut moon = world.body_mut(moon);
        // pybox2d's `shapes=` fixture: default density 0, friction 0.2.
        moon.create_fixture(&b2::EdgeShape::new_with(&vec2(0.0, 0.0), &vec2(w, 0.0)), &mut b2::FixtureDef::new());
        for i in 0..TERRAIN_CHUNKS - 1 {
            let edge = b2::EdgeShape::new_with(&vec2(chunk_x[i], smooth_y[i]), &vec2(chunk_x[i + 1], smooth_y[i + 1]));
            let mut def = b2::FixtureDef::new();
            def.density = 0.0;
            def.friction = 0.1;
            moon.create_fixture(&edge, &mut def);
        }
    }

    /// The lander at the top centre, given its random initial push.
    fn add_lander(&mut self, world: &mut b2::World<Tags>) -> b2::BodyHandle {
        let mut lander_def = b2::BodyDef::new();
        lander_def.body_type = b2::BodyType::Dynamic;
        lander_def.position = vec2(INITIAL_X, INITIAL_Y);
        let lander = world.create_body_with(&lander_def, Part::Lander);
        let mut body = world.body_mut(lander);
        let points: Vec<b2::Vec2> = LANDER_POLY.iter().map(|&(x, y)| vec2(x / SCALE, y / SCALE)).collect();
        let mut def = b2::FixtureDef::new();
        def.density = 5.0;
        def.friction = 0.1;
        def.restitution = 0.0;
        def.filter.category_bits = 0x0010;
        def.filter.mask_bits = 0x0001; // collide only with the ground
        body.create_fixture(&b2::PolygonShape::new_with(&points), &mut def);
        let fx = self.rng.uniform(-INITIAL_RANDOM, INITIAL_RANDOM);
        let fy = self.rng.uniform(-INITIAL_RANDOM, INITIAL_RANDOM);
        body.apply_force_to_center(&vec2(fx, fy), true);
        lander
    }

    fn apply_wind(&mut self, physics: &mut Physics) {
        let on_ground = physics.contacts.leg_contact.iter().any(Cell::get);
        if !self.options.enable_wind || on_ground {
            return;
        }
        // tanh(sin(2k x) + sin(πk x)) with k = 0.01: never periodic.
        let gust = |idx: i64| (((0.02 * idx as f64).sin()) + (PI * 0.01 * idx as f64).sin()).tanh();
        let wind = gust(self.wind_idx) * self.options.wind_power;
        self.wind_idx += 1;
        let torque = gust(self.torque_idx) * self.options.turbulence_power;
        self.torque_idx += 1;
        let mut lander = physics.world.body_mut(physics.lander);
        lander.apply_force_to_center(&vec2(wind, 0.0), true);
        lander.apply_torque(torque as f32, true);
    }

    /// The engines' throttles for an already validated action: (main power,
    /// side power, side direction -1 left / +1 right).
    fn throttles(&self, action: &[f32]) -> (f64, f64, f64) {
        if self.options.continuous {
            let main = action[0].clamp(-1.0, 1.0) as f64;
            let lateral = action[1].clamp(-1.0, 1.0) as f64;
            let m_power = if main > 0.0 { (main.clamp(0.0, 1.0) + 1.0) * 0.5 } else { 0.0 };
            let (s_power, direction) = if lateral.abs() > 0.5 { (lateral.abs().clamp(0.5, 1.0), lateral.signum()) } else { (0.0, 0.0) };
            (m_power, s_power, direction)
        } else {
            match action[0] as u8 {
                1 => (0.0, 1.0, -1.0),
                2 => (1.0, 0.0, 0.0),
                3 => (0.0, 1.0, 1.0),
                _ => (0.0, 0.0, 0.0),
            }
        }
    }

    /// One step of gymnasium's `step`, on an action already checked.
    fn advance(&mut self, physics: &mut Physics, action: &[f32], obs: &mut [f32]) -> StepOutcome {
        self.apply_wind(physics);
        let (m_power, s_power, direction) = self.throttles(action);
        let angle = physics.world.body(physics.lander).angle() as f64;
        // tip: the lander's axis; side: perpendicular to it.
        let tip = (angle.sin(), angle.cos());
        let side = (-tip.1, tip.0);
        let dispersion = [self.rng.uniform(-1.0, 1.0) / SCALE, self.rng.uniform(-1.0, 1.0) / SCALE];
        {
            let mut lander = physics.world.body_mut(physics.lander);
            let pos = *lander.position();
            let (px, py) = (pos.x as f64, pos.y as f64);
            if m_power > 0.0 {
                let reach = MAIN_ENGINE_Y_LOCATION / SCALE + 2.0 * dispersion[0];
                let ox = tip.0 * reach + side.0 * dispersion[1];
                let oy = -tip.1 * reach - side.1 * dispersion[1];
                let impulse = vec2(-ox * MAIN_ENGINE_POWER * m_power, -oy * MAIN_ENGINE_POWER * m_power);
                lander.apply_linear_impulse(&impulse, &vec2(px + ox, py + oy), true);
            }
            if s_power > 0.0 {
                let lever = 3.0 * dispersion[1] + direction * SIDE_ENGINE_AWAY / SCALE;
                let ox = tip.0 * dispersion[0] + side.0 * lever;
                let oy = -tip.1 * dispersion[0] - side.1 * lever;
                let at = vec2(px + ox - tip.0 * SIDE_ENGINE_X_OFFSET / SCALE, py + oy + tip.1 * SIDE_ENGINE_HEIGHT / SCALE);
                let impulse = vec2(-ox * SIDE_ENGINE_POWER * s_power, -oy * SIDE_ENGINE_POWER * s_power);
                lander.apply_linear_impulse(&impulse, &at, true);
            }
        }
        physics.world.step((1.0 / FPS) as f32, VELOCITY_ITERATIONS, POSITION_ITERATIONS);

        let lander = physics.world.body(physics.lander);
        let (pos, vel) = (*lander.position(), *lander.linear_velocity());
        let half_w = VIEWPORT_W / SCALE / 2.0;
        let half_h = VIEWPORT_H / SCALE / 2.0;
        let legs = [&physics.contacts.leg_contact[0], &physics.contacts.leg_contact[1]].map(|c| if c.get() { 1.0 } else { 0.0 });
        let state = [
            (pos.x as f64 - half_w) / half_w,
            (pos.y as f64 - (self.helipad_y + LEG_DOWN / SCALE)) / half_h,
            vel.x as f64 * half_w / FPS,
            vel.y as f64 * half_h / FPS,
            lander.angle() as f64,
            20.0 * lander.angular_velocity() as f64 / FPS,
            legs[0],
            legs[1],
        ];
        for (o, s) in obs.iter_mut().zip(state) {
            *o = s as f32;
        }
        // Potential-based shaping: closer, slower, more level, legs down.
        let shaping = -100.0 * (state[0] * state[0] + state[1] * state[1]).sqrt()
            - 100.0 * (state[2] * state[2] + state[3] * state[3]).sqrt()
            - 100.0 * state[4].abs()
            + 10.0 * state[6]
            + 10.0 * state[7];
        let mut reward = self.prev_shaping.map_or(0.0, |prev| shaping - prev);
        self.prev_shaping = Some(shaping);
        reward -= m_power * 0.30; // fuel
        reward -= s_power * 0.03;
        let mut terminated = false;
        if physics.contacts.game_over.get() || state[0].abs() >= 1.0 {
            terminated = true;
            reward = -100.0;
        }
        if !lander.is_awake() {
            terminated = true;
            reward = 100.0;
        }
        StepOutcome { reward, terminated, truncated: false }
    }
}

impl Env for LunarLander {
    fn id(&self) -> &str {
        "LunarLander-v3"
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
        self.physics = None; // gymnasium builds a new world on every reset
        self.prev_shaping = None;
        let mut physics = self.build_world();
        // gymnasium's reset returns the observation after one no-op step.
        let noop = [0.0f32; 2];
        let noop = if self.options.continuous { &noop[..] } else { &noop[..1] };
        let out = self.advance(&mut physics, noop, obs);
        self.terminated = out.terminated;
        self.physics = Some(physics);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        self.action_space.check_action(action).map_err(|e| EnvError::InvalidAction { env: self.id().into(), message: e.0 })?;
        if self.terminated {
            return Err(EnvError::NeedsReset { env: self.id().into() });
        }
        let mut physics = self.physics.take().ok_or_else(|| EnvError::NeedsReset { env: self.id().into() })?;
        let out = self.advance(&mut physics, action, obs);
        self.physics = Some(physics);
        self.terminated = out.terminated;
        Ok(out)
    }
}

/// gymnasium's hand-written `heuristic(env, s)` controller, re-implemented:
/// steer toward the pad while hovering at a height proportional to the
/// horizontal offset, then only brake the fall once a leg touches. Computed in
/// f32 as numpy computes it on the float32 observation. Writes one number
/// (discrete) or two (continuous) into `action`.
pub fn heuristic(s: &[f32], continuous: bool, action: &mut [f32]) {
    let angle_targ = (s[0] * 0.5 + s[2] * 1.0).clamp(-0.4, 0.4); // more than 22 degrees is bad
    let hover_targ = 0.55 * s[0].abs();
    let mut angle_todo = (angle_targ - s[4]) * 0.5 - s[5] * 1.0;
    let mut hover_todo = (hover_targ - s[1]) * 0.5 - s[3] * 0.5;
    if s[6] != 0.0 || s[7] != 0.0 {
        angle_todo = 0.0;
        hover_todo = -s[3] * 0.5;
    }
    if continuous {
        action[0] = (hover_todo * 20.0 - 1.0).clamp(-1.0, 1.0);
        action[1] = (-angle_todo * 20.0).clamp(-1.0, 1.0);
    } else {
        action[0] = if hover_todo > angle_todo.abs() && hover_todo > 0.05 {
            2.0
        } else if angle_todo < -0.05 {
            3.0
        } else if angle_todo > 0.05 {
            1.0
        } else {
            0.0
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_heuristic(continuous: bool, seed: u64) -> (f64, usize, bool) {
        let mut env = LunarLander::new(LunarLanderOptions { continuous, ..Default::default() });
        let mut obs = [0f32; 8];
        let mut action = [0f32; 2];
        env.reset(Some(seed), &mut obs);
        let (mut total, mut steps) = (0.0, 0);
        loop {
            heuristic(&obs, continuous, &mut action);
            let n = if continuous { 2 } else { 1 };
            let out = env.step(&action[..n], &mut obs).unwrap();
            total += out.reward;
            steps += 1;
            if out.terminated || steps == 1000 {
                return (total, steps, out.reward == 100.0);
            }
        }
    }

    #[test]
    fn heuristic_lands_and_the_lander_falls_asleep() {
        for continuous in [false, true] {
            let (total, steps, landed) = run_heuristic(continuous, 1);
            assert!(landed && total > 200.0, "continuous={continuous}: return {total} after {steps} steps");
        }
    }

    #[test]
    fn same_seed_same_episode() {
        assert_eq!(run_heuristic(false, 7), run_heuristic(false, 7));
    }

    /// (the moon's helipad height, observations) of 40 no-op steps from seed 5.
    fn falling(options: LunarLanderOptions) -> (f64, Vec<[f32; 8]>) {
        let mut env = LunarLander::new(options);
        let mut obs = [0f32; 8];
        env.reset(Some(5), &mut obs);
        let mut seen = vec![obs];
        for _ in 0..40 {
            env.step(&[0.0], &mut obs).unwrap();
            seen.push(obs);
        }
        (env.helipad_y, seen)
    }

    #[test]
    fn another_gravity_and_wind_change_the_fall_and_nothing_else() {
        let (moon, calm) = falling(LunarLanderOptions::default());
        let (weak_moon, weak) = falling(LunarLanderOptions { gravity: -5.0, ..Default::default() });
        let (windy_moon, windy) =
            falling(LunarLanderOptions { enable_wind: true, wind_power: 20.0, turbulence_power: 0.0, ..Default::default() });
        // The same terrain and the same push at the start (the wind's phases are drawn after both).
        assert_eq!((moon, moon), (weak_moon, windy_moon));
        assert!(
            (calm[0][0] - weak[0][0]).abs() < 1e-3 && (calm[0][0] - windy[0][0]).abs() < 1e-2,
            "{:?} {:?} {:?}",
            calm[0],
            weak[0],
            windy[0]
        );
        // Half the gravity: it falls slower; the sideways motion is the push's alone.
        assert!(weak[40][3] > calm[40][3] + 0.1, "vertical speed after 40 steps: {} at g -5, {} at g -10", weak[40][3], calm[40][3]);
        assert!((weak[40][2] - calm[40][2]).abs() < 1e-3, "horizontal speed {} and {}", weak[40][2], calm[40][2]);
        // The wind (a steady gust here, no turbulence) pushes it sideways, not up or down.
        assert!((windy[40][2] - calm[40][2]).abs() > 0.05, "horizontal speed {} in wind, {} calm", windy[40][2], calm[40][2]);
        assert!((windy[40][3] - calm[40][3]).abs() < 1e-3, "vertical speed {} in wind, {} calm", windy[40][3], calm[40][3]);
    }

    #[test]
    fn doing_nothing_crashes_with_minus_100() {
        let mut env = LunarLander::new(LunarLanderOptions::default());
        let mut obs = [0f32; 8];
        env.reset(Some(0), &mut obs);
        // Reset state: near the top centre, legs in the air.
        assert!(obs[0].abs() < 0.05 && obs[1] > 1.3 && obs[6] == 0.0 && obs[7] == 0.0, "{obs:?}");
        let mut last = None;
        for _ in 0..1000 {
            let out = env.step(&[0.0], &mut obs).unwrap();
            if out.terminated {
                last = Some(out.reward);
                break;
            }
        }
        assert_eq!(last, Some(-100.0));
        assert!(matches!(env.step(&[0.0], &mut obs), Err(EnvError::NeedsReset { .. })));
    }

    #[test]
    fn bad_actions_and_options_are_errors() {
        let mut env = LunarLander::new(LunarLanderOptions::default());
        let mut obs = [0f32; 8];
        env.reset(Some(0), &mut obs);
        assert!(env.step(&[4.0], &mut obs).is_err());
        assert!(env.step(&[1.5], &mut obs).is_err());
        let mut env = LunarLander::new(LunarLanderOptions { continuous: true, ..Default::default() });
        env.reset(Some(0), &mut obs);
        assert!(env.step(&[f32::NAN, 0.0], &mut obs).is_err());
        assert!(env.step(&[0.0], &mut obs).is_err());
        // Out-of-range continuous actions are clipped, as in gymnasium.
        assert!(env.step(&[3.0, -3.0], &mut obs).is_ok());
        let bad = LunarLanderOptions { gravity: 1.0, ..Default::default() };
        assert_eq!(bad.validate().unwrap_err().0, "gravity");
        let bad = LunarLanderOptions { gravity: -12.0, ..Default::default() };
        assert_eq!(bad.validate().unwrap_err().0, "gravity");
        let strong = LunarLanderOptions { wind_power: 25.0, ..Default::default() };
        assert_eq!(strong.validate().unwrap().len(), 1);
    }
}
