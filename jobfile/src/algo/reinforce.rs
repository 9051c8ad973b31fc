//! `[reinforce]`: REINFORCE with a learned baseline (Williams 1992); the
//! algorithm is server/src/algo/reinforce.rs.

use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// REINFORCE hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReinforceConfig {
    /// Adam step size for the policy.
    pub learning_rate: f64,
    /// Adam step size for the baseline.
    pub value_learning_rate: f64,
    /// Discount factor γ.
    pub gamma: f64,
    /// Whiten advantages (zero mean, unit variance) over the batch.
    pub normalize_advantages: bool,
    /// Weight of the entropy bonus.
    pub entropy_coef: f64,
    /// Gradients are rescaled to at most this global norm.
    pub max_grad_norm: f64,
    /// Passes of baseline regression per update.
    pub value_epochs: usize,
    /// Steps per gradient step of the baseline's regression onto the returns
    /// (default 256).
    pub value_minibatch_size: usize,
}

impl Default for ReinforceConfig {
    fn default() -> Self {
        Self {
            learning_rate: 1e-3,
            value_learning_rate: 1e-3,
            gamma: 0.99,
            normalize_advantages: true,
            entropy_coef: 0.0,
            max_grad_norm: 1.0,
            value_epochs: 5,
            value_minibatch_size: 256,
        }
    }
}

impl ReinforceConfig {
    /// Checks the ranges: `learning_rate`, `value_learning_rate` and
    /// `max_grad_norm` positive, `gamma` in [0, 1], `entropy_coef`
    /// non-negative, `value_epochs` at most 10,000 (0: the baseline is never
    /// fitted), `value_minibatch_size` from 1 to 1,000,000. The error names the
    /// first field out of range (`reinforce.gamma`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("reinforce");
        t.positive(&[
            ("learning_rate", self.learning_rate),
            ("value_learning_rate", self.value_learning_rate),
            ("max_grad_norm", self.max_grad_norm),
        ])?;
        t.unit_interval(&[("gamma", self.gamma)])?;
        t.non_negative(&[("entropy_coef", self.entropy_coef)])?;
        t.at_least_one(&[("value_minibatch_size", self.value_minibatch_size as u64)])?;
        t.at_most(&[
            ("value_epochs", self.value_epochs as u64, 10_000),
            ("value_minibatch_size", self.value_minibatch_size as u64, 1_000_000),
        ])
    }
}
