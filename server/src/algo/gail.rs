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
//!
//! No absorbing state (SQIL and DAC have one, algo/absorbing.rs): the
//! terminal cut values an end at 0, the best any state is worth under
//! `log D` and the worst under `-log(1 - D)`, and the default sign follows
//! how the episodes end (`irl_core::envs::Termination`), so the cut's bias
//! points the task's way (docs/ALGORITHMS.md, "SQIL's absorbing state").

use crate::checkpoint::State;
use crate::optim::{Adam, AdamConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use tch::{Reduction, Tensor, nn};

use super::batch::{Batch, to_vec};
use super::{AlgoError, RewardLearner, RewardStats, check_finite, check_rewards_finite, discriminator_accuracy, sample_rows};
use irl_core::Space;
use irl_core::nets::{self, PolicyNet};
use irl_core::nets::{Discriminator, EncoderArch, RewardArch};
use irl_jobfile::GailConfig;

/// Binary cross-entropy of the discriminator, experts labelled 1.
pub(crate) fn discriminator_loss(expert_logits: &Tensor, policy_logits: &Tensor) -> Tensor {
    let logits = Tensor::cat(&[expert_logits, policy_logits], 0);
    let labels = Tensor::cat(&[expert_logits.ones_like(), policy_logits.zeros_like()], 0);
    logits.binary_cross_entropy_with_logits::<Tensor>(&labels, None, None, Reduction::Mean)
}

/// The policy's reward for discriminator logits (the function lives with
/// the networks, in irl-core, where reward.safetensors is read back).
pub(crate) use irl_core::nets::gail_reward as reward_from_logits;

pub(crate) struct Gail {
    config: GailConfig,
    arch: RewardArch,
    vs: nn::VarStore,
    discriminator: Discriminator,
    optimizer: Adam,
    rng: Pcg64,
    /// DrQ's random shift of frames in discriminator steps, in pixels.
    random_shift: usize,
}

impl Gail {
    pub(crate) fn new(
        config: GailConfig,
        vs: nn::VarStore,
        (obs_dim, encoder): (usize, Option<&EncoderArch>),
        action_space: &Space,
        init: &mut Pcg64,
        seed: u64,
    ) -> Self {
        let discriminator = Discriminator::new(&vs.root(), (obs_dim, encoder), action_space, &config.hidden, config.activation, init);
        let optimizer =
            Adam::with_config(&vs, config.learning_rate, AdamConfig { weight_decay: config.weight_decay, ..Default::default() });
        let arch = RewardArch::Gail {
            obs_dim,
            action_space: action_space.clone(),
            hidden: config.hidden.clone(),
            activation: config.activation,
            reward: config.reward(),
            absorbing_flag: false,
            encoder: encoder.cloned(),
        };
        Self { config, arch, vs, discriminator, optimizer, rng: Pcg64::seed_from_u64(seed), random_shift: 0 }
    }

    /// Discriminator steps from now on shift each frame by up to `pad`
    /// pixels (`[policy] random_shift`, DrQ's augmentation).
    pub(crate) fn with_random_shift(mut self, pad: usize) -> Self {
        self.random_shift = pad;
        self
    }

    fn shifted(&mut self, obs: &Tensor) -> Tensor {
        self.discriminator.random_shift(obs, self.random_shift, &mut self.rng)
    }
}

impl RewardLearner for Gail {
    /// Trains the discriminator on the expert data against `batch`, then
    /// returns the policy's reward for every step of `batch`.
    fn update(&mut self, expert: &Batch, batch: &Batch, _policy: &PolicyNet) -> Result<(Vec<f32>, RewardStats), AlgoError> {
        let n_expert = expert.obs.size()[0] as usize;
        let n_policy = batch.len();
        self.discriminator.update_normalizer(&Tensor::cat(&[&expert.obs, &batch.obs], 0));
        let mut stats = RewardStats::default();
        let k = self.config.batch_size;
        let device = batch.obs.device();
        for _ in 0..self.config.updates_per_iteration {
            super::stop::check()?;
            let e = sample_rows(&mut self.rng, n_expert, k, device);
            let p = sample_rows(&mut self.rng, n_policy, k, device);
            let (expert_obs, policy_obs) = (self.shifted(&expert.obs.index_select(0, &e)), self.shifted(&batch.obs.index_select(0, &p)));
            let expert_logits = self.discriminator.logits(&expert_obs, &expert.actions.index_select(0, &e));
            let policy_logits = self.discriminator.logits(&policy_obs, &batch.actions.index_select(0, &p));
            let loss = discriminator_loss(&expert_logits, &policy_logits);
            stats.loss = check_finite("gail discriminator loss", loss.double_value(&[]))?;
            self.optimizer.zero_grad();
            loss.backward();
            self.optimizer.step();
            stats.accuracy = discriminator_accuracy(&expert_logits, &policy_logits);
        }
        let rewards =
            tch::no_grad(|| to_vec(&reward_from_logits(&self.discriminator.logits(&batch.obs, &batch.actions), self.config.reward())));
        check_rewards_finite("gail reward", &rewards)?;
        Ok((rewards, stats))
    }

    fn learned_reward(&self, batch: &Batch) -> Vec<f32> {
        tch::no_grad(|| to_vec(&reward_from_logits(&self.discriminator.logits(&batch.obs, &batch.actions), self.config.reward())))
    }

    fn save(&self) -> Result<Vec<u8>, AlgoError> {
        Ok(nets::save_vars(&self.vs, nets::reward_metadata(&self.arch))?)
    }

    fn save_state(&self, state: &mut State) {
        state.put_vars("gail.", &self.vs);
        self.optimizer.save_state("gail.adam.", state);
        state.put("gail.rng", &self.rng);
    }

    fn load_state(&mut self, state: &State) -> Result<(), AlgoError> {
        state.load_vars("gail.", &self.vs)?;
        self.optimizer.load_state("gail.adam.", state)?;
        self.rng = state.get("gail.rng")?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use irl_jobfile::GailReward;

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
