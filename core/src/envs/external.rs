//! Environments the server does not have: `external:NAME` in a job file.
//!
//! Workers that serve NAME step them (the Python SDK's worker, or any
//! program that speaks docs/PROTOCOL.md); here an external environment is
//! only what the job declared about it — its spaces, its time limit, its
//! clock — which is all the learner needs to size networks, bound messages
//! and set deadlines. It cannot be stepped in this process.

use std::time::Duration;

use crate::env::{Env, EnvError, StepOutcome};
use crate::space::Space;

/// Job-file ids of external environments start with this.
pub const PREFIX: &str = "external:";

/// Longest name a worker may serve an environment under.
pub const MAX_NAME_CHARS: usize = 128;

/// What a job declares about an external environment.
#[derive(Clone, Debug, PartialEq)]
pub struct Declaration {
    /// The id the workers serve (what follows `external:`).
    pub name: String,
    /// The observation space the workers' environment has (always a box; the job
    /// file rejects a Discrete one).
    pub observation_space: Space,
    /// The action space the workers' environment takes, Discrete or a box.
    pub action_space: Space,
    /// The time limit the workers apply (gymnasium's TimeLimit).
    pub max_episode_steps: u32,
    /// Wall time of one step on the simulator's clock, for real-time
    /// simulators (AirSim at ClockSpeed 1: its control period).
    pub step_seconds: Option<f64>,
}

/// The learner's view of an external environment.
pub struct ExternalEnv {
    id: String,
    declared: Declaration,
}

impl ExternalEnv {
    /// The environment `external:<declared.name>`. Its `reset` writes zeros and
    /// its `step` always fails with `EnvError::External`: workers step it.
    pub fn new(declared: Declaration) -> Self {
        Self { id: format!("{PREFIX}{}", declared.name), declared }
    }
}

/// A name no worker can serve an environment under, and why.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct InvalidName(String);

/// Whether `name` can be served under: printable, no spaces, not too long.
pub fn check_name(name: &str) -> Result<(), InvalidName> {
    if name.is_empty() || name.chars().count() > MAX_NAME_CHARS {
        return Err(InvalidName(format!("the name after '{PREFIX}' needs 1..={MAX_NAME_CHARS} characters")));
    }
    if let Some(c) = name.chars().find(|c| c.is_whitespace() || c.is_control()) {
        return Err(InvalidName(format!("the name after '{PREFIX}' may not hold {c:?}")));
    }
    Ok(())
}

impl Env for ExternalEnv {
    fn id(&self) -> &str {
        &self.id
    }
    fn observation_space(&self) -> &Space {
        &self.declared.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.declared.action_space
    }
    fn reset(&mut self, _seed: Option<u64>, obs: &mut [f32]) {
        obs.fill(0.0);
    }
    fn step(&mut self, _action: &[f32], _obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        Err(EnvError::External { env: self.id.clone() })
    }
    fn max_episode_steps(&self) -> Option<u32> {
        Some(self.declared.max_episode_steps)
    }
    fn real_time_step(&self) -> Option<Duration> {
        self.declared.step_seconds.and_then(|s| Duration::try_from_secs_f64(s).ok())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_external_env_is_what_was_declared_and_cannot_be_stepped_here() {
        let declared = Declaration {
            name: "AirSim-Quad-v0".into(),
            observation_space: Space::uniform_box(15, f32::NEG_INFINITY, f32::INFINITY),
            action_space: Space::uniform_box(2, -1.0, 1.0),
            max_episode_steps: 300,
            step_seconds: Some(0.1),
        };
        let mut env = ExternalEnv::new(declared);
        assert_eq!(env.id(), "external:AirSim-Quad-v0");
        assert_eq!((env.observation_space().flat_dim(), env.max_episode_steps()), (15, Some(300)));
        assert_eq!(env.real_time_step(), Some(Duration::from_millis(100)));
        let err = env.step(&[0.0, 0.0], &mut [0.0; 15]).unwrap_err();
        assert!(err.to_string().contains("served by workers"), "{err}");
        assert!(check_name("has space").is_err() && check_name("").is_err() && check_name("Quad_v0").is_ok());
    }
}
