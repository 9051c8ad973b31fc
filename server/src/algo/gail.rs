//! Generative Adversarial Imitation Learning (Ho & Ermon 2016).
//!
//! A discriminator D(s, a) = σ(logit) learns to tell expert pairs (label 1)
//! from the policy's (label 0) by binary cross-entropy; the policy is then
//! trained by the policy optimizer on a reward derived from D:
//! `-log(1 - D)` (always positive: suits tasks where surviving longer is
//! better, like CartPole) or `log D` (always negative: suits tasks that end on
//! success, like landing, where a positive per-step reward would teach the
//! agent to hover). Observations are normalized by running statistics and
//! discrete actions one-hot encoded inside the discriminator.

use crate::checkpoint::State;
use crate::optim::{Adam, AdamConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use tch::{Reduction, Tensor, nn};

use super::check::{FieldError, Table};
use super::{Batch, RewardLearner, RewardStats, check_finite, check_rewards_finite, discriminator_accuracy, sample_rows, to_vec};
use irl_core::Space;
use irl_core::nets::{self, PolicyNet};
use irl_core::nets::{Activation, Discriminator};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GailReward {
    /// -log(1 - D(s, a)) = softplus(logit).
    NegLogOneMinusD,
    /// log D(s, a) = -softplus(-logit).
    LogD,
}

/// GAIL hyperparameters (`[gail]` in a job file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GailConfig {
    /// Adam step size of the discriminator.
    pub learning_rate: f64,
    /// Discriminator gradient steps per iteration.
    pub updates_per_iteration: usize,
    /// Expert pairs and policy pairs per discriminator step (each).
    pub batch_size: usize,
    pub hidden: Vec<usize>,
    pub activation: Activation,
    /// Which function of D the policy maximizes.
    pub reward: GailReward,
    /// L2 penalty on the discriminator's weights (Adam weight decay).
    pub weight_decay: f64,
}

impl Default for GailConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            updates_per_iteration: 4,
            batch_size: 256,
            hidden: vec![64, 64],
            activation: Activation::Tanh,
            reward: GailReward::NegLogOneMinusD,
            weight_decay: 0.0,
        }
    }
}

impl GailConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        let t = Table("gail");
        t.positive(&[("learning_rate", self.learning_rate)])?;
        t.at_least_one(&[("batch_size", self.batch_size)])?;
        t.widths(&[("hidden", &self.hidden)])?;
        t.non_negative(&[("weight_decay", self.weight_decay)])
    }
}

/// Binary cross-entropy of the discriminator, experts labelled 1.
pub fn discriminator_loss(expert_logits: &Tensor, policy_logits: &Tensor) -> Tensor {
    let logits = Tensor::cat(&[expert_logits, policy_logits], 0);
    let labels = Tensor::cat(&[expert_logits.ones_like(), policy_logits.zeros_like()], 0);
    logits.binary_cross_entropy_with_logits::<Tensor>(&labels, None, None, Reduction::Mean)
}

/// The policy's reward for discriminator logits.
pub fn reward_from_logits(logits: &Tensor, kind: GailReward) -> Tensor {
    match kind {
        GailReward::NegLogOneMinusD => logits.softplus(),
        GailReward::LogD => -(-logits).softplus(),
    }
}

pub struct Gail {
    pub config: GailConfig,
    vs: nn::VarStore,
    pub discriminator: Discriminator,
    optimizer: Adam,
    rng: Pcg64,
}

impl Gail {
    pub fn new(config: GailConfig, vs: nn::VarStore, obs_dim: usize, action_space: &Space, seed: u64) -> Result<Self, tch::TchError> {
        let discriminator = Discriminator::new(&vs.root(), obs_dim, action_space, &config.hidden, config.activation);
        let optimizer =
            Adam::with_config(&vs, config.learning_rate, AdamConfig { weight_decay: config.weight_decay, ..Default::default() });
        Ok(Self { config, vs, discriminator, optimizer, rng: Pcg64::seed_from_u64(seed) })
    }
}

impl RewardLearner for Gail {
    /// Trains the discriminator on the expert data against `batch`, then
    /// returns the policy's reward for every step of `batch`.
    fn update(&mut self, expert: &Batch, batch: &Batch, _policy: &PolicyNet) -> Result<(Vec<f32>, RewardStats), String> {
        let n_expert = expert.obs.size()[0] as usize;
        let n_policy = batch.len();
        self.discriminator.update_normalizer(&Tensor::cat(&[&expert.obs, &batch.obs], 0));
        let mut stats = RewardStats::default();
        let k = self.config.batch_size;
        let device = batch.obs.device();
        for _ in 0..self.config.updates_per_iteration {
            let e = sample_rows(&mut self.rng, n_expert, k, device);
            let p = sample_rows(&mut self.rng, n_policy, k, device);
            let expert_logits = self.discriminator.logits(&expert.obs.index_select(0, &e), &expert.actions.index_select(0, &e));
            let policy_logits = self.discriminator.logits(&batch.obs.index_select(0, &p), &batch.actions.index_select(0, &p));
            let loss = discriminator_loss(&expert_logits, &policy_logits);
            stats.loss = check_finite("gail discriminator loss", loss.double_value(&[]))?;
            self.optimizer.zero_grad();
            loss.backward();
            self.optimizer.step();
            stats.accuracy = discriminator_accuracy(&expert_logits, &policy_logits);
        }
        let rewards =
            tch::no_grad(|| to_vec(&reward_from_logits(&self.discriminator.logits(&batch.obs, &batch.actions), self.config.reward)));
        check_rewards_finite("gail reward", &rewards)?;
        Ok((rewards, stats))
    }

    fn learned_reward(&self, batch: &Batch) -> Vec<f32> {
        tch::no_grad(|| to_vec(&reward_from_logits(&self.discriminator.logits(&batch.obs, &batch.actions), self.config.reward)))
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), String> {
        nets::load_vars(&mut self.vs, bytes).map_err(|e| e.to_string())
    }

    fn save(&self) -> Result<Vec<u8>, String> {
        let mut meta = std::collections::HashMap::new();
        meta.insert("format".to_string(), "irl-gail-discriminator/1".to_string());
        meta.insert("reward".to_string(), serde_json::to_string(&self.config.reward).expect("serializes"));
        nets::save_vars(&self.vs, meta).map_err(|e| e.to_string())
    }

    fn save_state(&self, state: &mut State) {
        state.put_vars("gail.", &self.vs);
        self.optimizer.save_state("gail.adam.", state);
        state.put("gail.rng", &self.rng);
    }

    fn load_state(&mut self, state: &State) -> Result<(), String> {
        state.load_vars("gail.", &self.vs)?;
        self.optimizer.load_state("gail.adam.", state)?;
        self.rng = state.get("gail.rng")?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discriminator_loss_is_bce_with_experts_labelled_one() {
        // Expert logit 2 (label 1): -log σ(2) = softplus(-2).
        // Policy logit 0 (label 0): -log(1 - σ(0)) = ln 2.
        let loss = discriminator_loss(&Tensor::from_slice(&[2f32]), &Tensor::from_slice(&[0f32])).double_value(&[]);
        let softplus = |x: f64| (1.0 + x.exp()).ln();
        let want = (softplus(-2.0) + 2f64.ln()) / 2.0;
        assert!((loss - want).abs() < 1e-6, "{loss} vs {want}");
    }

    #[test]
    fn reward_sign_and_value() {
        let logits = Tensor::from_slice(&[0f32, 3.0, -3.0]);
        let r = to_vec(&reward_from_logits(&logits, GailReward::NegLogOneMinusD));
        // -log(1 - σ(0)) = ln 2; more expert-like (higher D) earns more; always > 0.
        assert!((r[0] - 2f32.ln()).abs() < 1e-6);
        assert!(r[1] > r[0] && r[0] > r[2] && r[2] > 0.0);
        let d = 1.0 / (1.0 + (-3f32).exp());
        assert!((r[1] - -(1.0 - d).ln()).abs() < 1e-5);
        let r = to_vec(&reward_from_logits(&logits, GailReward::LogD));
        // log σ(0) = -ln 2; always < 0; still increasing in D.
        assert!((r[0] + 2f32.ln()).abs() < 1e-6);
        assert!(r[1] > r[0] && r[0] > r[2] && r[1] < 0.0);
    }
}
