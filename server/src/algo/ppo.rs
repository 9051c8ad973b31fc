//! Proximal Policy Optimization (Schulman et al. 2017), the RL step inside
//! GAIL and the expert trainer.
//!
//! One update: compute advantages with GAE(γ, λ) per segment (bootstrapping
//! from V(final observation) unless the episode terminated), then several
//! epochs of minibatch steps on
//!     L = -E[min(r A, clip(r, 1-ε, 1+ε) A)] + c_v E[(V - R)²] - c_e E[H],
//! with r = π(a|s) / π_old(a|s) and advantages whitened per minibatch.

use crate::checkpoint::State;
use crate::optim::{Adam, AdamConfig};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64;
use tch::{Kind, Tensor, nn};

use super::advantage::{batch_advantages, whiten};
use super::batch::Batch;
use super::{AlgoError, PolicyOptimizer, PolicyStats, check_finite, step_both};
use irl_core::nets::{PolicyNet, ValueNet};
use irl_jobfile::PpoConfig;

/// The clipped surrogate objective, as a loss to minimize.
pub(crate) fn clipped_surrogate_loss(ratio: &Tensor, advantages: &Tensor, clip_range: f64) -> Tensor {
    let unclipped = ratio * advantages;
    let clipped = ratio.clamp(1.0 - clip_range, 1.0 + clip_range) * advantages;
    -unclipped.min_other(&clipped).mean(Kind::Float)
}

/// The policy and value networks with their optimizers.
pub(crate) struct Ppo {
    pub config: PpoConfig,
    policy_opt: Adam,
    value_opt: Adam,
    rng: Pcg64,
}

impl Ppo {
    pub(crate) fn new(config: PpoConfig, policy_vs: &nn::VarStore, value_vs: &nn::VarStore, seed: u64) -> Self {
        let adam = AdamConfig { eps: 1e-5, ..Default::default() };
        Self {
            policy_opt: Adam::with_config(policy_vs, config.learning_rate, adam),
            value_opt: Adam::with_config(value_vs, config.learning_rate, adam),
            config,
            rng: Pcg64::seed_from_u64(seed),
        }
    }
}

impl PolicyOptimizer for Ppo {
    fn set_progress(&mut self, progress: f64) {
        if self.config.anneal_learning_rate {
            let lr = self.config.learning_rate * (1.0 - progress).max(0.0);
            self.policy_opt.set_lr(lr);
            self.value_opt.set_lr(lr);
        }
    }

    fn update(&mut self, policy: &PolicyNet, value: &ValueNet, batch: &Batch, rewards: &[f32]) -> Result<PolicyStats, AlgoError> {
        let (advantages, returns) = batch_advantages(value, batch, rewards, self.config.gamma, self.config.gae_lambda);
        let n = batch.len();
        let mut order: Vec<i64> = (0..n as i64).collect();
        let mut stats = PolicyStats::default();
        let mut steps = 0usize;
        'epochs: for _ in 0..self.config.epochs {
            order.shuffle(&mut self.rng);
            let mut epoch_kl = 0.0;
            let mut epoch_steps = 0usize;
            for chunk in order.chunks(self.config.minibatch_size) {
                super::stop::check()?;
                let idx = Tensor::from_slice(chunk).to_device(batch.obs.device());
                let obs = batch.obs.index_select(0, &idx);
                let dist = policy.dist(&obs);
                let log_probs = dist.log_prob(&batch.actions.index_select(0, &idx));
                let log_ratio = &log_probs - batch.old_log_probs.index_select(0, &idx);
                let ratio = log_ratio.exp();
                let mut adv = advantages.index_select(0, &idx);
                if self.config.normalize_advantages {
                    adv = whiten(&adv);
                }
                let policy_loss = clipped_surrogate_loss(&ratio, &adv, self.config.clip_range);
                let value_loss = (value.forward(&obs) - returns.index_select(0, &idx)).square().mean(Kind::Float);
                let entropy = dist.entropy().mean(Kind::Float);
                let loss = &policy_loss + &value_loss * self.config.value_coef - &entropy * self.config.entropy_coef;
                check_finite("ppo loss", loss.double_value(&[]))?;

                step_both(&mut self.policy_opt, &mut self.value_opt, &loss, self.config.max_grad_norm);

                let (kl, clipped) = tch::no_grad(|| {
                    // The low-variance KL estimator E[(r - 1) - log r].
                    let kl = ((&ratio - 1.0) - &log_ratio).mean(Kind::Float).double_value(&[]);
                    let clipped = (&ratio - 1.0).abs().gt(self.config.clip_range).to_kind(Kind::Float).mean(Kind::Float).double_value(&[]);
                    (kl, clipped)
                });
                stats.policy_loss += policy_loss.double_value(&[]);
                stats.value_loss += value_loss.double_value(&[]);
                stats.entropy += entropy.double_value(&[]);
                stats.approx_kl += kl;
                stats.clip_fraction += clipped;
                steps += 1;
                epoch_kl += kl;
                epoch_steps += 1;
            }
            if let Some(target) = self.config.target_kl
                && epoch_kl / epoch_steps.max(1) as f64 > target
            {
                break 'epochs;
            }
        }
        let k = steps.max(1) as f64;
        Ok(PolicyStats {
            policy_loss: stats.policy_loss / k,
            value_loss: stats.value_loss / k,
            entropy: stats.entropy / k,
            approx_kl: stats.approx_kl / k,
            clip_fraction: stats.clip_fraction / k,
        })
    }

    fn save_state(&self, state: &mut State) {
        self.policy_opt.save_state("ppo.policy_adam.", state);
        self.value_opt.save_state("ppo.value_adam.", state);
        state.put("ppo.rng", &self.rng);
    }

    fn load_state(&mut self, state: &State) -> Result<(), AlgoError> {
        self.policy_opt.load_state("ppo.policy_adam.", state)?;
        self.value_opt.load_state("ppo.value_adam.", state)?;
        self.rng = state.get("ppo.rng")?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipped_objective_takes_the_pessimistic_side() {
        // ε = 0.2. Positive advantage: ratio 1.5 is clipped to 1.2 -> 1.2*2 = 2.4.
        // Negative advantage: ratio 0.5 is clipped to 0.8 -> min(-0.5, -0.8) = -0.8.
        // Inside the range: ratio 1.1, A = 1 -> 1.1.
        let ratio = Tensor::from_slice(&[1.5f32, 0.5, 1.1]);
        let adv = Tensor::from_slice(&[2.0f32, -1.0, 1.0]);
        let loss = clipped_surrogate_loss(&ratio, &adv, 0.2).double_value(&[]);
        let want = -(2.4 - 0.8 + 1.1) / 3.0;
        assert!((loss - want).abs() < 1e-6, "{loss} vs {want}");
        // Ratio 1.5 with a negative advantage is not clipped (pessimistic): -1.5.
        let loss = clipped_surrogate_loss(&Tensor::from_slice(&[1.5f32]), &Tensor::from_slice(&[-1.0f32]), 0.2).double_value(&[]);
        assert!((loss - 1.5).abs() < 1e-6);
    }
}
