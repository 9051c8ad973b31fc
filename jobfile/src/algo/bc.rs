//! `[bc]`: behavioural cloning, as a job of its own (`algo = "bc"`) or as the
//! warm start of another (`[bc] warm_start = true`); the algorithm is
//! server/src/algo/bc.rs.

use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// Behavioural-cloning hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BcConfig {
    /// Adam steps on minibatches: a budget in steps rather than epochs, so
    /// one demonstration is not cloned with 1/25th of the updates of 25
    /// (docs/RESULTS.md, "Defaults and why").
    pub gradient_steps: usize,
    /// Adam step size of the policy (default 1e-3).
    pub learning_rate: f64,
    /// Demonstration steps per gradient step (default 64).
    pub minibatch_size: usize,
    /// Weight of the entropy bonus (keeps a little exploration for a warm start).
    pub entropy_coef: f64,
    /// L2 penalty on the policy's weights (Adam weight decay).
    pub weight_decay: f64,
}

impl Default for BcConfig {
    fn default() -> Self {
        Self { gradient_steps: 10_000, learning_rate: 1e-3, minibatch_size: 64, entropy_coef: 1e-3, weight_decay: 0.0 }
    }
}

impl BcConfig {
    /// Checks the ranges: `learning_rate` positive, `gradient_steps` from 1 to
    /// 10,000,000, `minibatch_size` from 1 to 1,000,000, `entropy_coef` and
    /// `weight_decay` non-negative. The error names the first field out of
    /// range (`bc.learning_rate`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("bc");
        t.positive(&[("learning_rate", self.learning_rate)])?;
        t.at_least_one(&[("gradient_steps", self.gradient_steps as u64), ("minibatch_size", self.minibatch_size as u64)])?;
        t.at_most(&[
            ("gradient_steps", self.gradient_steps as u64, 10_000_000),
            ("minibatch_size", self.minibatch_size as u64, 1_000_000),
        ])?;
        t.non_negative(&[("entropy_coef", self.entropy_coef), ("weight_decay", self.weight_decay)])
    }
}
