//! Behavioural cloning: maximum likelihood of the expert's actions,
//!     L = -E_demos[log π(a|s)] - c_e E[H(π(·|s))],
//! by minibatch Adam over the demonstrations. Used alone (`algo = "bc"`) or
//! as a warm start for the other algorithms (`[bc] warm_start = true`),
//! which rescues adversarial methods on hard tasks.

use crate::optim::{Adam, AdamConfig};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor, nn};

use super::check::{FieldError, Table};
use super::{Batch, check_finite};
use irl_core::nets::PolicyNet;

/// Behavioural-cloning hyperparameters (`[bc]` in a job file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BcConfig {
    /// Adam steps on minibatches. A budget in steps rather than epochs, so
    /// one demonstration is not cloned with 1/25th of the updates of 25
    /// (50 epochs left Pendulum's BC at 0.59 normalized from 25 demos;
    /// 10k steps reach 0.995 from 10).
    pub gradient_steps: usize,
    pub learning_rate: f64,
    pub minibatch_size: usize,
    /// Weight of the entropy bonus (keeps a little exploration for a warm start).
    pub entropy_coef: f64,
    /// L2 penalty on the policy's weights (Adam weight decay).
    pub weight_decay: f64,
    /// For algorithms other than "bc": clone the demos first.
    pub warm_start: bool,
}

impl Default for BcConfig {
    fn default() -> Self {
        Self { gradient_steps: 10_000, learning_rate: 1e-3, minibatch_size: 64, entropy_coef: 1e-3, weight_decay: 0.0, warm_start: false }
    }
}

impl BcConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        let t = Table("bc");
        t.positive(&[("learning_rate", self.learning_rate)])?;
        t.at_least_one(&[("gradient_steps", self.gradient_steps), ("minibatch_size", self.minibatch_size)])?;
        t.non_negative(&[("entropy_coef", self.entropy_coef), ("weight_decay", self.weight_decay)])
    }
}

/// What cloning reached.
#[derive(Clone, Copy, Debug, Default)]
pub struct BcStats {
    /// Mean negative log-likelihood of the demos' actions over the last pass.
    pub loss: f64,
    /// Discrete actions: fraction of demo states where the most likely action is the expert's.
    pub accuracy: Option<f64>,
}

/// Fits `policy` (whose parameters live in `policy_vs`) to the demos.
pub fn clone_demos(config: &BcConfig, policy: &PolicyNet, policy_vs: &nn::VarStore, demos: &Batch, seed: u64) -> Result<BcStats, String> {
    let mut optimizer =
        Adam::with_config(policy_vs, config.learning_rate, AdamConfig { weight_decay: config.weight_decay, ..Default::default() });
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut order: Vec<i64> = (0..demos.len() as i64).collect();
    let mut stats = BcStats::default();
    if demos.is_empty() {
        return Err("bc: no demonstration steps to clone".into());
    }
    let mut steps_left = config.gradient_steps;
    while steps_left > 0 {
        order.shuffle(&mut rng);
        let (mut total, mut steps) = (0.0, 0usize);
        for chunk in order.chunks(config.minibatch_size).take(steps_left) {
            let idx = Tensor::from_slice(chunk).to_device(demos.obs.device());
            let dist = policy.dist(&demos.obs.index_select(0, &idx));
            let nll = -dist.log_prob(&demos.actions.index_select(0, &idx)).mean(Kind::Float);
            let loss = &nll - dist.entropy().mean(Kind::Float) * config.entropy_coef;
            total += check_finite("bc loss", nll.double_value(&[]))?;
            steps += 1;
            optimizer.zero_grad();
            loss.backward();
            optimizer.step();
        }
        steps_left -= steps;
        stats.loss = total / steps.max(1) as f64;
    }
    if policy.arch.action_space.is_discrete() {
        stats.accuracy = Some(tch::no_grad(|| match policy.dist(&demos.obs) {
            irl_core::nets::Dist::Categorical { log_probs } => {
                let chosen = log_probs.argmax(-1, false).to_kind(Kind::Float);
                chosen.eq_tensor(&demos.actions.view([-1])).to_kind(Kind::Float).mean(Kind::Float).double_value(&[])
            }
            irl_core::nets::Dist::Gaussian { .. } => unreachable!("discrete policies are categorical"),
        }));
    }
    Ok(stats)
}
