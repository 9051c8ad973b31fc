//! The replay of an off-policy job: the transitions its actors streamed,
//! kept in memory for sampling ([`ReplayBuffer`], a ring of the newest
//! `capacity`) and on disk so none is lost in a crash ([`wal`], its
//! write-ahead log).

mod rows;
pub(crate) mod wal;

use irl_core::trajectory::Segment;
use rand::Rng;
pub(crate) use rows::ObsLayout;
use rows::ObsRows;

/// One accepted segment as the replay keeps it: what a transition needs
/// (s, a, r, s', terminal) and where it came from.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct ReplaySegment {
    /// The sequence number of its first transition among all the job
    /// accepted (given by the log).
    pub(crate) seq: u64,
    /// The policy version that chose its actions.
    pub(crate) policy_version: u64,
    pub(crate) env_index: u32,
    pub(crate) obs_dim: u32,
    pub(crate) action_dim: u32,
    /// `len * obs_dim`: the observation each action was taken in.
    pub(crate) observations: Vec<f32>,
    /// The observation after the last action.
    pub(crate) final_observation: Vec<f32>,
    /// `len * action_dim` (discrete: the index as f32).
    pub(crate) actions: Vec<f32>,
    /// The environment's reward (for the true-reward jobs and evaluation).
    pub(crate) env_rewards: Vec<f32>,
    /// The last step ended the episode in a terminal state (no bootstrap).
    pub(crate) terminated: bool,
    /// The last step hit the time limit (bootstrap from its next state).
    pub(crate) truncated: bool,
}

/// Why a payload is not a segment.
#[derive(Debug, thiserror::Error, PartialEq)]
pub(crate) enum DecodeError {
    #[error("{0} bytes where the header says more")]
    Short(usize),
    #[error("sizes disagree: {0}")]
    Sizes(String),
}

const FIXED_BYTES: usize = 8 + 8 + 4 + 4 + 4 + 4 + 1;

impl ReplaySegment {
    pub(crate) fn from_segment(segment: &Segment, policy_version: u64, obs_dim: usize, action_dim: usize) -> Self {
        Self {
            seq: 0,
            policy_version,
            env_index: segment.env_index,
            obs_dim: obs_dim as u32,
            action_dim: action_dim as u32,
            observations: segment.observations.clone(),
            final_observation: segment.final_observation.clone(),
            actions: segment.actions.clone(),
            env_rewards: segment.env_rewards.clone(),
            terminated: segment.terminated,
            truncated: segment.truncated,
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.env_rewards.len()
    }

    /// Little-endian: seq u64, policy_version u64, env_index u32, obs_dim
    /// u32, action_dim u32, len u32, flags u8 (1 terminated, 2 truncated),
    /// then the observations and the final observation in `layout` (f32s,
    /// and a byte a pixel for uint8 frames), then the f32s of actions and
    /// rewards.
    pub(crate) fn encode(&self, layout: &ObsLayout) -> Vec<u8> {
        let observations = (self.len() + 1) * layout.bytes_per_observation();
        let mut out = Vec::with_capacity(FIXED_BYTES + observations + 4 * (self.actions.len() + self.env_rewards.len()));
        out.extend_from_slice(&self.seq.to_le_bytes());
        out.extend_from_slice(&self.policy_version.to_le_bytes());
        for n in [self.env_index, self.obs_dim, self.action_dim, self.len() as u32] {
            out.extend_from_slice(&n.to_le_bytes());
        }
        out.push(u8::from(self.terminated) | (u8::from(self.truncated) << 1));
        layout.encode_into(&self.observations, &mut out);
        layout.encode_into(&self.final_observation, &mut out);
        for values in [&self.actions, &self.env_rewards] {
            for v in values.iter() {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        out
    }

    /// The observation and action widths a payload's header gives, if it
    /// has a whole header.
    pub(crate) fn header_dims(bytes: &[u8]) -> Option<(u32, u32)> {
        let u32_at = |at: usize| Some(u32::from_le_bytes(bytes.get(at..at + 4)?.try_into().ok()?));
        Some((u32_at(20)?, u32_at(24)?))
    }

    /// Reads what [`Self::encode`] wrote in `layout`.
    pub(crate) fn decode(bytes: &[u8], layout: &ObsLayout) -> Result<Self, DecodeError> {
        if bytes.len() < FIXED_BYTES {
            return Err(DecodeError::Short(bytes.len()));
        }
        let u64_at = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"));
        let u32_at = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"));
        let (obs_dim, action_dim, len) = (u32_at(20), u32_at(24), u32_at(28) as usize);
        if obs_dim as usize != layout.obs_dim() {
            return Err(DecodeError::Sizes(format!("{obs_dim}-wide observations where the layout has {}", layout.obs_dim())));
        }
        let observation_bytes = (len + 1) * layout.bytes_per_observation();
        let expected = FIXED_BYTES + observation_bytes + 4 * (len * action_dim as usize + len);
        if bytes.len() != expected {
            return Err(DecodeError::Sizes(format!("{} bytes, {len} steps of {obs_dim} + {action_dim} need {expected}", bytes.len())));
        }
        let (observed, rest) = bytes[FIXED_BYTES..].split_at(observation_bytes);
        let mut observations = layout.decode(observed, len + 1);
        let final_observation = observations.split_off(len * obs_dim as usize);
        let mut floats = rest.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")));
        let mut take = |n: usize| floats.by_ref().take(n).collect::<Vec<f32>>();
        let flags = bytes[32];
        Ok(Self {
            seq: u64_at(0),
            policy_version: u64_at(8),
            env_index: u32_at(16),
            obs_dim,
            action_dim,
            observations,
            final_observation,
            actions: take(len * action_dim as usize),
            env_rewards: take(len),
            terminated: flags & 1 != 0,
            truncated: flags & 2 != 0,
        })
    }
}

/// The newest `capacity` transitions, flat, for uniform sampling.
pub(crate) struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    action_dim: usize,
    obs: ObsRows,
    next_obs: ObsRows,
    actions: Vec<f32>,
    env_rewards: Vec<f32>,
    /// 1.0 where s' is terminal (no bootstrap).
    terminals: Vec<f32>,
    policy_versions: Vec<u64>,
    /// Where the next transition goes.
    head: usize,
    len: usize,
    /// Sequence number of the next transition pushed.
    next_seq: u64,
}

/// Row indices of a sampled minibatch, with the rows themselves.
#[derive(Debug, Default, PartialEq)]
pub(crate) struct Transitions {
    pub(crate) obs: Vec<f32>,
    pub(crate) actions: Vec<f32>,
    pub(crate) env_rewards: Vec<f32>,
    pub(crate) next_obs: Vec<f32>,
    pub(crate) terminals: Vec<f32>,
    pub(crate) policy_versions: Vec<u64>,
}

impl Transitions {
    /// Appends `other`'s rows.
    pub(crate) fn extend(&mut self, other: Transitions) {
        self.obs.extend(other.obs);
        self.actions.extend(other.actions);
        self.env_rewards.extend(other.env_rewards);
        self.next_obs.extend(other.next_obs);
        self.terminals.extend(other.terminals);
        self.policy_versions.extend(other.policy_versions);
    }
}

impl ReplayBuffer {
    /// Room for `capacity` transitions of vector observations.
    #[cfg(test)]
    pub(crate) fn new(capacity: usize, obs_dim: usize, action_dim: usize) -> Self {
        Self::with_layout(capacity, &ObsLayout::floats(obs_dim), action_dim)
    }

    /// Room for `capacity` transitions of observations in `layout` (a
    /// frame's pixels a byte each).
    pub(crate) fn with_layout(capacity: usize, layout: &ObsLayout, action_dim: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            capacity,
            obs_dim: layout.obs_dim(),
            action_dim,
            obs: ObsRows::new(capacity, layout.clone()),
            next_obs: ObsRows::new(capacity, layout.clone()),
            actions: vec![0.0; capacity * action_dim],
            env_rewards: vec![0.0; capacity],
            terminals: vec![0.0; capacity],
            policy_versions: vec![0; capacity],
            head: 0,
            len: 0,
            next_seq: 0,
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.len
    }

    /// Sequence number of the oldest transition held (what the log must keep).
    pub(crate) fn oldest_seq(&self) -> u64 {
        self.next_seq - self.len as u64
    }

    /// Adds a segment's transitions, the oldest ones dropping out past capacity.
    pub(crate) fn push(&mut self, segment: &ReplaySegment) {
        let (o, a) = (self.obs_dim, self.action_dim);
        let n = segment.len();
        for t in 0..n {
            let row = self.head;
            self.obs.write(row, &segment.observations[t * o..(t + 1) * o]);
            let next = if t + 1 < n { &segment.observations[(t + 1) * o..(t + 2) * o] } else { &segment.final_observation[..] };
            self.next_obs.write(row, next);
            self.actions[row * a..(row + 1) * a].copy_from_slice(&segment.actions[t * a..(t + 1) * a]);
            self.env_rewards[row] = segment.env_rewards[t];
            self.terminals[row] = if t + 1 == n && segment.terminated { 1.0 } else { 0.0 };
            self.policy_versions[row] = segment.policy_version;
            self.head = (self.head + 1) % self.capacity;
            self.len = (self.len + 1).min(self.capacity);
        }
        self.next_seq = segment.seq + n as u64;
    }

    /// `batch` transitions drawn uniformly with replacement.
    pub(crate) fn sample(&self, rng: &mut impl Rng, batch: usize) -> Transitions {
        let rows: Vec<usize> = (0..batch).map(|_| rng.random_range(0..self.len.max(1))).collect();
        self.rows(&rows)
    }

    /// The transitions at these row indices (0..len).
    pub(crate) fn rows(&self, rows: &[usize]) -> Transitions {
        let a = self.action_dim;
        let mut out = Transitions::default();
        for &row in rows {
            self.obs.read_into(row, &mut out.obs);
            self.next_obs.read_into(row, &mut out.next_obs);
            out.actions.extend_from_slice(&self.actions[row * a..(row + 1) * a]);
            out.env_rewards.push(self.env_rewards[row]);
            out.terminals.push(self.terminals[row]);
            out.policy_versions.push(self.policy_versions[row]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_step(seq: u64, terminated: bool) -> ReplaySegment {
        ReplaySegment {
            seq,
            policy_version: 7,
            env_index: 0,
            obs_dim: 1,
            action_dim: 1,
            observations: vec![10.0 + seq as f32, 11.0 + seq as f32],
            final_observation: vec![12.0 + seq as f32],
            actions: vec![0.5, -0.5],
            env_rewards: vec![1.0, 2.0],
            terminated,
            truncated: !terminated,
        }
    }

    #[test]
    fn a_payload_round_trips_and_a_bad_one_is_refused() {
        let s = two_step(5, true);
        let layout = ObsLayout::floats(1);
        let bytes = s.encode(&layout);
        assert_eq!(bytes.len(), FIXED_BYTES + 4 * (2 + 1 + 2 + 2));
        assert_eq!(ReplaySegment::decode(&bytes, &layout).unwrap(), s);
        assert!(matches!(ReplaySegment::decode(&bytes[..bytes.len() - 4], &layout), Err(DecodeError::Sizes(_))));
        assert_eq!(ReplaySegment::decode(&bytes[..10], &layout), Err(DecodeError::Short(10)));
    }

    #[test]
    fn transitions_pair_each_state_with_the_next_and_only_a_terminal_end_is_terminal() {
        let mut buffer = ReplayBuffer::new(10, 1, 1);
        buffer.push(&two_step(0, true));
        buffer.push(&two_step(2, false));
        let t = buffer.rows(&[0, 1, 2, 3]);
        assert_eq!(t.obs, vec![10.0, 11.0, 12.0, 13.0]);
        assert_eq!(t.next_obs, vec![11.0, 12.0, 13.0, 14.0]);
        assert_eq!(t.terminals, vec![0.0, 1.0, 0.0, 0.0], "a truncated end bootstraps");
        assert_eq!(t.env_rewards, vec![1.0, 2.0, 1.0, 2.0]);
        assert_eq!(buffer.oldest_seq(), 0);
    }

    #[test]
    fn past_capacity_the_oldest_transitions_drop_out() {
        let mut buffer = ReplayBuffer::new(3, 1, 1);
        buffer.push(&two_step(0, false));
        buffer.push(&two_step(2, false));
        assert_eq!(buffer.len(), 3);
        assert_eq!(buffer.oldest_seq(), 1);
        // Rows 0..3 of the ring: the newest overwrote row 0.
        assert_eq!(buffer.rows(&[0, 1, 2]).obs, vec![13.0, 11.0, 12.0]);
    }
}
