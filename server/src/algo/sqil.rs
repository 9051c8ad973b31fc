//! Soft Q imitation learning (Reddy et al. 2019, "SQIL: Imitation Learning
//! via Reinforcement Learning with Sparse Rewards"): SAC (algo/sac.rs) on
//! minibatches that mix demonstration rows, rewarded 1, with replay rows,
//! rewarded 0, whatever the environment paid. No reward is learned; the
//! constant labels make the critic value staying on the demonstrations'
//! states. Hyperparameters: `irl_jobfile::SqilConfig` (`[sqil]`, with `[sac]`).

use irl_core::nets::PolicyNet;
use irl_jobfile::SqilConfig;

use super::sac::{Sac, SacBatch, SacStats};
use super::{AlgoError, OffPolicyObjective, Replay};
use crate::replay::ReplayBuffer;

pub(crate) struct Sqil {
    config: SqilConfig,
    /// The demonstrations' transitions.
    demos: ReplayBuffer,
}

impl Sqil {
    pub(crate) fn new(config: SqilConfig, demos: ReplayBuffer) -> Self {
        Self { config, demos }
    }
}

impl OffPolicyObjective for Sqil {
    /// Replay rows rewarded 0, then `sqil.demo_fraction` of the minibatch
    /// from the demonstrations, rewarded 1.
    fn update(&mut self, sac: &mut Sac, actor: &PolicyNet, replay: Replay) -> Result<SacStats, AlgoError> {
        let from_demos = self.config.demo_rows(replay.batch_size);
        let mut rows = replay.buffer.sample(replay.rng, replay.batch_size - from_demos);
        let replay_rows = rows.env_rewards.len();
        rows.extend(self.demos.sample(replay.rng, from_demos));
        let rewards = labels(replay_rows, rows.env_rewards.len());
        sac.update(actor, &SacBatch::of(&rows, (replay.obs_dim, replay.action_dim), &rewards))
    }
}

/// SQIL's rewards: 0 on the first `replay_rows` rows, 1 on the rest (up to `rows`).
fn labels(replay_rows: usize, rows: usize) -> Vec<f32> {
    let mut rewards = vec![0f32; replay_rows];
    rewards.resize(rows, 1.0);
    rewards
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
        let sqil = Sqil::new(SqilConfig { demo_fraction: 0.25 }, demos);
        let from_demos = sqil.config.demo_rows(8);
        let mut rows = replay.sample(&mut rng, 8 - from_demos);
        rows.extend(sqil.demos.sample(&mut rng, from_demos));
        let batch = SacBatch::of(&rows, (1, 1), &labels(8 - from_demos, 8));
        let obs: Vec<f32> = Vec::try_from(batch.obs.view([-1])).unwrap();
        let rewards: Vec<f32> = Vec::try_from(batch.rewards).unwrap();
        assert_eq!(obs, vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 2.0]);
        assert_eq!(rewards, vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0]);
    }
}
