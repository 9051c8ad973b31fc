//! Pure checks of what a worker sends against the task it runs: no state,
//! no locks, each answer a [`Violation`] naming what was wrong (tests below;
//! a fuzz target, `tests/fuzz/fuzz_targets/hub_messages.rs`, feeds them
//! arbitrary messages).

use irl_core::packing::Codec;
use irl_core::{Segment, Space};
use irl_proto::v1 as pb;

use crate::tasks::{RunError, TaskShape};

/// What a worker sent that breaks the protocol: its session is ended with this.
#[derive(Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub(crate) struct Violation(pub(super) String);

/// A TaskDone must count what arrived, and deliver all its task asked for.
pub(super) fn check_done(done: &pb::TaskDone, task: &pb::RolloutTask, segments: &[Segment]) -> Result<(), Violation> {
    if segments.len() as u64 != done.segments as u64 {
        return Err(Violation(format!("task {}: done says {} segments, {} arrived", done.task_id, done.segments, segments.len())));
    }
    let steps: u64 = segments.iter().map(|s| s.len() as u64).sum();
    if steps != done.env_steps {
        return Err(Violation(format!("task {}: done says {} env steps, segments hold {steps}", done.task_id, done.env_steps)));
    }
    check_complete(task, segments)
}

/// A TaskDone must deliver all its task asked for: every step of a steps
/// task, every episode of an episodes task. (A worker answering
/// `TaskDone{segments: 0}` at once must not let a job "succeed" with
/// nothing.)
pub(super) fn check_complete(task: &pb::RolloutTask, segments: &[Segment]) -> Result<(), Violation> {
    let (delivered, asked, what) = if task.episodes_per_env > 0 {
        let episodes = segments.iter().filter(|s| s.terminated || s.truncated).count() as u64;
        (episodes, task.num_envs as u64 * task.episodes_per_env as u64, "episodes")
    } else {
        let steps = segments.iter().map(|s| s.len() as u64).sum();
        (steps, task.num_envs as u64 * task.steps_per_env as u64, "env steps")
    };
    if delivered != asked {
        return Err(Violation(format!("task {}: done after {delivered} {what}; the task asked for {asked}", task.task_id)));
    }
    Ok(())
}

/// A task's segments are bounded by what it asked for, so a worker cannot
/// grow the server's memory past its tasks: `arrived` segments so far, and
/// one more on its way.
pub(super) fn check_segment_budget(task: &pb::RolloutTask, arrived: u32) -> Result<(), Violation> {
    let per_env = if task.episodes_per_env > 0 { task.episodes_per_env } else { task.steps_per_env };
    if arrived >= task.num_envs.saturating_mul(per_env) {
        return Err(Violation(format!("task {}: more segments than its {} envs can produce", task.task_id, task.num_envs)));
    }
    Ok(())
}

/// Policy weights a worker could not receive fail the job at once, saying
/// why, instead of dropping every worker that tries to take them.
pub(super) fn check_deliverable(weights: &pb::PolicyWeights) -> Result<(), RunError> {
    match irl_proto::oversized_mb(weights) {
        Some(mb) => Err(RunError::TaskFailed(format!(
            "the policy's weights are {mb} MB, past the {} MB a message may carry to a worker: use a smaller policy ([policy] hidden)",
            irl_proto::MAX_MESSAGE_BYTES >> 20
        ))),
        None => Ok(()),
    }
}

/// Checks a trajectory against its task and turns it into a [`Segment`];
/// `version` is the policy version it must carry.
pub(super) fn decode_trajectory(
    mut t: pb::Trajectory,
    task: &pb::RolloutTask,
    shape: &TaskShape,
    expected_index: u32,
    version: u64,
) -> Result<Segment, Violation> {
    let where_ = format!("task {} segment {}", t.task_id, t.segment_index);
    if t.policy_version != version {
        return Err(Violation(format!("{where_}: policy version {} but the task is for {version}", t.policy_version)));
    }
    if t.segment_index != expected_index {
        return Err(Violation(format!("{where_}: expected segment {expected_index}")));
    }
    if t.env_index >= task.num_envs {
        return Err(Violation(format!("{where_}: env_index {} but the task has {} envs", t.env_index, task.num_envs)));
    }
    let n = t.length as usize;
    if t.log_probs.len() != n {
        return Err(Violation(format!("{where_}: length {n} but {} log_probs", t.log_probs.len())));
    }
    let (observations, final_observation) = unpack_observations(&where_, &mut t, shape)?;
    let actions = match &shape.action_space {
        Space::Discrete { .. } => {
            if !t.continuous_actions.is_empty() || t.discrete_actions.len() != n {
                return Err(Violation(format!("{where_}: a discrete action space needs {n} discrete_actions and no continuous ones")));
            }
            t.discrete_actions.iter().map(|a| *a as f32).collect()
        }
        _ => {
            if !t.discrete_actions.is_empty() {
                return Err(Violation(format!("{where_}: a continuous action space takes no discrete_actions")));
            }
            t.continuous_actions
        }
    };
    let segment = Segment {
        env_index: t.env_index,
        observations,
        actions,
        log_probs: t.log_probs,
        env_rewards: t.env_rewards,
        final_observation,
        terminated: t.terminated,
        truncated: t.truncated,
        starts_episode: t.starts_episode,
        episode_metrics: t.episode_metrics.into_iter().collect::<std::collections::BTreeMap<_, _>>().into_iter().collect(),
    };
    segment.validate(shape.obs_dim, &shape.action_space).map_err(|e| Violation(format!("{where_}: {e}")))?;
    Ok(segment)
}

/// The observations and the final one as numbers: as sent, or unpacked
/// from `packed_observations` in the task's layout (only a job whose
/// observations hold frames takes them packed). The decompressed size is
/// fixed by the layout and the length before anything is allocated.
fn unpack_observations(where_: &str, t: &mut pb::Trajectory, shape: &TaskShape) -> Result<(Vec<f32>, Vec<f32>), Violation> {
    if t.packed_observations.is_empty() {
        return Ok((std::mem::take(&mut t.observations), std::mem::take(&mut t.final_observation)));
    }
    let Some(layout) = &shape.packing else {
        return Err(Violation(format!("{where_}: packed_observations for a job whose observations hold no frames: send observations")));
    };
    if !t.observations.is_empty() || !t.final_observation.is_empty() {
        return Err(Violation(format!("{where_}: packed_observations and observations both set: send one")));
    }
    let count = t.length as usize + 1;
    let expected = count.saturating_mul(layout.bytes_per_observation());
    let codec = Codec::from_name(&t.compression).map_err(|e| Violation(format!("{where_}: {e}")))?;
    let packed = codec.decompress(std::mem::take(&mut t.packed_observations), expected).map_err(|e| Violation(format!("{where_}: {e}")))?;
    let mut observations = layout.decode(&packed, count);
    let final_observation = observations.split_off((count - 1) * layout.obs_dim());
    Ok((observations, final_observation))
}

/// The fuzz target's body: any bytes as a task (the first five) and a
/// worker's messages about it (the rest, a protobuf `Trajectory`), through
/// every validator. Refused or accepted, never a panic; what is accepted
/// holds what the task asked for.
pub(crate) fn fuzz_one(data: &[u8]) {
    use prost::Message;
    let Some((head, rest)) = data.split_first_chunk::<5>() else { return };
    let [flags, obs_dim, act, envs, per_env] = *head;
    let action_space = match flags & 1 {
        0 => Space::Discrete { n: (act % 8) as usize + 1 },
        _ => Space::vector(vec![-1.0; (act % 8) as usize + 1], vec![1.0; (act % 8) as usize + 1]),
    };
    let shape = TaskShape { obs_dim: (obs_dim % 8) as usize, action_space, packing: None, env_model: None };
    let (steps_per_env, episodes_per_env) = if flags & 2 == 0 { (per_env as u32, 0) } else { (0, per_env as u32) };
    let task = pb::RolloutTask { task_id: 1, num_envs: envs as u32, steps_per_env, episodes_per_env, ..Default::default() };
    let Ok(trajectory) = pb::Trajectory::decode(rest) else { return };
    let (length, version) = (trajectory.length as usize, trajectory.policy_version);
    if check_segment_budget(&task, 0).is_err() {
        return;
    }
    let Ok(segment) = decode_trajectory(trajectory, &task, &shape, 0, version) else { return };
    assert_eq!(segment.len(), length, "an accepted segment has the steps it says");
    assert!(segment.env_index < task.num_envs);
    let segments = [segment];
    let done = pb::TaskDone { task_id: 1, segments: 1, env_steps: length as u64 };
    if check_done(&done, &task, &segments).is_ok() {
        assert!(check_complete(&task, &segments).is_ok());
    }
}

#[cfg(test)]
#[path = "validate_tests.rs"]
mod tests;
