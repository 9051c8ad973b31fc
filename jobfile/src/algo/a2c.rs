//! `[a2c]`: advantage actor-critic (Mnih et al. 2016, synchronous); the
//! algorithm is server/src/algo/a2c.rs.

use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// A2C hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct A2cConfig {
    /// Adam step size for policy and value networks.
    pub learning_rate: f64,
    /// Discount factor γ.
    pub gamma: f64,
    /// GAE's λ: 1 is Monte Carlo, 0 is one-step TD.
    pub gae_lambda: f64,
    /// Weight of the value loss.
    pub value_coef: f64,
    /// Weight of the entropy bonus.
    pub entropy_coef: f64,
    /// Gradients are rescaled to at most this global norm.
    pub max_grad_norm: f64,
    /// Whiten advantages over the batch.
    pub normalize_advantages: bool,
}

impl Default for A2cConfig {
    fn default() -> Self {
        Self {
            learning_rate: 1e-3,
            gamma: 0.99,
            gae_lambda: 0.95,
            value_coef: 0.5,
            entropy_coef: 0.0,
            max_grad_norm: 0.5,
            normalize_advantages: true,
        }
    }
}

impl A2cConfig {
    /// Checks the ranges: `learning_rate` and `max_grad_norm` positive, `gamma`
    /// and `gae_lambda` in [0, 1], `value_coef` and `entropy_coef`
    /// non-negative. The error names the first field out of range
    /// (`a2c.gamma`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("a2c");
        t.positive(&[("learning_rate", self.learning_rate), ("max_grad_norm", self.max_grad_norm)])?;
        t.unit_interval(&[("gamma", self.gamma), ("gae_lambda", self.gae_lambda)])?;
        t.non_negative(&[("value_coef", self.value_coef), ("entropy_coef", self.entropy_coef)])
    }
}
