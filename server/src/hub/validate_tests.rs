//! The validators on hand-made cases: each kind of violation, and input
//! that passes.

use super::*;

/// A segment of `len` steps in env `env`, ending its episode or not.
fn segment(env: u32, len: usize, ends: bool) -> Segment {
    Segment { env_index: env, log_probs: vec![0.0; len], terminated: ends, ..Default::default() }
}

fn cartpole() -> TaskShape {
    TaskShape { obs_dim: 4, action_space: Space::Discrete { n: 2 }, packing: None, env_model: None }
}

/// A valid one-step episode of task 7 in env 0, for policy version 3.
fn trajectory() -> pb::Trajectory {
    pb::Trajectory {
        task_id: 7,
        policy_version: 3,
        env_index: 0,
        segment_index: 0,
        length: 1,
        observations: vec![0.1, 0.2, 0.3, 0.4],
        discrete_actions: vec![1],
        log_probs: vec![-0.7],
        env_rewards: vec![1.0],
        final_observation: vec![0.5, 0.6, 0.7, 0.8],
        terminated: true,
        ..Default::default()
    }
}

fn task() -> pb::RolloutTask {
    pb::RolloutTask { task_id: 7, policy_version: 3, num_envs: 2, episodes_per_env: 1, ..Default::default() }
}

fn refused(t: pb::Trajectory, shape: &TaskShape) -> String {
    decode_trajectory(t, &task(), shape, 0, 3).unwrap_err().0
}

#[test]
fn a_done_must_count_what_arrived_and_deliver_all_its_task_asked_for() {
    let steps_task = pb::RolloutTask { task_id: 7, num_envs: 2, steps_per_env: 3, ..Default::default() };
    let done = |segments, env_steps| pb::TaskDone { task_id: 7, segments, env_steps };
    let full = [segment(0, 3, false), segment(1, 2, true), segment(1, 1, false)];
    assert_eq!(check_done(&done(3, 6), &steps_task, &full), Ok(()));
    // The old hub's unreachable!(): a done that miscounts its segments.
    let miscounted = check_done(&done(4, 6), &steps_task, &full).unwrap_err().0;
    assert_eq!(miscounted, "task 7: done says 4 segments, 3 arrived");
    assert_eq!(check_done(&done(3, 5), &steps_task, &full).unwrap_err().0, "task 7: done says 5 env steps, segments hold 6");
    let short = check_done(&done(2, 5), &steps_task, &full[..2]).unwrap_err().0;
    assert_eq!(short, "task 7: done after 5 env steps; the task asked for 6");
    assert_eq!(check_done(&done(0, 0), &steps_task, &[]).unwrap_err().0, "task 7: done after 0 env steps; the task asked for 6");

    // Episodes: exactly one ending per env and episode asked for.
    let episodes_task = pb::RolloutTask { task_id: 7, num_envs: 2, episodes_per_env: 1, ..Default::default() };
    let both = [segment(0, 5, true), segment(1, 9, true)];
    assert_eq!(check_done(&done(2, 14), &episodes_task, &both), Ok(()));
    // A 2-env, 1-episode task answered with one 1-step episode.
    let one = check_done(&done(1, 1), &episodes_task, &[segment(0, 1, true)]).unwrap_err().0;
    assert_eq!(one, "task 7: done after 1 episodes; the task asked for 2");
    let unfinished = [segment(0, 5, true), segment(1, 9, false)];
    assert!(check_done(&done(2, 14), &episodes_task, &unfinished).is_err());
}

#[test]
fn a_complete_answer_counts_truncated_episodes_and_more_episodes_is_wrong_too() {
    let task = pb::RolloutTask { task_id: 7, num_envs: 1, episodes_per_env: 1, ..Default::default() };
    let truncated = Segment { truncated: true, ..segment(0, 4, false) };
    assert_eq!(check_complete(&task, &[truncated]), Ok(()));
    let two = check_complete(&task, &[segment(0, 1, true), segment(0, 1, true)]).unwrap_err().0;
    assert_eq!(two, "task 7: done after 2 episodes; the task asked for 1");
}

#[test]
fn a_task_takes_no_more_segments_than_its_envs_can_produce() {
    let steps = pb::RolloutTask { task_id: 7, num_envs: 2, steps_per_env: 3, ..Default::default() };
    assert_eq!(check_segment_budget(&steps, 5), Ok(()));
    assert_eq!(check_segment_budget(&steps, 6).unwrap_err().0, "task 7: more segments than its 2 envs can produce");
    let episodes = pb::RolloutTask { task_id: 7, num_envs: 2, episodes_per_env: 1, ..Default::default() };
    assert!(check_segment_budget(&episodes, 1).is_ok() && check_segment_budget(&episodes, 2).is_err());
    // Huge counts saturate instead of wrapping to a small budget.
    let huge = pb::RolloutTask { num_envs: u32::MAX, steps_per_env: u32::MAX, ..Default::default() };
    assert!(check_segment_budget(&huge, u32::MAX - 1).is_ok());
}

#[test]
fn a_valid_trajectory_becomes_its_segment() {
    let segment = decode_trajectory(trajectory(), &task(), &cartpole(), 0, 3).unwrap();
    assert_eq!((segment.len(), segment.actions.as_slice(), segment.terminated), (1, &[1.0][..], true));
    let continuous = TaskShape { action_space: Space::vector(vec![-1.0], vec![1.0]), ..cartpole() };
    let t = pb::Trajectory { discrete_actions: vec![], continuous_actions: vec![0.5], ..trajectory() };
    assert_eq!(decode_trajectory(t, &task(), &continuous, 0, 3).unwrap().actions, vec![0.5]);
}

#[test]
fn each_kind_of_bad_trajectory_is_refused_naming_what_is_wrong() {
    let shape = cartpole();
    let wrong_version = refused(pb::Trajectory { policy_version: 2, ..trajectory() }, &shape);
    assert_eq!(wrong_version, "task 7 segment 0: policy version 2 but the task is for 3");
    let out_of_order = refused(pb::Trajectory { segment_index: 1, ..trajectory() }, &shape);
    assert_eq!(out_of_order, "task 7 segment 1: expected segment 0");
    let env = refused(pb::Trajectory { env_index: 2, ..trajectory() }, &shape);
    assert_eq!(env, "task 7 segment 0: env_index 2 but the task has 2 envs");
    let length = refused(pb::Trajectory { length: 2, ..trajectory() }, &shape);
    assert_eq!(length, "task 7 segment 0: length 2 but 1 log_probs");
    let mixed = refused(pb::Trajectory { continuous_actions: vec![0.5], ..trajectory() }, &shape);
    assert!(mixed.contains("a discrete action space needs 1 discrete_actions"), "{mixed}");
    let boxed = TaskShape { action_space: Space::vector(vec![-1.0], vec![1.0]), ..cartpole() };
    assert!(refused(trajectory(), &boxed).contains("a continuous action space takes no discrete_actions"));
    // What Segment::validate finds: a wrong-length observation, a NaN, an
    // action outside the space.
    let long = refused(pb::Trajectory { observations: vec![0.0; 5], ..trajectory() }, &shape);
    assert!(long.starts_with("task 7 segment 0: observations has 5 numbers, expected 4"), "{long}");
    let nan = refused(pb::Trajectory { env_rewards: vec![f32::NAN], ..trajectory() }, &shape);
    assert!(nan.contains("env_rewards[0] is NaN"), "{nan}");
    let action = refused(pb::Trajectory { discrete_actions: vec![2], ..trajectory() }, &shape);
    assert!(action.starts_with("task 7 segment 0: actions[0]"), "{action}");
    let empty = pb::Trajectory {
        length: 0,
        observations: vec![],
        discrete_actions: vec![],
        log_probs: vec![],
        env_rewards: vec![],
        ..trajectory()
    };
    assert!(refused(empty, &shape).contains("no steps"));
}

#[test]
fn weights_too_large_for_a_message_fail_the_job_at_once() {
    assert!(check_deliverable(&pb::PolicyWeights::default()).is_ok());
    let huge = pb::PolicyWeights { safetensors: vec![0; irl_proto::MAX_MESSAGE_BYTES + 1].into(), ..Default::default() };
    let RunError::TaskFailed(why) = check_deliverable(&huge).unwrap_err() else { panic!("not a task failure") };
    assert!(why.contains("MB, past the") && why.contains("[policy] hidden"), "{why}");
}

#[test]
fn the_fuzz_body_takes_any_bytes() {
    use prost::Message;
    for data in [&[][..], &[0; 5], &[255; 64], &[3, 4, 1, 2, 1, 0xff, 0xff]] {
        fuzz_one(data);
    }
    // A valid trajectory of a 1-env, 1-episode task goes through every check.
    let t = pb::Trajectory { task_id: 1, policy_version: 0, ..trajectory() };
    let mut data = vec![2, 4, 1, 1, 1];
    data.extend(t.encode_to_vec());
    fuzz_one(&data);
}

#[test]
fn camera_frames_arrive_packed_a_byte_a_pixel_and_bad_packings_are_refused() {
    use irl_core::packing::{Codec, ObsLayout};
    use std::collections::BTreeMap;

    // Dict{camera: 2x2x1 bytes, state: 1 float}: 5 numbers, 8 bytes packed.
    let spaces = BTreeMap::from([("camera".to_string(), Space::image(2, 2, 1)), ("state".to_string(), Space::uniform_box(1, -1.0, 1.0))]);
    let layout = ObsLayout::of(&Space::Dict { spaces });
    let shape = TaskShape { obs_dim: 5, packing: Some(layout.clone()), ..cartpole() };
    let (observations, final_observation) = (vec![0.0, 64.0, 128.0, 255.0, -0.5], vec![1.0, 2.0, 3.0, 4.0, 0.5]);
    let floats = pb::Trajectory { observations: observations.clone(), final_observation: final_observation.clone(), ..trajectory() };
    let sent_as_floats = decode_trajectory(floats, &task(), &shape, 0, 3).unwrap();
    let mut packed = Vec::new();
    layout.encode_into(&observations, &mut packed);
    layout.encode_into(&final_observation, &mut packed);
    assert_eq!(packed.len(), 2 * 8);
    let packed_as = |codec: Codec, bytes: Vec<u8>| pb::Trajectory {
        observations: vec![],
        final_observation: vec![],
        packed_observations: codec.compress(bytes),
        compression: codec.name().into(),
        ..trajectory()
    };
    for codec in [Codec::None, Codec::Zstd] {
        assert_eq!(decode_trajectory(packed_as(codec, packed.clone()), &task(), &shape, 0, 3).unwrap(), sent_as_floats, "{codec:?}");
    }
    let short = refused(packed_as(Codec::Zstd, packed[..15].to_vec()), &shape);
    assert!(short.contains("do not decompress to the 16 bytes expected"), "{short}");
    let unknown = refused(pb::Trajectory { compression: "lz9".into(), ..packed_as(Codec::None, packed.clone()) }, &shape);
    assert!(unknown.contains("compression 'lz9'"), "{unknown}");
    let both = refused(pb::Trajectory { observations: observations.clone(), ..packed_as(Codec::None, packed.clone()) }, &shape);
    assert!(both.contains("both set"), "{both}");
    let vector_job = refused(packed_as(Codec::None, packed), &cartpole());
    assert!(vector_job.contains("hold no frames"), "{vector_job}");
}
