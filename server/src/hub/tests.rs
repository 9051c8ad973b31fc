//! The hub's scheduling on paused time (tokio's clock, advanced by hand or
//! by the runtime when every task waits): routing, retry, deadlines,
//! affinity and requeueing, with fake workers that answer through the
//! protocol's state machine.

use std::sync::Arc;
use std::time::Duration;

use irl_core::Space;
use irl_proto::v1 as pb;
use tokio::sync::{Semaphore, mpsc};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tonic::Status;

use super::Hub;
use super::dispatch::{Held, Inflight};
use super::queue::{AFFINITY_WAIT, EnvOfTask, Queued};
use super::workers::WorkerInfo;
use crate::tasks::{HubTask, RunError, TaskResult, TaskShape};

mod scheduling;

pub(super) fn hello(env_ids: &[&str], envs: Vec<pb::EnvDescription>) -> pb::WorkerHello {
    let env_ids = env_ids.iter().map(|s| s.to_string()).collect();
    pb::WorkerHello { name: "w".into(), slots: 2, env_ids, version: env!("CARGO_PKG_VERSION").into(), envs, compressions: vec![] }
}

pub(super) fn queued(env_id: &str, obs_dim: usize, action_space: Space) -> Queued {
    let (reply, _) = mpsc::unbounded_channel();
    let task = pb::RolloutTask { env_id: env_id.into(), env_options_json: "{}".into(), ..Default::default() };
    let shape = Arc::new(TaskShape { obs_dim, action_space, packing: None, env_model: None });
    Queued::new(task, 0, (&Arc::new(pb::PolicyWeights::default()), &shape), &reply, Duration::from_secs(1))
}

pub(super) fn description(env_id: &str, obs_dim: usize, n: u32) -> pb::EnvDescription {
    let obs = pb::SpaceDescription {
        discrete_n: 0,
        low: vec![f32::NEG_INFINITY; obs_dim],
        high: vec![f32::INFINITY; obs_dim],
        ..Default::default()
    };
    let act = pb::SpaceDescription { discrete_n: n, ..Default::default() };
    pb::EnvDescription { env_id: env_id.into(), observation_space: Some(obs), action_space: Some(act) }
}

fn worker(ids: &[&str]) -> Arc<WorkerInfo> {
    Arc::new(WorkerInfo::from_hello(&hello(ids, vec![])).unwrap())
}

/// `task` in flight on `worker`, holding one of `slots`.
fn in_flight(hub: &Hub, worker: &str, task: Queued, slots: &Arc<Semaphore>) {
    let (session, _) = mpsc::channel(1);
    let slot = slots.clone().try_acquire_owned().unwrap();
    let held = Held { worker_id: worker.into(), deadline: Instant::now(), session, slot };
    let id = hub.new_task_id();
    hub.inflight.insert(id, Inflight { queued: task, segments: vec![], streamed: 0, held });
}

/// A worker connected to the hub without gRPC: its dispatcher runs, and
/// what it would be sent arrives on `inbox`.
pub(super) struct FakeWorker {
    pub(super) id: String,
    pub(super) inbox: mpsc::Receiver<Result<pb::ServerMessage, Status>>,
    dispatcher: tokio::task::JoinHandle<()>,
}

impl FakeWorker {
    pub(super) fn connect(hub: &Arc<Hub>, id: &str, slots: u32) -> Self {
        let info = Arc::new(WorkerInfo::from_hello(&pb::WorkerHello { slots, ..hello(&["CartPole-v1"], vec![]) }).unwrap());
        hub.workers.insert(id.into(), info.clone());
        let (out, inbox) = mpsc::channel(64);
        let dispatcher = tokio::spawn(hub.clone().dispatch(id.into(), info, Arc::new(Semaphore::new(slots as usize)), out));
        Self { id: id.into(), inbox, dispatcher }
    }

    /// The next task it is sent (weights and models before it skipped).
    pub(super) async fn task(&mut self) -> pb::RolloutTask {
        loop {
            match self.inbox.recv().await.expect("session open").expect("not an error").msg {
                Some(pb::server_message::Msg::Task(task)) => return task,
                _ => continue,
            }
        }
    }

    /// Whether a task arrives within `wait` (of the hub's clock).
    pub(super) async fn gets_a_task_within(&mut self, wait: Duration) -> bool {
        tokio::time::timeout(wait, self.task()).await.is_ok()
    }

    /// Sends `msg` as the worker would; Err: the hub ends its session.
    pub(super) fn send(&self, hub: &Hub, msg: pb::worker_message::Msg) -> Result<(), String> {
        hub.on_worker_message(&self.id, pb::WorkerMessage { msg: Some(msg) }).map_err(|v| v.0)
    }

    /// Answers `task` (one env, one episode) with a one-step episode.
    pub(super) fn finish(&self, hub: &Hub, task: &pb::RolloutTask) -> Result<(), String> {
        self.send(hub, pb::worker_message::Msg::Trajectory(one_step(task)))?;
        self.send(hub, pb::worker_message::Msg::Done(pb::TaskDone { task_id: task.task_id, segments: 1, env_steps: 1 }))
    }

    /// Its session ends (`reason`), as the service ends it.
    pub(super) async fn disconnect(self, hub: &Hub, reason: &str) {
        self.dispatcher.abort();
        let _ = self.dispatcher.await;
        hub.disconnected(&self.id, reason);
    }
}

/// A one-step CartPole episode of env 0 of `task`.
pub(super) fn one_step(task: &pb::RolloutTask) -> pb::Trajectory {
    pb::Trajectory {
        task_id: task.task_id,
        policy_version: task.policy_version,
        length: 1,
        observations: vec![0.0; 4],
        discrete_actions: vec![0],
        log_probs: vec![0.0],
        env_rewards: vec![1.0],
        final_observation: vec![0.0; 4],
        terminated: true,
        ..Default::default()
    }
}

/// A job's run of `n` one-env, one-episode CartPole tasks, each allowed
/// `timeout`, on its own tokio task.
pub(super) fn run(hub: &Arc<Hub>, job: &str, n: usize, timeout: Duration) -> tokio::task::JoinHandle<Result<Vec<TaskResult>, RunError>> {
    let hub = hub.clone();
    let weights = Arc::new(pb::PolicyWeights { job_id: job.into(), version: 1, ..Default::default() });
    let shape = Arc::new(TaskShape { obs_dim: 4, action_space: Space::Discrete { n: 2 }, packing: None, env_model: None });
    let tasks = cartpole_tasks(job, n, timeout);
    tokio::spawn(async move { hub.run_tasks(tasks, weights, shape, &CancellationToken::new(), None).await })
}

#[test]
fn a_worker_takes_only_the_envs_it_serves_with_the_sizes_it_described() {
    let worker = WorkerInfo::from_hello(&hello(&["CartPole-v1", "learned:*"], vec![description("CartPole-v1", 4, 2)])).unwrap();
    assert_eq!(worker.refusal(&queued("CartPole-v1", 4, Space::Discrete { n: 2 })), None);
    assert_eq!(worker.refusal(&queued("learned:model.safetensors", 3, Space::Discrete { n: 2 })), None);
    let lunar = worker.refusal(&queued("LunarLander-v3", 8, Space::Discrete { n: 4 })).unwrap();
    assert_eq!(lunar, "it serves CartPole-v1, learned:*");
    let sizes = worker.objection("w1", &queued("CartPole-v1", 5, Space::Discrete { n: 2 })).unwrap();
    assert!(sizes.contains("4-number observations") && sizes.contains("the job has 5"), "{sizes}");
    // Options may change the spaces (LunarLander's continuous = true):
    // the worker, not its description, says whether it can.
    let mut with_options = queued("CartPole-v1", 5, Space::Discrete { n: 2 });
    with_options.task.env_options_json = r#"{"max_episode_steps":50,"sutton_barto_reward":true}"#.into();
    with_options.env = EnvOfTask::of(&with_options.task);
    assert_eq!(worker.objection("w1", &with_options), None);

    let task = queued("CartPole-v1", 4, Space::Discrete { n: 2 });
    worker.note_cannot(&task, "no such option");
    assert_eq!(worker.objection("w1", &task).as_deref(), Some("it cannot: no such option"));
}

#[test]
fn only_an_external_envs_declared_bounds_are_checked_against_the_workers() {
    let box_of = |low: f32, high: f32| Space::vector(vec![low], vec![high]);
    let torque = |env_id: &str| pb::EnvDescription {
        env_id: env_id.into(),
        observation_space: Some(pb::SpaceDescription {
            discrete_n: 0,
            low: vec![-1.0, -1.0, -8.0],
            high: vec![1.0, 1.0, 8.0],
            ..Default::default()
        }),
        action_space: Some(pb::SpaceDescription { discrete_n: 0, low: vec![-2.0], high: vec![2.0], ..Default::default() }),
    };
    let worker = WorkerInfo::from_hello(&hello(
        &["Pendulum-v1", "external:Pendulum-v1"],
        vec![torque("Pendulum-v1"), torque("external:Pendulum-v1")],
    ))
    .unwrap();
    // A job trained in a model of logged torques, evaluated in the built-in
    // Pendulum: its bounds are the logs', and the worker clips to its own.
    assert_eq!(worker.mismatch("w1", &queued("Pendulum-v1", 3, box_of(-4.26, 4.52))), None);
    // A job that declares an external simulator's bounds wider than it serves.
    let external = worker.mismatch("w1", &queued("external:Pendulum-v1", 3, box_of(-4.0, 4.0)));
    assert_eq!(external.as_deref(), Some("action[0]: the job declares [-4, 4], worker w1 serves [-2, 2]"));
    assert_eq!(worker.mismatch("w1", &queued("external:Pendulum-v1", 3, box_of(-2.0, 2.0))), None);
}

#[test]
fn a_hello_describes_a_camera_frame_in_a_dict_and_its_bad_forms_are_refused() {
    // As the Python worker sends a gymnasium Dict: a frame's bounds once.
    let frame =
        pb::SpaceDescription { low: vec![0.0], high: vec![255.0], shape: vec![64, 64, 3], dtype: "uint8".into(), ..Default::default() };
    let state = pb::SpaceDescription { low: vec![-1.0; 2], high: vec![1.0; 2], ..Default::default() };
    let dict = |entries: Vec<(&str, pb::SpaceDescription)>| pb::SpaceDescription {
        entries: entries.into_iter().map(|(k, s)| (k.to_string(), s)).collect(),
        ..Default::default()
    };
    let with_obs = |obs: pb::SpaceDescription| {
        let mut d = description("external:Cam-v0", 1, 2);
        d.observation_space = Some(obs);
        hello(&["external:Cam-v0"], vec![d])
    };
    let worker = WorkerInfo::from_hello(&with_obs(dict(vec![("camera", frame.clone()), ("state", state.clone())]))).unwrap();
    assert_eq!(worker.mismatch("w1", &queued("external:Cam-v0", 64 * 64 * 3 + 2, Space::Discrete { n: 2 })), None);
    let flat = worker.mismatch("w1", &queued("external:Cam-v0", 2, Space::Discrete { n: 2 })).unwrap();
    assert!(flat.contains("12290-number observations"), "{flat}");

    let refused = |obs: pb::SpaceDescription| WorkerInfo::from_hello(&with_obs(obs)).unwrap_err().message().to_string();
    let nested = refused(dict(vec![("inner", dict(vec![("state", state.clone())]))]));
    assert!(
        nested.contains("hello.envs[0].observation_space: entries['inner']: entries: a dict of at most 64 boxes, not nested"),
        "{nested}"
    );
    let bad_type = refused(pb::SpaceDescription { dtype: "int16".into(), ..frame.clone() });
    assert!(bad_type.contains("dtype 'int16'"), "{bad_type}");
    let absurd = refused(pb::SpaceDescription { shape: vec![u32::MAX, u32::MAX, 3], ..frame.clone() });
    assert!(absurd.contains("more than 65536 numbers"), "{absurd}");
    let wide = pb::SpaceDescription { shape: vec![256, 256], ..frame.clone() };
    // 60 boxes of 65,536 each, a few bytes apiece on the wire.
    let keys: Vec<String> = (0..60).map(|k| format!("e{k}")).collect();
    let many = refused(dict(keys.iter().map(|k| (k.as_str(), wide.clone())).collect()));
    assert!(many.contains("entries: more than 65536 numbers in all"), "{many}");
    let short = refused(pb::SpaceDescription { low: vec![0.0; 7], ..frame.clone() });
    assert!(short.contains("low: 7 bounds for shape [64, 64, 3]"), "{short}");
    let mut pixel_actions = description("external:Cam-v0", 2, 0);
    pixel_actions.action_space = Some(frame);
    let actions = WorkerInfo::from_hello(&hello(&["external:Cam-v0"], vec![pixel_actions])).unwrap_err();
    assert!(actions.message().contains("action_space: an action space is Discrete or a flat float32 Box"), "{}", actions.message());
}

#[test]
fn hellos_are_bounded_and_versions_checked() {
    let refused = |h: pb::WorkerHello| WorkerInfo::from_hello(&h).unwrap_err();
    assert!(refused(hello(&[], vec![])).message().starts_with("hello.env_ids"));
    let undeclared = refused(hello(&["CartPole-v1"], vec![description("Pendulum-v1", 3, 2)]));
    assert!(undeclared.message().contains("'Pendulum-v1' is not one of env_ids"), "{}", undeclared.message());
    let mut empty_box = description("CartPole-v1", 0, 2);
    empty_box.observation_space.as_mut().unwrap().low.clear();
    assert!(refused(hello(&["CartPole-v1"], vec![empty_box])).message().contains("observation_space"));

    let mut old = hello(&["CartPole-v1"], vec![]);
    old.version = "0.1.4".into();
    let status = refused(old);
    assert_eq!(status.code(), tonic::Code::FailedPrecondition);
    assert!(status.message().contains("irl 0.1.4"), "{}", status.message());
    let mut home_made = hello(&["CartPole-v1"], vec![]);
    home_made.version = "my-worker".into();
    assert!(WorkerInfo::from_hello(&home_made).is_ok());
}

#[test]
fn a_failed_task_goes_to_another_worker_first_and_back_to_its_own_if_none_can() {
    let hub = Hub::default();
    let (a, b) = (worker(&["CartPole-v1"]), worker(&["Pendulum-v1"]));
    hub.workers.insert("a".into(), a.clone());
    hub.workers.insert("b".into(), b.clone());
    let mut task = queued("CartPole-v1", 4, Space::Discrete { n: 2 });
    task.failed_on.push("a".into());
    // b does not serve CartPole: a gets it again.
    assert!(hub.takes("a", &a, &task));
    let c = worker(&["CartPole-v1"]);
    hub.workers.insert("c".into(), c.clone());
    assert!(!hub.takes("a", &a, &task) && hub.takes("c", &c, &task) && !hub.takes("b", &b, &task));
}

#[test]
fn a_job_blames_its_actors_only_when_they_hold_every_slot() {
    let hub = Hub::default();
    hub.workers.insert("w".into(), worker(&["Pendulum-v1"]));
    let slots = Arc::new(Semaphore::new(2));
    // The job waits for its tasks' replies as long as it runs.
    let (reply, _replies) = mpsc::unbounded_channel();
    let job_task = || {
        let mut q = Queued { reply: reply.clone(), ..queued("Pendulum-v1", 3, Space::vector(vec![-2.0], vec![2.0])) };
        q.task.job_id = "job-1".into();
        q
    };
    let (stream, _rx) = std::sync::mpsc::sync_channel(1);
    in_flight(&hub, "w", Queued { stream: Some(stream), ..job_task() }, &slots);
    // The other slot runs one of the job's evaluation tasks: the next
    // one waits for it, which ends; the job is not short of a slot.
    in_flight(&hub, "w", job_task(), &slots);
    hub.queue.push_back(job_task());
    assert_eq!(hub.waiting_for("job-1"), None);
    // With actors in both slots, nothing the job waits for ever ends.
    hub.inflight.retain(|_, e| e.queued.stream.is_some());
    let (stream, _rx) = std::sync::mpsc::sync_channel(1);
    in_flight(&hub, "w", Queued { stream: Some(stream), ..job_task() }, &slots);
    let said = hub.waiting_for("job-1").expect("a reason");
    assert!(said.starts_with("waiting for a free slot: its 2 actor task(s)"), "{said}");
}

#[tokio::test(start_paused = true)]
async fn a_task_waits_a_moment_for_the_worker_that_holds_its_environments() {
    let hub = Hub::default();
    let (a, b) = (worker(&["CartPole-v1"]), worker(&["CartPole-v1"]));
    hub.workers.insert("a".into(), a.clone());
    hub.workers.insert("b".into(), b.clone());
    let mut task = queued("CartPole-v1", 4, Space::Discrete { n: 2 });
    task.prefer = Some("a".into());
    assert!(hub.takes("a", &a, &task) && !hub.takes("b", &b, &task), "a holds its stream: b waits");
    tokio::time::advance(AFFINITY_WAIT - Duration::from_millis(1)).await;
    assert!(!hub.takes("b", &b, &task), "b still waits");
    // After AFFINITY_WAIT in the queue anyone may run it (from a reset).
    tokio::time::advance(Duration::from_millis(1)).await;
    assert!(hub.takes("b", &b, &task));
    // A preferred worker that went away holds nothing back.
    task.queued_at = Instant::now();
    hub.workers.remove("a");
    assert!(hub.takes("b", &b, &task));
}

#[tokio::test(start_paused = true)]
async fn a_queued_task_goes_to_another_worker_once_its_preferred_one_stays_busy() {
    let hub = Hub::new();
    let busy = FakeWorker::connect(&hub, "a", 1);
    let mut other = FakeWorker::connect(&hub, "b", 1);
    let weights = Arc::new(pb::PolicyWeights { job_id: "job-1".into(), version: 1, ..Default::default() });
    let shape = Arc::new(TaskShape { obs_dim: 4, action_space: Space::Discrete { n: 2 }, packing: None, env_model: None });
    // Both tasks prefer a, which has one slot: the second goes to b, but
    // only after AFFINITY_WAIT.
    let task = HubTask { prefer: Some("a".into()), ..cartpole_tasks("job-1", 1, Duration::from_secs(60)).remove(0) };
    let hub2 = hub.clone();
    let job = tokio::spawn(async move { hub2.run_tasks(vec![task.clone(), task], weights, shape, &CancellationToken::new(), None).await });
    let started = Instant::now();
    let second = other.task().await;
    let waited = started.elapsed();
    assert!(waited >= AFFINITY_WAIT && waited < AFFINITY_WAIT * 2, "b took it after {waited:?}");
    other.finish(&hub, &second).unwrap();
    drop(busy);
    job.abort();
}

#[test]
fn a_job_says_which_worker_it_waits_for() {
    let hub = Hub::default();
    let task = queued("LunarLander-v3", 8, Space::Discrete { n: 4 });
    let (reply, _keep) = mpsc::unbounded_channel();
    let mut task = Queued { reply, ..task };
    task.task.job_id = "job-1".into();
    hub.queue.push_back(task);
    assert_eq!(hub.waiting_for("job-1").as_deref(), Some("waiting for workers: none is connected"));
    hub.workers.insert("w1".into(), worker(&["CartPole-v1"]));
    assert_eq!(
        hub.waiting_for("job-1").as_deref(),
        Some("waiting for a worker that serves LunarLander-v3 (connected: w1: it serves CartPole-v1)")
    );
    hub.workers.insert("w2".into(), worker(&["LunarLander-v3"]));
    assert_eq!(hub.waiting_for("job-1"), None);
}

/// `n` one-env, one-episode tasks of `job` with its weights and the shape
/// of CartPole.
fn cartpole_tasks(job: &str, n: usize, timeout: Duration) -> Vec<HubTask> {
    let wire = pb::RolloutTask {
        job_id: job.into(),
        env_id: "CartPole-v1".into(),
        env_options_json: "{}".into(),
        num_envs: 1,
        episodes_per_env: 1,
        ..Default::default()
    };
    (0..n).map(|_| HubTask { wire: wire.clone(), timeout, prefer: None }).collect()
}

#[tokio::test]
async fn a_pop_drops_the_stopped_jobs_tasks_it_passes_and_looks_no_further_than_the_one_it_takes() {
    let queue = super::queue::TaskQueue::default();
    let (running, _job) = mpsc::unbounded_channel();
    let (stopped, ended) = mpsc::unbounded_channel();
    drop(ended);
    let task = |id: u64, reply: &mpsc::UnboundedSender<_>| {
        let mut q = Queued { reply: reply.clone(), ..queued("CartPole-v1", 4, Space::Discrete { n: 2 }) };
        q.task.task_id = id;
        q
    };
    let ids = |queue: &super::queue::TaskQueue| queue.items().iter().map(|q| q.task.task_id).collect::<Vec<_>>();
    queue.push_all([task(1, &stopped), task(2, &running), task(3, &stopped), task(4, &running), task(5, &stopped)]);
    let taken = queue.pop(|q| q.task.task_id % 2 == 0 && q.task.task_id > 2).await;
    assert_eq!(taken.task.task_id, 4);
    assert_eq!(ids(&queue), [2, 5], "1 and 3 were passed and dropped; 5, past the one taken, was not looked at");
    assert_eq!(queue.pop(|_| true).await.task.task_id, 2);
    let nothing = tokio::time::timeout(Duration::from_millis(10), queue.pop(|_| true)).await;
    assert!(nothing.is_err() && ids(&queue).is_empty(), "5 was dropped on the next look");
}
