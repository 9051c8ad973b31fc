//! One iteration's experience as tensors: the segments workers sent, laid
//! out row by row in segment order, with where each segment sits, for the
//! reward learners and policy optimizers to read.

use irl_core::{Segment, Space};
use tch::{Device, Tensor};

/// Where one segment sits in a [`Batch`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct SegmentSpan {
    pub(crate) start: usize,
    pub(crate) len: usize,
    /// The episode ended in a terminal state: nothing to bootstrap.
    pub(crate) terminated: bool,
    /// The segment is a whole episode, from reset to its end.
    pub(crate) complete: bool,
}

/// One iteration's experience as tensors, in segment order.
pub(crate) struct Batch {
    pub(crate) obs: Tensor,
    /// Flat actions `[n, flat_dim]` (the index, for discrete spaces).
    pub(crate) actions: Tensor,
    pub(crate) old_log_probs: Tensor,
    /// The observation after the last step of each segment, `[segments, obs_dim]`.
    pub(crate) final_obs: Tensor,
    /// s' of every step, `[n, obs_dim]`: the next step's observation, or the
    /// segment's final observation after its last step.
    pub(crate) next_obs: Tensor,
    /// 1 where the step ended the episode in a terminal state (s' absorbing).
    pub(crate) dones: Tensor,
    pub(crate) env_rewards: Vec<f32>,
    pub(crate) spans: Vec<SegmentSpan>,
}

impl Batch {
    pub(crate) fn from_segments(segments: &[Segment], obs_dim: usize, action_space: &Space, device: Device) -> Self {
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
    pub(crate) fn from_rows(obs: &[f32], actions: &[f32], obs_dim: usize, action_space: &Space, device: Device) -> Self {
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

    pub(crate) fn len(&self) -> usize {
        self.env_rewards.len()
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.env_rewards.is_empty()
    }
}

/// Tensor to Vec<f32>, for the per-segment loops that are clearer on the CPU.
pub(crate) fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.to_device(Device::Cpu).to_kind(tch::Kind::Float).contiguous().view([-1])).expect("float tensor")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn next_observations_and_terminal_flags_follow_the_segments() {
        // Two one-dimensional segments: a terminated 2-step episode and a cut 1-step piece.
        let a = Segment {
            observations: vec![0.0, 1.0],
            actions: vec![0.0, 1.0],
            log_probs: vec![0.0; 2],
            env_rewards: vec![1.0; 2],
            final_observation: vec![2.0],
            terminated: true,
            ..Default::default()
        };
        let b = Segment {
            observations: vec![5.0],
            actions: vec![1.0],
            log_probs: vec![0.0],
            env_rewards: vec![1.0],
            final_observation: vec![6.0],
            ..Default::default()
        };
        let batch = Batch::from_segments(&[a, b], 1, &Space::Discrete { n: 2 }, Device::Cpu);
        assert_eq!(to_vec(&batch.next_obs), vec![1.0, 2.0, 6.0]);
        assert_eq!(to_vec(&batch.dones), vec![0.0, 1.0, 0.0]);
        assert_eq!(to_vec(&batch.final_obs), vec![2.0, 6.0]);
        assert_eq!(batch.spans[1], SegmentSpan { start: 2, len: 1, terminated: false, complete: false });
    }
}
