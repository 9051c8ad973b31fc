//! Discriminator-Actor-Critic (Kostrikov et al. 2019): GAIL's discriminator
//! trained off-policy, on replay samples against the demonstrations, with a
//! gradient penalty; SAC (algo/sac.rs) is the policy step, its reward
//! re-computed from the discriminator on every sampled minibatch.
//! Hyperparameters: `irl_jobfile::DacConfig` (`[dac]`).
//!
//! One discriminator step, on demo rows E and replay rows π (inputs x =
//! (s, a, flag), D = sigmoid(logit)):
//!
//!   loss = BCE(logit(E), 1) + BCE(logit(π), 0)
//!        + λ · mean (‖∇_x̂ logit(x̂)‖₂ - 1)²,  x̂ = ε x_E + (1 - ε) x_π, ε ~ U(0, 1)
//!
//! (the gradient with respect to the network's (normalized s, a); the flag
//! is mixed but held).
//!
//! and the policy's reward is log D - log(1 - D) = logit(s, a) (the paper's
//! choice: unbiased in sign, so neither survival nor ending early pays by
//! itself).
//!
//! Absorbing states (the paper's section 4.2, algo/absorbing.rs): an
//! episode that terminates leads to the absorbing state s_a, which leads to
//! itself for ever; the critics bootstrap through it (no `done` cut) and the
//! discriminator learns the reward of s_a like any other state's — so
//! ending an episode is worth whatever the demos make it, not a fixed 0.
//! The critics and the discriminator take the absorbing flag as a last
//! input; the actor does not.

use irl_core::Space;
use irl_core::arch::PolicyArch;
use irl_core::nets::{self, Discriminator, GailReward, PolicyNet, RewardArch, encode_actions};
use irl_jobfile::DacConfig;
use rand::Rng;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use tch::{Kind, Tensor, nn};

use super::absorbing::{FlaggedRows, absorbing_rows};
use super::sac::{Sac, SacStats};
use super::{AlgoError, OffPolicyObjective, Replay, RewardStats, check_finite, discriminator_accuracy};
use crate::checkpoint::State;
use crate::optim::Adam;
use crate::replay::ReplayBuffer;

/// DAC as an off-policy job's objective: the discriminator, the
/// demonstrations it learns from, and its last step's figures.
pub(crate) struct DacObjective {
    dac: Dac,
    demos: ReplayBuffer,
    stats: RewardStats,
}

impl DacObjective {
    pub(crate) fn new(dac: Dac, demos: ReplayBuffer) -> Self {
        Self { dac, demos, stats: RewardStats::default() }
    }
}

impl OffPolicyObjective for DacObjective {
    /// Replay rows with the absorbing state, rewarded by the discriminator
    /// after its step (every `dac.update_every` updates) on as many demo
    /// rows against them.
    fn update(&mut self, sac: &mut Sac, actor: &PolicyNet, replay: Replay) -> Result<SacStats, AlgoError> {
        let (n, obs_dim, action_dim) = (replay.batch_size, replay.obs_dim, replay.action_dim);
        let flagged = |rows| FlaggedRows::of(&absorbing_rows(&rows, obs_dim, action_dim), action_dim, replay.device);
        let t = flagged(replay.buffer.sample(replay.rng, n));
        if sac.updates().is_multiple_of(self.dac.config.update_every) {
            let d = flagged(self.demos.sample(replay.rng, n));
            self.stats = self.dac.update(&input(&d), &input(&t))?;
        }
        let rewards = self.dac.reward(&t.obs, &t.actions);
        sac.update(actor, &t.into_batch(rewards))
    }

    /// The critics take the absorbing flag as a last input.
    fn critic_obs_dim(&self, obs_dim: usize) -> usize {
        obs_dim + 1
    }

    fn reward_stats(&self) -> RewardStats {
        self.stats
    }

    fn reward_file(&self, _sac: &Sac, _actor: (&PolicyArch, &nn::VarStore)) -> Result<Option<Vec<u8>>, AlgoError> {
        Ok(Some(self.dac.save()?))
    }

    fn save_state(&self, state: &mut State) {
        self.dac.save_state(state);
    }

    fn load_state(&mut self, state: &State) -> Result<(), AlgoError> {
        self.dac.load_state(state)
    }
}

/// Flagged rows as the discriminator takes them.
fn input(rows: &FlaggedRows) -> DacInput<'_> {
    DacInput { obs: &rows.obs, actions: &rows.actions, real: &rows.real }
}

/// Rows as the discriminator takes them: flagged observations
/// `[n, obs_dim + 1]`, flat actions, and the indices of the real rows.
pub(crate) struct DacInput<'a> {
    pub(crate) obs: &'a Tensor,
    pub(crate) actions: &'a Tensor,
    pub(crate) real: &'a Tensor,
}

pub(crate) struct Dac {
    config: DacConfig,
    arch: RewardArch,
    vs: nn::VarStore,
    disc: Discriminator,
    optimizer: Adam,
    action_space: Space,
    obs_dim: usize,
    rng: Pcg64,
    /// DrQ's random shift of frames in discriminator steps, in pixels.
    random_shift: usize,
}

impl Dac {
    pub(crate) fn new(
        config: DacConfig,
        (obs_dim, encoder): (usize, Option<&nets::EncoderArch>),
        action_space: &Space,
        device: tch::Device,
        init: &mut Pcg64,
        seed: u64,
    ) -> Self {
        let vs = nn::VarStore::new(device);
        let activation = nets::Activation::Tanh;
        let disc = Discriminator::with_absorbing_flag(&vs.root(), (obs_dim, encoder), action_space, &config.hidden, activation, init);
        let optimizer = Adam::new(&vs, config.learning_rate);
        // Exported as GAIL's discriminator with the logit as its reward.
        let arch = RewardArch::Gail {
            obs_dim,
            action_space: action_space.clone(),
            hidden: config.hidden.clone(),
            activation,
            reward: GailReward::Logit,
            absorbing_flag: true,
            encoder: encoder.cloned(),
        };
        let rng = Pcg64::seed_from_u64(seed);
        Self { config, arch, vs, disc, optimizer, action_space: action_space.clone(), obs_dim, rng, random_shift: 0 }
    }

    /// Discriminator steps from now on shift each frame by up to `pad`
    /// pixels (`[policy] random_shift`, DrQ's augmentation).
    pub(crate) fn with_random_shift(mut self, pad: usize) -> Self {
        self.random_shift = pad;
        self
    }

    /// One discriminator step on demo rows against replay rows.
    pub(crate) fn update(&mut self, expert: &DacInput, policy: &DacInput) -> Result<RewardStats, AlgoError> {
        let (expert_obs, policy_obs) = (self.shifted(expert.obs), self.shifted(policy.obs));
        let expert = &DacInput { obs: &expert_obs, ..*expert };
        let policy = &DacInput { obs: &policy_obs, ..*policy };
        let real_obs = |x: &DacInput| self.split(x.obs).0.index_select(0, x.real);
        self.disc.update_normalizer(&Tensor::cat(&[real_obs(expert), real_obs(policy)], 0));
        let logits = |x: &DacInput| {
            let (obs, flags) = self.split(x.obs);
            self.disc.logits_flagged(&obs, &encode_actions(x.actions, &self.action_space), &flags)
        };
        let (e, p) = (logits(expert), logits(policy));
        let bce = e.binary_cross_entropy_with_logits::<Tensor>(&e.ones_like(), None, None, tch::Reduction::Mean)
            + p.binary_cross_entropy_with_logits::<Tensor>(&p.zeros_like(), None, None, tch::Reduction::Mean);
        let penalty = self.gradient_penalty(expert, policy);
        let loss = bce + penalty * self.config.gradient_penalty;
        let value = check_finite("dac discriminator loss", loss.double_value(&[]))?;
        self.optimizer.backward_step(&loss);
        Ok(RewardStats { loss: value, accuracy: discriminator_accuracy(&e, &p) })
    }

    /// Flagged observations with their frames shifted (the flag, past the
    /// observation, is not).
    fn shifted(&mut self, flagged: &Tensor) -> Tensor {
        self.disc.random_shift(flagged, self.random_shift, &mut self.rng)
    }

    /// A flagged observation batch as (observations, flags).
    fn split(&self, flagged: &Tensor) -> (Tensor, Tensor) {
        let d = self.obs_dim as i64;
        (flagged.narrow(1, 0, d), flagged.select(1, d))
    }

    /// mean (‖∇ logit(x̂)‖ - 1)² on interpolates x̂ of the two batches' (s,
    /// a) as the network takes them (observations normalized: in raw units
    /// a dimension that barely varies would make the gradient, and the
    /// penalty, enormous); their absorbing flags are interpolated alike but
    /// are no input of the gradient (an indicator has no slope to hold at 1).
    fn gradient_penalty(&mut self, expert: &DacInput, policy: &DacInput) -> Tensor {
        let n = expert.obs.size()[0].min(policy.obs.size()[0]);
        let eps: Vec<f32> = (0..n).map(|_| self.rng.random::<f32>()).collect();
        let eps = Tensor::from_slice(&eps).view([n, 1]).to_device(expert.obs.device());
        let mix = |e: &Tensor, p: &Tensor| (&eps * e.narrow(0, 0, n) + (-&eps + 1.0) * p.narrow(0, 0, n)).detach();
        let ((eo, ef), (po, pf)) = (self.split(expert.obs), self.split(policy.obs));
        let obs = tch::no_grad(|| mix(&self.disc.normalize(&eo), &self.disc.normalize(&po))).set_requires_grad(true);
        let flags = mix(&ef.view([-1, 1]), &pf.view([-1, 1])).view([-1]);
        // Discrete actions mix as their one-hot codes; the discriminator
        // takes codes, so it is given the mixed code directly.
        let codes = mix(&encode_actions(expert.actions, &self.action_space), &encode_actions(policy.actions, &self.action_space))
            .set_requires_grad(true);
        let logits = self.disc.logits_of_normalized(&obs, &codes, &flags);
        let grads = Tensor::run_backward(&[logits.sum(Kind::Float)], &[&obs, &codes], true, true);
        let norm =
            (grads[0].square().sum_dim_intlist(-1, false, Kind::Float) + grads[1].square().sum_dim_intlist(-1, false, Kind::Float) + 1e-12)
                .sqrt();
        (norm - 1.0).square().mean(Kind::Float)
    }

    /// The policy's reward logit(s, a) = log D - log(1 - D), per row of
    /// flagged observations `[n, obs_dim + 1]`.
    pub(crate) fn reward(&self, flagged_obs: &Tensor, actions: &Tensor) -> Tensor {
        let (obs, flags) = self.split(flagged_obs);
        tch::no_grad(|| self.disc.logits_flagged(&obs, &encode_actions(actions, &self.action_space), &flags))
    }

    /// reward.safetensors: the discriminator, read back as GAIL's with the
    /// logit reward.
    pub(crate) fn save(&self) -> Result<Vec<u8>, AlgoError> {
        Ok(nets::save_vars(&self.vs, nets::reward_metadata(&self.arch))?)
    }

    pub(crate) fn save_state(&self, state: &mut State) {
        state.put_vars("dac.disc.", &self.vs);
        self.optimizer.save_state("dac.adam.", state);
        state.put("dac.rng", &self.rng);
    }

    pub(crate) fn load_state(&mut self, state: &State) -> Result<(), AlgoError> {
        state.load_vars("dac.disc.", &self.vs)?;
        self.optimizer.load_state("dac.adam.", state)?;
        self.rng = state.get("dac.rng")?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The output layer's weights of a discriminator with no hidden layer,
    /// over (observation, action, absorbing flag).
    fn set_weights(dac: &Dac, w: [f32; 3]) {
        tch::no_grad(|| {
            for (name, mut t) in dac.vs.variables() {
                if name.ends_with("out.weight") {
                    t.copy_(&Tensor::from_slice(&w).view([1, 3]));
                }
            }
        })
    }

    #[test]
    fn the_gradient_penalty_is_zero_for_a_unit_gradient_and_grows_with_its_norm() {
        // A discriminator with no hidden layer is linear: logit = w·x + b on
        // the normalized inputs (fresh statistics: mean 0, var 1, so x as
        // given up to 1e-8). Its gradient everywhere is w.
        let config = DacConfig { hidden: vec![], ..Default::default() };
        let space = Space::vector(vec![-1.0], vec![1.0]);
        let mut dac = Dac::new(config, (1, None), &space, tch::Device::Cpu, &mut Pcg64::seed_from_u64(1), 2);
        // Flagged observations (s, flag) and actions of two rows each.
        let (eo, ea) = (Tensor::from_slice(&[0.1f32, 0.0, 0.6, 0.0]).view([2, 2]), Tensor::from_slice(&[0.2f32, 0.7]).view([2, 1]));
        let (po, pa) = (Tensor::from_slice(&[-0.3f32, 0.0, 0.2, 0.0]).view([2, 2]), Tensor::from_slice(&[0.4f32, 0.0]).view([2, 1]));
        let real = Tensor::from_slice(&[0i64, 1]);
        let (expert, policy) = (DacInput { obs: &eo, actions: &ea, real: &real }, DacInput { obs: &po, actions: &pa, real: &real });
        set_weights(&dac, [0.6, 0.8, 0.0]);
        let penalty = dac.gradient_penalty(&expert, &policy).double_value(&[]);
        assert!(penalty < 1e-6, "‖(0.6, 0.8, 0)‖ = 1: {penalty}");
        set_weights(&dac, [3.0, 4.0, 0.0]);
        let penalty = dac.gradient_penalty(&expert, &policy).double_value(&[]);
        assert!((penalty - 16.0).abs() < 1e-3, "(5 - 1)² = 16: {penalty}");
        // The flag is an input: the absorbing row's logit moves by its weight.
        set_weights(&dac, [0.0, 0.0, 2.5]);
        let real_and_absorbing = Tensor::from_slice(&[-0.3f32, 0.0, 0.0, 1.0]).view([2, 2]);
        let r = dac.reward(&real_and_absorbing, &pa);
        assert!((r.double_value(&[1]) - r.double_value(&[0]) - 2.5).abs() < 1e-5, "{r:?}");
        // The absorbing state's observation counts as 0 after normalization,
        // however the statistics stand: raw zeros would be (0 - 100) / 0.005
        // = -20,000 standard deviations here.
        dac.disc.update_normalizer(&Tensor::from_slice(&[99.995f32, 100.005]).view([2, 1]));
        set_weights(&dac, [1.0, 0.0, 2.5]);
        let at_mean = Tensor::from_slice(&[100.0f32, 0.0, 0.0, 1.0]).view([2, 2]);
        let r = dac.reward(&at_mean, &Tensor::zeros([2, 1], (Kind::Float, tch::Device::Cpu)));
        assert!((r.double_value(&[1]) - r.double_value(&[0]) - 2.5).abs() < 1e-4, "{r:?}");
        // What `irl reward score` reports of the absorbing state is that row's logit.
        let absorbing = dac.disc.absorbing_logit(tch::Device::Cpu).expect("DAC's discriminator has the flag").double_value(&[0]);
        assert!((absorbing - r.double_value(&[1])).abs() < 1e-6, "{absorbing} against {r:?}");
    }
}
