//! `[gail]`: generative adversarial imitation learning (Ho & Ermon 2016);
//! the algorithm is server/src/algo/gail.rs.

use irl_core::arch::Activation;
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
    pub hidden: Vec<usize>,
    pub activation: Activation,
    /// Which function of D the policy maximizes.
    pub reward: GailReward,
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
            reward: GailReward::NegLogOneMinusD,
            weight_decay: 0.0,
        }
    }
}

impl GailConfig {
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
