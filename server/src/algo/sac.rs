//! Soft actor-critic (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms
//! and Applications"), and its discrete-action form (Christodoulou 2019):
//! the policy step of the off-policy jobs, over minibatches sampled from the
//! replay buffer. Hyperparameters: `irl_jobfile::SacConfig` (`[sac]`).
//!
//! One update, on a minibatch (s, a, r, s', d), in this order:
//!
//! 0. Draw ã ~ π(·|s), reparameterized, once: steps 1 and 3 share it (as
//!    Stable-Baselines3 does), which saves a pass of the actor and critics.
//! 1. Temperature (when tuned): loss -log α · (log π(ã|s) + H̄), the
//!    log-probability held fixed; discrete: E_π[log π] in its place. The
//!    update uses α before this step.
//! 2. Critics: y = r + γ (1 - d) V'(s'), with the soft value of the target
//!    critics V'(s') = min_i Q'_i(s', a') - α log π(a'|s'), a' ~ π(·|s')
//!    (discrete: Σ_a π(a|s') (min_i Q'_i(s', a) - α log π(a|s'))); loss
//!    Σ_i mean (Q_i(s, a) - y)².
//! 3. Actor: mean of α log π(ã|s) - min_i Q_i(s, ã) with the critics
//!    just updated (discrete: Σ_a π(a|s) (α log π(a|s) - min_i Q_i(s, a))).
//!    The critics' weights take no gradient here (only ã does), which
//!    saves their weight-gradient products.
//! 4. Targets: θ' ← τ θ + (1 - τ) θ' (Polyak).
//!
//! `r` is whatever the job's method says (the env's reward, DAC's
//! discriminator, SQIL's labels); IQ-Learn replaces step 2's loss with its
//! own ([`Sac::update_with_critic_loss`]).

use irl_core::Space;
use irl_core::nets::{Activation, Dist, EncoderArch, PolicyNet, TwinQ, standard_normal};
use irl_jobfile::{ActorEncoder, SacConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use tch::{Kind, Tensor, nn};

use super::{AlgoError, OffPolicyObjective, Replay, check_finite, stop};
use crate::checkpoint::State;
use crate::optim::Adam;
use crate::replay::Transitions;

/// A minibatch of transitions (s, a, r, s', d) as tensors.
pub(crate) struct SacBatch {
    /// `[n, obs_dim]`.
    pub(crate) obs: Tensor,
    /// `[n, flat action dim]` (discrete: the index as a float, `[n, 1]`).
    pub(crate) actions: Tensor,
    /// `[n]`: the reward the method trains on.
    pub(crate) rewards: Tensor,
    pub(crate) next_obs: Tensor,
    /// `[n]`: 1 where s' is terminal (no bootstrap), else 0.
    pub(crate) terminals: Tensor,
    /// The rows the actor and the temperature step on (None: all of them;
    /// DAC leaves out its absorbing-state rows).
    pub(crate) policy_rows: Option<Tensor>,
}

impl SacBatch {
    /// Sampled transitions as tensors on `device`, with `rewards` (one per
    /// row; the method's, not necessarily the environment's).
    pub(crate) fn of(t: &Transitions, (obs_dim, action_dim): (usize, usize), rewards: &[f32], device: tch::Device) -> Self {
        let n = t.env_rewards.len() as i64;
        let rows = |v: &[f32], width: usize| Tensor::from_slice(v).view([n, width as i64]).to_device(device);
        Self {
            obs: rows(&t.obs, obs_dim),
            actions: rows(&t.actions, action_dim),
            rewards: Tensor::from_slice(rewards).to_device(device),
            next_obs: rows(&t.next_obs, obs_dim),
            terminals: Tensor::from_slice(&t.terminals).to_device(device),
            policy_rows: None,
        }
    }
}

/// The actor's frame-encoder variables (`encoder.*`) paired with the
/// critics' of the same name and shape, each set to the critics' value and
/// out of the actor's gradient: the actor reads the critics' encoder,
/// detached, as DrQ's does.
fn share_encoder(actor_vs: &nn::VarStore, critic_vars: &std::collections::HashMap<String, Tensor>) -> Vec<(Tensor, Tensor)> {
    let pairs: Vec<(Tensor, Tensor)> = actor_vs
        .variables()
        .into_iter()
        .filter(|(name, _)| name.starts_with("encoder."))
        .filter_map(|(name, actor)| critic_vars.get(&name).filter(|c| c.size() == actor.size()).map(|c| (actor, c.shallow_clone())))
        .collect();
    for (actor, _) in &pairs {
        _ = actor.set_requires_grad(false);
    }
    pairs
}

/// SAC on the environment's own reward (`algo = "rl"`, `optimizer = "sac"`).
pub(crate) struct EnvReward;

impl OffPolicyObjective for EnvReward {
    fn update(&mut self, sac: &mut Sac, actor: &PolicyNet, replay: Replay) -> Result<SacStats, AlgoError> {
        let sampled = replay.buffer.sample(replay.rng, replay.batch_size);
        sac.update(actor, &SacBatch::of(&sampled, (replay.obs_dim, replay.action_dim), &sampled.env_rewards, replay.device))
    }
}

/// What one update did, for progress reports and metrics.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct SacStats {
    pub(crate) critic_loss: f64,
    pub(crate) actor_loss: f64,
    /// The policy's entropy on the batch (estimated from its samples).
    pub(crate) entropy: f64,
}

/// Step 0's draw from the policy on a batch's states, with its graph.
pub(crate) enum PolicyDraw {
    /// `[n, d]` reparameterized actions and their `[n]` log π.
    Box { actions: Tensor, log_prob: Tensor },
    /// `[n, k]` log π of every action.
    Discrete { log_probs: Tensor },
}

impl PolicyDraw {
    /// log π per state (discrete: E_π[log π]), the negative entropy.
    fn neg_entropy(&self) -> Tensor {
        match self {
            Self::Box { log_prob, .. } => log_prob.shallow_clone(),
            Self::Discrete { log_probs } => (log_probs.exp() * log_probs).sum_dim_intlist(-1, false, Kind::Float),
        }
    }
}

pub(crate) struct Sac {
    config: SacConfig,
    target_entropy: f64,
    critic_vs: nn::VarStore,
    critics: TwinQ,
    target_vs: nn::VarStore,
    targets: TwinQ,
    alpha_vs: nn::VarStore,
    log_alpha: Tensor,
    actor_opt: Adam,
    critic_opt: Adam,
    alpha_opt: Adam,
    /// (target, critic) variable pairs, matched by name once for Polyak.
    target_pairs: Vec<(Tensor, Tensor)>,
    rng: Pcg64,
    updates: u64,
    /// DrQ's random shift of frames in every update's s and s', in pixels
    /// (0: none; vector observations have no frames to shift).
    random_shift: usize,
    /// (actor, critic) variables of the frame encoder the actor reads from
    /// the critics (`[sac] actor_encoder = "critic"`), matched by name:
    /// copied into the actor before every update. Empty without frames, or
    /// with an encoder of its own.
    shared_encoder: Vec<(Tensor, Tensor)>,
}

impl Sac {
    /// SAC over the actor in `actor_vs`, its critics initialized from
    /// `init` and its own draws seeded by `seed`.
    pub(crate) fn new(
        config: SacConfig,
        actor_vs: &nn::VarStore,
        observations: (usize, Option<&EncoderArch>),
        action_space: &Space,
        init: &mut Pcg64,
        seed: u64,
    ) -> Self {
        let device = actor_vs.device();
        let critic_vs = nn::VarStore::new(device);
        let critics = TwinQ::new(&critic_vs.root(), observations, action_space, &config.critic_hidden, Activation::Relu, init);
        let mut target_vs = nn::VarStore::new(device);
        let targets = TwinQ::new(&target_vs.root(), observations, action_space, &config.critic_hidden, Activation::Relu, init);
        target_vs.copy(&critic_vs).expect("the target critics have the critics' shapes");
        target_vs.freeze();
        let alpha_vs = nn::VarStore::new(device);
        let log_alpha = alpha_vs.root().var("log_alpha", &[1], nn::Init::Const(config.initial_temperature.ln()));
        let discrete_n = match action_space {
            Space::Discrete { n } => Some(*n),
            _ => None,
        };
        let target_entropy = config.target_entropy_for(action_space.flat_dim(), discrete_n);
        let critic_vars = critic_vs.variables();
        let target_pairs = target_vs.variables().into_iter().map(|(name, t)| (t, critic_vars[&name].shallow_clone())).collect();
        // Before the actor's optimizer is made: it leaves the shared ones out.
        let shared_encoder = match (config.actor_encoder, observations.1) {
            (ActorEncoder::Critic, Some(_)) => share_encoder(actor_vs, &critic_vars),
            _ => Vec::new(),
        };
        Self {
            actor_opt: Adam::new(actor_vs, config.learning_rate),
            critic_opt: Adam::new(&critic_vs, config.learning_rate),
            alpha_opt: Adam::new(&alpha_vs, config.learning_rate),
            target_entropy,
            critic_vs,
            critics,
            target_vs,
            targets,
            alpha_vs,
            log_alpha,
            target_pairs,
            rng: Pcg64::seed_from_u64(seed),
            random_shift: 0,
            shared_encoder,
            updates: 0,
            config,
        }
    }

    /// The critics' encoder into the actor's (`[sac] actor_encoder = "critic"`).
    fn sync_actor_encoder(&self) {
        tch::no_grad(|| {
            for (actor, critic) in &self.shared_encoder {
                actor.shallow_clone().copy_(critic);
            }
        });
    }

    /// The temperature α now.
    pub(crate) fn temperature(&self) -> f64 {
        self.log_alpha.exp().double_value(&[0])
    }

    /// Gradient steps taken so far.
    pub(crate) fn updates(&self) -> u64 {
        self.updates
    }

    /// Where its networks live (the actor's device).
    pub(crate) fn device(&self) -> tch::Device {
        self.critic_vs.device()
    }

    /// Updates from now on shift each frame of s and s' by up to `pad`
    /// pixels (`[policy] random_shift`), with draws from SAC's generator.
    pub(crate) fn set_random_shift(&mut self, pad: usize) {
        self.random_shift = pad;
    }

    /// `batch` with its frames shifted (DrQ), s and s' independently.
    fn shifted(&mut self, batch: &SacBatch) -> SacBatch {
        let critics = &self.critics;
        SacBatch {
            obs: critics.random_shift(&batch.obs, self.random_shift, &mut self.rng),
            next_obs: critics.random_shift(&batch.next_obs, self.random_shift, &mut self.rng),
            actions: batch.actions.shallow_clone(),
            rewards: batch.rewards.shallow_clone(),
            terminals: batch.terminals.shallow_clone(),
            policy_rows: batch.policy_rows.as_ref().map(Tensor::shallow_clone),
        }
    }

    /// One SAC update on `batch`.
    pub(crate) fn update(&mut self, actor: &PolicyNet, batch: &SacBatch) -> Result<SacStats, AlgoError> {
        self.update_with_critic_loss(actor, batch, |sac, actor, batch, alpha| sac.soft_td_loss(actor, batch, alpha))
    }

    /// One update whose critic loss is `critic_loss(self, actor, batch, α)`
    /// instead of the soft TD error (IQ-Learn's objective).
    pub(crate) fn update_with_critic_loss(
        &mut self,
        actor: &PolicyNet,
        batch: &SacBatch,
        critic_loss: impl FnOnce(&mut Self, &PolicyNet, &SacBatch, f64) -> Tensor,
    ) -> Result<SacStats, AlgoError> {
        stop::check()?;
        self.sync_actor_encoder();
        let shifted;
        let batch = if self.random_shift > 0 {
            shifted = self.shifted(batch);
            &shifted
        } else {
            batch
        };
        let alpha = self.temperature();
        let policy_obs = match &batch.policy_rows {
            Some(rows) => batch.obs.index_select(0, rows),
            None => batch.obs.shallow_clone(),
        };
        let draw = self.draw_actions(actor, &policy_obs);
        let neg_entropy = draw.neg_entropy().detach();
        if self.config.tune_temperature {
            let loss = temperature_loss(&self.log_alpha, &neg_entropy, self.target_entropy);
            self.alpha_opt.backward_step(&loss);
        }
        let loss = critic_loss(self, actor, batch, alpha);
        let critic_loss = check_finite("sac critic loss", loss.double_value(&[]))?;
        self.critic_opt.backward_step(&loss);

        let actor_loss = self.actor_loss(&policy_obs, &draw, alpha);
        let stats = SacStats {
            critic_loss,
            actor_loss: check_finite("sac actor loss", actor_loss.double_value(&[]))?,
            entropy: -neg_entropy.mean(Kind::Float).double_value(&[]),
        };
        self.actor_opt.backward_step(&actor_loss);
        self.update_targets();
        self.updates += 1;
        Ok(stats)
    }

    /// Step 0: ã ~ π(·|s) reparameterized, or π's whole distribution.
    fn draw_actions(&mut self, actor: &PolicyNet, obs: &Tensor) -> PolicyDraw {
        match actor.dist(&actor_view(actor, obs)) {
            Dist::Categorical { log_probs } => PolicyDraw::Discrete { log_probs },
            dist => {
                let (n, d) = (obs.size()[0] as usize, actor.arch.action_space.flat_dim());
                let noise = standard_normal(&mut self.rng, n, d, obs.device());
                let (actions, log_prob) = dist.rsample(&noise);
                PolicyDraw::Box { actions, log_prob }
            }
        }
    }

    /// Step 3's loss, mean α log π(ã|s) - min_i Q_i(s, ã), its gradient
    /// reaching the actor through ã and log π only.
    fn actor_loss(&self, obs: &Tensor, draw: &PolicyDraw, alpha: f64) -> Tensor {
        let critic_weights = self.critic_vs.trainable_variables();
        let held = |requires_grad| critic_weights.iter().for_each(|w| _ = w.set_requires_grad(requires_grad));
        held(false);
        let per_state = match draw {
            PolicyDraw::Box { actions, log_prob } => log_prob * alpha - self.critics.min_q(obs, actions),
            PolicyDraw::Discrete { log_probs } => {
                (log_probs.exp() * (log_probs * alpha - self.critics.min_all(obs))).sum_dim_intlist(-1, false, Kind::Float)
            }
        };
        held(true);
        per_state.mean(Kind::Float)
    }

    /// Step 2's loss: Σ_i mean (Q_i(s, a) - y)², y from the target critics.
    pub(crate) fn soft_td_loss(&mut self, actor: &PolicyNet, batch: &SacBatch, alpha: f64) -> Tensor {
        let target = tch::no_grad(|| {
            let next_value = self.soft_value(actor, &batch.next_obs, alpha, true);
            soft_td_target(&batch.rewards, &batch.terminals, &next_value, self.config.gamma)
        });
        let (q1, q2) = self.critics.q(&batch.obs, &batch.actions);
        (q1 - &target).square().mean(Kind::Float) + (q2 - &target).square().mean(Kind::Float)
    }

    /// V(s) = E_{a~π}[min Q(s, a) - α log π(a|s)], from the target critics
    /// (`target`) or the critics; one draw for boxes, exact for discrete.
    /// Its gradient reaches the critics only: the policy is held fixed.
    pub(crate) fn soft_value(&mut self, actor: &PolicyNet, obs: &Tensor, alpha: f64, target: bool) -> Tensor {
        let draw = tch::no_grad(|| self.draw_actions(actor, obs));
        let critics = if target { &self.targets } else { &self.critics };
        match &draw {
            PolicyDraw::Discrete { log_probs } => discrete_soft_value(log_probs, &critics.min_all(obs), alpha),
            PolicyDraw::Box { actions, log_prob } => critics.min_q(obs, actions) - log_prob * alpha,
        }
    }

    /// Step 4 on every target variable.
    fn update_targets(&mut self) {
        polyak(&mut self.target_pairs, self.config.tau);
    }

    /// The critics' min Q(s, a).
    #[cfg(test)]
    pub(crate) fn q(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        self.critics.min_q(obs, actions)
    }

    /// The critics' variables (`q1.*`, `q2.*`), for IQ-Learn's reward file.
    pub(crate) fn critic_variables(&self) -> std::collections::HashMap<String, Tensor> {
        self.critic_vs.variables()
    }

    pub(crate) fn critic_hidden(&self) -> &[usize] {
        &self.config.critic_hidden
    }

    /// Each critic's Q(s, a) (IQ-Learn's loss takes them one by one).
    pub(crate) fn twin_q(&self, obs: &Tensor, actions: &Tensor) -> (Tensor, Tensor) {
        self.critics.q(obs, actions)
    }

    pub(crate) fn gamma(&self) -> f64 {
        self.config.gamma
    }

    pub(crate) fn save_state(&self, state: &mut State) {
        state.put_vars("sac.critics.", &self.critic_vs);
        state.put_vars("sac.targets.", &self.target_vs);
        state.put_vars("sac.alpha.", &self.alpha_vs);
        self.actor_opt.save_state("sac.actor_adam.", state);
        self.critic_opt.save_state("sac.critic_adam.", state);
        self.alpha_opt.save_state("sac.alpha_adam.", state);
        state.put("sac.rng", &self.rng);
        state.put("sac.updates", &self.updates);
    }

    pub(crate) fn load_state(&mut self, state: &State) -> Result<(), AlgoError> {
        state.load_vars("sac.critics.", &self.critic_vs)?;
        state.load_vars("sac.targets.", &self.target_vs)?;
        state.load_vars("sac.alpha.", &self.alpha_vs)?;
        self.actor_opt.load_state("sac.actor_adam.", state)?;
        self.critic_opt.load_state("sac.critic_adam.", state)?;
        self.alpha_opt.load_state("sac.alpha_adam.", state)?;
        self.rng = state.get("sac.rng")?;
        self.updates = state.get("sac.updates")?;
        Ok(())
    }
}

/// The actor's input: the critics' observation without the columns it
/// does not take (DAC's absorbing flag, last).
fn actor_view(actor: &PolicyNet, obs: &Tensor) -> Tensor {
    obs.narrow(1, 0, actor.arch.obs_dim as i64)
}

/// y = r + γ (1 - d) V'(s').
pub(crate) fn soft_td_target(rewards: &Tensor, terminals: &Tensor, next_value: &Tensor, gamma: f64) -> Tensor {
    rewards + (-terminals + 1.0) * next_value * gamma
}

/// Σ_a π(a|s) (Q(s, a) - α log π(a|s)) per state, from `[n, k]` log π and Q.
pub(crate) fn discrete_soft_value(log_probs: &Tensor, q: &Tensor, alpha: f64) -> Tensor {
    (log_probs.exp() * (q - log_probs * alpha)).sum_dim_intlist(-1, false, Kind::Float)
}

/// The temperature's loss -log α · (log π + H̄), mean over states, with the
/// (negative) entropy estimate `neg_entropy` held fixed: its gradient
/// raises α while the policy's entropy is below the target H̄.
pub(crate) fn temperature_loss(log_alpha: &Tensor, neg_entropy: &Tensor, target_entropy: f64) -> Tensor {
    -(log_alpha * (neg_entropy.detach() + target_entropy)).mean(Kind::Float)
}

/// θ' ← τ θ + (1 - τ) θ' for every (θ', θ) pair.
pub(crate) fn polyak(pairs: &mut [(Tensor, Tensor)], tau: f64) {
    tch::no_grad(|| {
        for (target, source) in pairs {
            let _ = target.lerp_(source, tau);
        }
    });
}

#[cfg(test)]
mod tests {
    use tch::Device;

    use super::*;

    fn t(values: &[f32]) -> Tensor {
        Tensor::from_slice(values)
    }

    fn close(a: &Tensor, want: &[f32]) {
        let got: Vec<f32> = Vec::try_from(a.contiguous().view([-1])).unwrap();
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-5, "{got:?} vs {want:?}");
        }
        assert_eq!(got.len(), want.len());
    }

    #[test]
    fn the_critic_target_bootstraps_the_soft_value_except_at_a_terminal() {
        // min Q'(s', a') = 5, log π(a'|s') = -1.2, α = 0.5: V' = 5 + 0.6 = 5.6.
        let next_value = t(&[5.0, 5.0]) - t(&[-1.2, -1.2]) * 0.5;
        // r = 1, γ = 0.9: y = 1 + 0.9 · 5.6 = 6.04; at a terminal y = r = 1.
        let y = soft_td_target(&t(&[1.0, 1.0]), &t(&[0.0, 1.0]), &next_value, 0.9);
        close(&y, &[6.04, 1.0]);
    }

    #[test]
    fn the_discrete_soft_value_is_the_expectation_over_the_policy() {
        // π = (0.25, 0.75), Q = (1, 3), α = 0.1:
        // 0.25 (1 - 0.1 ln 0.25) + 0.75 (3 - 0.1 ln 0.75)
        // = 0.25 · 1.138629 + 0.75 · 3.028768 = 2.556233.
        let log_probs = t(&[0.25f32.ln(), 0.75f32.ln()]).view([1, 2]);
        let v = discrete_soft_value(&log_probs, &t(&[1.0, 3.0]).view([1, 2]), 0.1);
        close(&v, &[2.556233]);
    }

    #[test]
    fn the_temperature_rises_while_the_entropy_is_below_its_target() {
        let vs = nn::VarStore::new(Device::Cpu);
        let log_alpha = vs.root().var("log_alpha", &[1], nn::Init::Const(0.0));
        // log π = -0.5 (entropy 0.5) against a target of 1.5:
        // loss = -log α · (-0.5 + 1.5) = -log α, d loss / d log α = -1.
        let loss = temperature_loss(&log_alpha, &t(&[-0.5, -0.5]), 1.5);
        loss.backward();
        close(&log_alpha.grad(), &[-1.0]);
        // Above the target the gradient turns: entropy 2, target 1.5 → +0.5.
        let mut grad = log_alpha.grad();
        let _ = grad.zero_();
        temperature_loss(&log_alpha, &t(&[-2.0]), 1.5).backward();
        close(&log_alpha.grad(), &[0.5]);
    }

    #[test]
    fn polyak_moves_the_target_by_tau() {
        let w = t(&[3.0, 3.0]);
        polyak(&mut [(w.shallow_clone(), t(&[1.0, 1.0]))], 0.25);
        // 0.25 · 1 + 0.75 · 3 = 2.5.
        close(&w, &[2.5, 2.5]);
    }

    fn batch(n: usize) -> SacBatch {
        let obs = Tensor::from_slice(&(0..n * 3).map(|i| (i as f32 * 0.1).sin()).collect::<Vec<_>>()).view([n as i64, 3]);
        SacBatch {
            next_obs: &obs * 0.9,
            obs,
            actions: Tensor::from_slice(&(0..n).map(|i| (i % 2) as f32).collect::<Vec<_>>()).view([n as i64, 1]),
            rewards: Tensor::ones([n as i64], (Kind::Float, Device::Cpu)),
            terminals: Tensor::zeros([n as i64], (Kind::Float, Device::Cpu)),
            policy_rows: None,
        }
    }

    /// SAC's actor as the jobs build it: a squashed Gaussian with a
    /// state-dependent std over ReLU layers.
    fn squashed_actor(
        obs_dim: usize,
        action_space: &Space,
        hidden: Vec<usize>,
        encoder: Option<irl_core::nets::EncoderArch>,
    ) -> irl_core::nets::PolicyArch {
        irl_core::nets::PolicyArch {
            obs_dim,
            action_space: action_space.clone(),
            hidden,
            activation: Activation::Relu,
            state_dependent_std: true,
            init_log_std: 0.0,
            normalize_observations: false,
            squash: true,
            encoder,
        }
    }

    #[test]
    fn updates_move_the_critics_towards_the_targets_and_are_seeded() {
        use irl_core::nets::PolicyArch;
        let arch = PolicyArch {
            obs_dim: 3,
            action_space: Space::Discrete { n: 2 },
            hidden: vec![16],
            activation: Activation::Tanh,
            state_dependent_std: false,
            init_log_std: 0.0,
            normalize_observations: false,
            squash: false,
            encoder: None,
        };
        let run = || {
            let actor_vs = nn::VarStore::new(Device::Cpu);
            let mut init = Pcg64::seed_from_u64(1);
            let actor = PolicyNet::new(&actor_vs.root(), &arch, &mut init);
            let config = SacConfig { critic_hidden: vec![16], learning_rate: 1e-2, ..Default::default() };
            let mut sac = Sac::new(config, &actor_vs, (3, None), &arch.action_space, &mut init, 2);
            let b = batch(32);
            let q_mean = |sac: &Sac| sac.q(&b.obs, &b.actions).mean(Kind::Float).double_value(&[]);
            let q_before = q_mean(&sac);
            let first = sac.update(&actor, &b).unwrap();
            for _ in 0..200 {
                sac.update(&actor, &b).unwrap();
            }
            (first, q_before, q_mean(&sac), sac.updates())
        };
        let (first, q_before, q_after, updates) = run();
        assert_eq!(updates, 201);
        // r = 1 every step: Q heads for 1 / (1 - γ) plus the entropy bonus,
        // so it grows from ~0 while the loss stays finite.
        assert!(q_after > q_before + 1.0, "{q_before} -> {q_after}");
        let (again, ..) = run();
        assert_eq!(first.critic_loss, again.critic_loss, "the same seeds give the same update");
    }

    #[test]
    fn the_actor_reads_the_critics_frame_encoder_unless_told_otherwise() {
        use irl_core::arch::ConvLayer;
        use irl_core::nets::{CnnArch, EncoderArch};
        let frames = Space::image(8, 8, 1);
        let cnn = CnnArch { layers: vec![ConvLayer { channels: 4, kernel: 4, stride: 4 }], features: 8 };
        let encoder = EncoderArch::for_space(&frames, &cnn).unwrap().unwrap();
        let obs_dim = frames.flat_dim();
        let space = Space::vector(vec![-1.0], vec![1.0]);
        let arch = squashed_actor(obs_dim, &space, vec![8], Some(encoder.clone()));
        let n = 16;
        tch::manual_seed(3);
        let pixels = || (Tensor::rand([n, obs_dim as i64], (Kind::Float, Device::Cpu)) * 255.0).round();
        let b = SacBatch {
            obs: pixels(),
            next_obs: pixels(),
            actions: Tensor::rand([n, 1], (Kind::Float, Device::Cpu)) * 2.0 - 1.0,
            rewards: Tensor::ones([n], (Kind::Float, Device::Cpu)),
            terminals: Tensor::zeros([n], (Kind::Float, Device::Cpu)),
            policy_rows: None,
        };
        let encoder_vars = |vs: &nn::VarStore| -> Vec<(String, Tensor)> {
            let mut vars: Vec<_> = vs.variables().into_iter().filter(|(name, _)| name.starts_with("encoder.")).collect();
            vars.sort_by(|a, b| a.0.cmp(&b.0));
            vars.into_iter().map(|(name, t)| (name, t.detach().copy())).collect()
        };
        for mode in [ActorEncoder::Critic, ActorEncoder::Own] {
            let actor_vs = nn::VarStore::new(Device::Cpu);
            let mut init = Pcg64::seed_from_u64(1);
            let actor = PolicyNet::new(&actor_vs.root(), &arch, &mut init);
            let config = SacConfig { critic_hidden: vec![8], learning_rate: 1e-2, actor_encoder: mode, ..Default::default() };
            let mut sac = Sac::new(config, &actor_vs, (obs_dim, Some(&encoder)), &space, &mut init, 2);
            let initial = encoder_vars(&actor_vs);
            assert!(!initial.is_empty(), "the actor has a frame encoder");
            for _ in 0..3 {
                sac.update(&actor, &b).unwrap();
            }
            let critics_before = encoder_vars(&sac.critic_vs);
            sac.update(&actor, &b).unwrap();
            let (actor_now, critics_now) = (encoder_vars(&actor_vs), encoder_vars(&sac.critic_vs));
            let same =
                |a: &[(String, Tensor)], b: &[(String, Tensor)]| a.iter().zip(b).all(|((na, ta), (nb, tb))| na == nb && ta.equal(tb));
            match mode {
                // The critics' encoder as the update began: copied in, then
                // left alone by the actor's step.
                ActorEncoder::Critic => {
                    assert_eq!(actor_now.len(), critics_now.len());
                    assert!(same(&actor_now, &critics_before), "the actor's encoder is the critics' of before the update");
                    assert!(!same(&actor_now, &critics_now), "the critics' step moved theirs");
                    let learned = actor_vs.variables().values().filter(|t| t.requires_grad()).count();
                    assert_eq!(learned, actor_vs.variables().len() - actor_now.len(), "the encoder is out of the actor's gradient");
                }
                ActorEncoder::Own => {
                    assert!(!same(&actor_now, &initial), "its own, trained by the actor's loss");
                    assert!(!same(&actor_now, &critics_before));
                }
            }
        }
    }

    /// Where the update-rate measurements run: IRL_BENCH_DEVICE (`cpu`,
    /// the default; `cuda`, ...: bench/gpu_check.sh sets it), and how a
    /// line names it.
    fn bench_device() -> (Device, String) {
        let asked = std::env::var("IRL_BENCH_DEVICE").unwrap_or_else(|_| "cpu".into());
        let choice: irl_core::device::DeviceChoice = asked.parse().unwrap_or_else(|e| panic!("IRL_BENCH_DEVICE: {e}"));
        let device = choice.resolve().unwrap_or_else(|e| panic!("IRL_BENCH_DEVICE={asked}: {e}"));
        (device, irl_core::device::device_name(device))
    }

    /// Waits for the device's queued work (CUDA runs it asynchronously), so
    /// that a clock read after it counts the work.
    fn finish(device: Device) {
        if let Device::Cuda(i) = device {
            tch::Cuda::synchronize(i as i64);
        }
    }

    fn on(b: SacBatch, device: Device) -> SacBatch {
        SacBatch {
            obs: b.obs.to_device(device),
            next_obs: b.next_obs.to_device(device),
            actions: b.actions.to_device(device),
            rewards: b.rewards.to_device(device),
            terminals: b.terminals.to_device(device),
            policy_rows: b.policy_rows.map(|r| r.to_device(device)),
        }
    }

    /// The learner's update rate (docs/BENCHMARKS.md; bench/sac_sb3.py
    /// runs it beside SB3's): SAC updates per second on Pendulum's sizes,
    /// one libtorch thread, and where an update's time goes; with the
    /// issue's 256 x 256 networks and batches of 256, and with the SB3
    /// comparison's 64 x 64 and 128. On IRL_BENCH_DEVICE (cpu unless set).
    ///   cargo test --release -p irl-server --lib sac_update_rate -- --ignored --nocapture
    #[test]
    #[ignore = "a measurement, not a check: run it by name"]
    fn sac_update_rate() {
        tch::set_num_threads(1);
        for (hidden, batch_size) in [(256, 256), (64, 128)] {
            measure_update_rate(hidden, batch_size);
        }
    }

    /// The same from 64x64x3 frames, every network reading them through
    /// `[policy] encoder = "nature"` (SB3's NatureCNN) before 256x256
    /// layers, at batches of 128 and 256: the comparison with SB3's
    /// SAC and its CnnPolicy (`python3 bench/sac_sb3.py --cnn-update-rate`).
    ///   cargo test --release -p irl-server --lib sac_cnn_update_rate -- --ignored --nocapture
    #[test]
    #[ignore = "a measurement, not a check: run it by name"]
    fn sac_cnn_update_rate() {
        use std::time::Instant;

        use irl_core::nets::{CnnArch, EncoderArch};
        tch::set_num_threads(1);
        let (frames, space) = (Space::image(64, 64, 3), Space::vector(vec![-1.0; 2], vec![1.0; 2]));
        let encoder = EncoderArch::for_space(&frames, &CnnArch::nature()).unwrap().unwrap();
        let obs_dim = frames.flat_dim();
        let (device, device_name) = bench_device();
        for batch_size in [128, 256] {
            let arch = squashed_actor(obs_dim, &space, vec![256, 256], Some(encoder.clone()));
            let actor_vs = nn::VarStore::new(device);
            let mut init = Pcg64::seed_from_u64(1);
            let actor = PolicyNet::new(&actor_vs.root(), &arch, &mut init);
            let config = SacConfig { critic_hidden: vec![256, 256], batch_size, ..Default::default() };
            let mut sac = Sac::new(config, &actor_vs, (obs_dim, Some(&encoder)), &space, &mut init, 2);
            let n = batch_size as i64;
            let pixels = |seed: i64| {
                tch::manual_seed(seed);
                (Tensor::rand([n, obs_dim as i64], (Kind::Float, Device::Cpu)) * 255.0).round()
            };
            let b = SacBatch {
                obs: pixels(1),
                next_obs: pixels(2),
                actions: Tensor::rand([n, 2], (Kind::Float, Device::Cpu)) * 2.0 - 1.0,
                rewards: Tensor::ones([n], (Kind::Float, Device::Cpu)),
                terminals: Tensor::zeros([n], (Kind::Float, Device::Cpu)),
                policy_rows: None,
            };
            let b = on(b, device);
            for _ in 0..3 {
                sac.update(&actor, &b).unwrap();
            }
            let mut ms: Vec<f64> = (0..5)
                .map(|_| {
                    let started = Instant::now();
                    for _ in 0..10 {
                        sac.update(&actor, &b).unwrap();
                    }
                    finish(device);
                    started.elapsed().as_secs_f64() / 10.0 * 1e3
                })
                .collect();
            ms.sort_by(f64::total_cmp);
            println!(
                "irl SAC update on {device_name}, nature CNN 64x64x3 + 256x256, batch {batch_size}, 1 thread: {:.1} ms median of 5 x 10 = {:.2} updates/s",
                ms[2],
                1e3 / ms[2]
            );
        }
    }

    fn measure_update_rate(hidden: usize, batch_size: usize) {
        use std::time::Instant;

        let space = Space::vector(vec![-2.0], vec![2.0]);
        let arch = squashed_actor(3, &space, vec![hidden, hidden], None);
        let (device, device_name) = bench_device();
        let actor_vs = nn::VarStore::new(device);
        let mut init = Pcg64::seed_from_u64(1);
        let actor = PolicyNet::new(&actor_vs.root(), &arch, &mut init);
        let config = SacConfig { critic_hidden: vec![hidden, hidden], batch_size, ..Default::default() };
        let mut sac = Sac::new(config, &actor_vs, (3, None), &space, &mut init, 2);
        let mut b = batch(batch_size);
        b.actions = Tensor::rand([batch_size as i64, 1], (Kind::Float, Device::Cpu)) * 4.0 - 2.0;
        let b = on(b, device);
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let time = |n: usize, f: &mut dyn FnMut()| {
            let started = Instant::now();
            for _ in 0..n {
                f();
            }
            finish(device);
            started.elapsed().as_secs_f64() / n as f64 * 1e3
        };
        for _ in 0..50 {
            sac.update(&actor, &b).unwrap();
        }
        let (mut whole, mut critic, mut policy, mut targets) = (vec![], vec![], vec![], vec![]);
        for _ in 0..5 {
            whole.push(time(300, &mut || {
                sac.update(&actor, &b).unwrap();
            }));
            critic.push(time(300, &mut || {
                let loss = sac.soft_td_loss(&actor, &b, 0.2);
                sac.critic_opt.backward_step(&loss);
            }));
            policy.push(time(300, &mut || {
                let draw = sac.draw_actions(&actor, &b.obs);
                let loss = sac.actor_loss(&b.obs, &draw, 0.2);
                sac.actor_opt.backward_step(&loss);
            }));
            targets.push(time(300, &mut || sac.update_targets()));
        }
        let ms = median(whole);
        println!(
            "irl SAC update on {device_name}, {hidden}x{hidden}, batch {batch_size}, 1 thread: {ms:.2} ms median of 5 x 300 = {:.0} updates/s",
            1e3 / ms
        );
        println!(
            "  critic step (soft TD target, twin loss, backward, Adam) {:.2} ms; actor step (draw, loss, backward, Adam) \
             {:.2} ms; Polyak {:.2} ms; the rest (temperature, reading the losses) {:.2} ms",
            median(critic.clone()),
            median(policy.clone()),
            median(targets.clone()),
            ms - median(critic) - median(policy) - median(targets)
        );
    }
}
