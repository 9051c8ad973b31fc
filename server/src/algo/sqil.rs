//! Soft Q imitation learning (Reddy et al. 2019, "SQIL: Imitation Learning
//! via Reinforcement Learning with Sparse Rewards"): SAC (algo/sac.rs) on
//! minibatches that mix demonstration rows, rewarded 1, with replay rows,
//! rewarded 0, whatever the environment paid. No reward is learned; the
//! constant labels make the critic value staying on the demonstrations'
//! states. Hyperparameters: `irl_jobfile::SqilConfig` (`[sqil]`, with `[sac]`).
//!
//! Absorbing states (`sqil.absorbing`, algo/absorbing.rs): with the plain
//! terminal cut an episode's end is worth 0, while every step on the
//! demonstrations' states is worth up to 1 / (1 - γ). Where episodes end on
//! success, reaching the goal then ends the pay, and a policy that circles
//! on demo-like states for ever is worth more than one that finishes: SQIL
//! learns to keep away from the goal (gymnasium's Acrobot: -147 after 5k
//! env steps, then -500, never reaching it, from 11k). With the absorbing
//! state, a terminal step leads to s_a and s_a to itself, and those rows
//! are labelled as their source is: 1 from the demonstrations, 0 from the
//! replay. The critics bootstrap through s_a (no row is terminal), so
//! ending where the expert ended is worth what staying on its states is.
//! With discrete actions s_a's loop is a row under every action (the
//! critics' V(s_a) weighs them all; algo/absorbing.rs, `loop_every_action`).

use irl_core::Space;
use irl_core::nets::PolicyNet;
use irl_jobfile::SqilConfig;
use tch::Tensor;

use super::absorbing::{AbsorbingRows, FlaggedRows, absorbing_rows, loop_every_action};
use super::sac::{Sac, SacBatch, SacStats};
use super::{AlgoError, OffPolicyObjective, Replay};
use crate::replay::{ReplayBuffer, Transitions};

pub(crate) struct Sqil {
    config: SqilConfig,
    /// The demonstrations' transitions.
    demos: ReplayBuffer,
    /// How many actions, for a discrete action space (None: a box).
    discrete: Option<usize>,
}

impl Sqil {
    pub(crate) fn new(config: SqilConfig, demos: ReplayBuffer, action_space: &Space) -> Self {
        let discrete = match action_space {
            Space::Discrete { n } => Some(*n),
            _ => None,
        };
        Self { config, demos, discrete }
    }
}

impl OffPolicyObjective for Sqil {
    /// Replay rows rewarded 0, then `sqil.demo_fraction` of the minibatch
    /// from the demonstrations, rewarded 1; with `sqil.absorbing`, each
    /// part's absorbing rows carry its label.
    fn update(&mut self, sac: &mut Sac, actor: &PolicyNet, replay: Replay) -> Result<SacStats, AlgoError> {
        let from_demos = self.config.demo_rows(replay.batch_size);
        let replay_rows = replay.buffer.sample(replay.rng, replay.batch_size - from_demos);
        let demo_rows = self.demos.sample(replay.rng, from_demos);
        let dims = (replay.obs_dim, replay.action_dim);
        let batch = if self.config.absorbing() {
            let (rows, rewards) = absorbing_minibatch(&replay_rows, &demo_rows, dims, self.discrete);
            FlaggedRows::of(&rows, replay.action_dim, replay.device).into_batch(Tensor::from_slice(&rewards))
        } else {
            let (from_replay, mut rows) = (replay_rows.env_rewards.len(), replay_rows);
            rows.extend(demo_rows);
            SacBatch::of(&rows, dims, &labels(from_replay, rows.env_rewards.len()), replay.device)
        };
        sac.update(actor, &batch)
    }

    /// With the absorbing state, the critics take its flag as a last input.
    fn critic_obs_dim(&self, obs_dim: usize) -> usize {
        obs_dim + usize::from(self.config.absorbing())
    }
}

/// SQIL's rewards: 0 on the first `replay_rows` rows, 1 on the rest (up to `rows`).
fn labels(replay_rows: usize, rows: usize) -> Vec<f32> {
    let mut rewards = vec![0f32; replay_rows];
    rewards.resize(rows, 1.0);
    rewards
}

/// The replay's rows with their absorbing rows, then the demonstrations'
/// with theirs (s_a's loop under each of `discrete` actions), and the
/// labels: 0 on every replay row (s_a's included), 1 on every
/// demonstration row.
fn absorbing_minibatch(
    replay: &Transitions,
    demos: &Transitions,
    (obs_dim, action_dim): (usize, usize),
    discrete: Option<usize>,
) -> (AbsorbingRows, Vec<f32>) {
    let flagged = |t: &Transitions| {
        let rows = absorbing_rows(t, obs_dim, action_dim);
        match discrete {
            Some(n) => loop_every_action(rows, n, obs_dim),
            None => rows,
        }
    };
    let mut rows = flagged(replay);
    let from_replay = rows.len(action_dim);
    rows.append(flagged(demos), action_dim);
    let rewards = labels(from_replay, rows.len(action_dim));
    (rows, rewards)
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_pcg::Pcg64;

    use super::*;
    use crate::replay::ReplaySegment;

    #[test]
    fn replay_rows_are_rewarded_zero_and_demonstration_rows_one() {
        assert_eq!(labels(3, 5), vec![0.0, 0.0, 0.0, 1.0, 1.0]);
        // Whatever the environment paid: a replay of reward 7 and demos of reward -2.
        let buffer = |reward: f32, obs: f32| {
            let mut b = ReplayBuffer::new(4, 1, 1);
            let segment = ReplaySegment {
                obs_dim: 1,
                action_dim: 1,
                observations: vec![obs; 4],
                final_observation: vec![obs],
                actions: vec![0.0; 4],
                env_rewards: vec![reward; 4],
                ..Default::default()
            };
            b.push(&segment);
            b
        };
        let (replay, demos) = (buffer(7.0, 1.0), buffer(-2.0, 2.0));
        let mut rng = Pcg64::seed_from_u64(1);
        let sqil = Sqil::new(SqilConfig { demo_fraction: 0.25, absorbing: Some(false) }, demos, &Space::Discrete { n: 2 });
        let from_demos = sqil.config.demo_rows(8);
        let mut rows = replay.sample(&mut rng, 8 - from_demos);
        rows.extend(sqil.demos.sample(&mut rng, from_demos));
        let batch = SacBatch::of(&rows, (1, 1), &labels(8 - from_demos, 8), tch::Device::Cpu);
        let obs: Vec<f32> = Vec::try_from(batch.obs.view([-1])).unwrap();
        let rewards: Vec<f32> = Vec::try_from(batch.rewards).unwrap();
        assert_eq!(obs, vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 2.0]);
        assert_eq!(rewards, vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0]);
    }

    /// Transitions of a 1-d observation and action, one per (obs, next, terminal).
    fn transitions(rows: &[(f32, f32, bool)]) -> Transitions {
        Transitions {
            obs: rows.iter().map(|r| r.0).collect(),
            actions: rows.iter().map(|r| r.0 / 10.0).collect(),
            env_rewards: vec![-1.0; rows.len()],
            next_obs: rows.iter().map(|r| r.1).collect(),
            terminals: rows.iter().map(|r| f32::from(u8::from(r.2))).collect(),
            policy_versions: vec![0; rows.len()],
        }
    }

    #[test]
    fn with_the_absorbing_state_a_demonstrations_end_is_rewarded_one_and_the_replays_zero() {
        // The replay: a step on (1 -> 2), then one that reached the goal
        // (3 -> terminal); the demos: one terminal step (5 -> terminal).
        let replay = transitions(&[(1.0, 2.0, false), (3.0, 9.0, true)]);
        let demos = transitions(&[(5.0, 9.0, true)]);
        let (rows, rewards) = absorbing_minibatch(&replay, &demos, (1, 1), None);
        // Rows: replay 1 -> 2, replay 3 -> s_a, replay s_a -> s_a, demo 5 ->
        // s_a, demo s_a -> s_a; s_a = (0, flag 1), real states flagged 0.
        assert_eq!(rows.obs, vec![1.0, 0.0, 3.0, 0.0, 0.0, 1.0, 5.0, 0.0, 0.0, 1.0]);
        assert_eq!(rows.next_obs, vec![2.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0]);
        assert_eq!(rows.actions, vec![0.1, 0.3, 0.0, 0.5, 0.0]);
        // The actor steps on the three real states only.
        assert_eq!(rows.real, vec![0, 1, 3]);
        // s_a is worth 1 a step where the expert ended, 0 where the policy did.
        assert_eq!(rewards, vec![0.0, 0.0, 0.0, 1.0, 1.0]);

        // As SAC takes them: nothing terminal, so the goal bootstraps.
        let batch = FlaggedRows::of(&rows, 1, tch::Device::Cpu).into_batch(Tensor::from_slice(&rewards));
        let terminals: Vec<f32> = Vec::try_from(&batch.terminals).unwrap();
        assert_eq!(terminals, vec![0.0; 5]);
        assert_eq!(batch.obs.size(), vec![5, 2]);
        let policy_rows: Vec<i64> = Vec::try_from(batch.policy_rows.as_ref().unwrap()).unwrap();
        assert_eq!(policy_rows, vec![0, 1, 3]);

        // Without a terminal row nothing is added: labels as before, flag 0.
        let (rows, rewards) = absorbing_minibatch(&transitions(&[(1.0, 2.0, false)]), &transitions(&[(5.0, 6.0, false)]), (1, 1), Some(2));
        assert_eq!((rows.obs, rows.real, rewards), (vec![1.0, 0.0, 5.0, 0.0], vec![0, 1], vec![0.0, 1.0]));

        // Two discrete actions: each s_a loop also under action 1, labelled
        // as its source (the demos' actions here are indices 0 and 1).
        let replay = transitions(&[(3.0, 9.0, true)]);
        let demos = Transitions { actions: vec![1.0], ..transitions(&[(5.0, 9.0, true)]) };
        let (rows, rewards) = absorbing_minibatch(&replay, &demos, (1, 1), Some(2));
        assert_eq!(rows.actions, vec![0.3, 0.0, 1.0, 1.0, 0.0, 1.0]);
        assert_eq!(rows.real, vec![0, 3]);
        assert_eq!(rewards, vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn the_critics_take_the_flag_only_with_the_absorbing_state() {
        let sqil = |absorbing| {
            let config = SqilConfig { absorbing: Some(absorbing), ..Default::default() };
            Sqil::new(config, ReplayBuffer::new(1, 3, 1), &Space::Discrete { n: 2 })
        };
        assert_eq!(sqil(true).critic_obs_dim(3), 4);
        assert_eq!(sqil(false).critic_obs_dim(3), 3);
    }
}
