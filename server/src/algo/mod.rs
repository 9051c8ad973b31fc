//! The learning algorithms. Each one is one file, readable top to bottom,
//! with its hyperparameters in one documented serde struct:
//!
//! - [`ppo`]: the policy optimizer (clipped surrogate, GAE, value baseline).
//! - [`gail`]: the adversarial imitation reward (discriminator, -log(1-D)).
//!
//! They work on a [`Batch`]: the segments of one iteration's rollouts laid
//! out as tensors.

pub mod gail;
pub mod ppo;

use irl_core::{Segment, Space};
use tch::{Device, Tensor};

/// Where one segment sits in a [`Batch`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SegmentSpan {
    pub start: usize,
    pub len: usize,
    /// The episode ended in a terminal state: nothing to bootstrap.
    pub terminated: bool,
}

/// One iteration's experience as tensors, in segment order.
pub struct Batch {
    pub obs: Tensor,
    /// Flat actions `[n, flat_dim]` (the index, for discrete spaces).
    pub actions: Tensor,
    pub old_log_probs: Tensor,
    /// The observation after the last step of each segment, `[segments, obs_dim]`.
    pub final_obs: Tensor,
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
        let mut spans = Vec::with_capacity(segments.len());
        for s in segments {
            spans.push(SegmentSpan { start: log_probs.len(), len: s.len(), terminated: s.terminated });
            obs.extend_from_slice(&s.observations);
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
            env_rewards,
            spans,
        }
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

/// Fails loudly on NaN/inf instead of training on: `what` names the loss.
pub(crate) fn check_finite(what: &str, value: f64) -> Result<f64, String> {
    if value.is_finite() { Ok(value) } else { Err(format!("{what} diverged (value {value})")) }
}
