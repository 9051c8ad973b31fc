//! REINFORCE (Williams 1992) with a learned baseline.
//!
//! One update: discounted returns G_t per segment (bootstrapping from
//! V(final observation) where an episode was cut rather than terminated),
//! advantages A_t = G_t - V(s_t), optionally whitened; one gradient step on
//!     L = -E[log π(a_t|s_t) A_t] - c_e E[H],
//! then the baseline V is regressed on G_t.

use crate::checkpoint::State;
use crate::optim::Adam;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use tch::{Kind, nn};

use super::check::{FieldError, Table};
use super::{Batch, PolicyOptimizer, PolicyStats, approx_kl, batch_advantages, check_finite, fit_value, whiten};
use irl_core::nets::{PolicyNet, ValueNet};

/// REINFORCE hyperparameters (`[reinforce]` in a job file).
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
    pub fn validate(&self) -> Result<(), FieldError> {
        let t = Table("reinforce");
        t.positive(&[
            ("learning_rate", self.learning_rate),
            ("value_learning_rate", self.value_learning_rate),
            ("max_grad_norm", self.max_grad_norm),
        ])?;
        t.unit_interval(&[("gamma", self.gamma)])?;
        t.non_negative(&[("entropy_coef", self.entropy_coef)])?;
        t.at_least_one(&[("value_minibatch_size", self.value_minibatch_size)])
    }
}

pub struct Reinforce {
    config: ReinforceConfig,
    policy_opt: Adam,
    value_opt: Adam,
    rng: Pcg64,
}

impl Reinforce {
    pub fn new(config: ReinforceConfig, policy_vs: &nn::VarStore, value_vs: &nn::VarStore, seed: u64) -> Result<Self, tch::TchError> {
        Ok(Self {
            policy_opt: Adam::new(policy_vs, config.learning_rate),
            value_opt: Adam::new(value_vs, config.value_learning_rate),
            config,
            rng: Pcg64::seed_from_u64(seed),
        })
    }
}

impl PolicyOptimizer for Reinforce {
    fn update(&mut self, policy: &PolicyNet, value: &ValueNet, batch: &Batch, rewards: &[f32]) -> Result<PolicyStats, String> {
        // λ = 1: the advantages are G_t - V(s_t) and the targets G_t.
        let (advantages, returns) = batch_advantages(value, batch, rewards, self.config.gamma, 1.0);
        let advantages = if self.config.normalize_advantages { whiten(&advantages) } else { advantages };
        let dist = policy.dist(&batch.obs);
        let log_probs = dist.log_prob(&batch.actions);
        let entropy = dist.entropy().mean(Kind::Float);
        let policy_loss = -(&log_probs * &advantages).mean(Kind::Float) - &entropy * self.config.entropy_coef;
        check_finite("reinforce policy loss", policy_loss.double_value(&[]))?;
        self.policy_opt.zero_grad();
        policy_loss.backward();
        self.policy_opt.clip_grad_norm(self.config.max_grad_norm);
        self.policy_opt.step();
        let approx_kl = approx_kl(policy, batch);
        let value_loss = fit_value(
            value,
            &mut self.value_opt,
            &batch.obs,
            &returns,
            self.config.value_epochs,
            self.config.value_minibatch_size,
            &mut self.rng,
        )?;
        Ok(PolicyStats {
            policy_loss: policy_loss.double_value(&[]),
            value_loss,
            entropy: entropy.double_value(&[]),
            approx_kl,
            clip_fraction: 0.0,
        })
    }

    fn save_state(&self, state: &mut State) {
        self.policy_opt.save_state("reinforce.policy_adam.", state);
        self.value_opt.save_state("reinforce.value_adam.", state);
        state.put("reinforce.rng", &self.rng);
    }

    fn load_state(&mut self, state: &State) -> Result<(), String> {
        self.policy_opt.load_state("reinforce.policy_adam.", state)?;
        self.value_opt.load_state("reinforce.value_adam.", state)?;
        self.rng = state.get("reinforce.rng")?;
        Ok(())
    }
}
