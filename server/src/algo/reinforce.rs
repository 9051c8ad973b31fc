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
use tch::{Kind, nn};

use super::advantage::{batch_advantages, whiten};
use super::batch::Batch;
use super::{AlgoError, PolicyOptimizer, PolicyStats, approx_kl, check_finite, fit_value};
use irl_core::nets::{PolicyNet, ValueNet};
use irl_jobfile::ReinforceConfig;

pub(crate) struct Reinforce {
    config: ReinforceConfig,
    policy_opt: Adam,
    value_opt: Adam,
    rng: Pcg64,
}

impl Reinforce {
    pub(crate) fn new(config: ReinforceConfig, policy_vs: &nn::VarStore, value_vs: &nn::VarStore, seed: u64) -> Self {
        Self {
            policy_opt: Adam::new(policy_vs, config.learning_rate),
            value_opt: Adam::new(value_vs, config.value_learning_rate),
            config,
            rng: Pcg64::seed_from_u64(seed),
        }
    }
}

impl PolicyOptimizer for Reinforce {
    fn update(&mut self, policy: &PolicyNet, value: &ValueNet, batch: &Batch, rewards: &[f32]) -> Result<PolicyStats, AlgoError> {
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

    fn load_state(&mut self, state: &State) -> Result<(), AlgoError> {
        self.policy_opt.load_state("reinforce.policy_adam.", state)?;
        self.value_opt.load_state("reinforce.value_adam.", state)?;
        self.rng = state.get("reinforce.rng")?;
        Ok(())
    }
}
