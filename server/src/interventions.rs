//! A job's interventions: the stretches of live episodes a person flew
//! (JobService.Pilot), kept as demonstrations that join the job's expert
//! data from its next iteration on (docs/ALGORITHMS.md says how they are
//! weighted). On disk in the job's directory, rewritten atomically after
//! each stretch, so they survive a crash and a restart:
//!
//! - `interventions.safetensors`: a demo file (docs/DEMOS.md) of the
//!   stretches, each an "episode" (a stretch handed back mid-episode is
//!   neither terminated nor truncated);
//! - `interventions.json`: who flew each stretch, when, and from which
//!   episode.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use irl_core::demos::Demos;
use irl_core::{Segment, Space};
use serde::{Deserialize, Serialize};

/// Intervention steps a job keeps at most; more are refused.
pub(crate) const MAX_STEPS: usize = 1_000_000;

/// Who flew one stretch, and when.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Record {
    pub(crate) who: String,
    pub(crate) unix_ms: i64,
    pub(crate) steps: usize,
    /// The live episode's reset seed, and the step of it the stretch began at.
    pub(crate) episode_seed: u64,
    pub(crate) first_step: usize,
}

#[derive(Default)]
struct Stored {
    stretches: Vec<Segment>,
    records: Vec<Record>,
}

/// One job's interventions.
pub(crate) struct Interventions {
    dir: PathBuf,
    env_id: String,
    spaces: (Space, Space),
    stored: Mutex<Stored>,
    /// Stretches stored so far: the training loop joins them when it changes.
    count: AtomicU64,
}

#[derive(Debug, thiserror::Error)]
pub(crate) enum InterventionError {
    #[error("the job keeps at most {MAX_STEPS} intervention steps")]
    Full,
    #[error("cannot write {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    #[error("{0}: {1}")]
    Unreadable(PathBuf, String),
}

impl Interventions {
    /// The interventions stored in `dir`, if any.
    pub(crate) fn open(dir: &Path, env_id: &str, spaces: (Space, Space)) -> Result<Self, InterventionError> {
        let mut stored = Stored::default();
        let demos_path = dir.join("interventions.safetensors");
        if demos_path.exists() {
            let demos = Demos::load(&demos_path).map_err(|e| InterventionError::Unreadable(demos_path.clone(), e.to_string()))?;
            let records_path = dir.join("interventions.json");
            let text = std::fs::read_to_string(&records_path).unwrap_or_else(|_| "[]".into());
            stored.records = serde_json::from_str(&text).map_err(|e| InterventionError::Unreadable(records_path, e.to_string()))?;
            stored.stretches = demos.episodes;
        }
        let count = AtomicU64::new(stored.stretches.len() as u64);
        Ok(Self { dir: dir.to_path_buf(), env_id: env_id.to_string(), spaces, stored: Mutex::new(stored), count })
    }

    /// Stretches stored so far.
    pub(crate) fn count(&self) -> u64 {
        self.count.load(Ordering::SeqCst)
    }

    /// Every stored stretch.
    pub(crate) fn stretches(&self) -> Vec<Segment> {
        self.stored.lock().unwrap_or_else(|p| p.into_inner()).stretches.clone()
    }

    pub(crate) fn steps(&self) -> usize {
        self.stored.lock().unwrap_or_else(|p| p.into_inner()).stretches.iter().map(Segment::len).sum()
    }

    /// Keeps `stretch`, flown as `record` says, on disk before it counts.
    pub(crate) fn add(&self, stretch: Segment, record: Record) -> Result<usize, InterventionError> {
        let mut stored = self.stored.lock().unwrap_or_else(|p| p.into_inner());
        let steps: usize = stored.stretches.iter().map(Segment::len).sum::<usize>() + stretch.len();
        if steps > MAX_STEPS {
            return Err(InterventionError::Full);
        }
        stored.stretches.push(stretch);
        stored.records.push(record);
        if let Err(e) = self.write(&stored) {
            stored.stretches.pop();
            stored.records.pop();
            return Err(e);
        }
        self.count.store(stored.stretches.len() as u64, Ordering::SeqCst);
        Ok(steps)
    }

    fn write(&self, stored: &Stored) -> Result<(), InterventionError> {
        let demos = Demos {
            env_id: self.env_id.clone(),
            observation_space: self.spaces.0.clone(),
            action_space: self.spaces.1.clone(),
            episodes: stored.stretches.clone(),
        };
        let demos_path = self.dir.join("interventions.safetensors");
        let bytes = demos.to_bytes().map_err(|e| InterventionError::Unreadable(demos_path.clone(), e.to_string()))?;
        let records = serde_json::to_vec_pretty(&stored.records).expect("records serialize");
        // The records first: a crash between the two leaves records of a
        // stretch not yet stored, which `open` ignores past the demos' count.
        for (name, data) in [("interventions.json", &records), ("interventions.safetensors", &bytes)] {
            let path = self.dir.join(name);
            irl_core::write_atomically(&path, data).map_err(|source| InterventionError::Write { path, source })?;
        }
        Ok(())
    }
}

/// The stretches of `episode` the person flew (`human[k]`: step k was
/// theirs), each a segment of its own: the last one ends as the episode
/// did, the others are cut where the person gave the controls back.
pub(crate) fn stretches_of(episode: &Segment, human: &[bool], obs_dim: usize, act_dim: usize) -> Vec<(usize, Segment)> {
    let len = episode.len();
    let mut out = Vec::new();
    let mut k = 0;
    while k < len {
        if !human.get(k).copied().unwrap_or(false) {
            k += 1;
            continue;
        }
        let start = k;
        while k < len && human.get(k).copied().unwrap_or(false) {
            k += 1;
        }
        let ends_episode = k == len;
        let final_observation = match ends_episode {
            true => episode.final_observation.clone(),
            false => episode.observations[k * obs_dim..(k + 1) * obs_dim].to_vec(),
        };
        let stretch = Segment {
            env_index: 0,
            observations: episode.observations[start * obs_dim..k * obs_dim].to_vec(),
            actions: episode.actions[start * act_dim..k * act_dim].to_vec(),
            log_probs: vec![0.0; k - start],
            env_rewards: episode.env_rewards[start..k].to_vec(),
            final_observation,
            terminated: ends_episode && episode.terminated,
            truncated: ends_episode && episode.truncated,
            starts_episode: start == 0 && episode.starts_episode,
            episode_metrics: if ends_episode { episode.episode_metrics.clone() } else { vec![] },
        };
        out.push((start, stretch));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(len: usize) -> Segment {
        Segment {
            env_index: 0,
            observations: (0..len * 2).map(|v| v as f32).collect(),
            actions: (0..len).map(|v| v as f32 * 10.0).collect(),
            log_probs: vec![-1.0; len],
            env_rewards: vec![1.0; len],
            final_observation: vec![100.0, 101.0],
            terminated: true,
            truncated: false,
            starts_episode: true,
            episode_metrics: vec![("success".into(), 1.0)],
        }
    }

    #[test]
    fn the_flown_stretches_are_cut_where_control_went_back_and_the_last_ends_as_the_episode() {
        let human = [false, true, true, false, false, true];
        let stretches = stretches_of(&episode(6), &human, 2, 1);
        assert_eq!(stretches.len(), 2);
        let (start, first) = &stretches[0];
        assert_eq!((*start, first.actions.as_slice(), first.observations.as_slice()), (1, &[10.0, 20.0][..], &[2.0, 3.0, 4.0, 5.0][..]));
        // Cut where the policy took over again: the next step's observation.
        assert_eq!((first.final_observation.as_slice(), first.terminated, first.starts_episode), (&[6.0, 7.0][..], false, false));
        assert!(first.episode_metrics.is_empty());
        let (start, last) = &stretches[1];
        assert_eq!((*start, last.actions.as_slice(), last.final_observation.as_slice()), (5, &[50.0][..], &[100.0, 101.0][..]));
        assert!(last.terminated && last.episode_metrics == vec![("success".to_string(), 1.0)]);
        assert_eq!(last.log_probs, vec![0.0]);
        // A human flag past the episode (a frame of a longer one) is ignored.
        assert_eq!(stretches_of(&episode(2), &[true, true, true], 2, 1).len(), 1);
        assert!(stretches_of(&episode(3), &[], 2, 1).is_empty());
    }

    #[test]
    fn interventions_are_kept_on_disk_and_read_back_with_who_flew_them() {
        let dir = std::env::temp_dir().join(format!("irl-interventions-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let spaces = (Space::vector(vec![-1e3; 2], vec![1e3; 2]), Space::vector(vec![-100.0], vec![100.0]));
        let stored = Interventions::open(&dir, "test", spaces.clone()).unwrap();
        assert_eq!((stored.count(), stored.steps()), (0, 0));
        let (_, stretch) = stretches_of(&episode(4), &[true, true, false, false], 2, 1).remove(0);
        let record = Record { who: "pilot".into(), unix_ms: 5, steps: 2, episode_seed: 7, first_step: 0 };
        assert_eq!(stored.add(stretch.clone(), record.clone()).unwrap(), 2);
        let again = Interventions::open(&dir, "test", spaces).unwrap();
        assert_eq!((again.count(), again.steps()), (1, 2));
        assert_eq!(again.stretches()[0].actions, stretch.actions);
        let records: Vec<Record> = serde_json::from_str(&std::fs::read_to_string(dir.join("interventions.json")).unwrap()).unwrap();
        assert_eq!(records, vec![record]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
