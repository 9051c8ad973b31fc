//! A reward another job learned, held fixed, for an `algo = "rl"` job with
//! `[reward] from = "job-..."` (irl_jobfile::RewardFrom): the test of a
//! learned reward is whether a fresh policy trained on it in a changed world
//! does well there by the world's true reward (AIRL's transfer protocol,
//! docs/RESULTS.md). The reward is what the other job computed
//! (`irl_core::nets::LearnedReward::transition_reward`: GAIL's function of
//! D, DAC's logit, AIRL's g, GCL's -c, IQ-Learn's r(s, a, s')), from its
//! reward.safetensors and with that file's own input normalization; or, as
//! `[reward]` chooses, AIRL's shaped f, or another function of GAIL's D.
//!
//! On-policy optimizers take it as a [`RewardLearner`] that learns nothing;
//! SAC as an [`OffPolicyObjective`] that rewards each replay minibatch with
//! it (the replay keeps the environment's rewards, for the metrics).
//! Nothing is learned, so nothing of it is checkpointed: a resumed job reads
//! the same file again.

use irl_core::Space;
use irl_core::arch::PolicyArch;
use irl_core::nets::{LearnedReward, PolicyNet, WeightsError};
use irl_jobfile::{AirlReward, RewardFrom};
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
    /// AIRL's f: the γ of its shaping (None: the file's reward as it is).
    shaping: Option<f64>,
    /// τ of the entropy term an on-policy optimizer's rewards get:
    /// r - τ log π(a|s).
    entropy_bonus: f64,
}

/// The spaces of the job a reward is to reward, and its discount.
pub(crate) struct RewardedJob<'a> {
    pub(crate) obs_dim: usize,
    pub(crate) action_space: &'a Space,
    pub(crate) gamma: f64,
    pub(crate) device: Device,
}

impl Transferred {
    /// Reads `file`, which must take the job's observations and actions,
    /// and applies `[reward]`'s choices of AIRL's f or GAIL's function of D.
    pub(crate) fn new(file: Vec<u8>, from: &RewardFrom, job: &RewardedJob) -> Result<Self, AlgoError> {
        let (arch, mut net) = LearnedReward::from_bytes(&file, job.device)?;
        if let Some((_, why)) = from.misfit(&arch, job.obs_dim, job.action_space) {
            return Err(WeightsError::Mismatch(why).into());
        }
        if let Some(kind) = from.gail_reward {
            net.set_gail_reward(kind);
        }
        let shaping = (from.airl_reward == AirlReward::F).then_some(job.gamma);
        Ok(Self { net, file, shaping, entropy_bonus: from.entropy_bonus })
    }

    /// r(s, a, s') of each row, `[n]`.
    fn rewards(&self, obs: &Tensor, actions: &Tensor, next_obs: &Tensor, dones: &Tensor) -> Result<Vec<f32>, AlgoError> {
        let rewards = to_vec(&self.reward_tensor(obs, actions, next_obs, dones));
        match rewards.iter().position(|r| !r.is_finite()) {
            Some(step) => Err(AlgoError::RewardDiverged { what: "the transferred reward", step, value: rewards[step] }),
            None => Ok(rewards),
        }
    }

    fn reward_tensor(&self, obs: &Tensor, actions: &Tensor, next_obs: &Tensor, dones: &Tensor) -> Tensor {
        let shaped = self.shaping.and_then(|gamma| self.net.airl_shaped_reward(obs, actions, next_obs, dones, gamma));
        shaped.unwrap_or_else(|| self.net.transition_reward(obs, actions, next_obs, dones))
    }
}

impl RewardLearner for Transferred {
    /// Learns nothing: the rewards of the samples, with `entropy_bonus`
    /// times -log π of each action as the policy took it.
    fn update(&mut self, _expert: &Batch, samples: &Batch, _policy: &PolicyNet) -> Result<(Vec<f32>, RewardStats), AlgoError> {
        let mut rewards = self.rewards(&samples.obs, &samples.actions, &samples.next_obs, &samples.dones)?;
        if self.entropy_bonus > 0.0 {
            let log_probs = to_vec(&samples.old_log_probs);
            for (r, log_pi) in rewards.iter_mut().zip(log_probs) {
                *r -= (self.entropy_bonus * log_pi as f64) as f32;
            }
        }
        Ok((rewards, RewardStats::default()))
    }

    fn learns(&self) -> bool {
        false
    }

    fn save(&self) -> Result<Vec<u8>, AlgoError> {
        Ok(self.file.clone())
    }

    fn learned_reward(&self, batch: &Batch) -> Vec<f32> {
        to_vec(&self.reward_tensor(&batch.obs, &batch.actions, &batch.next_obs, &batch.dones))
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
        let batch = SacBatch::of(&sampled, (replay.obs_dim, replay.action_dim), &sampled.env_rewards, replay.device);
        let rewards = self.0.rewards(&batch.obs, &batch.actions, &batch.next_obs, &batch.terminals)?;
        sac.update(actor, &SacBatch { rewards: Tensor::from_slice(&rewards).to_device(replay.device), ..batch })
    }

    fn reward_file(&self, _sac: &Sac, _actor: (&PolicyArch, &nn::VarStore)) -> Result<Option<Vec<u8>>, AlgoError> {
        Ok(Some(self.0.file.clone()))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use irl_core::arch::{Activation, GailReward, RewardArch};
    use irl_core::nets::{Discriminator, gail_reward, reward_metadata};
    use irl_core::trajectory::Segment;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    use super::*;

    fn from(job: &str) -> RewardFrom {
        RewardFrom { from: Some(job.into()), ..Default::default() }
    }

    fn job(obs_dim: usize, action_space: &Space) -> RewardedJob<'_> {
        RewardedJob { obs_dim, action_space, gamma: 0.9, device: Device::Cpu }
    }

    /// A GAIL discriminator's reward.safetensors for CartPole's spaces, and
    /// the discriminator.
    fn gail_file() -> (Vec<u8>, nn::VarStore, Discriminator) {
        let vs = nn::VarStore::new(Device::Cpu);
        let space = Space::Discrete { n: 2 };
        let disc = Discriminator::new(&vs.root(), (4, None), &space, &[8], Activation::Tanh, &mut Pcg64::seed_from_u64(3));
        let arch = RewardArch::Gail {
            obs_dim: 4,
            action_space: space,
            hidden: vec![8],
            activation: Activation::Tanh,
            reward: GailReward::LogD,
            absorbing_flag: false,
            encoder: None,
        };
        let file = irl_core::nets::save_vars(&vs, reward_metadata(&arch)).unwrap();
        (file, vs, disc)
    }

    #[test]
    fn it_rewards_samples_as_the_job_that_learned_it_and_learns_nothing() {
        let (file, _vs, disc) = gail_file();
        let transferred = Transferred::new(file.clone(), &from("job-1"), &job(4, &Space::Discrete { n: 2 })).unwrap();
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
        let wider = Transferred::new(file.clone(), &from("job-1"), &job(8, &Space::Discrete { n: 2 })).err().unwrap().to_string();
        assert!(wider.contains("takes 4-dim observations, this job's environment gives 8"), "{wider}");
        let boxed = Transferred::new(file, &from("job-1"), &job(4, &Space::uniform_box(1, -1.0, 1.0))).err().unwrap().to_string();
        assert!(boxed.contains("the reward takes actions of"), "{boxed}");
    }

    /// Random steps of `obs_dim`-wide states in `space`, some terminal.
    fn steps(obs_dim: usize, space: &Space, seed: u64) -> Batch {
        let mut rng = Pcg64::seed_from_u64(seed);
        let segments: Vec<Segment> = (0..4)
            .map(|k| {
                let len = 5 + k;
                let action = |rng: &mut Pcg64| match space {
                    Space::Discrete { n } => vec![rng.random_range(0..*n) as f32],
                    other => (0..other.flat_dim()).map(|_| rng.random_range(-1.0..1.0)).collect(),
                };
                Segment {
                    observations: (0..len * obs_dim).map(|_| rng.random_range(-3.0..3.0)).collect(),
                    actions: (0..len).flat_map(|_| action(&mut rng)).collect(),
                    log_probs: (0..len).map(|t| -0.5 - 0.1 * t as f32).collect(),
                    env_rewards: vec![0.0; len],
                    final_observation: (0..obs_dim).map(|_| rng.random_range(-3.0..3.0)).collect(),
                    terminated: k % 2 == 0,
                    ..Default::default()
                }
            })
            .collect();
        Batch::from_segments(&segments, obs_dim, space, Device::Cpu)
    }

    /// A small Tanh policy of these spaces, weights seeded 5 (the other
    /// algorithms' tests use it too).
    pub(crate) fn policy(obs_dim: usize, space: &Space) -> (nn::VarStore, PolicyNet) {
        let vs = nn::VarStore::new(Device::Cpu);
        let arch = PolicyArch {
            obs_dim,
            action_space: space.clone(),
            hidden: vec![8],
            activation: Activation::Tanh,
            state_dependent_std: false,
            init_log_std: 0.0,
            normalize_observations: false,
            squash: false,
            encoder: None,
        };
        let net = PolicyNet::new(&vs.root(), &arch, &mut Pcg64::seed_from_u64(5));
        (vs, net)
    }

    fn assert_close(got: &[f32], want: &[f32], what: &str) {
        assert_eq!(got.len(), want.len(), "{what}");
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-6, "{what}: {got:?} against the job's own {want:?}");
        }
    }

    #[test]
    fn every_kind_of_reward_from_a_file_is_the_training_jobs_own_reward() {
        use irl_jobfile::{AirlConfig, GailConfig, GclConfig, Reward};

        let (obs_dim, gamma) = (3, 0.9);
        for space in [Space::Discrete { n: 3 }, Space::uniform_box(2, -1.0, 1.0)] {
            let (expert, samples) = (steps(obs_dim, &space, 1), steps(obs_dim, &space, 2));
            let (_policy_vs, policy) = policy(obs_dim, &space);
            let observation_space = Space::uniform_box(obs_dim, -1.0, 1.0);
            let shapes = super::super::Shapes {
                observation_space: &observation_space,
                obs_dim,
                encoder: None,
                random_shift: 0,
                action_space: &space,
                device: Device::Cpu,
                gamma,
            };
            let gail = |kind| Reward::Gail(GailConfig { reward: Some(kind), hidden: vec![8], batch_size: 8, ..Default::default() });
            let airl = |state_only, absorbing| AirlConfig {
                state_only,
                absorbing,
                absorbing_gamma: 0.8,
                reward_hidden: vec![8],
                potential_hidden: vec![8],
                batch_size: 8,
                ..Default::default()
            };
            let gcl = GclConfig { hidden: vec![8], batch_size: 8, demo_density_steps: 5, entropy_weight: 0.3, ..Default::default() };
            let kinds = [
                ("gail -log(1-D)", gail(GailReward::NegLogOneMinusD)),
                ("gail log D", gail(GailReward::LogD)),
                ("gail logit", gail(GailReward::Logit)),
                ("airl g(s)", Reward::Airl(airl(true, false))),
                ("airl g(s, a)", Reward::Airl(airl(false, false))),
                ("airl g(s), absorbing", Reward::Airl(airl(true, true))),
                ("airl g(s, a), absorbing", Reward::Airl(airl(false, true))),
                ("gcl -c", Reward::Gcl(gcl)),
            ];
            for (what, reward) in kinds {
                let what = format!("{what}, {}", space.describe());
                let mut learner =
                    super::super::build_reward_learner(&reward, &shapes, (&mut Pcg64::seed_from_u64(3), 4), None).unwrap().unwrap();
                // One update: weights and input statistics off their start.
                let (trained_on, _) = learner.update(&expert, &samples, &policy).unwrap();
                let job = RewardedJob { obs_dim, action_space: &space, gamma, device: Device::Cpu };
                let file = learner.save().unwrap();
                let mut g = Transferred::new(file.clone(), &from("job-1"), &job).unwrap();
                // On the steps that do not end an episode; an end adds the
                // absorbing state's value, checked below.
                let not_terminal = |r: Vec<f32>| -> Vec<f32> {
                    r.into_iter().zip(to_vec(&samples.dones)).filter(|(_, d)| *d == 0.0).map(|(r, _)| r).collect()
                };
                assert_close(&not_terminal(g.learned_reward(&samples)), &not_terminal(learner.learned_reward(&samples)), &what);
                if what.starts_with("gcl") {
                    // -c, -c_abs γ / (1 - γ) at an end, and GCL's entropy term.
                    g.entropy_bonus = 0.3;
                    assert_close(&g.update(&expert, &samples, &policy).unwrap().0, &trained_on, &format!("{what}: trained on"));
                }
                if what.starts_with("airl") {
                    // f - log π is the logit the job's policy trained on.
                    let f = Transferred::new(file, &RewardFrom { airl_reward: AirlReward::F, ..from("job-1") }, &job).unwrap();
                    let log_pi = to_vec(&tch::no_grad(|| policy.dist(&samples.obs).log_prob(&samples.actions)));
                    let logit: Vec<f32> = f.learned_reward(&samples).iter().zip(&log_pi).map(|(f, l)| f - l).collect();
                    assert_close(&logit, &trained_on, &format!("{what}: f"));
                }
            }
        }
    }

    #[test]
    fn a_dac_reward_from_a_file_is_the_discriminators_logit_on_real_states() {
        let space = Space::uniform_box(2, -1.0, 1.0);
        let batch = steps(3, &space, 6);
        let mut dac = super::super::dac::Dac::new(Default::default(), (3, None), &space, Device::Cpu, &mut Pcg64::seed_from_u64(2), 3);
        let flagged = Tensor::cat(&[&batch.obs, &batch.obs.narrow(1, 0, 1).zeros_like()], 1);
        let real = Tensor::arange(batch.obs.size()[0], (tch::Kind::Int64, Device::Cpu));
        let input = super::super::dac::DacInput { obs: &flagged, actions: &batch.actions, real: &real };
        dac.update(&input, &input).unwrap();
        let job = RewardedJob { obs_dim: 3, action_space: &space, gamma: 0.99, device: Device::Cpu };
        let transferred = Transferred::new(dac.save().unwrap(), &from("job-1"), &job).unwrap();
        assert_close(&transferred.learned_reward(&batch), &to_vec(&dac.reward(&flagged, &batch.actions)), "dac");
    }

    #[test]
    fn the_choices_of_reward_apply_to_their_own_kind_only() {
        let (file, _vs, disc) = gail_file();
        let space = Space::Discrete { n: 2 };
        let log_d = Transferred::new(file.clone(), &RewardFrom { gail_reward: Some(GailReward::Logit), ..from("job-7") }, &job(4, &space));
        let batch = steps(4, &space, 8);
        let want = to_vec(&gail_reward(&disc.logits(&batch.obs, &batch.actions), GailReward::Logit));
        assert_close(&log_d.unwrap().learned_reward(&batch), &want, "gail_reward = logit");
        let airl_f = Transferred::new(file, &RewardFrom { airl_reward: AirlReward::F, ..from("job-7") }, &job(4, &space));
        let why = airl_f.err().unwrap().to_string();
        assert!(why.contains("\"f\" is AIRL's shaped reward, and job-7's reward is GAIL's (or DAC's)"), "{why}");
    }

    #[test]
    fn an_entropy_bonus_adds_tau_times_minus_log_pi_of_each_taken_action() {
        let (file, _vs, _disc) = gail_file();
        let space = Space::Discrete { n: 2 };
        let batch = steps(4, &space, 9);
        let (_policy_vs, policy) = policy(4, &space);
        let plain = Transferred::new(file.clone(), &from("job-1"), &job(4, &space)).unwrap();
        let mut bonus = Transferred::new(file, &RewardFrom { entropy_bonus: 0.5, ..from("job-1") }, &job(4, &space)).unwrap();
        let (rewards, _) = bonus.update(&batch, &batch, &policy).unwrap();
        // r - 0.5 log π: the steps' log π are -0.5, -0.6, ... (steps above).
        let want: Vec<f32> = plain.learned_reward(&batch).iter().zip(to_vec(&batch.old_log_probs)).map(|(r, l)| r - 0.5 * l).collect();
        assert_close(&rewards, &want, "entropy bonus");
        assert_close(&bonus.learned_reward(&batch), &plain.learned_reward(&batch), "the reward itself, for the metrics");
    }
}
