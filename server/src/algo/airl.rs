//! Adversarial Inverse Reinforcement Learning (Fu, Luo & Levine 2018).
//!
//! The discriminator is shaped so that its optimum recovers a reward:
//!     f(s, a, s') = g(s) + γ h(s') - h(s)        (h(s') = 0 after a terminal step)
//!     D(s, a, s') = exp f / (exp f + π(a|s)),   i.e.  logit D = f - log π(a|s),
//! trained by binary cross-entropy with expert transitions labelled 1, where
//! π is the current policy (its log-probabilities enter as constants). The
//! policy's reward is log D - log(1 - D) = f - log π: the shaped reward plus
//! an entropy bonus. g is the learned reward: g(s, a) by default; with
//! `state_only` it depends on s alone, the form the paper shows transfers to
//! new dynamics — but on Pendulum the state-only form did not learn here
//! (normalized 0.09 against 0.88 for g(s, a), 10 demos; docs/RESULTS.md).
//! h is a potential that absorbs the shaping. Observations are normalized by
//! running statistics, and discrete actions one-hot encoded.

use crate::checkpoint::State;
use crate::optim::{Adam, AdamConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor, nn};

use super::check::{FieldError, Table};
use super::gail::discriminator_loss;
use super::{Batch, RewardLearner, RewardStats, check_finite, check_rewards_finite, discriminator_accuracy, sample_rows, to_vec};
use irl_core::Space;
use irl_core::nets::{self, Activation, PolicyNet, RunningNorm};

/// AIRL hyperparameters (`[airl]` in a job file).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AirlConfig {
    /// Adam step size of g and h.
    pub learning_rate: f64,
    /// Discriminator gradient steps per iteration.
    pub updates_per_iteration: usize,
    /// Expert transitions and policy transitions per step (each).
    pub batch_size: usize,
    /// The reward g depends on the state only (else on state and action):
    /// the paper's form for rewards that transfer across dynamics.
    pub state_only: bool,
    /// γ of the shaping term; match the policy optimizer's.
    pub gamma: f64,
    pub reward_hidden: Vec<usize>,
    pub potential_hidden: Vec<usize>,
    pub activation: Activation,
    /// L2 penalty on g and h (Adam weight decay).
    pub weight_decay: f64,
}

impl Default for AirlConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            updates_per_iteration: 4,
            batch_size: 256,
            state_only: false,
            gamma: 0.99,
            reward_hidden: vec![64, 64],
            potential_hidden: vec![64, 64],
            activation: Activation::Relu,
            weight_decay: 0.0,
        }
    }
}

impl AirlConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        let t = Table("airl");
        t.positive(&[("learning_rate", self.learning_rate)])?;
        t.at_least_one(&[("batch_size", self.batch_size)])?;
        t.unit_interval(&[("gamma", self.gamma)])?;
        t.widths(&[("reward_hidden", &self.reward_hidden), ("potential_hidden", &self.potential_hidden)])?;
        t.non_negative(&[("weight_decay", self.weight_decay)])
    }
}

/// AIRL's discriminator logit from its parts: f - log π, with
/// f = g + γ (1 - done) h' - h.
pub fn airl_logit(g: &Tensor, h: &Tensor, h_next: &Tensor, dones: &Tensor, log_pi: &Tensor, gamma: f64) -> Tensor {
    let f = g + (1.0 - dones) * h_next * gamma - h;
    f - log_pi
}

pub struct Airl {
    config: AirlConfig,
    action_space: Space,
    vs: nn::VarStore,
    obs_norm: RunningNorm,
    reward_net: nn::Sequential,
    potential_net: nn::Sequential,
    optimizer: Adam,
    rng: Pcg64,
}

impl Airl {
    pub fn new(config: AirlConfig, vs: nn::VarStore, obs_dim: usize, action_space: &Space, seed: u64) -> Result<Self, tch::TchError> {
        let root = vs.root();
        let reward_input = obs_dim + if config.state_only { 0 } else { action_space.encoded_dim() };
        let obs_norm = RunningNorm::new(&(&root / "obs_norm"), obs_dim);
        let reward_net = nets::mlp(&(&root / "g"), reward_input, &config.reward_hidden, 1, config.activation, 1.0);
        let potential_net = nets::mlp(&(&root / "h"), obs_dim, &config.potential_hidden, 1, config.activation, 1.0);
        let optimizer =
            Adam::with_config(&vs, config.learning_rate, AdamConfig { weight_decay: config.weight_decay, ..Default::default() });
        Ok(Self {
            config,
            action_space: action_space.clone(),
            vs,
            obs_norm,
            reward_net,
            potential_net,
            optimizer,
            rng: Pcg64::seed_from_u64(seed),
        })
    }

    /// The learned reward g(s) (or g(s, a)), `[n]`.
    pub fn reward(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        use tch::nn::Module;
        let s = self.obs_norm.normalize(obs);
        let input = if self.config.state_only { s } else { Tensor::cat(&[s, nets::encode_actions(actions, &self.action_space)], 1) };
        self.reward_net.forward(&input).squeeze_dim(-1)
    }

    fn potential(&self, obs: &Tensor) -> Tensor {
        use tch::nn::Module;
        self.potential_net.forward(&self.obs_norm.normalize(obs)).squeeze_dim(-1)
    }

    /// Discriminator logits of the rows `idx` of `data`.
    fn logits(&self, data: &Batch, idx: &Tensor, policy: &PolicyNet) -> Tensor {
        let obs = data.obs.index_select(0, idx);
        let actions = data.actions.index_select(0, idx);
        let log_pi = tch::no_grad(|| policy.dist(&obs).log_prob(&actions));
        airl_logit(
            &self.reward(&obs, &actions),
            &self.potential(&obs),
            &self.potential(&data.next_obs.index_select(0, idx)),
            &data.dones.index_select(0, idx),
            &log_pi,
            self.config.gamma,
        )
    }
}

impl RewardLearner for Airl {
    fn update(&mut self, expert: &Batch, samples: &Batch, policy: &PolicyNet) -> Result<(Vec<f32>, RewardStats), String> {
        self.obs_norm.update(&Tensor::cat(&[&expert.obs, &samples.obs], 0));
        let device = samples.obs.device();
        let k = self.config.batch_size;
        let mut stats = RewardStats::default();
        for _ in 0..self.config.updates_per_iteration {
            let e = sample_rows(&mut self.rng, expert.len(), k, device);
            let p = sample_rows(&mut self.rng, samples.len(), k, device);
            let expert_logits = self.logits(expert, &e, policy);
            let policy_logits = self.logits(samples, &p, policy);
            let loss = discriminator_loss(&expert_logits, &policy_logits);
            stats.loss = check_finite("airl discriminator loss", loss.double_value(&[]))?;
            self.optimizer.zero_grad();
            loss.backward();
            self.optimizer.step();
            stats.accuracy = discriminator_accuracy(&expert_logits, &policy_logits);
        }
        let all = Tensor::arange(samples.len() as i64, (Kind::Int64, device));
        let rewards = tch::no_grad(|| to_vec(&self.logits(samples, &all, policy)));
        check_rewards_finite("airl reward", &rewards)?;
        Ok((rewards, stats))
    }

    fn learned_reward(&self, batch: &Batch) -> Vec<f32> {
        tch::no_grad(|| to_vec(&self.reward(&batch.obs, &batch.actions)))
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), String> {
        nets::load_vars(&mut self.vs, bytes).map_err(|e| e.to_string())
    }

    fn save(&self) -> Result<Vec<u8>, String> {
        let mut meta = std::collections::HashMap::new();
        meta.insert("format".to_string(), "irl-airl-reward/1".to_string());
        meta.insert("state_only".to_string(), self.config.state_only.to_string());
        meta.insert("gamma".to_string(), self.config.gamma.to_string());
        nets::save_vars(&self.vs, meta).map_err(|e| e.to_string())
    }

    fn save_state(&self, state: &mut State) {
        state.put_vars("airl.", &self.vs);
        self.optimizer.save_state("airl.adam.", state);
        state.put("airl.rng", &self.rng);
    }

    fn load_state(&mut self, state: &State) -> Result<(), String> {
        state.load_vars("airl.", &self.vs)?;
        self.optimizer.load_state("airl.adam.", state)?;
        self.rng = state.get("airl.rng")?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logit_is_shaped_reward_minus_log_pi() {
        // g = 1, h(s) = 0.5, h(s') = 2, γ = 0.9, log π = ln 0.25:
        // f = 1 + 0.9*2 - 0.5 = 2.3; logit = 2.3 - ln 0.25 = 2.3 + ln 4.
        // Terminal step: h(s') drops out: f = 1 - 0.5 = 0.5.
        let t = |v: &[f32]| Tensor::from_slice(v);
        let logit = airl_logit(&t(&[1.0, 1.0]), &t(&[0.5, 0.5]), &t(&[2.0, 2.0]), &t(&[0.0, 1.0]), &t(&[0.25f32.ln(), 0.25f32.ln()]), 0.9);
        let got = to_vec(&logit);
        assert!((got[0] - (2.3 + 4f32.ln())).abs() < 1e-5, "{got:?}");
        assert!((got[1] - (0.5 + 4f32.ln())).abs() < 1e-5, "{got:?}");
        // D = exp f / (exp f + π) = σ(f - log π).
        let d = 1.0 / (1.0 + (-got[0] as f64).exp());
        let want = 2.3f64.exp() / (2.3f64.exp() + 0.25);
        assert!((d - want).abs() < 1e-5);
    }
}
