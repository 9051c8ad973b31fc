//! The environment interface, with gymnasium's semantics: `reset(seed)` gives
//! the first observation; `step(action)` gives the next one, the reward, and
//! two separate flags, `terminated` (the MDP reached a terminal state: do not
//! bootstrap) and `truncated` (cut by a time limit: bootstrap from the final
//! observation).
//!
//! Observations are written into caller-owned buffers so that stepping
//! millions of times allocates nothing.

use crate::space::Space;

/// Why an environment cannot be made or stepped.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum EnvError {
    /// The registry does not know the id it was asked to make.
    #[error(
        "unknown environment '{id}'; available: {available}; or your own simulator, served by your workers, as \"external:NAME\" with its spaces declared (docs/PROTOCOL.md)"
    )]
    UnknownEnv {
        /// The id asked for.
        id: String,
        /// The registered ids, comma-separated.
        available: String,
    },
    /// An option of the `[env]` table is unknown or has a bad value (a
    /// learned environment made without its model names the option `id`).
    #[error("environment {env}: option '{option}': {message}")]
    BadOption {
        /// The environment's id.
        env: String,
        /// The option's key.
        option: String,
        /// What is wrong with it, and what is accepted.
        message: String,
    },
    /// An action that is not an element of the action space
    /// ([`Space::check_action`]).
    #[error("environment {env}: invalid action: {message}")]
    InvalidAction {
        /// The environment's id.
        env: String,
        /// What is wrong with the action.
        message: String,
    },
    /// `step` with no episode running: the last one ended (terminated, or a
    /// learned environment's horizon reached) or, in environments that track
    /// it, none was begun; `reset` first. A TimeLimit truncation alone does
    /// not cause it.
    #[error("environment {env}: step called after the episode ended; call reset first")]
    NeedsReset {
        /// The environment's id.
        env: String,
    },
    /// `step` of an `external:NAME` environment, which only the user's own
    /// workers can step.
    #[error("environment {env} is served by workers (docs/PROTOCOL.md): it cannot be stepped in this process")]
    External {
        /// The environment's id, `external:NAME`.
        env: String,
    },
}

/// What one step gives besides the observation (which it writes into the
/// caller's buffer).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    /// The environment's own reward for the step.
    pub reward: f64,
    /// The MDP reached a terminal state: do not bootstrap from the next
    /// observation.
    pub terminated: bool,
    /// The episode was cut short by a time limit, not by the MDP: bootstrap
    /// from the next observation (unless `terminated` is set too, as
    /// TimeLimit sets this even on a terminal step).
    pub truncated: bool,
}

impl StepOutcome {
    /// Whether the episode ended, terminated or truncated: the caller resets
    /// before it steps again.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// An environment with gymnasium's semantics (see the module
/// documentation); `Send`, so that it can move to the thread that steps it.
pub trait Env: Send {
    /// The gymnasium id this environment was made from.
    fn id(&self) -> &str;
    /// What `reset` and `step` write into `obs`: a buffer of its `flat_dim`
    /// numbers.
    fn observation_space(&self) -> &Space;
    /// What `step` accepts ([`Space::check_action`]; a box action out of
    /// bounds is not refused: the native environments clip it).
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
    /// `inner`, its episodes truncated after `max_steps` steps (counted
    /// from each `reset`).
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
