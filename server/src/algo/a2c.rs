//! Advantage actor-critic (A2C, the synchronous form of Mnih et al. 2016)
//! with GAE(γ, λ) advantages (Schulman et al. 2016).
//!
//! One update is one gradient step over the whole batch on
//!     L = -E[log π(a|s) A] + c_v E[(V(s) - R)²] - c_e E[H],
//! where R = A + V(s) are the λ-returns.

use crate::checkpoint::State;
use crate::optim::Adam;
use serde::{Deserialize, Serialize};
use tch::{Kind, nn};

use super::check::{FieldError, Table};
use super::{Batch, PolicyOptimizer, PolicyStats, approx_kl, batch_advantages, check_finite, step_both, whiten};
use irl_core::nets::{PolicyNet, ValueNet};

/// A2C hyperparameters (`[a2c]` in a job file).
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
    pub fn validate(&self) -> Result<(), FieldError> {
        let t = Table("a2c");
        t.positive(&[("learning_rate", self.learning_rate), ("max_grad_norm", self.max_grad_norm)])?;
        t.unit_interval(&[("gamma", self.gamma), ("gae_lambda", self.gae_lambda)])?;
        t.non_negative(&[("value_coef", self.value_coef), ("entropy_coef", self.entropy_coef)])
    }
}

pub struct A2c {
    config: A2cConfig,
    policy_opt: Adam,
    value_opt: Adam,
}

impl A2c {
    pub fn new(config: A2cConfig, policy_vs: &nn::VarStore, value_vs: &nn::VarStore) -> Result<Self, tch::TchError> {
        Ok(Self { policy_opt: Adam::new(policy_vs, config.learning_rate), value_opt: Adam::new(value_vs, config.learning_rate), config })
    }
}

impl PolicyOptimizer for A2c {
    fn update(&mut self, policy: &PolicyNet, value: &ValueNet, batch: &Batch, rewards: &[f32]) -> Result<PolicyStats, String> {
        let (advantages, returns) = batch_advantages(value, batch, rewards, self.config.gamma, self.config.gae_lambda);
        let advantages = if self.config.normalize_advantages { whiten(&advantages) } else { advantages };
        let dist = policy.dist(&batch.obs);
        let log_probs = dist.log_prob(&batch.actions);
        let entropy = dist.entropy().mean(Kind::Float);
        let policy_loss = -(&log_probs * &advantages).mean(Kind::Float);
        let value_loss = (value.forward(&batch.obs) - &returns).square().mean(Kind::Float);
        let loss = &policy_loss + &value_loss * self.config.value_coef - &entropy * self.config.entropy_coef;
        check_finite("a2c loss", loss.double_value(&[]))?;
        step_both(&mut self.policy_opt, &mut self.value_opt, &loss, self.config.max_grad_norm);
        let approx_kl = approx_kl(policy, batch);
        Ok(PolicyStats {
            policy_loss: policy_loss.double_value(&[]),
            value_loss: value_loss.double_value(&[]),
            entropy: entropy.double_value(&[]),
            approx_kl,
            clip_fraction: 0.0,
        })
    }

    fn save_state(&self, state: &mut State) {
        self.policy_opt.save_state("a2c.policy_adam.", state);
        self.value_opt.save_state("a2c.value_adam.", state);
    }

    fn load_state(&mut self, state: &State) -> Result<(), String> {
        self.policy_opt.load_state("a2c.policy_adam.", state)?;
        self.value_opt.load_state("a2c.value_adam.", state)?;
        Ok(())
    }
}
