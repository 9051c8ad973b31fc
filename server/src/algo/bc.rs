//! Behavioural cloning: maximum likelihood of the expert's actions,
//!     L = -E_demos[log π(a|s)] - c_e E[H(π(·|s))],
//! by minibatch Adam over the demonstrations. Used alone (`algo = "bc"`) or
//! as a warm start for the other algorithms (`[bc] warm_start = true`),
//! which rescues adversarial methods on hard tasks.

use crate::optim::{Adam, AdamConfig};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64;
use tch::{Kind, Tensor, nn};

use super::batch::Batch;
use super::{AlgoError, check_finite};
use irl_core::nets::PolicyNet;
use irl_jobfile::BcConfig;

/// What cloning reached.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct BcStats {
    /// Mean negative log-likelihood of the demos' actions over the last pass.
    pub loss: f64,
    /// Discrete actions: fraction of demo states where the most likely action is the expert's.
    pub accuracy: Option<f64>,
}

/// Fits `policy` (whose parameters live in `policy_vs`) to the demos.
pub(crate) fn clone_demos(
    config: &BcConfig,
    policy: &PolicyNet,
    policy_vs: &nn::VarStore,
    demos: &Batch,
    seed: u64,
) -> Result<BcStats, AlgoError> {
    let mut optimizer =
        Adam::with_config(policy_vs, config.learning_rate, AdamConfig { weight_decay: config.weight_decay, ..Default::default() });
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut order: Vec<i64> = (0..demos.len() as i64).collect();
    let mut stats = BcStats::default();
    if demos.is_empty() {
        return Err(AlgoError::NoData("bc: no demonstration steps to clone".into()));
    }
    let mut steps_left = config.gradient_steps;
    while steps_left > 0 {
        order.shuffle(&mut rng);
        let (mut total, mut steps) = (0.0, 0usize);
        for chunk in order.chunks(config.minibatch_size).take(steps_left) {
            super::stop::check()?;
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
            _ => unreachable!("discrete policies are categorical"),
        }));
    }
    Ok(stats)
}
