//! The learning algorithms. Each one is one file, readable top to bottom,
//! with its hyperparameters in one documented serde struct.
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
//! And [`bc`], behavioural cloning, alone or as a warm start; [`maxent`],
//! MaxEnt IRL with known dynamics on a tabular MDP, solved exactly.
//!
//! They work on a [`Batch`]: the segments of one iteration's rollouts laid
//! out as tensors.

pub mod a2c;
pub mod airl;
pub mod bc;
pub mod check;
pub mod dynamics;
pub mod gail;
pub mod gcl;
pub mod maxent;
pub mod ppo;
pub mod reinforce;
pub mod trpo;

use crate::checkpoint::State;
use crate::optim::Adam;
use irl_core::nets::{PolicyNet, ValueNet};
use irl_core::{Segment, Space};
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn};

/// What one reward-model update did, for progress reports.
#[derive(Clone, Copy, Debug, Default)]
pub struct RewardStats {
    pub loss: f64,
    /// Fraction of expert and policy samples classified correctly.
    pub accuracy: f64,
}

/// A learned reward (GAIL's discriminator, AIRL's f, GCL's cost): updated
/// on the demonstrations against each iteration's samples, then asked for
/// the policy's reward on every step of those samples.
pub trait RewardLearner: Send {
    fn update(&mut self, expert: &Batch, samples: &Batch, policy: &PolicyNet) -> Result<(Vec<f32>, RewardStats), String>;
    /// reward.safetensors: the weights, with a "format" metadata entry.
    fn save(&self) -> Result<Vec<u8>, String>;
    /// Loads weights written by `save` (shapes must match the job's).
    fn load(&mut self, bytes: &[u8]) -> Result<(), String>;
    /// The learned reward of every step of `batch`, as the algorithm defines
    /// it (GAIL: its reward of D; AIRL: g; GCL: -c), for comparison with the
    /// true reward.
    fn learned_reward(&self, batch: &Batch) -> Vec<f32>;
    /// Its networks, optimizer moments and generator, for a checkpoint.
    fn save_state(&self, state: &mut State);
    /// Restores what `save_state` wrote.
    fn load_state(&mut self, state: &State) -> Result<(), String>;
}

/// The job's learned reward, if its algorithm learns one (GAIL, AIRL, GCL),
/// with freshly initialized networks.
pub fn build_reward_learner(
    spec: &crate::spec::JobSpec,
    obs_dim: usize,
    action_space: &Space,
    device: Device,
    seed: u64,
) -> Result<Option<Box<dyn RewardLearner>>, tch::TchError> {
    use crate::spec::AlgoKind;
    let vs = nn::VarStore::new(device);
    Ok(match spec.algo {
        AlgoKind::Gail => Some(Box::new(gail::Gail::new(spec.gail.clone(), vs, obs_dim, action_space, seed)?)),
        AlgoKind::Airl => Some(Box::new(airl::Airl::new(spec.airl.clone(), vs, obs_dim, action_space, seed)?)),
        AlgoKind::Gcl => Some(Box::new(gcl::Gcl::new(spec.gcl.clone(), vs, obs_dim, action_space, seed)?)),
        AlgoKind::Ppo | AlgoKind::Bc | AlgoKind::Maxent | AlgoKind::Dynamics => None,
    })
}

/// Which policy optimizer a job uses (`optimizer = "..."` in a job file).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OptimizerKind {
    Reinforce,
    A2c,
    #[default]
    Ppo,
    Trpo,
}

/// What one policy update did, for progress reports and metrics.csv.
#[derive(Clone, Copy, Debug, Default)]
pub struct PolicyStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    /// KL(old || new) over the batch, estimated.
    pub approx_kl: f64,
    /// PPO only: the fraction of ratios outside the clipping range.
    pub clip_fraction: f64,
}

/// The RL step: improves `policy` (and its baseline `value`) on `batch`,
/// with one reward per step given in `rewards` (the env's, or a learned one).
pub trait PolicyOptimizer: Send {
    fn update(&mut self, policy: &PolicyNet, value: &ValueNet, batch: &Batch, rewards: &[f32]) -> Result<PolicyStats, String>;
    /// The fraction of training done, in [0, 1], for learning-rate schedules.
    fn set_progress(&mut self, _progress: f64) {}
    /// Its optimizers' moments and its generator, for a checkpoint.
    fn save_state(&self, state: &mut State);
    /// Restores what `save_state` wrote.
    fn load_state(&mut self, state: &State) -> Result<(), String>;
}

/// Generalized advantage estimation over one segment.
/// `bootstrap` is V(s_T) after the last step (0 if the episode terminated).
/// Returns (advantages, value targets = advantages + values).
pub fn gae(rewards: &[f32], values: &[f32], bootstrap: f32, gamma: f64, lambda: f64) -> (Vec<f32>, Vec<f32>) {
    let n = rewards.len();
    let mut advantages = vec![0f32; n];
    let mut running = 0f64;
    let mut next_value = bootstrap as f64;
    for t in (0..n).rev() {
        let delta = rewards[t] as f64 + gamma * next_value - values[t] as f64;
        running = delta + gamma * lambda * running;
        advantages[t] = running as f32;
        next_value = values[t] as f64;
    }
    let returns = advantages.iter().zip(values).map(|(a, v)| a + v).collect();
    (advantages, returns)
}

/// GAE over every segment of `batch`: bootstraps from V(final observation)
/// unless the episode terminated. With λ = 1 the value targets are the
/// discounted returns (REINFORCE's). Returns (advantages, value targets).
pub fn batch_advantages(value: &ValueNet, batch: &Batch, rewards: &[f32], gamma: f64, lambda: f64) -> (Tensor, Tensor) {
    let (values, bootstrap) = tch::no_grad(|| (to_vec(&value.forward(&batch.obs)), to_vec(&value.forward(&batch.final_obs))));
    let mut advantages = Vec::with_capacity(batch.len());
    let mut returns = Vec::with_capacity(batch.len());
    for (i, span) in batch.spans.iter().enumerate() {
        let range = span.start..span.start + span.len;
        let boot = if span.terminated { 0.0 } else { bootstrap[i] };
        let (a, r) = gae(&rewards[range.clone()], &values[range], boot, gamma, lambda);
        advantages.extend(a);
        returns.extend(r);
    }
    let device = batch.obs.device();
    (Tensor::from_slice(&advantages).to_device(device), Tensor::from_slice(&returns).to_device(device))
}

/// KL(behaviour || current policy) on the batch, by the low-variance
/// estimator E[(r - 1) - log r] with r the probability ratio.
pub fn approx_kl(policy: &PolicyNet, batch: &Batch) -> f64 {
    tch::no_grad(|| {
        let log_ratio = policy.dist(&batch.obs).log_prob(&batch.actions) - &batch.old_log_probs;
        ((log_ratio.exp() - 1.0) - &log_ratio).mean(Kind::Float).double_value(&[])
    })
}

/// Builds the job's policy optimizer over the policy and value networks.
pub fn build_optimizer(
    spec: &crate::spec::JobSpec,
    policy_vs: &nn::VarStore,
    value_vs: &nn::VarStore,
    seed: u64,
) -> Result<Box<dyn PolicyOptimizer>, tch::TchError> {
    Ok(match spec.optimizer {
        OptimizerKind::Reinforce => Box::new(reinforce::Reinforce::new(spec.reinforce.clone(), policy_vs, value_vs, seed)?),
        OptimizerKind::A2c => Box::new(a2c::A2c::new(spec.a2c.clone(), policy_vs, value_vs)?),
        OptimizerKind::Ppo => Box::new(ppo::Ppo::new(spec.ppo.clone(), policy_vs, value_vs, seed)?),
        OptimizerKind::Trpo => Box::new(trpo::Trpo::new(spec.trpo.clone(), policy_vs, value_vs, seed)?),
    })
}

/// Pearson correlation of two equally long series; NaN when either is
/// constant (CartPole's true reward, for one), where it is undefined.
pub fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let cov: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let vx: f64 = x.iter().map(|a| (a - mx).powi(2)).sum();
    let vy: f64 = y.iter().map(|b| (b - my).powi(2)).sum();
    if vx == 0.0 || vy == 0.0 {
        return f64::NAN;
    }
    cov / (vx * vy).sqrt()
}

/// `k` row indices drawn uniformly (with replacement) from `0..n`.
pub fn sample_rows(rng: &mut rand_pcg::Pcg64, n: usize, k: usize, device: Device) -> Tensor {
    use rand::Rng;
    let idx: Vec<i64> = (0..k).map(|_| rng.random_range(0..n as i64)).collect();
    Tensor::from_slice(&idx).to_device(device)
}

/// Fraction of expert logits above 0 and policy logits at or below 0.
pub fn discriminator_accuracy(expert_logits: &Tensor, policy_logits: &Tensor) -> f64 {
    tch::no_grad(|| {
        let right =
            expert_logits.gt(0.0).to_kind(Kind::Float).sum(Kind::Float) + policy_logits.le(0.0).to_kind(Kind::Float).sum(Kind::Float);
        right.double_value(&[]) / (expert_logits.numel() + policy_logits.numel()).max(1) as f64
    })
}

/// One step of a policy and a value optimizer on a joint loss, each
/// network's gradients clipped to `max_grad_norm`.
pub fn step_both(policy_opt: &mut Adam, value_opt: &mut Adam, loss: &Tensor, max_grad_norm: f64) {
    policy_opt.zero_grad();
    value_opt.zero_grad();
    loss.backward();
    policy_opt.clip_grad_norm(max_grad_norm);
    value_opt.clip_grad_norm(max_grad_norm);
    policy_opt.step();
    value_opt.step();
}

/// Zero mean, unit variance (left alone for a single element).
pub fn whiten(x: &Tensor) -> Tensor {
    if x.numel() < 2 {
        return x.shallow_clone();
    }
    (x - x.mean(Kind::Float)) / (x.std(true) + 1e-8)
}

/// Regresses `value` on `targets` with minibatch steps of `optimizer`;
/// returns the mean squared error over the steps taken.
pub fn fit_value(
    value: &ValueNet,
    optimizer: &mut Adam,
    obs: &Tensor,
    targets: &Tensor,
    epochs: usize,
    minibatch_size: usize,
    rng: &mut rand_pcg::Pcg64,
) -> Result<f64, String> {
    use rand::seq::SliceRandom;
    let n = obs.size()[0];
    let mut order: Vec<i64> = (0..n).collect();
    let (mut total, mut steps) = (0.0, 0usize);
    for _ in 0..epochs {
        order.shuffle(rng);
        for chunk in order.chunks(minibatch_size.max(1)) {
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

/// Where one segment sits in a [`Batch`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SegmentSpan {
    pub start: usize,
    pub len: usize,
    /// The episode ended in a terminal state: nothing to bootstrap.
    pub terminated: bool,
    /// The segment is a whole episode, from reset to its end.
    pub complete: bool,
}

/// One iteration's experience as tensors, in segment order.
pub struct Batch {
    pub obs: Tensor,
    /// Flat actions `[n, flat_dim]` (the index, for discrete spaces).
    pub actions: Tensor,
    pub old_log_probs: Tensor,
    /// The observation after the last step of each segment, `[segments, obs_dim]`.
    pub final_obs: Tensor,
    /// s' of every step, `[n, obs_dim]`: the next step's observation, or the
    /// segment's final observation after its last step.
    pub next_obs: Tensor,
    /// 1 where the step ended the episode in a terminal state (s' absorbing).
    pub dones: Tensor,
    pub env_rewards: Vec<f32>,
    pub spans: Vec<SegmentSpan>,
}

impl Batch {
    pub fn from_segments(segments: &[Segment], obs_dim: usize, action_space: &Space, device: Device) -> Self {
        let act_dim = action_space.flat_dim() as i64;
        let mut obs = Vec::new();
        let mut actions = Vec::new();
        let mut log_probs = Vec::new();
        let mut final_obs = Vec::new();
        let mut env_rewards = Vec::new();
        let mut next_obs = Vec::new();
        let mut dones = Vec::new();
        let mut spans = Vec::with_capacity(segments.len());
        for s in segments {
            spans.push(SegmentSpan { start: log_probs.len(), len: s.len(), terminated: s.terminated, complete: s.is_complete_episode() });
            obs.extend_from_slice(&s.observations);
            next_obs.extend_from_slice(s.observations.get(obs_dim..).unwrap_or(&[]));
            next_obs.extend_from_slice(&s.final_observation);
            dones.extend((0..s.len()).map(|t| (s.terminated && t + 1 == s.len()) as u8 as f32));
            actions.extend_from_slice(&s.actions);
            log_probs.extend_from_slice(&s.log_probs);
            final_obs.extend_from_slice(&s.final_observation);
            env_rewards.extend_from_slice(&s.env_rewards);
        }
        let d = obs_dim as i64;
        Self {
            obs: Tensor::from_slice(&obs).view([-1, d]).to_device(device),
            actions: Tensor::from_slice(&actions).view([-1, act_dim]).to_device(device),
            old_log_probs: Tensor::from_slice(&log_probs).to_device(device),
            final_obs: Tensor::from_slice(&final_obs).view([-1, d]).to_device(device),
            next_obs: Tensor::from_slice(&next_obs).view([-1, d]).to_device(device),
            dones: Tensor::from_slice(&dones).to_device(device),
            env_rewards,
            spans,
        }
    }

    /// Arbitrary (s, a) rows as a batch, to evaluate a learned reward on
    /// (a grid to draw, EPIC's coverage samples); flat `[n, dim]` slices.
    pub fn from_rows(obs: &[f32], actions: &[f32], obs_dim: usize, action_space: &Space, device: Device) -> Self {
        let n = obs.len() / obs_dim;
        let segment = Segment {
            observations: obs.to_vec(),
            actions: actions.to_vec(),
            log_probs: vec![0.0; n],
            env_rewards: vec![0.0; n],
            final_observation: vec![0.0; obs_dim],
            ..Default::default()
        };
        Self::from_segments(std::slice::from_ref(&segment), obs_dim, action_space, device)
    }

    pub fn len(&self) -> usize {
        self.env_rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.env_rewards.is_empty()
    }
}

/// Tensor to Vec<f32>, for the per-segment loops that are clearer on the CPU.
pub(crate) fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.to_device(Device::Cpu).to_kind(tch::Kind::Float).contiguous().view([-1])).expect("float tensor")
}

/// Fails loudly on a NaN/inf learned reward: `what` names it ("gail reward").
pub(crate) fn check_rewards_finite(what: &str, rewards: &[f32]) -> Result<(), String> {
    match rewards.iter().position(|r| !r.is_finite()) {
        Some(i) => Err(format!("{what} diverged at step {i} ({})", rewards[i])),
        None => Ok(()),
    }
}

/// Fails loudly on NaN/inf instead of training on: `what` names the loss.
pub(crate) fn check_finite(what: &str, value: f64) -> Result<f64, String> {
    if value.is_finite() { Ok(value) } else { Err(format!("{what} diverged (value {value})")) }
}
