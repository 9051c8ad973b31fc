//! Trust Region Policy Optimization (Schulman et al. 2015), the generator
//! of the GAIL paper.
//!
//! One update: GAE advantages (whitened); the surrogate
//!     L(θ) = E[π_θ(a|s) / π_old(a|s) A]
//! and its gradient g; the natural direction x = F⁻¹ g by conjugate gradient,
//! where F is the Fisher matrix, applied as Hessian-vector products of the
//! mean KL(π_old || π_θ) (plus damping); the step x · sqrt(2δ / xᵀF x) that
//! reaches KL δ under the quadratic model; then a backtracking line search
//! that keeps the first fraction of it whose true KL is within δ and whose
//! surrogate improves. The value baseline is fitted separately with Adam.

use crate::checkpoint::State;
use crate::optim::Adam;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use tch::{Kind, Tensor, nn};

use super::advantage::{batch_advantages, whiten};
use super::batch::Batch;
use super::{AlgoError, PolicyOptimizer, PolicyStats, check_finite, fit_value};
use irl_core::nets::{Dist, PolicyNet, ValueNet};
use irl_jobfile::TrpoConfig;

/// Solves A x = b for symmetric positive-definite A, given only `product(v)
/// = A v`, in at most `iterations` conjugate-gradient steps.
pub(crate) fn conjugate_gradient(mut product: impl FnMut(&Tensor) -> Tensor, b: &Tensor, iterations: usize) -> Tensor {
    const RESIDUAL_TOLERANCE: f64 = 1e-10;
    let mut x = b.zeros_like();
    let mut r = b.copy();
    let mut p = b.copy();
    let mut r_dot_r = r.dot(&r).double_value(&[]);
    for _ in 0..iterations {
        if r_dot_r < RESIDUAL_TOLERANCE {
            break;
        }
        let ap = product(&p);
        let alpha = r_dot_r / p.dot(&ap).double_value(&[]);
        x += &p * alpha;
        r -= &ap * alpha;
        let next = r.dot(&r).double_value(&[]);
        p = &r + &p * (next / r_dot_r);
        r_dot_r = next;
    }
    x
}

fn flat(tensors: &[Tensor]) -> Tensor {
    Tensor::cat(&tensors.iter().map(|t| t.reshape([-1])).collect::<Vec<_>>(), 0)
}

pub(crate) struct Trpo {
    config: TrpoConfig,
    /// The policy's parameters (sharing storage with its VarStore).
    params: Vec<Tensor>,
    value_opt: Adam,
    rng: Pcg64,
}

impl Trpo {
    pub(crate) fn new(config: TrpoConfig, policy_vs: &nn::VarStore, value_vs: &nn::VarStore, seed: u64) -> Self {
        Self {
            params: policy_vs.trainable_variables(),
            value_opt: Adam::new(value_vs, config.value_learning_rate),
            config,
            rng: Pcg64::seed_from_u64(seed),
        }
    }

    fn set_params(&self, values: &Tensor) {
        tch::no_grad(|| {
            let mut offset = 0;
            for p in &self.params {
                let n = p.numel() as i64;
                p.shallow_clone().copy_(&values.narrow(0, offset, n).view_as(p));
                offset += n;
            }
        });
    }
}

/// E[π(a|s) / π_old(a|s) A].
fn surrogate(dist: &Dist, batch: &Batch, old_log_probs: &Tensor, advantages: &Tensor) -> Tensor {
    ((dist.log_prob(&batch.actions) - old_log_probs).exp() * advantages).mean(Kind::Float)
}

impl PolicyOptimizer for Trpo {
    fn update(&mut self, policy: &PolicyNet, value: &ValueNet, batch: &Batch, rewards: &[f32]) -> Result<PolicyStats, AlgoError> {
        let cfg = &self.config;
        let (advantages, returns) = batch_advantages(value, batch, rewards, cfg.gamma, cfg.gae_lambda);
        let advantages = if cfg.normalize_advantages { whiten(&advantages) } else { advantages };
        let old_dist = tch::no_grad(|| policy.dist(&batch.obs)).detach();
        let old_log_probs = old_dist.log_prob(&batch.actions);

        let dist = policy.dist(&batch.obs);
        let entropy = dist.entropy().mean(Kind::Float).double_value(&[]);
        let objective = surrogate(&dist, batch, &old_log_probs, &advantages);
        let before = check_finite("trpo surrogate", objective.double_value(&[]))?;
        let g = flat(&Tensor::run_backward(&[&objective], &self.params, false, false));

        // Fisher-vector products: the Hessian of the mean KL at θ_old.
        let kl = old_dist.kl(&policy.dist(&batch.obs)).mean(Kind::Float);
        let kl_grad = flat(&Tensor::run_backward(&[&kl], &self.params, true, true));
        let damping = cfg.cg_damping;
        let params = &self.params;
        let fisher = |v: &Tensor| flat(&Tensor::run_backward(&[(&kl_grad * v).sum(Kind::Float)], params, true, false)) + v * damping;
        let direction = conjugate_gradient(fisher, &g, cfg.cg_iterations);
        let curvature = direction.dot(&fisher(&direction)).double_value(&[]);
        check_finite("trpo step curvature", curvature)?;

        let old_params = tch::no_grad(|| flat(&self.params));
        let mut accepted_kl = 0.0;
        let mut after = before;
        if curvature > 0.0 {
            let full_step = &direction * (2.0 * cfg.max_kl / curvature).sqrt();
            let mut fraction = 1.0;
            let mut accepted = false;
            for _ in 0..cfg.line_search_steps {
                self.set_params(&(&old_params + &full_step * fraction));
                let (objective, kl) = tch::no_grad(|| {
                    let dist = policy.dist(&batch.obs);
                    let objective = surrogate(&dist, batch, &old_log_probs, &advantages).double_value(&[]);
                    (objective, old_dist.kl(&dist).mean(Kind::Float).double_value(&[]))
                });
                if objective.is_finite() && kl.is_finite() && kl <= cfg.max_kl && objective > before {
                    accepted = true;
                    accepted_kl = kl;
                    after = objective;
                    break;
                }
                fraction *= 0.5;
            }
            if !accepted {
                self.set_params(&old_params);
            }
        }

        let value_loss =
            fit_value(value, &mut self.value_opt, &batch.obs, &returns, cfg.value_epochs, cfg.value_minibatch_size, &mut self.rng)?;
        Ok(PolicyStats { policy_loss: -after, value_loss, entropy, approx_kl: accepted_kl, clip_fraction: 0.0 })
    }

    fn save_state(&self, state: &mut State) {
        self.value_opt.save_state("trpo.value_adam.", state);
        state.put("trpo.rng", &self.rng);
    }

    fn load_state(&mut self, state: &State) -> Result<(), AlgoError> {
        self.value_opt.load_state("trpo.value_adam.", state)?;
        self.rng = state.get("trpo.rng")?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conjugate_gradient_solves_a_known_system() {
        // [[4, 1], [1, 3]] x = [1, 2]  ->  x = [1/11, 7/11], exactly in 2 steps.
        let a = Tensor::from_slice(&[4f64, 1.0, 1.0, 3.0]).view([2, 2]);
        let b = Tensor::from_slice(&[1f64, 2.0]);
        let x = conjugate_gradient(|v| a.mv(v), &b, 10);
        let x: Vec<f64> = Vec::try_from(x).unwrap();
        assert!((x[0] - 1.0 / 11.0).abs() < 1e-12 && (x[1] - 7.0 / 11.0).abs() < 1e-12, "{x:?}");
        // One iteration is the steepest-descent step: x = (r·r / r·Ar) b.
        let x1: Vec<f64> = Vec::try_from(conjugate_gradient(|v| a.mv(v), &b, 1)).unwrap();
        let alpha = 5.0 / (1.0 * 6.0 + 2.0 * 7.0);
        assert!((x1[0] - alpha).abs() < 1e-12 && (x1[1] - 2.0 * alpha).abs() < 1e-12, "{x1:?}");
    }
}
