//! CartPole-v1, faithful to gymnasium 1.x `classic_control/cartpole.py`:
//! same constants, Euler integration, termination thresholds, reward 1 on
//! every step (including the one that terminates), TimeLimit 500 (applied by
//! the registry). State is kept in f64 as gymnasium keeps it, observations
//! are handed out as f32 as gymnasium returns them, and resets draw from
//! numpy's generator exactly as gymnasium's do.

use crate::env::{Env, EnvError, StepOutcome};
use crate::np_random::NpRandom;
use crate::space::Space;

const GRAVITY: f64 = 9.8;
const MASS_CART: f64 = 1.0;
const MASS_POLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASS_POLE + MASS_CART;
/// Half the pole's length, as in gymnasium.
const HALF_POLE_LENGTH: f64 = 0.5;
const POLE_MASS_LENGTH: f64 = MASS_POLE * HALF_POLE_LENGTH;
const FORCE_MAG: f64 = 10.0;
/// Seconds between state updates.
pub const TAU: f64 = 0.02;
/// 12 degrees.
const THETA_THRESHOLD_RADIANS: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
const X_THRESHOLD: f64 = 2.4;
/// Reset draws every state component uniformly from [-0.05, 0.05].
const RESET_BOUND: f64 = 0.05;

/// gymnasium's TimeLimit for CartPole-v1, in steps (10 s of simulated time).
pub const MAX_EPISODE_STEPS: u32 = 500;

/// CartPole-v1 without its TimeLimit (`make` adds it). Observation: cart
/// position (m), cart velocity (m/s), pole angle (rad, 0 upright), pole angular
/// velocity (rad/s). Action: Discrete(2), 0 pushes the cart left, 1 right, with
/// 10 N. Terminates when the cart leaves ±2.4 m or the pole tilts past ±12°.
pub struct CartPole {
    state: [f64; 4],
    /// numpy's generator, seeded as gymnasium seeds it: same seed, same episode.
    rng: NpRandom,
    /// gymnasium's `sutton_barto_reward` option: 0 per step, -1 on failure.
    sutton_barto_reward: bool,
    /// The episode has terminated. gymnasium lets callers step on (with a
    /// warning and reward 0); here that is an error, since it is always a bug.
    terminated: bool,
    observation_space: Space,
    action_space: Space,
}

impl CartPole {
    /// An environment with gymnasium's `sutton_barto_reward` option (0 per step,
    /// -1 on failure, instead of 1 per step). It must be reset before the first
    /// step: until then `step` returns `NeedsReset`.
    pub fn new(sutton_barto_reward: bool) -> Self {
        // Observation bounds: twice the termination thresholds for x and theta,
        // unbounded velocities, as gymnasium declares them.
        let high = [(X_THRESHOLD * 2.0) as f32, f32::MAX, (THETA_THRESHOLD_RADIANS * 2.0) as f32, f32::MAX];
        Self {
            state: [0.0; 4],
            rng: NpRandom::new(0),
            sutton_barto_reward,
            terminated: true,
            observation_space: Space::vector(high.iter().map(|h| -h).collect(), high.to_vec()),
            action_space: Space::Discrete { n: 2 },
        }
    }

    fn write_obs(&self, obs: &mut [f32]) {
        for (o, s) in obs.iter_mut().zip(self.state.iter()) {
            *o = *s as f32;
        }
    }
}

impl Env for CartPole {
    fn id(&self) -> &str {
        "CartPole-v1"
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
        for s in self.state.iter_mut() {
            *s = self.rng.uniform(-RESET_BOUND, RESET_BOUND);
        }
        self.terminated = false;
        self.write_obs(obs);
    }

    fn reward_function(&self, _obs: &[f32], _action: &[f32]) -> Option<f64> {
        // 1 on every step (the Sutton-Barto variant depends on termination).
        (!self.sutton_barto_reward).then_some(1.0)
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        self.action_space.check_action(action).map_err(|e| EnvError::InvalidAction { env: self.id().into(), message: e.0 })?;
        if self.terminated {
            return Err(EnvError::NeedsReset { env: self.id().into() });
        }
        let [x, x_dot, theta, theta_dot] = self.state;
        let force = if action[0] == 1.0 { FORCE_MAG } else { -FORCE_MAG };
        let (sin_theta, cos_theta) = (theta.sin(), theta.cos());
        // Products grouped as gymnasium groups them (θ̇² and cos² first): the
        // same rounding, so long episodes stay identical.
        let temp = (force + POLE_MASS_LENGTH * (theta_dot * theta_dot) * sin_theta) / TOTAL_MASS;
        let theta_acc =
            (GRAVITY * sin_theta - cos_theta * temp) / (HALF_POLE_LENGTH * (4.0 / 3.0 - MASS_POLE * (cos_theta * cos_theta) / TOTAL_MASS));
        let x_acc = temp - POLE_MASS_LENGTH * theta_acc * cos_theta / TOTAL_MASS;
        // Explicit Euler, in gymnasium's order: positions use the old velocities.
        self.state = [x + TAU * x_dot, x_dot + TAU * x_acc, theta + TAU * theta_dot, theta_dot + TAU * theta_acc];
        let [x, _, theta, _] = self.state;
        let terminated =
            !(-X_THRESHOLD..=X_THRESHOLD).contains(&x) || !(-THETA_THRESHOLD_RADIANS..=THETA_THRESHOLD_RADIANS).contains(&theta);
        self.terminated = terminated;
        let reward = match (self.sutton_barto_reward, terminated) {
            (false, _) => 1.0,
            (true, false) => 0.0,
            (true, true) => -1.0,
        };
        self.write_obs(obs);
        Ok(StepOutcome { reward, terminated, truncated: false })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_step_matches_hand_computation() {
        let mut env = CartPole::new(false);
        let mut obs = [0f32; 4];
        env.reset(Some(0), &mut obs);
        env.state = [0.0, 0.0, 0.0, 0.0];
        let out = env.step(&[1.0], &mut obs).unwrap();
        // theta = 0: temp = 10/1.1; theta_acc = -temp / (0.5 (4/3 - 0.1/1.1));
        // x_acc = temp - 0.05 theta_acc / 1.1. Positions move only next step.
        let temp = 10.0 / 1.1;
        let theta_acc = -temp / (0.5 * (4.0 / 3.0 - 0.1 / 1.1));
        let x_acc = temp - 0.05 * theta_acc / 1.1;
        assert_eq!(env.state[0], 0.0);
        assert!((env.state[1] - 0.02 * x_acc).abs() < 1e-12);
        assert_eq!(env.state[2], 0.0);
        assert!((env.state[3] - 0.02 * theta_acc).abs() < 1e-12);
        assert_eq!(out, StepOutcome { reward: 1.0, terminated: false, truncated: false });
    }

    #[test]
    fn terminates_past_thresholds_with_reward_one() {
        let mut env = CartPole::new(false);
        let mut obs = [0f32; 4];
        env.reset(Some(1), &mut obs);
        env.state = [2.39, 1.0, 0.0, 0.0];
        let out = env.step(&[1.0], &mut obs).unwrap();
        assert!(out.terminated);
        assert_eq!(out.reward, 1.0);
        assert!(matches!(env.step(&[0.0], &mut obs), Err(EnvError::NeedsReset { .. })));
    }

    #[test]
    fn reset_is_deterministic_and_small() {
        let mut a = CartPole::new(false);
        let mut b = CartPole::new(false);
        let (mut oa, mut ob) = ([0f32; 4], [0f32; 4]);
        a.reset(Some(42), &mut oa);
        b.reset(Some(42), &mut ob);
        assert_eq!(oa, ob);
        assert!(oa.iter().all(|v| v.abs() <= 0.05));
    }

    #[test]
    fn bad_actions_are_errors() {
        let mut env = CartPole::new(false);
        let mut obs = [0f32; 4];
        env.reset(Some(0), &mut obs);
        assert!(matches!(env.step(&[2.0], &mut obs), Err(EnvError::InvalidAction { .. })));
        assert!(matches!(env.step(&[f32::NAN], &mut obs), Err(EnvError::InvalidAction { .. })));
    }
}
