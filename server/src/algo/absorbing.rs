//! Absorbing states (Kostrikov et al. 2019, section 4.2), for the
//! off-policy imitation objectives whose rewards would otherwise be biased
//! by how episodes end: DAC (dac.rs) and SQIL (sqil.rs). The on-policy
//! reward learners GCL (gcl.rs) and AIRL (airl.rs, `[airl] absorbing`) use
//! [`absorbing_steps`]: their policies' returns have no bootstrap to carry
//! s_a's worth, so a terminal step's reward adds it, γ / (1 - γ) r(s_a).
//!
//! With the usual terminal cut (y = r, no bootstrap, on a terminal step),
//! an episode's end is worth exactly 0 whatever the demonstrations did
//! there. A method that pays a positive reward per step (SQIL's label 1,
//! `-log(1 - D)`) then pays the policy to put off any end, the goal
//! included; one that pays a negative one pays it to end early. Instead,
//! a terminal step leads to the absorbing state s_a, which leads to itself
//! for ever: both are ordinary transitions (they bootstrap, no row is
//! terminal), so the critics learn s_a's worth from the rewards its rows
//! get, like any other state's. s_a is the all-zero observation with a
//! last input, the absorbing flag, set to 1 (real states: 0); the critics
//! take the flag, the actor does not (it never acts in s_a: s_a's rows are
//! left out of its step, [`SacBatch::policy_rows`]).
//!
//! [`absorbing_rows`] builds them from sampled transitions: each terminal
//! one's next state becomes s_a, and one s_a -> s_a row (zero action) is
//! added per terminal row, as the paper adds one per terminated episode to
//! its buffer.

use rand::Rng;
use tch::Tensor;

use super::batch::Batch;
use super::sac::SacBatch;
use crate::replay::Transitions;

/// Transitions with the absorbing state: observations carry the flag as a
/// last column, no row is terminal.
#[derive(Debug, PartialEq)]
pub(crate) struct AbsorbingRows {
    /// `n x (obs_dim + 1)`.
    pub(crate) obs: Vec<f32>,
    pub(crate) actions: Vec<f32>,
    /// `n x (obs_dim + 1)`.
    pub(crate) next_obs: Vec<f32>,
    /// The rows of real states, in order (the actor's step and the
    /// normalizer see only these).
    pub(crate) real: Vec<i64>,
}

impl AbsorbingRows {
    /// `other`'s rows after these (its real rows renumbered after them);
    /// `action_dim` is the flat width of an action.
    pub(crate) fn append(&mut self, other: AbsorbingRows, action_dim: usize) {
        let offset = (self.actions.len() / action_dim.max(1)) as i64;
        self.obs.extend(other.obs);
        self.actions.extend(other.actions);
        self.next_obs.extend(other.next_obs);
        self.real.extend(other.real.into_iter().map(|i| i + offset));
    }

    /// How many rows there are.
    pub(crate) fn len(&self, action_dim: usize) -> usize {
        self.actions.len() / action_dim.max(1)
    }
}

/// Absorbing steps to add to `k` steps sampled from `data`, for an
/// on-policy reward learner (GCL, AIRL) that scores s_a beside the steps:
/// as many as `data`'s episodes terminate per step, k x rate, rounded at
/// random (up with the probability of its fraction) so that the count is
/// right on average. Rounded to the nearest, a side whose k x rate is 0.4
/// never showed s_a and one at 0.6 always did: on the lander, demos that
/// end every 370 steps against a policy that ends every 700 made s_a look
/// like the demos' alone, and the learned value of ending came out
/// strongly positive (docs/RESULTS.md, "Reward transfer").
pub(crate) fn absorbing_steps(data: &Batch, k: usize, rng: &mut impl Rng) -> i64 {
    let terminated = data.spans.iter().filter(|s| s.terminated).count();
    let expected = k as f64 * terminated as f64 / data.len().max(1) as f64;
    let (whole, fraction) = (expected.floor(), expected - expected.floor());
    // No draw without a fraction: where nothing terminates, the learner's
    // other draws stay as they were.
    whole as i64 + i64::from(fraction > 0.0 && rng.random::<f64>() < fraction)
}

/// `t`'s rows with the flag 0 (a terminal row's next state s_a), then one
/// s_a -> s_a row, action zero, per terminal row.
pub(crate) fn absorbing_rows(t: &Transitions, obs_dim: usize, action_dim: usize) -> AbsorbingRows {
    let n = t.terminals.len();
    let mut absorbing = vec![0f32; obs_dim + 1];
    absorbing[obs_dim] = 1.0;
    let mut rows = AbsorbingRows { obs: Vec::new(), actions: t.actions.clone(), next_obs: Vec::new(), real: (0..n as i64).collect() };
    for i in 0..n {
        rows.obs.extend_from_slice(&t.obs[i * obs_dim..(i + 1) * obs_dim]);
        rows.obs.push(0.0);
        if t.terminals[i] > 0.5 {
            rows.next_obs.extend_from_slice(&absorbing);
        } else {
            rows.next_obs.extend_from_slice(&t.next_obs[i * obs_dim..(i + 1) * obs_dim]);
            rows.next_obs.push(0.0);
        }
    }
    for _ in t.terminals.iter().filter(|d| **d > 0.5) {
        rows.obs.extend_from_slice(&absorbing);
        rows.next_obs.extend_from_slice(&absorbing);
        rows.actions.extend(std::iter::repeat_n(0.0, action_dim));
    }
    rows
}

/// `rows` (as [`absorbing_rows`] made them) with each s_a -> s_a row
/// repeated for every action of a discrete space of `n` (1, 2, ... after
/// the row's 0). The critics' target in s_a, V(s_a) = Σ_a π(a|s_a) Q(s_a,
/// a) - α log π, weighs every action's Q by a policy that is never trained
/// there; with action 0's rows alone the other actions' Q in s_a are
/// whatever the network extrapolates, and V(s_a) drifts with them.
pub(crate) fn loop_every_action(mut rows: AbsorbingRows, n: usize, obs_dim: usize) -> AbsorbingRows {
    let loops = rows.len(1) - rows.real.len();
    let mut absorbing = vec![0f32; obs_dim + 1];
    absorbing[obs_dim] = 1.0;
    for _ in 0..loops {
        for action in 1..n {
            rows.obs.extend_from_slice(&absorbing);
            rows.next_obs.extend_from_slice(&absorbing);
            rows.actions.push(action as f32);
        }
    }
    rows
}

/// [`AbsorbingRows`] as tensors.
pub(crate) struct FlaggedRows {
    /// `[n, obs_dim + 1]`.
    pub(crate) obs: Tensor,
    /// `[n, action_dim]`.
    pub(crate) actions: Tensor,
    /// `[n, obs_dim + 1]`.
    pub(crate) next_obs: Tensor,
    /// `[k]`: the indices of the real rows.
    pub(crate) real: Tensor,
}

impl FlaggedRows {
    /// The rows as tensors on `device`.
    pub(crate) fn of(rows: &AbsorbingRows, action_dim: usize, device: tch::Device) -> Self {
        let n = rows.len(action_dim) as i64;
        Self {
            obs: Tensor::from_slice(&rows.obs).view([n, -1]).to_device(device),
            actions: Tensor::from_slice(&rows.actions).view([n, action_dim as i64]).to_device(device),
            next_obs: Tensor::from_slice(&rows.next_obs).view([n, -1]).to_device(device),
            real: Tensor::from_slice(&rows.real).to_device(device),
        }
    }

    /// SAC's minibatch of these rows with `rewards` (`[n]`, moved to the
    /// rows' device): no row is terminal (an episode's end leads to s_a),
    /// and the actor steps on the real rows only.
    pub(crate) fn into_batch(self, rewards: Tensor) -> SacBatch {
        let rewards = rewards.to_device(self.obs.device());
        SacBatch {
            terminals: rewards.zeros_like(),
            rewards,
            obs: self.obs,
            actions: self.actions,
            next_obs: self.next_obs,
            policy_rows: Some(self.real),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn absorbing_steps_follow_how_often_episodes_terminate_on_average() {
        // 30 steps in three segments, two of them ending by termination:
        // 2 absorbing steps per 30, so 64 sampled steps bring 4.27 on
        // average (4 or 5), and 6 bring 0.4 (0 or 1), not always 0.
        use rand::SeedableRng;
        let segment = |len: usize, terminated: bool| irl_core::trajectory::Segment {
            observations: vec![0.0; len],
            actions: vec![0.0; len],
            log_probs: vec![0.0; len],
            env_rewards: vec![0.0; len],
            final_observation: vec![0.0],
            terminated,
            ..Default::default()
        };
        let space = irl_core::Space::Discrete { n: 2 };
        let segments = [segment(10, true), segment(15, false), segment(5, true)];
        let batch = Batch::from_segments(&segments, 1, &space, tch::Device::Cpu);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
        let mean = |k: usize, rng: &mut rand_pcg::Pcg64| {
            let counts: Vec<i64> = (0..20_000).map(|_| absorbing_steps(&batch, k, rng)).collect();
            assert!(counts.iter().all(|c| (k as f64 * 2.0 / 30.0).floor() as i64 <= *c && *c <= (k as f64 * 2.0 / 30.0).ceil() as i64));
            counts.iter().sum::<i64>() as f64 / counts.len() as f64
        };
        assert!((mean(64, &mut rng) - 64.0 * 2.0 / 30.0).abs() < 0.01);
        assert!((mean(6, &mut rng) - 0.4).abs() < 0.01);
        assert_eq!(absorbing_steps(&batch, 15, &mut rng), 1, "15 x 2/30 is whole");
        let unterminated = Batch::from_segments(&segments[1..2], 1, &space, tch::Device::Cpu);
        assert_eq!(absorbing_steps(&unterminated, 64, &mut rng), 0);
    }

    #[test]
    fn a_terminal_step_leads_to_the_absorbing_state_which_leads_to_itself() {
        // Two rows of a 2-d observation, 1-d action; the second is terminal.
        let t = Transitions {
            obs: vec![1.0, 2.0, 3.0, 4.0],
            actions: vec![0.5, -0.5],
            env_rewards: vec![0.0, 0.0],
            next_obs: vec![3.0, 4.0, 9.0, 9.0],
            terminals: vec![0.0, 1.0],
            policy_versions: vec![1, 1],
        };
        let rows = absorbing_rows(&t, 2, 1);
        let want = AbsorbingRows {
            // The real rows flagged 0, then s_a = (0, 0, flag 1).
            obs: vec![1.0, 2.0, 0.0, 3.0, 4.0, 0.0, 0.0, 0.0, 1.0],
            // s_a's action is zero.
            actions: vec![0.5, -0.5, 0.0],
            // The terminal step's next state is s_a (its own 9, 9 is dropped),
            // and s_a leads to s_a.
            next_obs: vec![3.0, 4.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0],
            real: vec![0, 1],
        };
        assert_eq!(rows, want);
        // Without a terminal row nothing is added.
        let cut = Transitions { terminals: vec![0.0, 0.0], ..t };
        assert_eq!(absorbing_rows(&cut, 2, 1).obs.len(), 6);
    }

    #[test]
    fn with_discrete_actions_the_absorbing_state_loops_under_every_action() {
        let t = Transitions {
            obs: vec![1.0, 2.0],
            actions: vec![1.0, 2.0],
            env_rewards: vec![0.0, 0.0],
            next_obs: vec![3.0, 4.0],
            terminals: vec![1.0, 0.0],
            policy_versions: vec![0, 0],
        };
        // Three actions: s_a -> s_a under 0 (absorbing_rows'), then 1 and 2.
        let rows = loop_every_action(absorbing_rows(&t, 1, 1), 3, 1);
        assert_eq!(rows.obs, vec![1.0, 0.0, 2.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0]);
        assert_eq!(rows.actions, vec![1.0, 2.0, 0.0, 1.0, 2.0]);
        assert_eq!(rows.next_obs, vec![0.0, 1.0, 4.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0]);
        assert_eq!(rows.real, vec![0, 1]);
        // No terminal row, no loop to repeat.
        let cut = Transitions { terminals: vec![0.0, 0.0], ..t };
        assert_eq!(loop_every_action(absorbing_rows(&cut, 1, 1), 3, 1).actions, vec![1.0, 2.0]);
    }

    #[test]
    fn appended_rows_keep_their_order_and_their_real_rows_are_renumbered() {
        let t = |obs: f32, terminal: f32| Transitions {
            obs: vec![obs],
            actions: vec![obs],
            env_rewards: vec![0.0],
            next_obs: vec![obs + 1.0],
            terminals: vec![terminal],
            policy_versions: vec![0],
        };
        // Two rows (a terminal one and its s_a loop), then one.
        let mut rows = absorbing_rows(&t(1.0, 1.0), 1, 1);
        rows.append(absorbing_rows(&t(5.0, 0.0), 1, 1), 1);
        assert_eq!(rows.obs, vec![1.0, 0.0, 0.0, 1.0, 5.0, 0.0]);
        assert_eq!(rows.actions, vec![1.0, 0.0, 5.0]);
        assert_eq!(rows.next_obs, vec![0.0, 1.0, 0.0, 1.0, 6.0, 0.0]);
        assert_eq!(rows.real, vec![0, 2]);
        assert_eq!(rows.len(1), 3);
    }
}
