//! `[reward]` of an `algo = "rl"` job: train on a reward another job learned
//! (`from` a job on this server, or a reward file uploaded with the job:
//! `path`) instead of the environment's (the reward's transfer to a changed world:
//! AIRL's protocol). The reward is computed on the learner from the other
//! job's reward.safetensors as that job computes it
//! (server/src/algo/transferred.rs): GAIL's function of D, DAC's logit,
//! AIRL's g (or its shaped f), GCL's -c, IQ-Learn's r(s, a, s').

use serde::{Deserialize, Serialize};

use crate::SpecError;

use irl_core::Space;
use irl_core::arch::{GailReward, RewardArch};

/// Where the reward comes from: exactly one of `from` and `path`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardFrom {
    /// A job on this server that learned a reward and has ended
    /// (`irl jobs` lists them), e.g. "job-000003": its reward.safetensors.
    /// The reward's observation and action spaces must be this job's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from: Option<String>,
    /// A reward.safetensors on the client's disk (an `irl export` of a job
    /// on another server), relative to the job file: `irl submit` uploads
    /// it with the job, and the server checks it as it checks `from`'s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
    /// An AIRL reward only: "g" (the default), the reward AIRL
    /// disentangled from the dynamics, g(s) or g(s, a); or "f", that plus
    /// the shaping γ h(s') minus h(s), the reward its discriminator scored,
    /// with this job's γ (its shaping holds only in the world AIRL learned
    /// in).
    #[serde(default, skip_serializing_if = "AirlReward::is_default")]
    pub airl_reward: AirlReward,
    /// A GAIL or DAC reward only: the function of D to train on, instead of
    /// the one that job used (reward.safetensors names it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gail_reward: Option<GailReward>,
    /// On-policy optimizers only: train on r - τ log π(a|s), the reward
    /// with the entropy term of the maximum-entropy RL that AIRL's own
    /// policy was trained with (it maximizes f - log π: τ = 1), and GCL's
    /// (τ = its `entropy_weight`). 0 (the default): the reward alone.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub entropy_bonus: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// Which of AIRL's two rewards a transferred AIRL reward is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AirlReward {
    /// g(s) or g(s, a).
    #[default]
    G,
    /// g + γ (1 - done) h(s') - h(s).
    F,
}

impl AirlReward {
    fn is_default(&self) -> bool {
        *self == Self::G
    }
}

impl RewardFrom {
    /// Checks that exactly one of `from` and `path` is given, and `from` is
    /// a job id.
    pub fn validate(&self) -> Result<(), SpecError> {
        if !(self.entropy_bonus.is_finite() && self.entropy_bonus >= 0.0) {
            return Err(SpecError::new("reward.entropy_bonus", format!("expected a number >= 0, got {}", self.entropy_bonus)));
        }
        let from = match (&self.from, &self.path) {
            (Some(_), Some(_)) => {
                return Err(SpecError::new("reward", "give from (a job on this server) or path (a reward file), not both"));
            }
            (None, None) => {
                return Err(SpecError::new("reward", "give from = \"job-...\" (a job on this server) or path (a reward.safetensors)"));
            }
            (None, Some(_)) => return Ok(()),
            (Some(from), None) => from,
        };
        let digits = from.strip_prefix("job-").unwrap_or_default();
        if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
            return Err(SpecError::new("reward.from", format!("expected a job id such as \"job-000003\", got \"{from}\"")));
        }
        Ok(())
    }

    /// Why a reward of `arch` cannot reward a job of these spaces with
    /// these choices, if it cannot: the field to name and the reason.
    pub fn misfit(&self, arch: &RewardArch, obs_dim: usize, action_space: &Space) -> Option<(&'static str, String)> {
        let field = if self.path.is_some() { "reward.path" } else { "reward.from" };
        if arch.obs_dim() != obs_dim {
            return Some((field, format!("the reward takes {}-dim observations, this job's environment gives {obs_dim}", arch.obs_dim())));
        }
        if arch.action_space() != action_space {
            let (theirs, ours) = (arch.action_space().describe(), action_space.describe());
            return Some((field, format!("the reward takes actions of {theirs}, this job's environment takes {ours}")));
        }
        let kind = match arch {
            RewardArch::Gail { .. } => "GAIL's (or DAC's)",
            RewardArch::Airl { .. } => "AIRL's",
            RewardArch::Gcl { .. } => "GCL's",
            RewardArch::IqLearn { .. } => "IQ-Learn's",
        };
        if self.airl_reward == AirlReward::F && !matches!(arch, RewardArch::Airl { .. }) {
            return Some(("reward.airl_reward", format!("\"f\" is AIRL's shaped reward, and {}'s reward is {kind}", self.source())));
        }
        if self.gail_reward.is_some() && !matches!(arch, RewardArch::Gail { .. }) {
            return Some(("reward.gail_reward", format!("a function of GAIL's D, and {}'s reward is {kind}", self.source())));
        }
        None
    }

    /// What the reward is named by: the job id, or the file as the job file
    /// gives it.
    pub fn source(&self) -> &str {
        self.from.as_deref().or(self.path.as_deref()).unwrap_or_default()
    }
}

/// The reward architecture a reward.safetensors declares (its "arch"
/// metadata), if it is one.
pub fn reward_arch(file: &[u8]) -> Option<RewardArch> {
    let file = irl_core::safetensors_io::TensorFile::parse(file).ok()?;
    serde_json::from_str(file.metadata("arch").ok()?).ok()
}
