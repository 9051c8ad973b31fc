//! `[sac]`: soft actor-critic (Haarnoja et al. 2018; discrete actions as
//! Christodoulou 2019), the policy step of the off-policy jobs; the
//! algorithm is server/src/algo/sac.rs. `[replay]`: where its transitions
//! are kept.

use irl_core::Space;
use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// SAC hyperparameters. The actor is the job's `[policy]` network (a
/// Gaussian squashed into the action bounds, or a categorical); the twin
/// critics and their targets are sized here.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacConfig {
    /// Adam step size of the actor, the critics and the temperature.
    pub learning_rate: f64,
    /// Discount factor γ.
    pub gamma: f64,
    /// Polyak averaging of the target critics: θ' ← τ θ + (1 - τ) θ'.
    pub tau: f64,
    /// Transitions per gradient step.
    pub batch_size: usize,
    /// Hidden layers of each critic Q(s, a).
    pub critic_hidden: Vec<usize>,
    /// Gradient steps per env step received (the update-to-data ratio).
    pub updates_per_step: f64,
    /// Env steps of uniformly random actions before the first update.
    pub learning_starts: u64,
    /// The entropy temperature α at the start; it is then tuned to keep
    /// the policy's entropy at `target_entropy` (unless `tune_temperature`
    /// is false).
    pub initial_temperature: f64,
    /// Tune α by gradient steps towards `target_entropy` (default true); false
    /// keeps `initial_temperature` throughout.
    pub tune_temperature: bool,
    /// The entropy the temperature is tuned towards; default -dim(A) for
    /// boxes, 0.98 · 0.5 · ln(n) for Discrete(n) (half Christodoulou's
    /// near-uniform 0.98 ln n, so the policy may become nearly
    /// deterministic where the task needs it).
    pub target_entropy: Option<f64>,
    /// Publish the actor's weights to real-time actors every this many
    /// updates (actors of simulators without a clock get them whenever the
    /// learner has caught up with their data, and wait for them).
    pub publish_every: u64,
    /// Camera frames: which convolutions the actor reads them through.
    /// `"critic"` (the default; DrQ's): the critics', copied into the actor
    /// before every update, the actor's loss not reaching them, so the
    /// encoder learns from the TD loss alone; `"own"`: its own, trained by
    /// the actor's loss. Ignored for vector observations (and not written
    /// to spec.toml while it holds the default).
    #[serde(skip_serializing_if = "ActorEncoder::is_default")]
    pub actor_encoder: ActorEncoder,
}

/// `[sac] actor_encoder`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActorEncoder {
    /// The critics' encoder, detached (DrQ, Kostrikov et al. 2020).
    #[default]
    Critic,
    /// Its own, trained by the actor's loss.
    Own,
}

impl ActorEncoder {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            batch_size: 256,
            critic_hidden: vec![256, 256],
            updates_per_step: 1.0,
            learning_starts: 1_000,
            initial_temperature: 1.0,
            tune_temperature: true,
            target_entropy: None,
            publish_every: 16,
            actor_encoder: ActorEncoder::default(),
        }
    }
}

impl SacConfig {
    /// Checks the ranges: `learning_rate` and `initial_temperature` positive,
    /// `updates_per_step` in (0, 64], `gamma` in [0, 1], `tau` in (0, 1],
    /// `batch_size` and `publish_every` from 1 to 1,000,000, the
    /// `critic_hidden` widths, `target_entropy` finite if set. The error names
    /// the first field out of range (`sac.tau`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("sac");
        t.positive(&[
            ("learning_rate", self.learning_rate),
            ("tau", self.tau),
            ("updates_per_step", self.updates_per_step),
            ("initial_temperature", self.initial_temperature),
        ])?;
        t.unit_interval(&[("gamma", self.gamma), ("tau", self.tau)])?;
        t.at_least_one(&[("batch_size", self.batch_size as u64), ("publish_every", self.publish_every)])?;
        t.at_most(&[("batch_size", self.batch_size as u64, 1_000_000), ("publish_every", self.publish_every, 1_000_000)])?;
        if self.updates_per_step > 64.0 {
            return Err(t.error("updates_per_step", format!("at most 64 gradient steps per env step, got {}", self.updates_per_step)));
        }
        t.widths(&[("critic_hidden", &self.critic_hidden)])?;
        t.finite(&[("target_entropy", self.target_entropy)])
    }

    /// The entropy target for an action space of `dim` dimensions
    /// (`discrete_n`: a Discrete one).
    pub fn target_entropy_for(&self, dim: usize, discrete_n: Option<usize>) -> f64 {
        self.target_entropy.unwrap_or_else(|| match discrete_n {
            Some(n) => 0.98 * 0.5 * (n as f64).ln(),
            None => -(dim as f64),
        })
    }
}

/// `[replay]`: the replay buffer and its log on disk.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// Transitions kept (the oldest drop out); the log on disk keeps about
    /// as many.
    pub capacity: u64,
    /// The log is fsynced at least this often while transitions arrive: a
    /// crash loses at most this much of them.
    pub sync_seconds: f64,
    /// The log is rotated into files of about this size, so old ones can be
    /// deleted whole.
    pub file_mb: u64,
    /// Most memory the buffer may take, in MB: `capacity` transitions of
    /// two observations each (a camera frame's pixels a byte each), the
    /// action and three numbers. A job whose capacity needs more is refused
    /// when it is submitted.
    pub memory_mb: u64,
}

/// Most `[replay] memory_mb` a job may ask for: 64 GB.
pub const MAX_REPLAY_MEMORY_MB: u64 = 65_536;

impl Default for ReplayConfig {
    fn default() -> Self {
        Self { capacity: 1_000_000, sync_seconds: 1.0, file_mb: 64, memory_mb: 4096 }
    }
}

impl ReplayConfig {
    /// Bytes the buffer keeps a transition in: s and s' in their stored
    /// types, the action, the reward, the terminal flag (f32 each) and the
    /// policy version (u64).
    pub fn transition_bytes(observation: &Space, action: &Space) -> u64 {
        (2 * observation.stored_bytes() + 4 * action.flat_dim() + 4 + 4 + 8) as u64
    }

    /// Checks the ranges: `capacity` from 1 to 100,000,000, `file_mb` from 1 to
    /// 4096, `memory_mb` from 1 to [`MAX_REPLAY_MEMORY_MB`], `sync_seconds`
    /// in (0, 3600]. The error names the first field out of range
    /// (`replay.capacity`). Whether `capacity` fits in `memory_mb` depends on
    /// the environment: [`crate::PolicySpec::check_work`] checks it.
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("replay");
        t.at_least_one(&[("capacity", self.capacity), ("file_mb", self.file_mb), ("memory_mb", self.memory_mb)])?;
        t.at_most(&[
            ("capacity", self.capacity, 100_000_000),
            ("file_mb", self.file_mb, 4096),
            ("memory_mb", self.memory_mb, MAX_REPLAY_MEMORY_MB),
        ])?;
        t.positive(&[("sync_seconds", self.sync_seconds)])?;
        if self.sync_seconds > 3600.0 {
            return Err(t.error("sync_seconds", format!("at most an hour, got {}", self.sync_seconds)));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_hold_and_bad_fields_are_named() {
        SacConfig::default().validate().unwrap();
        ReplayConfig::default().validate().unwrap();
        assert_eq!(SacConfig { tau: 1.5, ..Default::default() }.validate().unwrap_err().field, "sac.tau");
        assert_eq!(SacConfig { updates_per_step: 100.0, ..Default::default() }.validate().unwrap_err().field, "sac.updates_per_step");
        assert_eq!(ReplayConfig { capacity: 0, ..Default::default() }.validate().unwrap_err().field, "replay.capacity");
    }

    #[test]
    fn the_entropy_target_follows_the_action_space() {
        let sac = SacConfig::default();
        assert_eq!(sac.target_entropy_for(2, None), -2.0);
        assert!((sac.target_entropy_for(1, Some(2)) - 0.98 * 0.5 * 2f64.ln()).abs() < 1e-12);
        assert_eq!(SacConfig { target_entropy: Some(-0.5), ..Default::default() }.target_entropy_for(2, None), -0.5);
    }
}
