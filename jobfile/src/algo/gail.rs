//! `[gail]`: generative adversarial imitation learning (Ho & Ermon 2016);
//! the algorithm is server/src/algo/gail.rs.

use irl_core::arch::Activation;
use irl_core::envs::Termination;
use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

pub use irl_core::arch::GailReward;

/// GAIL hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GailConfig {
    /// Adam step size of the discriminator.
    pub learning_rate: f64,
    /// Discriminator gradient steps per iteration.
    pub updates_per_iteration: usize,
    /// Expert pairs and policy pairs per discriminator step (each).
    pub batch_size: usize,
    /// Hidden-layer widths of the discriminator D(s, a) (default [64, 64]).
    pub hidden: Vec<usize>,
    /// Activation of the discriminator's hidden layers (default tanh).
    pub activation: Activation,
    /// Which function of D the policy maximizes. Unsaid, it follows how
    /// the environment's episodes end ([`GailConfig::default_reward`]), and
    /// the parsed job holds the choice (spec.toml shows it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reward: Option<GailReward>,
    /// L2 penalty on the discriminator's weights (Adam weight decay).
    pub weight_decay: f64,
}

impl Default for GailConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            updates_per_iteration: 4,
            batch_size: 256,
            hidden: vec![64, 64],
            activation: Activation::Tanh,
            reward: None,
            weight_decay: 0.0,
        }
    }
}

impl GailConfig {
    /// The reward the policy maximizes: the file's, or the environment's
    /// default once the job is parsed (before: `-log(1-D)`).
    pub fn reward(&self) -> GailReward {
        self.reward.unwrap_or(GailReward::NegLogOneMinusD)
    }

    /// The reward for episodes that end so: `log D` (a cost per step) where
    /// they end only on success, since `-log(1-D)`, positive, would pay the
    /// policy for every step it keeps from the goal; `-log(1-D)` otherwise
    /// (where an end is a failure, or a time limit, a bonus per step is
    /// what the expert earns too).
    pub fn default_reward(termination: Option<Termination>) -> GailReward {
        match termination {
            Some(Termination::Success) => GailReward::LogD,
            _ => GailReward::NegLogOneMinusD,
        }
    }

    /// Why the reward looks wrong for an environment (`env_id`) whose
    /// episodes end so, if it does: a survival bonus where only success
    /// ends an episode, a cost per step where only failure does.
    pub fn sign_warning(&self, env_id: &str, termination: Option<Termination>) -> Option<String> {
        match (self.reward(), termination?) {
            (GailReward::NegLogOneMinusD, Termination::Success) => Some(format!(
                "gail.reward: \"neg_log_one_minus_d\" pays the policy for every step, and {env_id}'s episodes end only on \
                 success: it learns to keep away from the goal; use \"log_d\" (the default there)"
            )),
            (GailReward::LogD, Termination::Failure) => Some(format!(
                "gail.reward: \"log_d\" costs the policy every step, and {env_id}'s episodes end only on failure: it learns \
                 to fail early; use \"neg_log_one_minus_d\" (the default there)"
            )),
            _ => None,
        }
    }

    /// Checks the ranges: `learning_rate` positive, `batch_size` from 1 to
    /// 1,000,000, `updates_per_iteration` at most 100,000, the `hidden` widths,
    /// `weight_decay` non-negative. The error names the first field out of
    /// range (`gail.batch_size`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("gail");
        t.positive(&[("learning_rate", self.learning_rate)])?;
        t.at_least_one(&[("batch_size", self.batch_size as u64)])?;
        t.at_most(&[
            ("batch_size", self.batch_size as u64, 1_000_000),
            ("updates_per_iteration", self.updates_per_iteration as u64, 100_000),
        ])?;
        t.widths(&[("hidden", &self.hidden)])?;
        t.non_negative(&[("weight_decay", self.weight_decay)])
    }
}
