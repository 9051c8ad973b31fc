//! `[trpo]`: trust region policy optimization (Schulman et al. 2015); the
//! algorithm is server/src/algo/trpo.rs.

use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// TRPO hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrpoConfig {
    /// The trust region δ: the largest mean KL(π_old || π_new) a step may take.
    pub max_kl: f64,
    /// Conjugate-gradient iterations for F⁻¹ g.
    pub cg_iterations: usize,
    /// Added to F's diagonal (F + λI): keeps the solve well-posed.
    pub cg_damping: f64,
    /// Halvings tried by the line search before the step is abandoned.
    pub line_search_steps: usize,
    /// Discount factor γ.
    pub gamma: f64,
    /// GAE's λ.
    pub gae_lambda: f64,
    /// Whiten advantages over the batch.
    pub normalize_advantages: bool,
    /// Adam step size for the value baseline.
    pub value_learning_rate: f64,
    /// Passes of baseline regression per update.
    pub value_epochs: usize,
    /// Steps per gradient step of the baseline's regression onto the returns
    /// (default 128).
    pub value_minibatch_size: usize,
}

impl Default for TrpoConfig {
    fn default() -> Self {
        Self {
            max_kl: 0.01,
            cg_iterations: 10,
            cg_damping: 0.1,
            line_search_steps: 10,
            gamma: 0.99,
            gae_lambda: 0.97,
            normalize_advantages: true,
            value_learning_rate: 1e-3,
            value_epochs: 5,
            value_minibatch_size: 128,
        }
    }
}

impl TrpoConfig {
    /// Checks the ranges: `max_kl` and `value_learning_rate` positive,
    /// `cg_damping` non-negative, `gamma` and `gae_lambda` in [0, 1],
    /// `cg_iterations` from 1 to 1,000, `line_search_steps` from 1 to 100,
    /// `value_epochs` at most 10,000 (0: the baseline is never fitted),
    /// `value_minibatch_size` from 1 to 1,000,000. The error names the first
    /// field out of range (`trpo.max_kl`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("trpo");
        t.positive(&[("max_kl", self.max_kl), ("value_learning_rate", self.value_learning_rate)])?;
        t.non_negative(&[("cg_damping", self.cg_damping)])?;
        t.unit_interval(&[("gamma", self.gamma), ("gae_lambda", self.gae_lambda)])?;
        t.at_least_one(&[
            ("cg_iterations", self.cg_iterations as u64),
            ("line_search_steps", self.line_search_steps as u64),
            ("value_minibatch_size", self.value_minibatch_size as u64),
        ])?;
        t.at_most(&[
            ("cg_iterations", self.cg_iterations as u64, 1_000),
            ("line_search_steps", self.line_search_steps as u64, 100),
            ("value_epochs", self.value_epochs as u64, 10_000),
            ("value_minibatch_size", self.value_minibatch_size as u64, 1_000_000),
        ])
    }
}
