//! Segments of experience, as workers send them and demo files store them.

use crate::space::Space;

/// The mean of each per-episode metric over the episodes that report it.
pub fn mean_episode_metrics<'a>(segments: impl IntoIterator<Item = &'a Segment>) -> std::collections::BTreeMap<String, f64> {
    mean_metrics(segments.into_iter().map(|s| s.episode_metrics.as_slice()))
}

/// The mean of each named metric over the lists that hold it.
pub fn mean_metrics<'a, N: AsRef<str> + 'a>(lists: impl IntoIterator<Item = &'a [(N, f64)]>) -> std::collections::BTreeMap<String, f64> {
    let mut sums: std::collections::BTreeMap<String, (f64, usize)> = Default::default();
    for list in lists {
        for (name, value) in list {
            let entry = sums.entry(name.as_ref().to_string()).or_default();
            entry.0 += value;
            entry.1 += 1;
        }
    }
    sums.into_iter().map(|(name, (sum, count))| (name, sum / count as f64)).collect()
}

/// A contiguous piece of one environment's experience: a whole episode, or
/// the part of one that fell inside a rollout task.
///
/// Actions are stored flat as f32: the index for discrete spaces (exact for
/// any realistic number of actions), the vector for boxes. Networks never see
/// the raw index: they one-hot encode it (see `nets::encode_actions`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Segment {
    /// Which of the rollout's environments this came from (0-based, below
    /// the task's number of environments); 0 in demo files.
    pub env_index: u32,
    /// `len * obs_dim`: the observation each action was taken in.
    pub observations: Vec<f32>,
    /// `len * action_flat_dim`.
    pub actions: Vec<f32>,
    /// log pi(a_t | s_t) under the behaviour policy, recorded at sampling time.
    pub log_probs: Vec<f32>,
    /// The environment's own reward; kept for evaluation, never for IRL.
    pub env_rewards: Vec<f32>,
    /// The observation after the last action.
    pub final_observation: Vec<f32>,
    /// The last step reached a terminal state (gymnasium's `terminated`):
    /// do not bootstrap from `final_observation`.
    pub terminated: bool,
    /// The last step was cut by a time limit (gymnasium's `truncated`):
    /// bootstrap from `final_observation`; may be set with `terminated`. A
    /// segment a step budget cut mid-episode has neither flag.
    pub truncated: bool,
    /// The segment begins at a reset.
    pub starts_episode: bool,
    /// The environment's per-episode measurements (`Env::episode_metrics`),
    /// on the segment that ends an episode.
    pub episode_metrics: Vec<(String, f64)>,
}

impl Segment {
    /// Appends one step: the observation the action was taken in, the
    /// action, its log-probability and the environment's reward.
    pub fn push_step(&mut self, obs: &[f32], action: &[f32], log_prob: f32, reward: f64) {
        self.observations.extend_from_slice(obs);
        self.actions.extend_from_slice(action);
        self.log_probs.push(log_prob);
        self.env_rewards.push(reward as f32);
    }

    /// Closes the episode `env` has just ended with `outcome`: its final
    /// observation, how it ended, and the environment's episode metrics.
    pub fn end_episode(&mut self, final_obs: &[f32], outcome: &crate::env::StepOutcome, env: &dyn crate::env::Env) {
        self.final_observation = final_obs.to_vec();
        self.terminated = outcome.terminated;
        self.truncated = outcome.truncated;
        self.episode_metrics = env.episode_metrics().into_iter().map(|(k, v)| (k.to_string(), v)).collect();
    }

    /// Steps in the segment.
    pub fn len(&self) -> usize {
        self.log_probs.len()
    }

    /// Whether the segment has no steps.
    pub fn is_empty(&self) -> bool {
        self.log_probs.is_empty()
    }

    /// A whole episode: starts at a reset and ends terminated or truncated.
    pub fn is_complete_episode(&self) -> bool {
        self.starts_episode && (self.terminated || self.truncated)
    }

    /// The undiscounted sum of the environment's rewards over the segment.
    pub fn env_return(&self) -> f64 {
        self.env_rewards.iter().map(|r| *r as f64).sum()
    }

    /// `len * obs_dim`: the observation after each action.
    pub fn next_observations(&self, obs_dim: usize) -> Vec<f32> {
        let mut next = Vec::with_capacity(self.observations.len());
        if self.observations.len() > obs_dim {
            next.extend_from_slice(&self.observations[obs_dim..]);
        }
        next.extend_from_slice(&self.final_observation);
        next
    }

    /// Checks every array's length and that all numbers are finite. Used on
    /// everything that arrives from outside (workers, demo files).
    pub fn validate(&self, obs_dim: usize, action_space: &Space) -> Result<(), InvalidSegment> {
        let n = self.len();
        let act_dim = action_space.flat_dim();
        let checks = [
            ("observations", self.observations.len(), n * obs_dim),
            ("actions", self.actions.len(), n * act_dim),
            ("env_rewards", self.env_rewards.len(), n),
            ("final_observation", self.final_observation.len(), obs_dim),
        ];
        for (name, got, want) in checks {
            if got != want {
                return Err(InvalidSegment(format!(
                    "{name} has {got} numbers, expected {want} ({n} steps, obs_dim {obs_dim}, action dim {act_dim})"
                )));
            }
        }
        if n == 0 {
            return Err(InvalidSegment("segment has no steps".into()));
        }
        if let Some((name, value)) = self.episode_metrics.iter().find(|(_, v)| !v.is_finite()) {
            return Err(InvalidSegment(format!("episode_metrics[{name}] is {value}")));
        }
        let arrays: [(&str, &[f32]); 5] = [
            ("observations", &self.observations),
            ("actions", &self.actions),
            ("log_probs", &self.log_probs),
            ("env_rewards", &self.env_rewards),
            ("final_observation", &self.final_observation),
        ];
        for (name, values) in arrays {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(InvalidSegment(format!("{name}[{i}] is {} (not finite)", values[i])));
            }
        }
        for t in 0..n {
            action_space
                .check_action(&self.actions[t * act_dim..(t + 1) * act_dim])
                .map_err(|e| InvalidSegment(format!("actions[{t}]: {e}")))?;
        }
        Ok(())
    }
}

/// A segment whose arrays do not fit its spaces, or hold non-finite numbers.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct InvalidSegment(pub String);

#[cfg(test)]
mod tests {
    use super::*;

    fn segment() -> Segment {
        Segment {
            env_index: 0,
            observations: vec![0.0, 1.0, 2.0, 3.0],
            actions: vec![1.0, 0.0],
            log_probs: vec![-0.5, -0.7],
            env_rewards: vec![1.0, 1.0],
            final_observation: vec![4.0, 5.0],
            terminated: true,
            truncated: false,
            starts_episode: true,
            episode_metrics: vec![("success".into(), 1.0)],
        }
    }

    #[test]
    fn metric_means_skip_episodes_without_them() {
        let mut other = segment();
        other.episode_metrics = vec![("success".into(), 0.0), ("touchdown_error".into(), 1.5)];
        let means = mean_episode_metrics(&[segment(), other, Segment::default()]);
        assert_eq!(means.get("success"), Some(&0.5));
        assert_eq!(means.get("touchdown_error"), Some(&1.5));
    }

    #[test]
    fn next_observations_shift_by_one_step() {
        assert_eq!(segment().next_observations(2), vec![2.0, 3.0, 4.0, 5.0]);
        assert_eq!(segment().env_return(), 2.0);
    }

    #[test]
    fn validation_names_the_bad_array() {
        let space = Space::Discrete { n: 2 };
        assert!(segment().validate(2, &space).is_ok());
        let mut s = segment();
        s.observations.pop();
        assert!(s.validate(2, &space).unwrap_err().0.contains("observations"));
        let mut s = segment();
        s.actions[1] = 3.0;
        assert!(s.validate(2, &space).unwrap_err().0.contains("actions[1]"));
        let mut s = segment();
        s.env_rewards[0] = f32::NAN;
        assert!(s.validate(2, &space).unwrap_err().0.contains("env_rewards[0]"));
        let mut s = segment();
        s.episode_metrics[0].1 = f64::INFINITY;
        assert!(s.validate(2, &space).unwrap_err().0.contains("episode_metrics[success]"));
    }
}
