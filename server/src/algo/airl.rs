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
//! new dynamics (but see docs/RESULTS.md, "Defaults and why", for how it
//! fared on Pendulum).
//! h is a potential that absorbs the shaping. Observations are normalized by
//! running statistics, and discrete actions one-hot encoded.
//!
//! With `absorbing` (absorbing.rs says why), a terminal step leads to the
//! absorbing state s_a, where g takes a flag input and h(s_a) = 0 (the
//! shaping's terminal cut, unchanged): s_a's steps enter both sides of the
//! discriminator with logit g(s_a) (no action is taken there, log π = 0), as
//! many per sampled step as that side's episodes terminate per step, and a
//! terminal step's reward adds γ_a / (1 - γ_a) g(s_a), the value of staying
//! in s_a for ever.

use crate::checkpoint::State;
use crate::optim::{Adam, AdamConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use tch::{Kind, Tensor, nn};

use super::absorbing::absorbing_steps;
use super::batch::{Batch, to_vec};
use super::gail::discriminator_loss;
use super::{AlgoError, RewardLearner, RewardStats, check_finite, check_rewards_finite, discriminator_accuracy, sample_rows};
use irl_core::Space;
use irl_core::nets::{self, AirlNets, AirlWidths, PolicyNet, RewardArch};
use irl_jobfile::AirlConfig;

/// AIRL's discriminator logit from its parts: f - log π, with
/// f = g + γ (1 - done) h' - h.
pub(crate) fn airl_logit(g: &Tensor, h: &Tensor, h_next: &Tensor, dones: &Tensor, log_pi: &Tensor, gamma: f64) -> Tensor {
    let f = g + (1.0 - dones) * h_next * gamma - h;
    f - log_pi
}

pub(crate) struct Airl {
    config: AirlConfig,
    /// γ of the shaping: the policy optimizer's.
    gamma: f64,
    arch: RewardArch,
    vs: nn::VarStore,
    nets: AirlNets,
    optimizer: Adam,
    rng: Pcg64,
}

impl Airl {
    pub(crate) fn new(
        config: AirlConfig,
        vs: nn::VarStore,
        obs_dim: usize,
        action_space: &Space,
        optimizer_gamma: f64,
        init: &mut Pcg64,
        seed: u64,
    ) -> Self {
        let absorbing_gamma = config.absorbing.then_some(config.absorbing_gamma);
        let arch = RewardArch::Airl {
            obs_dim,
            action_space: action_space.clone(),
            state_only: config.state_only,
            reward_hidden: config.reward_hidden.clone(),
            potential_hidden: config.potential_hidden.clone(),
            activation: config.activation,
            absorbing_gamma,
        };
        let widths =
            AirlWidths { reward_hidden: &config.reward_hidden, potential_hidden: &config.potential_hidden, activation: config.activation };
        let nets = AirlNets::new(&vs.root(), (obs_dim, action_space), (config.state_only, config.absorbing), &widths, init);
        let optimizer =
            Adam::with_config(&vs, config.learning_rate, AdamConfig { weight_decay: config.weight_decay, ..Default::default() });
        let gamma = config.discount(optimizer_gamma);
        Self { config, gamma, arch, vs, nets, optimizer, rng: Pcg64::seed_from_u64(seed) }
    }

    /// Discriminator logits of the rows `idx` of `data`.
    fn logits(&self, data: &Batch, idx: &Tensor, policy: &PolicyNet) -> Tensor {
        let obs = data.obs.index_select(0, idx);
        let actions = data.actions.index_select(0, idx);
        let log_pi = tch::no_grad(|| policy.dist(&obs).log_prob(&actions));
        let gamma = self.gamma;
        airl_logit(
            &self.nets.reward(&obs, &actions),
            &self.nets.potential(&obs),
            &self.nets.potential(&data.next_obs.index_select(0, idx)),
            &data.dones.index_select(0, idx),
            &log_pi,
            gamma,
        )
    }

    /// `logits` of sampled rows of `data`, and after them those of as many
    /// absorbing steps as `data`'s episodes terminate per `k` steps (none
    /// without `absorbing`: AIRL then draws as it always has).
    fn with_absorbing(&mut self, logits: Tensor, data: &Batch, k: usize) -> Tensor {
        if !self.config.absorbing {
            return logits;
        }
        let count = absorbing_steps(data, k, &mut self.rng);
        match self.nets.absorbing_reward(count, data.obs.device()) {
            Some(absorbing) => Tensor::cat(&[logits, absorbing], 0),
            None => logits,
        }
    }

    /// The policy's reward of every step of `samples`: the logit, and on a
    /// terminal step the absorbing state's value.
    fn policy_rewards(&self, samples: &Batch, policy: &PolicyNet) -> Tensor {
        let device = samples.obs.device();
        let logits = self.logits(samples, &Tensor::arange(samples.len() as i64, (Kind::Int64, device)), policy);
        match self.nets.absorbing_reward(1, device) {
            Some(g) => logits + &samples.dones * g * (self.config.absorbing_gamma / (1.0 - self.config.absorbing_gamma)),
            None => logits,
        }
    }
}

impl RewardLearner for Airl {
    fn update(&mut self, expert: &Batch, samples: &Batch, policy: &PolicyNet) -> Result<(Vec<f32>, RewardStats), AlgoError> {
        self.nets.obs_norm.update(&Tensor::cat(&[&expert.obs, &samples.obs], 0));
        let device = samples.obs.device();
        let k = self.config.batch_size;
        let mut stats = RewardStats::default();
        for _ in 0..self.config.updates_per_iteration {
            super::stop::check()?;
            let e = sample_rows(&mut self.rng, expert.len(), k, device);
            let p = sample_rows(&mut self.rng, samples.len(), k, device);
            let expert_logits = self.logits(expert, &e, policy);
            let expert_logits = self.with_absorbing(expert_logits, expert, k);
            let policy_logits = self.logits(samples, &p, policy);
            let policy_logits = self.with_absorbing(policy_logits, samples, k);
            let loss = discriminator_loss(&expert_logits, &policy_logits);
            stats.loss = check_finite("airl discriminator loss", loss.double_value(&[]))?;
            self.optimizer.zero_grad();
            loss.backward();
            self.optimizer.step();
            stats.accuracy = discriminator_accuracy(&expert_logits, &policy_logits);
        }
        let rewards = tch::no_grad(|| to_vec(&self.policy_rewards(samples, policy)));
        check_rewards_finite("airl reward", &rewards)?;
        Ok((rewards, stats))
    }

    fn learned_reward(&self, batch: &Batch) -> Vec<f32> {
        tch::no_grad(|| to_vec(&self.nets.reward(&batch.obs, &batch.actions)))
    }

    fn save(&self) -> Result<Vec<u8>, AlgoError> {
        Ok(nets::save_vars(&self.vs, nets::reward_metadata(&self.arch))?)
    }

    fn save_state(&self, state: &mut State) {
        state.put_vars("airl.", &self.vs);
        self.optimizer.save_state("airl.adam.", state);
        state.put("airl.rng", &self.rng);
    }

    fn load_state(&mut self, state: &State) -> Result<(), AlgoError> {
        state.load_vars("airl.", &self.vs)?;
        self.optimizer.load_state("airl.adam.", state)?;
        self.rng = state.get("airl.rng")?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use irl_core::trajectory::Segment;
    use rand::Rng;
    use tch::Device;

    /// `count` terminated episodes of `len` steps, states drawn alike.
    fn episodes(count: usize, len: usize, rng: &mut Pcg64) -> Batch {
        let segments: Vec<Segment> = (0..count)
            .map(|_| Segment {
                observations: (0..len * 2).map(|_| rng.random_range(-1.0..1.0)).collect(),
                actions: (0..len).map(|_| rng.random_range(0..2) as f32).collect(),
                log_probs: vec![0.5f32.ln(); len],
                env_rewards: vec![0.0; len],
                final_observation: vec![0.0; 2],
                terminated: true,
                ..Default::default()
            })
            .collect();
        Batch::from_segments(&segments, 2, &Space::Discrete { n: 2 }, Device::Cpu)
    }

    #[test]
    fn with_an_absorbing_state_ending_sooner_than_the_demos_costs() {
        // The demos' and the policy's states are alike; only how often
        // their episodes end differs: 2 per 100 steps against 10. With 64
        // steps a side, 1.28 and 6.4 absorbing steps join them on average
        // (absorbing_steps), so the best D(s_a) is about 1.28 / (1.28 +
        // 6.4) = 0.17, a logit g(s_a) of -1.6; and a terminal step's reward
        // carries 99 of it.
        let mut rng = Pcg64::seed_from_u64(1);
        let (expert, samples) = (episodes(2, 50, &mut rng), episodes(10, 10, &mut rng));
        let space = Space::Discrete { n: 2 };
        let (_policy_vs, policy) = super::super::transferred::tests::policy(2, &space);
        let config = AirlConfig {
            state_only: true,
            absorbing: true,
            batch_size: 64,
            updates_per_iteration: 400,
            learning_rate: 3e-3,
            reward_hidden: vec![16],
            potential_hidden: vec![16],
            ..Default::default()
        };
        let mut airl = Airl::new(config, nn::VarStore::new(Device::Cpu), 2, &space, 0.99, &mut Pcg64::seed_from_u64(3), 4);
        let (rewards, _) = airl.update(&expert, &samples, &policy).unwrap();
        let g_abs = airl.nets.absorbing_reward(1, Device::Cpu).unwrap().double_value(&[0]);
        assert!((-2.5..-0.9).contains(&g_abs), "g(s_a) = {g_abs}, expected about -1.6");
        let logits = to_vec(&tch::no_grad(|| airl.logits(&samples, &Tensor::arange(100, (Kind::Int64, Device::Cpu)), &policy)));
        for (t, (r, logit)) in rewards.iter().zip(&logits).enumerate() {
            let end = if t % 10 == 9 { 99.0 * g_abs } else { 0.0 };
            assert!((*r as f64 - (*logit as f64 + end)).abs() < 1e-3, "step {t}: {r} against {logit} + {end}");
        }
    }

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
