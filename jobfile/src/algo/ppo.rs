//! `[ppo]`: proximal policy optimization (Schulman et al. 2017); the
//! algorithm is server/src/algo/ppo.rs.

use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// PPO hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Adam step size for policy and value networks.
    pub learning_rate: f64,
    /// Decay the learning rate linearly to 0 over the job's iterations.
    pub anneal_learning_rate: bool,
    /// Passes over each iteration's batch.
    pub epochs: usize,
    /// Transitions per gradient step.
    pub minibatch_size: usize,
    /// Discount factor γ.
    pub gamma: f64,
    /// GAE's λ: 1 is Monte Carlo, 0 is one-step TD.
    pub gae_lambda: f64,
    /// Clipping range ε of the probability ratio.
    pub clip_range: f64,
    /// Weight of the value loss.
    pub value_coef: f64,
    /// Weight of the entropy bonus.
    pub entropy_coef: f64,
    /// Gradients are rescaled to at most this global norm.
    pub max_grad_norm: f64,
    /// Whiten advantages (zero mean, unit variance) in each minibatch.
    pub normalize_advantages: bool,
    /// Stop the epochs early once the approximate KL to the old policy
    /// exceeds this (none if absent).
    pub target_kl: Option<f64>,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            anneal_learning_rate: false,
            epochs: 10,
            minibatch_size: 64,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_range: 0.2,
            value_coef: 0.5,
            entropy_coef: 0.0,
            max_grad_norm: 0.5,
            normalize_advantages: true,
            target_kl: None,
        }
    }
}

impl PpoConfig {
    /// Checks the ranges: `learning_rate`, `clip_range` and `max_grad_norm`
    /// positive, `epochs` from 1 to 10,000, `minibatch_size` from 1 to
    /// 1,000,000, `gamma` and `gae_lambda` in [0, 1], `value_coef` and
    /// `entropy_coef` non-negative, `target_kl` positive if set. The error
    /// names the first field out of range (`ppo.learning_rate`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("ppo");
        t.positive(&[("learning_rate", self.learning_rate), ("clip_range", self.clip_range), ("max_grad_norm", self.max_grad_norm)])?;
        t.at_least_one(&[("epochs", self.epochs as u64), ("minibatch_size", self.minibatch_size as u64)])?;
        t.at_most(&[("epochs", self.epochs as u64, 10_000), ("minibatch_size", self.minibatch_size as u64, 1_000_000)])?;
        t.unit_interval(&[("gamma", self.gamma), ("gae_lambda", self.gae_lambda)])?;
        t.non_negative(&[("value_coef", self.value_coef), ("entropy_coef", self.entropy_coef)])?;
        if let Some(kl) = self.target_kl {
            t.positive(&[("target_kl", kl)])?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn negative_learning_rate_is_named() {
        let cfg = PpoConfig { learning_rate: -1e-3, ..Default::default() };
        let e = cfg.validate().unwrap_err();
        assert_eq!(e.field, "ppo.learning_rate");
        assert!(e.message.contains("-0.001"));
    }
}
