//! One iteration's experience as tensors: the segments workers sent, laid
//! out row by row in segment order, with where each segment sits, for the
//! reward learners and policy optimizers to read.

use irl_core::{Segment, Space};
use tch::{Device, Kind, Tensor};

/// Numbers gathered before each copy into a tensor being filled (1 MB).
const GROUP: usize = 1 << 18;

/// A `[rows, width]` f32 tensor filled a group at a time. Its pages are
/// touched as they are filled (empty, not zeros).
struct Filling {
    tensor: Tensor,
    group: Vec<f32>,
    width: usize,
    at: i64,
}

impl Filling {
    fn new(rows: usize, width: usize) -> Self {
        let tensor = Tensor::empty([rows as i64, width as i64], (Kind::Float, Device::Cpu));
        Self { tensor, group: Vec::with_capacity(GROUP), width, at: 0 }
    }

    /// Copies the gathered group in once it is full (or `now`); true if it did.
    fn flush(&mut self, now: bool) -> bool {
        if self.group.is_empty() || (!now && self.group.len() < GROUP) {
            return false;
        }
        let n = (self.group.len() / self.width.max(1)) as i64;
        self.tensor.narrow(0, self.at, n).copy_(&Tensor::from_slice(&self.group).view([n, self.width as i64]));
        self.at += n;
        self.group.clear();
        true
    }

    fn done(mut self) -> Tensor {
        self.flush(true);
        self.tensor
    }
}

/// A `[rows, width]` tensor of what `fill(i, v)` appends for i in `0..count`.
fn column(rows: usize, width: usize, count: usize, mut fill: impl FnMut(usize, &mut Vec<f32>)) -> Tensor {
    let mut t = Filling::new(rows, width);
    for i in 0..count {
        fill(i, &mut t.group);
        t.flush(false);
    }
    t.done()
}

/// Groups copied between two trims of the heap while owned segments are
/// emptied (8 MB: what freed episodes may hold resident at most).
const TRIM_EVERY: usize = 8;

/// The segments a batch is made from, borrowed or to be emptied.
enum Columns<'a> {
    Borrowed(&'a [Segment]),
    Owned(&'a mut Vec<Segment>),
}

impl Columns<'_> {
    fn all(&self) -> &[Segment] {
        match self {
            Columns::Borrowed(s) => s,
            Columns::Owned(s) => s,
        }
    }

    /// The environment's rewards of every step; owned segments give theirs up.
    fn rewards(&mut self, n: usize) -> Vec<f32> {
        let mut rewards = Vec::with_capacity(n);
        match self {
            Columns::Borrowed(s) => s.iter().for_each(|s| rewards.extend_from_slice(&s.env_rewards)),
            Columns::Owned(s) => s.iter_mut().for_each(|s| rewards.append(&mut s.env_rewards)),
        }
        rewards
    }

    /// The column `field` of every segment, as a `[rows, width]` tensor;
    /// owned segments give theirs up as it is copied.
    fn column(&mut self, rows: usize, width: usize, field: Field) -> Tensor {
        self.columns(rows, width, field, false).0
    }

    /// [`Columns::column`], and with `next` the s' of every step besides
    /// (the next step's observation, or the segment's final one), both
    /// filled in one pass: owned segments' observations can then go as
    /// they are copied.
    fn columns(&mut self, rows: usize, width: usize, field: Field, next: bool) -> (Tensor, Option<Tensor>) {
        let (mut this, mut after) = (Filling::new(rows, width), next.then(|| Filling::new(rows, width)));
        let mut groups = 0;
        let count = self.all().len();
        for i in 0..count {
            let s = &self.all()[i];
            this.group.extend_from_slice(field.of(s));
            if let Some(after) = after.as_mut() {
                after.group.extend_from_slice(s.observations.get(width..).unwrap_or(&[]));
                after.group.extend_from_slice(&s.final_observation);
                after.flush(false);
            }
            if let Columns::Owned(segments) = self {
                field.free(&mut segments[i]);
            }
            groups += this.flush(false) as usize;
            if matches!(self, Columns::Owned(_)) && groups >= TRIM_EVERY {
                give_back_freed_memory();
                groups = 0;
            }
        }
        if matches!(self, Columns::Owned(_)) {
            give_back_freed_memory();
        }
        (this.done(), after.map(Filling::done))
    }
}

/// A per-step column of a segment that a batch copies whole.
#[derive(Clone, Copy)]
enum Field {
    Observations,
    Actions,
    LogProbs,
}

impl Field {
    fn of(self, s: &Segment) -> &[f32] {
        match self {
            Field::Observations => &s.observations,
            Field::Actions => &s.actions,
            Field::LogProbs => &s.log_probs,
        }
    }

    fn free(self, s: &mut Segment) {
        let v = match self {
            Field::Observations => &mut s.observations,
            Field::Actions => &mut s.actions,
            Field::LogProbs => &mut s.log_probs,
        };
        *v = Vec::new();
    }
}

/// Returns the heap's free pages to the system. glibc's malloc keeps memory
/// freed in the middle of its heaps (the demos' episodes, a few KB each)
/// resident until it is asked to trim; without this, demos a job has let go
/// of would still count in the server's RSS.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
pub(crate) fn give_back_freed_memory() {
    unsafe extern "C" {
        fn malloc_trim(pad: usize) -> i32;
    }
    // SAFETY: malloc_trim takes no pointer and only walks glibc's own
    // arenas, under their locks: it is safe from any thread at any time.
    unsafe {
        malloc_trim(0);
    }
}

/// Elsewhere the allocator returns what it returns.
#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
pub(crate) fn give_back_freed_memory() {}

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
    /// The segments' steps as tensors, each filled a group of segments at
    /// a time (no column is gathered whole first).
    pub(crate) fn from_segments(segments: &[Segment], obs_dim: usize, action_space: &Space, device: Device) -> Self {
        Self::build(&mut Columns::Borrowed(segments), obs_dim, action_space, device)
    }

    /// [`Batch::from_segments`] of segments it may empty: each segment's
    /// numbers are freed as they are copied into the tensors (and the heap
    /// trimmed after each column), so that a large expert batch made from
    /// the demos costs the tensors and little more, not the tensors and the
    /// episodes at once.
    pub(crate) fn from_owned_segments(mut segments: Vec<Segment>, obs_dim: usize, action_space: &Space, device: Device) -> Self {
        Self::build(&mut Columns::Owned(&mut segments), obs_dim, action_space, device)
    }

    fn build(segments: &mut Columns<'_>, obs_dim: usize, action_space: &Space, device: Device) -> Self {
        let act_dim = action_space.flat_dim();
        let all = segments.all();
        let n: usize = all.iter().map(Segment::len).sum();
        let mut spans = Vec::with_capacity(all.len());
        let mut start = 0;
        for s in all {
            spans.push(SegmentSpan { start, len: s.len(), terminated: s.terminated, complete: s.is_complete_episode() });
            start += s.len();
        }
        let count = all.len();
        let final_obs = column(count, obs_dim, count, |i, v| v.extend_from_slice(&all[i].final_observation));
        let dones =
            column(n, 1, count, |i, v| v.extend((0..all[i].len()).map(|t| (all[i].terminated && t + 1 == all[i].len()) as u8 as f32)));
        // Then the columns owned segments give up as they are copied (the
        // log-probabilities last: a segment's `len` counts them).
        let env_rewards = segments.rewards(n);
        let (obs, next_obs) = segments.columns(n, obs_dim, Field::Observations, true);
        let next_obs = next_obs.unwrap_or_else(|| Tensor::empty([0, obs_dim as i64], (Kind::Float, Device::Cpu)));
        let actions = segments.column(n, act_dim, Field::Actions);
        let old_log_probs = segments.column(n, 1, Field::LogProbs);
        let on = |t: Tensor| t.to_device(device);
        Self {
            obs: on(obs),
            actions: on(actions),
            old_log_probs: on(old_log_probs.view([-1])),
            final_obs: on(final_obs),
            next_obs: on(next_obs),
            dones: on(dones.view([-1])),
            env_rewards,
            spans,
        }
    }

    /// The first `segments` segments of this batch, then all of `extra`'s
    /// (the demos, then the interventions as they grow): this batch's rows
    /// are narrowed, not copied out, before the one concatenation.
    pub(crate) fn keep_then(&self, segments: usize, extra: &Batch) -> Self {
        let kept = &self.spans[..segments.min(self.spans.len())];
        let steps = kept.last().map_or(0, |s| s.start + s.len);
        let rows = |t: &Tensor, n: usize, more: &Tensor| Tensor::cat(&[t.narrow(0, 0, n as i64), more.shallow_clone()], 0);
        let mut spans = kept.to_vec();
        spans.extend(extra.spans.iter().map(|s| SegmentSpan { start: s.start + steps, ..*s }));
        let mut env_rewards = self.env_rewards[..steps].to_vec();
        env_rewards.extend_from_slice(&extra.env_rewards);
        Self {
            obs: rows(&self.obs, steps, &extra.obs),
            actions: rows(&self.actions, steps, &extra.actions),
            old_log_probs: rows(&self.old_log_probs, steps, &extra.old_log_probs),
            final_obs: rows(&self.final_obs, kept.len(), &extra.final_obs),
            next_obs: rows(&self.next_obs, steps, &extra.next_obs),
            dones: rows(&self.dones, steps, &extra.dones),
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

    fn segments(count: usize, len: usize) -> Vec<Segment> {
        (0..count)
            .map(|k| Segment {
                observations: (0..len * 2).map(|i| (k * 1000 + i) as f32).collect(),
                actions: (0..len).map(|i| ((k + i) % 2) as f32).collect(),
                log_probs: vec![-0.5; len],
                env_rewards: (0..len).map(|i| i as f32).collect(),
                final_observation: vec![-1.0, -(k as f32)],
                terminated: k % 2 == 0,
                ..Default::default()
            })
            .collect()
    }

    fn same(a: &Batch, b: &Batch) {
        for (x, y) in [(&a.obs, &b.obs), (&a.actions, &b.actions), (&a.old_log_probs, &b.old_log_probs)].into_iter().chain([
            (&a.final_obs, &b.final_obs),
            (&a.next_obs, &b.next_obs),
            (&a.dones, &b.dones),
        ]) {
            assert_eq!(x.size(), y.size());
            assert_eq!(to_vec(x), to_vec(y));
        }
        assert_eq!(a.env_rewards, b.env_rewards);
        assert_eq!(a.spans, b.spans);
    }

    #[test]
    fn a_batch_of_owned_segments_is_the_batch_of_borrowed_ones_across_groups() {
        // 300 segments of 1,000 steps of 2 numbers: columns span several groups.
        let space = Space::Discrete { n: 2 };
        let borrowed = Batch::from_segments(&segments(300, 1000), 2, &space, Device::Cpu);
        let owned = Batch::from_owned_segments(segments(300, 1000), 2, &space, Device::Cpu);
        same(&owned, &borrowed);
        assert_eq!(owned.obs.size(), vec![300_000, 2]);
        assert_eq!(owned.old_log_probs.size(), vec![300_000]);
    }

    #[test]
    fn keep_then_is_the_batch_of_the_kept_segments_and_the_others() {
        let space = Space::Discrete { n: 2 };
        let (demos, stretches) = (segments(3, 4), segments(2, 5));
        let joined = Batch::from_segments(&demos, 2, &space, Device::Cpu)
            .keep_then(3, &Batch::from_segments(&stretches, 2, &space, Device::Cpu))
            // Joined twice: the first stretches are replaced, not kept.
            .keep_then(3, &Batch::from_segments(&stretches, 2, &space, Device::Cpu));
        let all: Vec<Segment> = demos.into_iter().chain(stretches).collect();
        same(&joined, &Batch::from_segments(&all, 2, &space, Device::Cpu));
    }
}
