//! The learning algorithms. Each one is one file, readable top to bottom;
//! its hyperparameters are one documented serde struct in irl-jobfile (the
//! table of the same name in a job file).
//!
//! Policy optimizers (the RL step inside IRL), behind [`PolicyOptimizer`]:
//! - [`reinforce`]: REINFORCE with a learned baseline.
//! - [`a2c`]: advantage actor-critic with GAE.
//! - [`ppo`]: clipped surrogate, several epochs of minibatches.
//! - [`trpo`]: natural gradient step under a KL limit (conjugate gradient,
//!   Fisher-vector products, backtracking line search).
//!
//! Learned rewards, behind [`RewardLearner`]:
//! - [`gail`]: the adversarial imitation reward (discriminator, -log(1-D)).
//! - [`gcl`]: guided cost learning, a cost fitted by importance-sampled
//!   maximum likelihood of the demonstrations.
//! - [`airl`]: adversarial inverse RL, a discriminator shaped as
//!   f = g(s) + γ h(s') - h(s) against the policy's own log-probabilities.
//!
//! The off-policy step, [`sac`] (soft actor-critic, continuous and
//! discrete), and what it optimizes, behind [`OffPolicyObjective`] (how a
//! minibatch is drawn from the replay and the demonstrations, and rewarded):
//! - [`sac::EnvReward`]: the environment's reward (`algo = "rl"` with SAC).
//! - [`sqil`]: demonstrations rewarded 1, the replay 0, with absorbing states.
//! - [`dac`]: a discriminator trained off-policy, with absorbing states.
//! - [`iq_learn`]: no reward; a critic loss that takes the TD loss's place.
//!
//! [`absorbing`] holds the absorbing state that DAC's and SQIL's episodes
//! end in, so that an end is worth what the demonstrations make it.
//!
//! And [`bc`], behavioural cloning, alone or as a warm start; [`maxent`],
//! MaxEnt IRL with known dynamics on a tabular MDP, solved exactly;
//! [`dynamics`], an ensemble fitted on logged transitions; [`stop`], how a
//! long update notices that its job must stop.
//!
//! The on-policy ones work on a [`batch::Batch`]: the segments of one
//! iteration's rollouts laid out as tensors; [`advantage`] turns rewards
//! into advantages.

pub(crate) mod a2c;
pub(crate) mod absorbing;
pub(crate) mod advantage;
pub(crate) mod airl;
pub(crate) mod batch;
pub(crate) mod bc;
pub(crate) mod dac;
pub(crate) mod dynamics;
pub(crate) mod gail;
pub(crate) mod gcl;
pub(crate) mod iq_learn;
pub(crate) mod maxent;
pub(crate) mod ppo;
pub(crate) mod reinforce;
pub(crate) mod sac;
pub(crate) mod sqil;
pub(crate) mod stop;
pub(crate) mod transferred;
pub(crate) mod trpo;

use irl_core::Space;
use irl_core::arch::PolicyArch;
use irl_core::demos::Demos;
use irl_core::nets::{EncoderArch, PolicyNet, ValueNet};
use irl_core::seed::SeedStream;
use irl_jobfile::{OffPolicyReward, Optimizer, Reward};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use tch::{Device, Kind, Tensor, nn};

use crate::checkpoint::{CheckpointError, State};
use crate::optim::Adam;
use crate::replay::{ObsLayout, ReplayBuffer, ReplaySegment};
use batch::Batch;
use sac::{Sac, SacStats};

/// Why an update could not be made.
#[derive(Debug, thiserror::Error)]
pub(crate) enum AlgoError {
    /// A loss became NaN or infinite: the job's settings do not train.
    #[error("{what} diverged (value {value})")]
    Diverged { what: &'static str, value: f64 },
    /// A learned reward became NaN or infinite on some step.
    #[error("{what} diverged at step {step} ({value})")]
    RewardDiverged { what: &'static str, step: usize, value: f32 },
    /// The data cannot be trained on (no demonstration steps, too few episodes).
    #[error("{0}")]
    NoData(String),
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
    #[error("weights: {0}")]
    Weights(#[from] irl_core::nets::WeightsError),
    #[error("checkpoint: {0}")]
    Checkpoint(#[from] CheckpointError),
    /// The job was cancelled or ran out of time mid-update ([`stop`]).
    #[error("stopped")]
    Stopped,
}

/// What one reward-model update did, for progress reports.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct RewardStats {
    pub(crate) loss: f64,
    /// Fraction of expert and policy samples classified correctly.
    pub(crate) accuracy: f64,
}

/// A learned reward (GAIL's discriminator, AIRL's f, GCL's cost): updated
/// on the demonstrations against each iteration's samples, then asked for
/// the policy's reward on every step of those samples.
pub(crate) trait RewardLearner: Send {
    fn update(&mut self, expert: &Batch, samples: &Batch, policy: &PolicyNet) -> Result<(Vec<f32>, RewardStats), AlgoError>;
    /// Whether it learns from demonstrations (all but a transferred reward,
    /// which is fixed and needs none).
    fn learns(&self) -> bool {
        true
    }
    /// reward.safetensors: the weights, with a "format" metadata entry.
    fn save(&self) -> Result<Vec<u8>, AlgoError>;
    /// The learned reward of every step of `batch`, as the algorithm defines
    /// it (GAIL: its reward of D; AIRL: g; GCL: -c), for comparison with the
    /// true reward.
    fn learned_reward(&self, batch: &Batch) -> Vec<f32>;
    /// Its networks, optimizer moments and generator, for a checkpoint.
    fn save_state(&self, state: &mut State);
    /// Restores what `save_state` wrote.
    fn load_state(&mut self, state: &State) -> Result<(), AlgoError>;
}

/// The sizes a job's networks are built for, and the discount its policy
/// optimizer uses (AIRL's shaping must use the same).
pub(crate) struct Shapes<'a> {
    /// The observation space (the replay keeps its frames as bytes).
    pub(crate) observation_space: &'a Space,
    pub(crate) obs_dim: usize,
    /// How the networks read camera frames, if the observations hold any.
    pub(crate) encoder: Option<&'a EncoderArch>,
    /// `[policy] random_shift`: DrQ's shift of frames in off-policy updates
    /// and discriminator steps, in pixels.
    pub(crate) random_shift: usize,
    pub(crate) action_space: &'a Space,
    pub(crate) device: Device,
    pub(crate) gamma: f64,
}

/// The job's learned reward, if it learns one (GAIL, AIRL, GCL), with
/// networks initialized from `init` and its own draws seeded by `seed`; or
/// the reward another job learned (`transferred`, read from this job's
/// directory), which it trains on.
pub(crate) fn build_reward_learner(
    reward: &Reward,
    shapes: &Shapes,
    (init, seed): (&mut Pcg64, u64),
    transferred: Option<transferred::Transferred>,
) -> Result<Option<Box<dyn RewardLearner>>, AlgoError> {
    let vs = nn::VarStore::new(shapes.device);
    let (obs_dim, action_space) = (shapes.obs_dim, shapes.action_space);
    Ok(match reward {
        Reward::Gail(c) => Some(Box::new(
            gail::Gail::new(c.clone(), vs, (obs_dim, shapes.encoder), action_space, init, seed).with_random_shift(shapes.random_shift),
        )),
        Reward::Airl(c) => Some(Box::new(airl::Airl::new(c.clone(), vs, obs_dim, action_space, shapes.gamma, init, seed))),
        Reward::Gcl(c) => Some(Box::new(gcl::Gcl::new(c.clone(), vs, obs_dim, action_space, init, seed))),
        Reward::Transferred(_) => Some(Box::new(transferred.ok_or_else(no_transferred_reward)?)),
        Reward::Env => None,
    })
}

fn no_transferred_reward() -> AlgoError {
    AlgoError::NoData("[reward] from: the job's directory holds no reward.safetensors to train on".into())
}

/// Where one off-policy update draws its replay rows from.
pub(crate) struct Replay<'a> {
    pub(crate) buffer: &'a ReplayBuffer,
    /// The job's sampling generator (checkpointed with the replay): the
    /// demonstrations' rows are drawn from it too.
    pub(crate) rng: &'a mut Pcg64,
    /// `sac.batch_size`: rows per minibatch.
    pub(crate) batch_size: usize,
    pub(crate) obs_dim: usize,
    pub(crate) action_dim: usize,
    /// Where the learner's tensors live: the minibatch is moved there.
    pub(crate) device: tch::Device,
}

/// What an off-policy job's SAC optimizes: how each update's minibatch is
/// drawn from the replay (and the demonstrations) and rewarded, or which
/// critic loss replaces the TD loss. One implementation per algorithm,
/// each in its own file: [`sac::EnvReward`], [`sqil::Sqil`], [`dac::DacObjective`],
/// [`iq_learn::IqLearn`].
pub(crate) trait OffPolicyObjective: Send {
    /// One update of `sac` (and its `actor`) on a minibatch from `replay`.
    fn update(&mut self, sac: &mut Sac, actor: &PolicyNet, replay: Replay) -> Result<SacStats, AlgoError>;
    /// Inputs of the critics' observation: `obs_dim`, or more (DAC's
    /// absorbing flag).
    fn critic_obs_dim(&self, obs_dim: usize) -> usize {
        obs_dim
    }
    /// What the last step of its learned reward did (DAC's discriminator).
    fn reward_stats(&self) -> RewardStats {
        RewardStats::default()
    }
    /// reward.safetensors, for the algorithms that learn a reward; `actor`
    /// is the policy's architecture and weights (IQ-Learn's reward is its
    /// critics with the policy's soft value).
    fn reward_file(&self, _sac: &Sac, _actor: (&PolicyArch, &nn::VarStore)) -> Result<Option<Vec<u8>>, AlgoError> {
        Ok(None)
    }
    /// Its own networks and generators, for a checkpoint.
    fn save_state(&self, _state: &mut State) {}
    /// Restores what `save_state` wrote.
    fn load_state(&mut self, _state: &State) -> Result<(), AlgoError> {
        Ok(())
    }
}

/// The job's off-policy objective, with its own networks seeded from the
/// job's `seed`; the imitation ones need `demos`.
pub(crate) fn build_off_policy_objective(
    reward: &OffPolicyReward,
    (demos, transferred): (Option<&Demos>, Option<transferred::Transferred>),
    shapes: &Shapes,
    seed: u64,
) -> Result<Box<dyn OffPolicyObjective>, AlgoError> {
    let action_dim = shapes.action_space.flat_dim();
    let demos = || {
        demos
            .map(|d| demo_buffer(d, &ObsLayout::of(shapes.observation_space), action_dim))
            .ok_or_else(|| AlgoError::NoData("this algorithm learns from demonstrations: the job has none".into()))
    };
    Ok(match reward {
        OffPolicyReward::Env => Box::new(sac::EnvReward),
        OffPolicyReward::Transferred(_) => Box::new(transferred::TransferredSac(transferred.ok_or_else(no_transferred_reward)?)),
        OffPolicyReward::Sqil(c) => Box::new(sqil::Sqil::new(c.clone(), demos()?, shapes.action_space)),
        OffPolicyReward::Dac(c) => {
            let mut init = Pcg64::seed_from_u64(SeedStream::RewardInit.of(seed));
            let observations = (shapes.obs_dim, shapes.encoder);
            let dac =
                dac::Dac::new(c.clone(), observations, shapes.action_space, shapes.device, &mut init, SeedStream::RewardLearner.of(seed))
                    .with_random_shift(shapes.random_shift);
            Box::new(dac::DacObjective::new(dac, demos()?))
        }
        OffPolicyReward::IqLearn(c) => Box::new(iq_learn::IqLearn::new(c.clone(), demos()?)),
    })
}

/// The demonstrations as replay transitions (their rewards are set per
/// minibatch).
fn demo_buffer(demos: &Demos, layout: &ObsLayout, action_dim: usize) -> ReplayBuffer {
    let steps: usize = demos.episodes.iter().map(irl_core::Segment::len).sum();
    let mut buffer = ReplayBuffer::with_layout(steps.max(1), layout, action_dim);
    let obs_dim = layout.obs_dim();
    let mut seq = 0;
    for episode in &demos.episodes {
        let mut segment = ReplaySegment::from_segment(episode, 0, obs_dim, action_dim);
        segment.seq = seq;
        seq += segment.len() as u64;
        buffer.push(&segment);
    }
    buffer
}

/// What one policy update did, for progress reports and metrics.csv.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct PolicyStats {
    pub(crate) policy_loss: f64,
    pub(crate) value_loss: f64,
    pub(crate) entropy: f64,
    /// KL(old || new) over the batch, estimated.
    pub(crate) approx_kl: f64,
    /// PPO only: the fraction of ratios outside the clipping range.
    pub(crate) clip_fraction: f64,
}

/// The RL step: improves `policy` (and its baseline `value`) on `batch`,
/// with one reward per step given in `rewards` (the env's, or a learned one).
pub(crate) trait PolicyOptimizer: Send {
    fn update(&mut self, policy: &PolicyNet, value: &ValueNet, batch: &Batch, rewards: &[f32]) -> Result<PolicyStats, AlgoError>;
    /// The fraction of training done, in [0, 1], for learning-rate schedules.
    fn set_progress(&mut self, _progress: f64) {}
    /// Its optimizers' moments and its generator, for a checkpoint.
    fn save_state(&self, state: &mut State);
    /// Restores what `save_state` wrote.
    fn load_state(&mut self, state: &State) -> Result<(), AlgoError>;
}

/// Builds the job's policy optimizer over the policy and value networks.
pub(crate) fn build_optimizer(
    optimizer: &Optimizer,
    policy_vs: &nn::VarStore,
    value_vs: &nn::VarStore,
    seed: u64,
) -> Box<dyn PolicyOptimizer> {
    match optimizer {
        Optimizer::Reinforce(c) => Box::new(reinforce::Reinforce::new(c.clone(), policy_vs, value_vs, seed)),
        Optimizer::A2c(c) => Box::new(a2c::A2c::new(c.clone(), policy_vs, value_vs)),
        Optimizer::Ppo(c) => Box::new(ppo::Ppo::new(c.clone(), policy_vs, value_vs, seed)),
        Optimizer::Trpo(c) => Box::new(trpo::Trpo::new(c.clone(), policy_vs, value_vs, seed)),
    }
}

/// KL(behaviour || current policy) on the batch, by the low-variance
/// estimator E[(r - 1) - log r] with r the probability ratio.
pub(crate) fn approx_kl(policy: &PolicyNet, batch: &Batch) -> f64 {
    tch::no_grad(|| {
        let log_ratio = policy.dist(&batch.obs).log_prob(&batch.actions) - &batch.old_log_probs;
        ((log_ratio.exp() - 1.0) - &log_ratio).mean(Kind::Float).double_value(&[])
    })
}

/// `k` row indices drawn uniformly (with replacement) from `0..n`.
pub(crate) fn sample_rows(rng: &mut Pcg64, n: usize, k: usize, device: Device) -> Tensor {
    use rand::Rng;
    let idx: Vec<i64> = (0..k).map(|_| rng.random_range(0..n as i64)).collect();
    Tensor::from_slice(&idx).to_device(device)
}

/// Fraction of expert logits above 0 and policy logits at or below 0.
pub(crate) fn discriminator_accuracy(expert_logits: &Tensor, policy_logits: &Tensor) -> f64 {
    tch::no_grad(|| {
        let right =
            expert_logits.gt(0.0).to_kind(Kind::Float).sum(Kind::Float) + policy_logits.le(0.0).to_kind(Kind::Float).sum(Kind::Float);
        right.double_value(&[]) / (expert_logits.numel() + policy_logits.numel()).max(1) as f64
    })
}

/// One step of a policy and a value optimizer on a joint loss, each
/// network's gradients clipped to `max_grad_norm`.
pub(crate) fn step_both(policy_opt: &mut Adam, value_opt: &mut Adam, loss: &Tensor, max_grad_norm: f64) {
    policy_opt.zero_grad();
    value_opt.zero_grad();
    loss.backward();
    policy_opt.clip_grad_norm(max_grad_norm);
    value_opt.clip_grad_norm(max_grad_norm);
    policy_opt.step();
    value_opt.step();
}

/// Regresses `value` on `targets` with minibatch steps of `optimizer`;
/// returns the mean squared error over the steps taken.
pub(crate) fn fit_value(
    value: &ValueNet,
    optimizer: &mut Adam,
    obs: &Tensor,
    targets: &Tensor,
    epochs: usize,
    minibatch_size: usize,
    rng: &mut Pcg64,
) -> Result<f64, AlgoError> {
    use rand::seq::SliceRandom;
    let n = obs.size()[0];
    let mut order: Vec<i64> = (0..n).collect();
    let (mut total, mut steps) = (0.0, 0usize);
    for _ in 0..epochs {
        order.shuffle(rng);
        for chunk in order.chunks(minibatch_size.max(1)) {
            stop::check()?;
            let idx = Tensor::from_slice(chunk).to_device(obs.device());
            let loss = (value.forward(&obs.index_select(0, &idx)) - targets.index_select(0, &idx)).square().mean(Kind::Float);
            total += check_finite("value loss", loss.double_value(&[]))?;
            steps += 1;
            optimizer.zero_grad();
            loss.backward();
            optimizer.step();
        }
    }
    Ok(total / steps.max(1) as f64)
}

/// Fails loudly on a NaN/inf learned reward: `what` names it ("gail reward").
pub(crate) fn check_rewards_finite(what: &'static str, rewards: &[f32]) -> Result<(), AlgoError> {
    match rewards.iter().position(|r| !r.is_finite()) {
        Some(step) => Err(AlgoError::RewardDiverged { what, step, value: rewards[step] }),
        None => Ok(()),
    }
}

/// Fails loudly on NaN/inf instead of training on: `what` names the loss.
pub(crate) fn check_finite(what: &'static str, value: f64) -> Result<f64, AlgoError> {
    if value.is_finite() { Ok(value) } else { Err(AlgoError::Diverged { what, value }) }
}
