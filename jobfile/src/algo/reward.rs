//! `[reward]` of an `algo = "rl"` job: train on a reward another job learned
//! instead of the environment's (the reward's transfer to a changed world:
//! AIRL's protocol). The reward is computed on the learner from the other
//! job's reward.safetensors as that job computes it
//! (server/src/algo/transferred.rs): GAIL's function of D, DAC's logit,
//! AIRL's g, GCL's -c, IQ-Learn's r(s, a, s').

use serde::{Deserialize, Serialize};

use crate::SpecError;

/// Where the reward comes from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardFrom {
    /// A job on this server that learned a reward and has ended
    /// (`irl jobs` lists them), e.g. "job-000003": its reward.safetensors.
    /// The reward's observation and action spaces must be this job's.
    pub from: String,
}

impl RewardFrom {
    /// Checks `from` is a job id.
    pub fn validate(&self) -> Result<(), SpecError> {
        let digits = self.from.strip_prefix("job-").unwrap_or_default();
        if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
            return Err(SpecError::new("reward.from", format!("expected a job id such as \"job-000003\", got \"{}\"", self.from)));
        }
        Ok(())
    }
}
