//! The environment interface, with gymnasium's semantics: `reset(seed)` gives
//! the first observation; `step(action)` gives the next one, the reward, and
//! two separate flags, `terminated` (the MDP reached a terminal state: do not
//! bootstrap) and `truncated` (cut by a time limit: bootstrap from the final
//! observation).
//!
//! Observations are written into caller-owned buffers so that stepping
//! millions of times allocates nothing.

use crate::space::Space;

#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum EnvError {
    #[error(
        "unknown environment '{id}'; available: {available}; or your own simulator, served by your workers, as \"external:NAME\" with its spaces declared (docs/PROTOCOL.md)"
    )]
    UnknownEnv { id: String, available: String },
    #[error("environment {env}: option '{option}': {message}")]
    BadOption { env: String, option: String, message: String },
    #[error("environment {env}: invalid action: {message}")]
    InvalidAction { env: String, message: String },
    #[error("environment {env}: step called after the episode ended; call reset first")]
    NeedsReset { env: String },
    #[error("environment {env} is served by workers (docs/PROTOCOL.md): it cannot be stepped in this process")]
    External { env: String },
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
}

impl StepOutcome {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

pub trait Env: Send {
    /// The gymnasium id this environment was made from.
    fn id(&self) -> &str;
    fn observation_space(&self) -> &Space;
    fn action_space(&self) -> &Space;
    /// Starts an episode. `Some(seed)` re-seeds the environment's random
    /// stream; `None` continues it (as gymnasium does).
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]);
    /// Takes one action: one number (the index) for discrete spaces, the
    /// vector for boxes. Invalid actions are an error, never a panic.
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError>;
    /// The TimeLimit this environment was registered with, if any.
    fn max_episode_steps(&self) -> Option<u32> {
        None
    }
    /// The true reward as a function of (observation, action), for
    /// environments where it is one (Pendulum, GridWorld, CartPole): what
    /// learned rewards are drawn beside. None where the reward depends on
    /// more than that (LunarLander's shaping depends on the previous step).
    fn reward_function(&self, _obs: &[f32], _action: &[f32]) -> Option<f64> {
        None
    }
    /// The wall time one step should take, for simulators that run on a
    /// clock (uav-landing's clock_speed, as AirSim's ClockSpeed). Rollouts
    /// pace the whole batch of environments to it rather than sleep in each
    /// environment, so one thread overlaps many real-time simulators.
    fn real_time_step(&self) -> Option<std::time::Duration> {
        None
    }
    /// Per-episode measurements besides the return (uav-landing: success and
    /// touchdown error), read once the episode has ended.
    fn episode_metrics(&self) -> Vec<(&'static str, f64)> {
        Vec::new()
    }
}

/// gymnasium's TimeLimit wrapper: sets `truncated` once `max_steps` steps
/// have been taken in the episode. Like gymnasium, it does so even when the
/// same step also terminated the episode.
pub struct TimeLimit<E> {
    inner: E,
    max_steps: u32,
    elapsed: u32,
}

impl<E: Env> TimeLimit<E> {
    pub fn new(inner: E, max_steps: u32) -> Self {
        Self { inner, max_steps, elapsed: 0 }
    }
}

impl<E: Env> Env for TimeLimit<E> {
    fn id(&self) -> &str {
        self.inner.id()
    }
    fn observation_space(&self) -> &Space {
        self.inner.observation_space()
    }
    fn action_space(&self) -> &Space {
        self.inner.action_space()
    }
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        self.elapsed = 0;
        self.inner.reset(seed, obs)
    }
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        let mut out = self.inner.step(action, obs)?;
        self.elapsed += 1;
        if self.elapsed >= self.max_steps {
            out.truncated = true;
        }
        Ok(out)
    }
    fn max_episode_steps(&self) -> Option<u32> {
        Some(self.max_steps)
    }
    fn reward_function(&self, obs: &[f32], action: &[f32]) -> Option<f64> {
        self.inner.reward_function(obs, action)
    }
    fn real_time_step(&self) -> Option<std::time::Duration> {
        self.inner.real_time_step()
    }
    fn episode_metrics(&self) -> Vec<(&'static str, f64)> {
        self.inner.episode_metrics()
    }
}
