//! The scheduling policies end to end on paused time: retry, deadlines,
//! requeueing, refusals, protocol violations, and a poisoned lock.

use std::sync::Arc;
use std::time::Duration;

use irl_core::Space;
use irl_proto::v1 as pb;
use tokio::sync::{Semaphore, mpsc};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

use super::super::Hub;
use super::super::queue::REFUSAL_WAIT;
use super::super::workers::WorkerInfo;
use super::{FakeWorker, hello, one_step, run};
use crate::tasks::{HubTask, RunError, TaskShape};

#[tokio::test(start_paused = true)]
async fn tasks_run_on_a_worker_and_come_back_in_order() {
    let hub = Hub::new();
    let mut w = FakeWorker::connect(&hub, "w1", 2);
    let job = run(&hub, "job-1", 3, Duration::from_secs(60));
    for _ in 0..3 {
        let task = w.task().await;
        w.finish(&hub, &task).unwrap();
    }
    let results = job.await.unwrap().unwrap();
    assert_eq!(results.len(), 3);
    assert!(results.iter().all(|r| r.worker_id == "w1" && r.segments.len() == 1));
}

#[tokio::test(start_paused = true)]
async fn a_task_that_fails_goes_to_another_worker_and_its_third_failure_fails_the_job() {
    let hub = Hub::new();
    let (mut a, mut b) = (FakeWorker::connect(&hub, "a", 1), FakeWorker::connect(&hub, "b", 1));
    let job = run(&hub, "job-1", 1, Duration::from_secs(60));
    let fail = |w: &FakeWorker, task: &pb::RolloutTask| {
        let failed = pb::TaskFailed { task_id: task.task_id, reason: "simulator crashed".into(), ..Default::default() };
        w.send(&hub, pb::worker_message::Msg::Failed(failed)).unwrap();
    };
    let first = a.task().await;
    fail(&a, &first);
    // Tried again on the other worker, under a new id.
    let second = b.task().await;
    assert_ne!(second.task_id, first.task_id);
    fail(&b, &second);
    let third = a.task().await;
    fail(&a, &third);
    let Err(RunError::TaskFailed(why)) = job.await.unwrap() else { panic!("the job did not fail") };
    assert!(why.contains("failed or timed out 3 times") && why.contains("worker a: simulator crashed"), "{why}");
}

#[tokio::test(start_paused = true)]
async fn a_task_past_its_deadline_is_taken_back_and_run_elsewhere() {
    let hub = Hub::new();
    tokio::spawn(hub.clone().enforce_deadlines());
    let mut silent = FakeWorker::connect(&hub, "silent", 1);
    let timeout = Duration::from_secs(30);
    let job = run(&hub, "job-1", 1, timeout);
    let held = silent.task().await;
    let started = Instant::now();
    let mut good = FakeWorker::connect(&hub, "good", 1);
    let task = good.task().await;
    let waited = started.elapsed();
    assert!(waited >= timeout && waited <= timeout + Duration::from_secs(1), "taken back after {waited:?}");
    assert_ne!(task.task_id, held.task_id);
    // The silent worker was told to stop it; its late answer is ignored.
    let told = silent.inbox.recv().await.unwrap().unwrap();
    assert!(matches!(told.msg, Some(pb::server_message::Msg::Cancel(pb::CancelTask { task_id })) if task_id == held.task_id));
    assert_eq!(silent.finish(&hub, &held), Ok(()));
    good.finish(&hub, &task).unwrap();
    let results = job.await.unwrap().unwrap();
    assert_eq!(results[0].worker_id, "good");
}

#[tokio::test(start_paused = true)]
async fn a_pause_of_the_server_itself_is_not_counted_against_its_tasks_deadlines() {
    let hub = Hub::new();
    tokio::spawn(hub.clone().enforce_deadlines());
    let mut worker = FakeWorker::connect(&hub, "w", 1);
    let timeout = Duration::from_secs(30);
    let job = run(&hub, "job-1", 1, timeout);
    let held = worker.task().await;
    // The whole process stopped for 100 s (kill -STOP, then -CONT): the
    // clock jumps, and nothing ran meanwhile. Before, the next check took
    // the task back at once (three such pauses failed the job).
    tokio::time::advance(Duration::from_secs(100)).await;
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert!(worker.inbox.try_recv().is_err(), "the task was taken back after the pause");
    assert!(hub.inflight.contains_key(&held.task_id));
    worker.finish(&hub, &held).unwrap();
    assert_eq!(job.await.unwrap().unwrap()[0].worker_id, "w");
}

#[tokio::test(start_paused = true)]
async fn a_worker_that_goes_away_has_its_task_requeued_and_counted_as_reassigned() {
    let hub = Hub::new();
    let mut leaving = FakeWorker::connect(&hub, "leaving", 1);
    let job = run(&hub, "job-1", 1, Duration::from_secs(60));
    let first = leaving.task().await;
    leaving.disconnect(&hub, "stream closed").await;
    assert_eq!(hub.reassigned("job-1"), 1);
    assert_eq!(
        hub.waiting_for("job-1").as_deref(),
        Some("waiting for workers: none is connected; last trouble: worker leaving: stream closed")
    );
    let mut next = FakeWorker::connect(&hub, "next", 1);
    let again = next.task().await;
    assert_ne!(again.task_id, first.task_id);
    next.finish(&hub, &again).unwrap();
    assert_eq!(job.await.unwrap().unwrap()[0].worker_id, "next");
    assert_eq!(hub.waiting_for("job-1"), None, "a task done clears what went wrong before");
}

#[tokio::test(start_paused = true)]
async fn a_poisoned_hub_lock_does_not_take_the_scheduler_down() {
    let hub = Hub::new();
    let mut w = FakeWorker::connect(&hub, "w1", 1);
    // A thread panics while it holds the queue's lock and a worker's.
    let (poisoner, info) = (hub.clone(), hub.workers.get("w1").unwrap().clone());
    let panicked = std::thread::spawn(move || {
        let _queue = poisoner.queue.items();
        let _cannot = info.cannot();
        panic!("poisoning the hub's locks");
    })
    .join();
    assert!(panicked.is_err());
    assert!(hub.workers.get("w1").unwrap().cannot.is_poisoned());
    let job = run(&hub, "job-1", 2, Duration::from_secs(60));
    for _ in 0..2 {
        let task = w.task().await;
        w.finish(&hub, &task).unwrap();
    }
    assert_eq!(job.await.unwrap().unwrap().len(), 2);
    assert_eq!(hub.load(), (1, 1, 0, 0));
    assert_eq!(hub.waiting_for("job-1"), None);
}

#[tokio::test(start_paused = true)]
async fn a_worker_that_keeps_breaking_the_protocol_fails_the_job_saying_what_it_did() {
    let hub = Hub::new();
    let job = run(&hub, "job-1", 1, Duration::from_secs(60));
    let mut said = String::new();
    // It reconnects after each disconnection (a new worker id each time),
    // and sends a five-number observation where the space has four.
    for attempt in 1..=3 {
        let mut w = FakeWorker::connect(&hub, &format!("w{attempt}"), 1);
        let task = w.task().await;
        let bad = pb::Trajectory { observations: vec![0.0; 5], ..one_step(&task) };
        let violation = w.send(&hub, pb::worker_message::Msg::Trajectory(bad)).unwrap_err();
        assert!(violation.contains("observations has 5 numbers, expected 4"), "{violation}");
        w.disconnect(&hub, &violation).await;
        if attempt < 3 {
            said = hub.waiting_for("job-1").expect("a status");
        }
    }
    assert!(said.starts_with("waiting for workers: none is connected; last trouble: worker w2 was disconnected: task"), "{said}");
    assert!(said.contains("observations has 5 numbers, expected 4"), "{said}");
    let Err(RunError::TaskFailed(why)) = job.await.unwrap() else { panic!("the job did not fail") };
    assert!(why.contains("3 times") && why.contains("worker w3 was disconnected") && why.contains("observations has 5 numbers"), "{why}");
    assert_eq!(hub.reassigned("job-1"), 0, "a violation is a failed try, not a lost worker");
}

#[tokio::test(start_paused = true)]
async fn a_job_its_only_worker_cannot_run_fails_after_three_refusals_with_the_worker_s_reason() {
    let hub = Hub::new();
    let mut unable = FakeWorker::connect(&hub, "w1", 1);
    let job = run(&hub, "job-1", 1, Duration::from_secs(60));
    let started = Instant::now();
    for refusal in 1..=3 {
        let task = unable.task().await;
        let cannot = pb::TaskFailed {
            task_id: task.task_id,
            reason: "TypeError: CartPoleEnv.__init__() got an unexpected keyword argument 'gravityy'".into(),
            kind: pb::FailureKind::Unsupported.into(),
        };
        unable.send(&hub, pb::worker_message::Msg::Failed(cannot)).unwrap();
        if refusal == 1 {
            let said = hub.waiting_for("job-1").unwrap();
            assert!(said.starts_with("waiting for a worker that can run CartPole-v1 (connected: w1: it cannot: TypeError"), "{said}");
            // Not asked again at once.
            assert!(!unable.gets_a_task_within(REFUSAL_WAIT / 2).await);
        }
    }
    let Err(RunError::TaskFailed(why)) = job.await.unwrap() else { panic!("the job did not fail") };
    assert!(why.contains("was refused 3 times") && why.contains("worker w1 cannot run it: TypeError"), "{why}");
    assert!(started.elapsed() >= REFUSAL_WAIT * 2, "asked again only after the wait");
}

#[tokio::test(start_paused = true)]
async fn a_task_a_worker_cannot_run_goes_to_one_that_can_and_never_back() {
    let hub = Hub::new();
    let mut unable = FakeWorker::connect(&hub, "w1", 1);
    let job = run(&hub, "job-1", 3, Duration::from_secs(60));
    let task = unable.task().await;
    let cannot = pb::TaskFailed { task_id: task.task_id, reason: "NameNotFound".into(), kind: pb::FailureKind::Unsupported.into() };
    unable.send(&hub, pb::worker_message::Msg::Failed(cannot)).unwrap();
    let mut able = FakeWorker::connect(&hub, "w2", 1);
    for _ in 0..3 {
        let task = able.task().await;
        able.finish(&hub, &task).unwrap();
    }
    assert!(job.await.unwrap().is_ok());
    assert!(!unable.gets_a_task_within(REFUSAL_WAIT * 3).await);
}

#[tokio::test(start_paused = true)]
async fn a_worker_serving_narrower_action_bounds_than_the_job_declares_is_refused_naming_the_dimension() {
    let hub = Hub::new();
    let thrust =
        pb::SpaceDescription { discrete_n: 0, low: vec![-1.0, -1.0, -1.0, 0.0], high: vec![1.0, 1.0, 1.0, 0.8], ..Default::default() };
    let obs = pb::SpaceDescription { discrete_n: 0, low: vec![f32::NEG_INFINITY; 3], high: vec![f32::INFINITY; 3], ..Default::default() };
    let quad = pb::EnvDescription { env_id: "external:Quad-v0".into(), observation_space: Some(obs), action_space: Some(thrust) };
    let info = Arc::new(WorkerInfo::from_hello(&pb::WorkerHello { slots: 1, ..hello(&["external:Quad-v0"], vec![quad]) }).unwrap());
    hub.workers.insert("w1".into(), info.clone());
    let (out, mut inbox) = mpsc::channel(64);
    tokio::spawn(hub.clone().dispatch("w1".into(), info.clone(), Arc::new(Semaphore::new(1)), out));
    let declared = Space::vector(vec![-1.0, -1.0, -1.0, -1.0], vec![1.0; 4]);
    let shape = Arc::new(TaskShape { obs_dim: 3, action_space: declared, packing: None, env_model: None });
    let weights = Arc::new(pb::PolicyWeights { job_id: "job-1".into(), version: 1, ..Default::default() });
    let wire = pb::RolloutTask {
        job_id: "job-1".into(),
        env_id: "external:Quad-v0".into(),
        env_options_json: "{}".into(),
        num_envs: 1,
        episodes_per_env: 1,
        ..Default::default()
    };
    let task = HubTask { wire, timeout: Duration::from_secs(60), prefer: None };
    let result = hub.run_tasks(vec![task], weights, shape, &CancellationToken::new(), None).await;
    let Err(RunError::TaskFailed(why)) = result else { panic!("the job ran on a worker of other bounds") };
    assert!(why.contains("was refused 3 times"), "{why}");
    assert!(why.contains("action[3]: the job declares [-1, 1], worker w1 serves [0, 0.8]"), "{why}");
    assert!(inbox.try_recv().is_err(), "the worker was sent nothing");
}
