//! A reward another job learned, held fixed, for an `algo = "rl"` job with
//! `[reward] from = "job-..."` (irl_jobfile::RewardFrom): the test of a
//! learned reward is whether a fresh policy trained on it in a changed world
//! does well there by the world's true reward (AIRL's transfer protocol,
//! docs/RESULTS.md). The reward is what the other job computed
//! (`irl_core::nets::LearnedReward::transition_reward`: GAIL's function of
//! D, DAC's logit, AIRL's g, GCL's -c, IQ-Learn's r(s, a, s')), from its
//! reward.safetensors and with that file's own input normalization.
//!
//! On-policy optimizers take it as a [`RewardLearner`] that learns nothing;
//! SAC as an [`OffPolicyObjective`] that rewards each replay minibatch with
//! it (the replay keeps the environment's rewards, for the metrics).
//! Nothing is learned, so nothing of it is checkpointed: a resumed job reads
//! the same file again.

use irl_core::Space;
use irl_core::arch::{PolicyArch, RewardArch};
use irl_core::nets::{LearnedReward, PolicyNet, WeightsError};
use tch::{Device, Tensor, nn};

use super::batch::{Batch, to_vec};
use super::sac::{Sac, SacBatch, SacStats};
use super::{AlgoError, OffPolicyObjective, Replay, RewardLearner, RewardStats};
use crate::checkpoint::State;

/// The fixed reward and the file it came from.
pub(crate) struct Transferred {
    net: LearnedReward,
    /// reward.safetensors as the other job wrote it: this job's
    /// reward.safetensors too, so its export says what it trained on.
    file: Vec<u8>,
}

impl Transferred {
    /// Reads `file`, which must take this job's observations (`obs_dim`
    /// wide) and actions.
    pub(crate) fn new(file: Vec<u8>, obs_dim: usize, action_space: &Space, device: Device) -> Result<Self, AlgoError> {
        let (arch, net) = LearnedReward::from_bytes(&file, device)?;
        if let Some(why) = misfit(&arch, obs_dim, action_space) {
            return Err(WeightsError::Mismatch(why).into());
        }
        Ok(Self { net, file })
    }

    /// r(s, a, s') of each row, `[n]`.
    fn rewards(&self, obs: &Tensor, actions: &Tensor, next_obs: &Tensor, dones: &Tensor) -> Result<Vec<f32>, AlgoError> {
        let rewards = to_vec(&self.net.transition_reward(obs, actions, next_obs, dones));
        match rewards.iter().position(|r| !r.is_finite()) {
            Some(step) => Err(AlgoError::RewardDiverged { what: "the transferred reward", step, value: rewards[step] }),
            None => Ok(rewards),
        }
    }
}

/// Why a reward of `arch` cannot reward a job of these spaces, if it cannot.
pub(crate) fn misfit(arch: &RewardArch, obs_dim: usize, action_space: &Space) -> Option<String> {
    if arch.obs_dim() != obs_dim {
        return Some(format!("the reward takes {}-dim observations, this job's environment gives {obs_dim}", arch.obs_dim()));
    }
    (arch.action_space() != action_space).then(|| {
        format!("the reward takes actions of {}, this job's environment takes {}", arch.action_space().describe(), action_space.describe())
    })
}

impl RewardLearner for Transferred {
    /// Learns nothing: the rewards of the samples, as they are.
    fn update(&mut self, _expert: &Batch, samples: &Batch, _policy: &PolicyNet) -> Result<(Vec<f32>, RewardStats), AlgoError> {
        Ok((self.rewards(&samples.obs, &samples.actions, &samples.next_obs, &samples.dones)?, RewardStats::default()))
    }

    fn learns(&self) -> bool {
        false
    }

    fn save(&self) -> Result<Vec<u8>, AlgoError> {
        Ok(self.file.clone())
    }

    fn learned_reward(&self, batch: &Batch) -> Vec<f32> {
        to_vec(&self.net.transition_reward(&batch.obs, &batch.actions, &batch.next_obs, &batch.dones))
    }

    fn save_state(&self, _state: &mut State) {}

    fn load_state(&mut self, _state: &State) -> Result<(), AlgoError> {
        Ok(())
    }
}

/// SAC on the transferred reward.
pub(crate) struct TransferredSac(pub(crate) Transferred);

impl OffPolicyObjective for TransferredSac {
    fn update(&mut self, sac: &mut Sac, actor: &PolicyNet, replay: Replay) -> Result<SacStats, AlgoError> {
        let sampled = replay.buffer.sample(replay.rng, replay.batch_size);
        let batch = SacBatch::of(&sampled, (replay.obs_dim, replay.action_dim), &sampled.env_rewards);
        let rewards = self.0.rewards(&batch.obs, &batch.actions, &batch.next_obs, &batch.terminals)?;
        sac.update(actor, &SacBatch { rewards: Tensor::from_slice(&rewards), ..batch })
    }

    fn reward_file(&self, _sac: &Sac, _actor: (&PolicyArch, &nn::VarStore)) -> Result<Option<Vec<u8>>, AlgoError> {
        Ok(Some(self.0.file.clone()))
    }
}

#[cfg(test)]
mod tests {
    use irl_core::arch::{Activation, GailReward};
    use irl_core::nets::{Discriminator, gail_reward, reward_metadata};
    use rand::SeedableRng;
    use rand_pcg::Pcg64;

    use super::*;

    /// A GAIL discriminator's reward.safetensors for CartPole's spaces, and
    /// the discriminator.
    fn gail_file() -> (Vec<u8>, nn::VarStore, Discriminator) {
        let vs = nn::VarStore::new(Device::Cpu);
        let space = Space::Discrete { n: 2 };
        let disc = Discriminator::new(&vs.root(), 4, &space, &[8], Activation::Tanh, &mut Pcg64::seed_from_u64(3));
        let arch = RewardArch::Gail {
            obs_dim: 4,
            action_space: space,
            hidden: vec![8],
            activation: Activation::Tanh,
            reward: GailReward::LogD,
            absorbing_flag: false,
        };
        let file = irl_core::nets::save_vars(&vs, reward_metadata(&arch)).unwrap();
        (file, vs, disc)
    }

    #[test]
    fn it_rewards_samples_as_the_job_that_learned_it_and_learns_nothing() {
        let (file, _vs, disc) = gail_file();
        let transferred = Transferred::new(file.clone(), 4, &Space::Discrete { n: 2 }, Device::Cpu).unwrap();
        let obs = Tensor::from_slice(&[0.1f32, -0.2, 0.3, 0.0, 1.0, 0.5, -0.5, 0.2]).view([2, 4]);
        let actions = Tensor::from_slice(&[0f32, 1.0]).view([2, 1]);
        let zeros = Tensor::zeros([2], (tch::Kind::Float, Device::Cpu));
        let got = transferred.rewards(&obs, &actions, &obs, &zeros).unwrap();
        let want = to_vec(&gail_reward(&disc.logits(&obs, &actions), GailReward::LogD));
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-6, "{got:?} against the discriminator's {want:?}");
        }
        assert!(!transferred.learns());
        assert_eq!(transferred.save().unwrap(), file, "its reward file is the one it was given");
    }

    #[test]
    fn a_reward_of_other_spaces_is_refused_naming_what_differs() {
        let (file, _vs, _disc) = gail_file();
        let wider = Transferred::new(file.clone(), 8, &Space::Discrete { n: 2 }, Device::Cpu).err().unwrap().to_string();
        assert!(wider.contains("takes 4-dim observations, this job's environment gives 8"), "{wider}");
        let boxed = Transferred::new(file, 4, &Space::uniform_box(1, -1.0, 1.0), Device::Cpu).err().unwrap().to_string();
        assert!(boxed.contains("the reward takes actions of"), "{boxed}");
    }
}
