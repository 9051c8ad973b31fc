//! IQ-Learn (Garg et al. 2021, "IQ-Learn: Inverse soft-Q Learning for
//! Imitation"): one soft Q function, no adversary. The reward a Q implies is
//! r(s, a, s') = Q(s, a) - γ V(s'), V(s) = E_π[Q(s, a) - α log π(a|s)], and
//! IQ-Learn fits Q so that this reward explains the demonstrations: it
//! maximizes the expert's implied reward against the value the policy
//! gets, under a χ² regularizer. SAC (algo/sac.rs) supplies the actor, the
//! twin critics and the temperature; this file is the critic's loss, which
//! takes the place of the TD loss. Hyperparameters: `irl_jobfile::IqLearnConfig`
//! (`[iq_learn]`, with `[sac]`).
//!
//! On a minibatch whose rows are demonstrations (E) or replay (ρ; online
//! only), for each critic Q_i, with y = γ (1 - d) V(s') from both critics'
//! minimum and the current (not target) critics, gradients through all of it:
//!
//!   loss_i = -mean_E (Q_i(s, a) - y)                  the expert's reward
//!          + mean_R (V(s) - y)                        the value the policy gets
//!          + 1/(4 α_χ²) mean_R (Q_i(s, a) - y)²       the χ² regularizer
//!
//! R is every row online (the paper's "value" objective with regularization
//! on expert and policy rows) and the demo rows offline ("value_expert",
//! with the regularizer on them); the critic loss is the mean over the two
//! critics. The actor then follows SAC's soft policy step on the new Q.

use irl_core::arch::PolicyArch;
use irl_core::nets::{PolicyNet, RewardArch};
use irl_jobfile::{IqLearnConfig, IqMode};
use tch::{Kind, Tensor, nn};

use super::sac::{Sac, SacBatch, SacStats};
use super::{AlgoError, OffPolicyObjective, Replay};
use crate::replay::ReplayBuffer;

/// IQ-Learn as an off-policy job's objective: its settings and the
/// demonstrations.
pub(crate) struct IqLearn {
    config: IqLearnConfig,
    demos: ReplayBuffer,
}

impl IqLearn {
    pub(crate) fn new(config: IqLearnConfig, demos: ReplayBuffer) -> Self {
        Self { config, demos }
    }
}

impl OffPolicyObjective for IqLearn {
    /// Replay rows (online; none offline) and `iq_learn.demo_fraction` of
    /// the minibatch from the demonstrations, under [`critic_loss`].
    fn update(&mut self, sac: &mut Sac, actor: &PolicyNet, replay: Replay) -> Result<SacStats, AlgoError> {
        let n = replay.batch_size;
        let from_demos = self.config.demo_rows(n);
        let mut rows = replay.buffer.sample(replay.rng, n - from_demos);
        let replay_rows = rows.env_rewards.len();
        rows.extend(self.demos.sample(replay.rng, from_demos));
        let mut expert = vec![0f32; replay_rows];
        expert.resize(rows.env_rewards.len(), 1.0);
        // No reward: the critic loss below takes the TD loss's place.
        let batch = SacBatch::of(&rows, (replay.obs_dim, replay.action_dim), &vec![0f32; expert.len()], replay.device);
        let expert = Tensor::from_slice(&expert).to_device(replay.device);
        let config = &self.config;
        sac.update_with_critic_loss(actor, &batch, |sac, actor, b, alpha| critic_loss(config, sac, actor, b, &expert, alpha))
    }

    /// The critics, with the policy (`policy.*`) whose soft value the
    /// reward r = Q(s, a) - γ V(s') uses.
    fn reward_file(&self, sac: &Sac, (arch, policy_vs): (&PolicyArch, &nn::VarStore)) -> Result<Option<Vec<u8>>, AlgoError> {
        let reward = RewardArch::IqLearn {
            obs_dim: arch.obs_dim,
            action_space: arch.action_space.clone(),
            critic_hidden: sac.critic_hidden().to_vec(),
            policy: arch.clone(),
            gamma: sac.gamma(),
            temperature: sac.temperature(),
        };
        let mut vars = sac.critic_variables();
        vars.extend(policy_vs.variables().into_iter().map(|(name, t)| (format!("policy.{name}"), t)));
        Ok(Some(irl_core::nets::save_tensors(&vars, irl_core::nets::reward_metadata(&reward))?))
    }
}

/// The critic loss of one update. `expert` is `[n]`, 1 on demo rows.
pub(crate) fn critic_loss(
    config: &IqLearnConfig,
    sac: &mut Sac,
    actor: &PolicyNet,
    batch: &SacBatch,
    expert: &Tensor,
    alpha: f64,
) -> Tensor {
    let value = sac.soft_value(actor, &batch.obs, alpha, false);
    let next_value = sac.soft_value(actor, &batch.next_obs, alpha, false);
    let (q1, q2) = sac.twin_q(&batch.obs, &batch.actions);
    let rows = Rows { expert, regularized: &value_rows(config, expert) };
    let objective = |q: &Tensor| iq_objective(q, &value, &next_value, &batch.terminals, &rows, sac.gamma(), config.chi2_alpha);
    (objective(&q1) + objective(&q2)) * 0.5
}

/// Which rows enter the value and χ² terms: every row online, the demo
/// rows offline.
fn value_rows(config: &IqLearnConfig, expert: &Tensor) -> Tensor {
    match config.mode {
        IqMode::Online => expert.ones_like(),
        IqMode::Offline => expert.shallow_clone(),
    }
}

/// The masks of [`iq_objective`]: 1 on the rows each term averages over.
pub(crate) struct Rows<'a> {
    pub(crate) expert: &'a Tensor,
    pub(crate) regularized: &'a Tensor,
}

/// -mean_E (q - y) + mean_R (v - y) + 1/(4 α_χ²) mean_R (q - y)², with
/// y = γ (1 - d) v', all `[n]` (α_χ² = 0: no regularizer).
pub(crate) fn iq_objective(
    q: &Tensor,
    v: &Tensor,
    next_v: &Tensor,
    terminals: &Tensor,
    rows: &Rows,
    gamma: f64,
    chi2_alpha: f64,
) -> Tensor {
    let y = (-terminals + 1.0) * next_v * gamma;
    let reward = q - &y;
    let mut loss = -masked_mean(&reward, rows.expert) + masked_mean(&(v - &y), rows.regularized);
    if chi2_alpha > 0.0 {
        loss += masked_mean(&reward.square(), rows.regularized) / (4.0 * chi2_alpha);
    }
    loss
}

fn masked_mean(values: &Tensor, mask: &Tensor) -> Tensor {
    (values * mask).sum(Kind::Float) / mask.sum(Kind::Float).clamp_min(1.0)
}

#[cfg(test)]
mod tests {
    use irl_core::Space;
    use irl_core::nets::{Activation, PolicyArch};
    use irl_jobfile::SacConfig;
    use rand::SeedableRng;
    use rand_pcg::Pcg64;
    use tch::{Device, nn};

    use super::*;

    fn t(values: &[f32]) -> Tensor {
        Tensor::from_slice(values)
    }

    #[test]
    fn the_objective_is_the_papers_on_a_hand_computed_batch() {
        // Two rows: an expert one (q 2, v 1.5, v' 1, not terminal) and a
        // replay one (q 0.5, v 1, v' 3, terminal). γ = 0.9, α_χ² = 0.5.
        // y = (0.9, 0); reward = q - y = (1.1, 0.5); v - y = (0.6, 1).
        let (q, v, next_v, terminals) = (t(&[2.0, 0.5]), t(&[1.5, 1.0]), t(&[1.0, 3.0]), t(&[0.0, 1.0]));
        let expert = t(&[1.0, 0.0]);
        // Online: -1.1 + mean(0.6, 1) + mean(1.21, 0.25) / 2 = -1.1 + 0.8 + 0.365.
        let all = t(&[1.0, 1.0]);
        let online = iq_objective(&q, &v, &next_v, &terminals, &Rows { expert: &expert, regularized: &all }, 0.9, 0.5);
        assert!((online.double_value(&[]) - 0.065).abs() < 1e-6, "{online:?}");
        // Offline, on the demo rows only: -1.1 + 0.6 + 1.21 / 2 = 0.105.
        let offline = iq_objective(&q, &v, &next_v, &terminals, &Rows { expert: &expert, regularized: &expert }, 0.9, 0.5);
        assert!((offline.double_value(&[]) - 0.105).abs() < 1e-6, "{offline:?}");
        // No regularizer: -1.1 + 0.8.
        let plain = iq_objective(&q, &v, &next_v, &terminals, &Rows { expert: &expert, regularized: &all }, 0.9, 0.0);
        assert!((plain.double_value(&[]) + 0.3).abs() < 1e-6, "{plain:?}");
    }

    /// A two-state MDP: one-hot states s0, s1; action a moves to state a.
    /// The expert always takes action 1; the replay rows (online) are a
    /// novice's, who always takes action 0.
    fn two_state_batch(online: bool) -> (SacBatch, Tensor) {
        let mut obs = Vec::new();
        let mut actions = Vec::new();
        let mut next_obs = Vec::new();
        let mut expert = Vec::new();
        let one_hot = |s: usize| if s == 0 { [1.0, 0.0] } else { [0.0, 1.0] };
        let mut push = |s: usize, a: usize, is_expert: bool| {
            obs.extend(one_hot(s));
            actions.push(a as f32);
            next_obs.extend(one_hot(a));
            expert.push(if is_expert { 1.0 } else { 0.0 });
        };
        for s in [0, 1, 1, 1] {
            push(s, 1, true);
        }
        if online {
            for (s, a) in [(0, 0), (0, 0), (0, 0), (0, 0)] {
                push(s, a, false);
            }
        }
        let n = expert.len() as i64;
        let batch = SacBatch {
            obs: t(&obs).view([n, 2]),
            actions: t(&actions).view([n, 1]),
            rewards: Tensor::zeros([n], (Kind::Float, Device::Cpu)),
            next_obs: t(&next_obs).view([n, 2]),
            terminals: Tensor::zeros([n], (Kind::Float, Device::Cpu)),
            policy_rows: None,
        };
        (batch, t(&expert))
    }

    /// The policy of the two-state MDP: one-hot states, two actions.
    fn two_state_policy() -> PolicyArch {
        PolicyArch {
            obs_dim: 2,
            action_space: Space::Discrete { n: 2 },
            hidden: vec![16],
            activation: Activation::Relu,
            state_dependent_std: false,
            init_log_std: 0.0,
            normalize_observations: false,
            squash: false,
            encoder: None,
        }
    }

    /// The implied reward r(s, a) = Q(s, a) - γ V(s') of both actions in
    /// both states, and π(1|s), after 1,500 updates.
    fn learn_two_state(mode: IqMode) -> ([[f64; 2]; 2], [f64; 2]) {
        let arch = two_state_policy();
        let actor_vs = nn::VarStore::new(Device::Cpu);
        let mut init = Pcg64::seed_from_u64(3);
        let actor = PolicyNet::new(&actor_vs.root(), &arch, &mut init);
        let sac_config = SacConfig {
            critic_hidden: vec![16],
            learning_rate: 3e-3,
            tune_temperature: false,
            initial_temperature: 0.01,
            gamma: 0.9,
            ..Default::default()
        };
        let mut sac = Sac::new(sac_config, &actor_vs, (2, None), &arch.action_space, &mut init, 4);
        let config = IqLearnConfig { mode, ..Default::default() };
        let (batch, expert) = two_state_batch(mode == IqMode::Online);
        for _ in 0..2000 {
            sac.update_with_critic_loss(&actor, &batch, |sac, actor, b, alpha| critic_loss(&config, sac, actor, b, &expert, alpha))
                .unwrap();
        }
        let states = t(&[1.0, 0.0, 0.0, 1.0]).view([2, 2]);
        // Action a leads to state a from either state.
        let mut of_action = |a: usize| {
            let actions = t(&[a as f32, a as f32]).view([2, 1]);
            let next = if a == 0 { t(&[1.0, 0.0, 1.0, 0.0]) } else { t(&[0.0, 1.0, 0.0, 1.0]) }.view([2, 2]);
            tch::no_grad(|| sac.q(&states, &actions) - sac.soft_value(&actor, &next, 0.01, false) * 0.9)
        };
        let (r0, r1) = (of_action(0), of_action(1));
        let reward = [0, 1].map(|s| [r0.double_value(&[s]), r1.double_value(&[s])]);
        let probs = match actor.dist(&states) {
            irl_core::nets::Dist::Categorical { log_probs } => log_probs.exp(),
            _ => unreachable!("discrete"),
        };
        (reward, [probs.double_value(&[0, 1]), probs.double_value(&[1, 1])])
    }

    #[test]
    fn on_a_two_state_mdp_the_implied_reward_prefers_the_experts_action_online_and_offline() {
        for mode in [IqMode::Online, IqMode::Offline] {
            let (reward, expert_prob) = learn_two_state(mode);
            // In both states the expert's action (1) earns more than the
            // other, though offline no row ever shows action 0.
            for (s, r) in reward.iter().enumerate() {
                assert!(r[1] > r[0] + 0.5, "{mode:?}: r(s{s}, ·) = {r:?}");
            }
            // Offline the policy takes it everywhere. (Online, the value term
            // averages over these eight rows as if they were a discounted
            // occupancy, which rows this short are not: the reward of s0's
            // novice loop comes out close to the expert's s1 loop, and the
            // policy stays undecided in s0; CartPole's test is the measure.)
            if mode == IqMode::Offline {
                assert!(expert_prob.iter().all(|p| *p > 0.9), "{mode:?}: π(1|s) = {expert_prob:?}");
            } else {
                assert!(expert_prob[1] > 0.9, "{mode:?}: π(1|s1) = {}", expert_prob[1]);
            }
        }
    }

    #[test]
    fn its_reward_file_gives_the_implied_reward_the_critics_and_policy_give() {
        // After a few updates of the two-state MDP: reward.safetensors read
        // back (as `[reward] from` reads it) against min Q(s, a) - γ V(s')
        // computed from the live critics and policy.
        let arch = two_state_policy();
        let actor_vs = nn::VarStore::new(Device::Cpu);
        let mut init = Pcg64::seed_from_u64(5);
        let actor = PolicyNet::new(&actor_vs.root(), &arch, &mut init);
        let sac_config =
            SacConfig { critic_hidden: vec![16], tune_temperature: false, initial_temperature: 0.05, gamma: 0.9, ..Default::default() };
        let mut sac = Sac::new(sac_config, &actor_vs, (2, None), &arch.action_space, &mut init, 4);
        let config = IqLearnConfig::default();
        let (batch, expert) = two_state_batch(true);
        for _ in 0..50 {
            sac.update_with_critic_loss(&actor, &batch, |sac, actor, b, alpha| critic_loss(&config, sac, actor, b, &expert, alpha))
                .unwrap();
        }
        let objective = IqLearn::new(config, crate::replay::ReplayBuffer::new(1, 2, 1));
        let file = objective.reward_file(&sac, (&arch, &actor_vs)).unwrap().unwrap();
        let (_, read) = irl_core::nets::LearnedReward::from_bytes(&file, Device::Cpu).unwrap();
        let states = t(&[1.0, 0.0, 0.0, 1.0, 1.0, 0.0]).view([3, 2]);
        let actions = t(&[0.0, 1.0, 1.0]).view([3, 1]);
        let next = t(&[1.0, 0.0, 0.0, 1.0, 0.0, 1.0]).view([3, 2]);
        let dones = t(&[0.0, 0.0, 1.0]);
        let alpha = sac.temperature();
        let value = tch::no_grad(|| sac.soft_value(&actor, &next, alpha, false));
        let want = tch::no_grad(|| sac.q(&states, &actions) - value * (dones.ones_like() - &dones) * 0.9);
        let got = read.transition_reward(&states, &actions, &next, &dones);
        let (got, want) = (Vec::<f32>::try_from(got).unwrap(), Vec::<f32>::try_from(want).unwrap());
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-6, "{got:?} against the live networks' {want:?}");
        }
    }
}
