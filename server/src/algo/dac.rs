//! Discriminator-Actor-Critic (Kostrikov et al. 2019): GAIL's discriminator
//! trained off-policy, on replay samples against the demonstrations, with a
//! gradient penalty; SAC (algo/sac.rs) is the policy step, its reward
//! re-computed from the discriminator on every sampled minibatch.
//! Hyperparameters: `irl_spec::DacConfig` (`[dac]`).
//!
//! One discriminator step, on demo rows E and replay rows π (inputs x =
//! (s, a), D = sigmoid(logit)):
//!
//!   loss = BCE(logit(E), 1) + BCE(logit(π), 0)
//!        + λ · mean (‖∇_x̂ logit(x̂)‖₂ - 1)²,  x̂ = ε x_E + (1 - ε) x_π, ε ~ U(0, 1)
//!
//! and the policy's reward is log D - log(1 - D) = logit(s, a) (the paper's
//! choice: unbiased in sign, so neither survival nor ending early pays by
//! itself).
//!
//! Not built yet: the paper's absorbing states for episodes that terminate
//! (a terminal transition's next state replaced by a learned absorbing one);
//! until then DAC treats terminal states as SAC does (no bootstrap), which
//! is exact for tasks that only end at their time limit (Pendulum).

use irl_core::Space;
use irl_core::nets::{self, Discriminator, GailReward, RewardArch, encode_actions};
use irl_spec::DacConfig;
use rand::Rng;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use tch::{Kind, Tensor, nn};

use super::{AlgoError, RewardStats, check_finite, discriminator_accuracy};
use crate::checkpoint::State;
use crate::optim::Adam;

pub(crate) struct Dac {
    config: DacConfig,
    arch: RewardArch,
    vs: nn::VarStore,
    disc: Discriminator,
    optimizer: Adam,
    action_space: Space,
    rng: Pcg64,
}

impl Dac {
    pub(crate) fn new(config: DacConfig, obs_dim: usize, action_space: &Space, device: tch::Device, init: &mut Pcg64, seed: u64) -> Self {
        let vs = nn::VarStore::new(device);
        let activation = nets::Activation::Tanh;
        let disc = Discriminator::new(&vs.root(), obs_dim, action_space, &config.hidden, activation, init);
        let optimizer = Adam::new(&vs, config.learning_rate);
        // Exported as GAIL's discriminator with the logit as its reward.
        let arch = RewardArch::Gail {
            obs_dim,
            action_space: action_space.clone(),
            hidden: config.hidden.clone(),
            activation,
            reward: GailReward::Logit,
        };
        Self { config, arch, vs, disc, optimizer, action_space: action_space.clone(), rng: Pcg64::seed_from_u64(seed) }
    }

    /// One discriminator step on demo rows (`expert_obs`, `expert_actions`)
    /// against replay rows.
    pub(crate) fn update(
        &mut self,
        (expert_obs, expert_actions): (&Tensor, &Tensor),
        (policy_obs, policy_actions): (&Tensor, &Tensor),
    ) -> Result<RewardStats, AlgoError> {
        self.disc.update_normalizer(&Tensor::cat(&[expert_obs, policy_obs], 0));
        let expert = self.disc.logits(expert_obs, expert_actions);
        let policy = self.disc.logits(policy_obs, policy_actions);
        let bce = expert.binary_cross_entropy_with_logits::<Tensor>(&expert.ones_like(), None, None, tch::Reduction::Mean)
            + policy.binary_cross_entropy_with_logits::<Tensor>(&policy.zeros_like(), None, None, tch::Reduction::Mean);
        let penalty = self.gradient_penalty((expert_obs, expert_actions), (policy_obs, policy_actions));
        let loss = bce + penalty * self.config.gradient_penalty;
        let value = check_finite("dac discriminator loss", loss.double_value(&[]))?;
        self.optimizer.backward_step(&loss);
        Ok(RewardStats { loss: value, accuracy: discriminator_accuracy(&expert, &policy) })
    }

    /// mean (‖∇ logit(x̂)‖ - 1)² on interpolates of the two batches' (s, a).
    fn gradient_penalty(&mut self, (eo, ea): (&Tensor, &Tensor), (po, pa): (&Tensor, &Tensor)) -> Tensor {
        let n = eo.size()[0].min(po.size()[0]);
        let eps: Vec<f32> = (0..n).map(|_| self.rng.random::<f32>()).collect();
        let eps = Tensor::from_slice(&eps).view([n, 1]).to_device(eo.device());
        let mix = |e: &Tensor, p: &Tensor| (&eps * e.narrow(0, 0, n) + (-&eps + 1.0) * p.narrow(0, 0, n)).detach().set_requires_grad(true);
        let obs = mix(eo, po);
        // Discrete actions mix as their one-hot codes; the discriminator
        // takes codes, so it is given the mixed code directly.
        let actions = mix(&encode_actions(ea, &self.action_space), &encode_actions(pa, &self.action_space));
        let logits = self.disc.logits_of_codes(&obs, &actions);
        let grads = Tensor::run_backward(&[logits.sum(Kind::Float)], &[&obs, &actions], true, true);
        let norm =
            (grads[0].square().sum_dim_intlist(-1, false, Kind::Float) + grads[1].square().sum_dim_intlist(-1, false, Kind::Float) + 1e-12)
                .sqrt();
        (norm - 1.0).square().mean(Kind::Float)
    }

    /// The policy's reward logit(s, a) = log D - log(1 - D), per row.
    pub(crate) fn reward(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        tch::no_grad(|| self.disc.logits(obs, actions))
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

    /// The output layer's weights of a discriminator with no hidden layer.
    fn set_weights(dac: &Dac, w: [f32; 2]) {
        tch::no_grad(|| {
            for (name, mut t) in dac.vs.variables() {
                if name.ends_with("out.weight") {
                    t.copy_(&Tensor::from_slice(&w).view([1, 2]));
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
        let space = Space::Box { low: vec![-1.0], high: vec![1.0] };
        let mut dac = Dac::new(config, 1, &space, tch::Device::Cpu, &mut Pcg64::seed_from_u64(1), 2);
        let rows = |v: f32| Tensor::from_slice(&[v, v + 0.5]).view([2, 1]);
        set_weights(&dac, [0.6, 0.8]);
        let penalty = dac.gradient_penalty((&rows(0.1), &rows(0.2)), (&rows(-0.3), &rows(0.4))).double_value(&[]);
        assert!(penalty < 1e-6, "‖(0.6, 0.8)‖ = 1: {penalty}");
        set_weights(&dac, [3.0, 4.0]);
        let penalty = dac.gradient_penalty((&rows(0.1), &rows(0.2)), (&rows(-0.3), &rows(0.4))).double_value(&[]);
        assert!((penalty - 16.0).abs() < 1e-3, "(5 - 1)² = 16: {penalty}");
    }
}
