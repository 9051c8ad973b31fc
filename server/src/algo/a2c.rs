//! Advantage actor-critic (A2C, the synchronous form of Mnih et al. 2016)
//! with GAE(γ, λ) advantages (Schulman et al. 2016).
//!
//! One update is one gradient step over the whole batch on
//!     L = -E[log π(a|s) A] + c_v E[(V(s) - R)²] - c_e E[H],
//! where R = A + V(s) are the λ-returns.

use crate::checkpoint::State;
use crate::optim::Adam;
use tch::{Kind, nn};

use super::advantage::{batch_advantages, whiten};
use super::batch::Batch;
use super::{AlgoError, PolicyOptimizer, PolicyStats, approx_kl, check_finite, step_both};
use irl_core::nets::{PolicyNet, ValueNet};
use irl_jobfile::A2cConfig;

pub(crate) struct A2c {
    config: A2cConfig,
    policy_opt: Adam,
    value_opt: Adam,
}

impl A2c {
    pub(crate) fn new(config: A2cConfig, policy_vs: &nn::VarStore, value_vs: &nn::VarStore) -> Self {
        Self { policy_opt: Adam::new(policy_vs, config.learning_rate), value_opt: Adam::new(value_vs, config.learning_rate), config }
    }
}

impl PolicyOptimizer for A2c {
    fn update(&mut self, policy: &PolicyNet, value: &ValueNet, batch: &Batch, rewards: &[f32]) -> Result<PolicyStats, AlgoError> {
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

    fn load_state(&mut self, state: &State) -> Result<(), AlgoError> {
        self.policy_opt.load_state("a2c.policy_adam.", state)?;
        self.value_opt.load_state("a2c.value_adam.", state)?;
        Ok(())
    }
}
