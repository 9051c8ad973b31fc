//! Pendulum-v1, faithful to gymnasium 1.x `classic_control/pendulum.py`:
//! swing-up with torque in [-2, 2], observation [cos θ, sin θ, θ̇], reward
//! -(θ² + 0.1 θ̇² + 0.001 u²) with θ normalized to [-π, π), no termination,
//! TimeLimit 200 (applied by the registry). Arithmetic follows numpy's
//! promotion rules as gymnasium runs them: the torque arrives as float32 and
//! the terms that touch only it stay float32, the rest is float64.

use std::f64::consts::PI;

use crate::env::{Env, EnvError, StepOutcome};
use crate::np_random::NpRandom;
use crate::space::Space;

const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f32 = 2.0;
/// Seconds per step (gymnasium's `dt`): θ̇ advances by it, then θ by the new θ̇ (semi-implicit Euler).
pub const DT: f64 = 0.05;
const MASS: f64 = 1.0;
const LENGTH: f64 = 1.0;
/// Reset draws θ from [-π, π] and θ̇ from [-1, 1].
const RESET_THETA: f64 = PI;
const RESET_THETA_DOT: f64 = 1.0;

/// gymnasium's TimeLimit for Pendulum-v1, in steps (10 s of simulated time).
pub const MAX_EPISODE_STEPS: u32 = 200;
/// Default of the `g` option, m/s², as in gymnasium.
pub const DEFAULT_GRAVITY: f64 = 10.0;

/// Pendulum-v1 without its TimeLimit (`make` adds it). θ is 0 upright, in
/// radians; θ̇ is clipped to ±8 rad/s. The action is a Box(1) torque, N·m, in
/// [-2, 2]: any finite number is accepted and clipped to that range.
pub struct Pendulum {
    theta: f64,
    theta_dot: f64,
    gravity: f64,
    rng: NpRandom,
    observation_space: Space,
    action_space: Space,
}

/// gymnasium's `angle_normalize`: Python's floored modulo into [-π, π).
fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

impl Pendulum {
    /// A pendulum under `gravity`, m/s² (the `g` option). Call `reset` before
    /// stepping: until then it stands upright and still.
    pub fn new(gravity: f64) -> Self {
        Self {
            theta: 0.0,
            theta_dot: 0.0,
            gravity,
            rng: NpRandom::new(0),
            observation_space: Space::vector(vec![-1.0, -1.0, -MAX_SPEED as f32], vec![1.0, 1.0, MAX_SPEED as f32]),
            action_space: Space::uniform_box(1, -MAX_TORQUE, MAX_TORQUE),
        }
    }

    fn write_obs(&self, obs: &mut [f32]) {
        obs[0] = self.theta.cos() as f32;
        obs[1] = self.theta.sin() as f32;
        obs[2] = self.theta_dot as f32;
    }
}

impl Env for Pendulum {
    fn id(&self) -> &str {
        "Pendulum-v1"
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
        self.theta = self.rng.uniform(-RESET_THETA, RESET_THETA);
        self.theta_dot = self.rng.uniform(-RESET_THETA_DOT, RESET_THETA_DOT);
        self.write_obs(obs);
    }

    fn reward_function(&self, obs: &[f32], action: &[f32]) -> Option<f64> {
        // The observation gives θ back through atan2, already in [-π, π].
        let theta = (obs[1] as f64).atan2(obs[0] as f64);
        let u = action[0].clamp(-MAX_TORQUE, MAX_TORQUE);
        Some(-(theta * theta + 0.1 * (obs[2] as f64).powi(2) + (0.001f32 * (u * u)) as f64))
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        self.action_space.check_action(action).map_err(|e| EnvError::InvalidAction { env: self.id().into(), message: e.0 })?;
        let u = action[0].clamp(-MAX_TORQUE, MAX_TORQUE);
        let (th, thdot) = (self.theta, self.theta_dot);
        let costs = angle_normalize(th).powi(2) + 0.1 * thdot * thdot + (0.001f32 * (u * u)) as f64;
        let torque_term = ((3.0 / (MASS * LENGTH * LENGTH)) as f32 * u) as f64;
        let new_thdot = (thdot + (3.0 * self.gravity / (2.0 * LENGTH) * th.sin() + torque_term) * DT).clamp(-MAX_SPEED, MAX_SPEED);
        self.theta = th + new_thdot * DT;
        self.theta_dot = new_thdot;
        self.write_obs(obs);
        Ok(StepOutcome { reward: -costs, terminated: false, truncated: false })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angle_normalize_is_floored() {
        assert!((angle_normalize(3.0 * PI / 2.0) - -PI / 2.0).abs() < 1e-12);
        assert!((angle_normalize(-3.0 * PI / 2.0) - PI / 2.0).abs() < 1e-12);
        assert_eq!(angle_normalize(0.0), 0.0);
    }

    #[test]
    fn hanging_still_pendulum_costs_pi_squared() {
        let mut env = Pendulum::new(DEFAULT_GRAVITY);
        let mut obs = [0f32; 3];
        env.reset(Some(0), &mut obs);
        env.theta = PI;
        env.theta_dot = 0.0;
        let out = env.step(&[0.0], &mut obs).unwrap();
        // angle_normalize(π) = -π: cost π²; sin(π) ≈ 0 so it stays put.
        assert!((out.reward + PI * PI).abs() < 1e-9);
        assert!(env.theta_dot.abs() < 1e-12);
        // Torque beyond the limit is clipped to 2: θ̇ += 3 * 2 * dt.
        env.theta = 0.0;
        env.step(&[5.0], &mut obs).unwrap();
        assert!((env.theta_dot - 0.3).abs() < 1e-7);
        assert!(env.step(&[f32::NAN], &mut obs).is_err());
    }
}
