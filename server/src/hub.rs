//! The worker registry and the scheduler.
//!
//! Every connected worker has one bidirectional stream (RolloutService) and a
//! number of slots. Jobs put rollout tasks on one shared queue; each worker's
//! dispatcher takes a task whenever one of its slots is free, sends the
//! policy weights first if that worker has not got that version yet, and
//! keeps the task in flight until its TaskDone arrives. A worker that
//! disconnects has its in-flight tasks put back at the head of the queue, so
//! another worker runs them: workers hold nothing that matters.

use std::collections::{HashMap, VecDeque};
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use dashmap::DashMap;
use futures::Stream;
use irl_core::{Segment, Space};
use irl_proto::v1 as pb;
use tokio::sync::{Notify, OwnedSemaphorePermit, Semaphore, mpsc};
use tokio_util::sync::CancellationToken;
use tonic::{Request, Response, Status, Streaming};
use tracing::{info, warn};

use crate::metrics::METRICS;

/// What every trajectory of a task must look like, and what a worker needs
/// besides the policy to run it.
#[derive(Clone, Debug)]
pub(crate) struct TaskShape {
    pub obs_dim: usize,
    pub action_space: Space,
    /// The dynamics model of a learned environment, sent to each worker
    /// once per job before its first task.
    pub env_model: Option<Arc<pb::EnvModel>>,
}

/// The result of one task, in the order the job listed its tasks.
#[derive(Debug)]
pub(crate) struct TaskResult {
    /// The task's id: with each segment's index, what makes delivery
    /// idempotent (a requeued task keeps it).
    pub task_id: u64,
    pub segments: Vec<Segment>,
}

#[derive(Debug, thiserror::Error)]
pub(crate) enum RunError {
    #[error("cancelled")]
    Cancelled,
    #[error("a worker could not run the task: {0}")]
    TaskFailed(String),
}

enum Outcome {
    Done { index: usize, result: TaskResult },
    Failed { reason: String },
}

struct Queued {
    task: pb::RolloutTask,
    index: usize,
    weights: Arc<pb::PolicyWeights>,
    shape: Arc<TaskShape>,
    reply: mpsc::UnboundedSender<Outcome>,
    /// When the job queued it (irl_policy_age_seconds measures from here).
    queued_at: std::time::Instant,
}

struct Inflight {
    worker_id: String,
    queued: Queued,
    segments: Vec<Segment>,
    _slot: OwnedSemaphorePermit,
}

/// What `irl-server` knows about a connected worker.
#[derive(Clone, Debug)]
pub(crate) struct WorkerInfo {
    pub slots: u32,
}

#[derive(Default)]
struct TaskQueue {
    items: Mutex<VecDeque<Queued>>,
    changed: Notify,
}

impl TaskQueue {
    fn push_back(&self, q: Queued) {
        self.items.lock().unwrap().push_back(q);
        self.changed.notify_waiters();
    }

    fn push_front(&self, q: Queued) {
        self.items.lock().unwrap().push_front(q);
        self.changed.notify_waiters();
    }

    /// The next task whose job still waits for it (a cancelled job's tasks
    /// are dropped here).
    async fn pop(&self) -> Queued {
        loop {
            let changed = self.changed.notified();
            {
                let mut items = self.items.lock().unwrap();
                while let Some(q) = items.pop_front() {
                    if !q.reply.is_closed() {
                        return q;
                    }
                }
            }
            changed.await;
        }
    }
}

#[derive(Default)]
pub(crate) struct Hub {
    workers: DashMap<String, WorkerInfo>,
    queue: TaskQueue,
    inflight: DashMap<u64, Inflight>,
    next_task_id: AtomicU64,
    next_worker_id: AtomicU64,
    /// Tasks handed to another worker after theirs went away, per job.
    reassigned: DashMap<String, u64>,
    /// Cancelled when the server shuts down: every session's stream to its
    /// worker ends, so workers let go (and reconnect to the next server)
    /// instead of holding the shutdown open.
    closing: CancellationToken,
}

impl Hub {
    pub(crate) fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// Runs `tasks` on whatever workers are connected (waiting for some if
    /// none are) and returns their results in order.
    pub(crate) async fn run_tasks(
        &self,
        tasks: Vec<pb::RolloutTask>,
        weights: Arc<pb::PolicyWeights>,
        shape: Arc<TaskShape>,
        cancel: &CancellationToken,
    ) -> Result<Vec<TaskResult>, RunError> {
        let (reply, mut outcomes) = mpsc::unbounded_channel();
        let n = tasks.len();
        for (index, mut task) in tasks.into_iter().enumerate() {
            task.task_id = self.next_task_id.fetch_add(1, Ordering::Relaxed) + 1;
            self.queue.push_back(Queued {
                task,
                index,
                weights: weights.clone(),
                shape: shape.clone(),
                reply: reply.clone(),
                queued_at: std::time::Instant::now(),
            });
        }
        drop(reply);
        let mut results: Vec<Option<TaskResult>> = (0..n).map(|_| None).collect();
        let mut remaining = n;
        while remaining > 0 {
            tokio::select! {
                _ = cancel.cancelled() => return Err(RunError::Cancelled),
                outcome = outcomes.recv() => match outcome {
                    Some(Outcome::Done { index, result }) => {
                        if results[index].replace(result).is_none() {
                            remaining -= 1;
                        }
                    }
                    Some(Outcome::Failed { reason }) => return Err(RunError::TaskFailed(reason)),
                    None => unreachable!("queued tasks hold a reply sender until they are answered"),
                }
            }
        }
        Ok(results.into_iter().map(|r| r.expect("all answered")).collect())
    }

    /// (connected workers, their slots, tasks queued, tasks in flight), for
    /// the metrics.
    pub(crate) fn load(&self) -> (usize, u64, usize, usize) {
        let slots = self.workers.iter().map(|w| w.slots as u64).sum();
        (self.workers.len(), slots, self.queue.items.lock().unwrap().len(), self.inflight.len())
    }

    /// Why `job_id` cannot progress right now, if it cannot: it has tasks
    /// queued and no worker is connected to run them.
    pub(crate) fn waiting_for(&self, job_id: &str) -> Option<String> {
        let queued = self.queue.items.lock().unwrap().iter().any(|q| q.task.job_id == job_id);
        (queued && self.workers.is_empty()).then(|| "waiting for workers: none is connected".to_string())
    }

    /// Ends every worker session (server shutdown).
    pub(crate) fn close_sessions(&self) {
        self.closing.cancel();
    }

    /// Tasks of `job_id` requeued because their worker went away.
    pub(crate) fn reassigned(&self, job_id: &str) -> u64 {
        self.reassigned.get(job_id).map(|n| *n).unwrap_or(0)
    }

    /// Puts a disconnected worker's in-flight tasks back on the queue.
    fn requeue_tasks_of(&self, worker_id: &str) {
        let ids: Vec<u64> = self.inflight.iter().filter(|e| e.value().worker_id == worker_id).map(|e| *e.key()).collect();
        for id in ids {
            if let Some((_, inflight)) = self.inflight.remove(&id) {
                info!(task_id = id, worker_id, "requeueing task of a disconnected worker");
                *self.reassigned.entry(inflight.queued.task.job_id.clone()).or_default() += 1;
                METRICS.tasks_reassigned.inc();
                self.queue.push_front(inflight.queued);
            }
        }
    }

    /// Feeds the queue to one worker: one task per free slot.
    async fn dispatch(self: Arc<Self>, worker_id: String, slots: Arc<Semaphore>, out: mpsc::Sender<Result<pb::ServerMessage, Status>>) {
        let mut sent_versions: HashMap<String, u64> = HashMap::new();
        let mut sent_models: std::collections::HashSet<String> = Default::default();
        loop {
            let Ok(slot) = slots.clone().acquire_owned().await else { return };
            let queued = self.queue.pop().await;
            let job_id = queued.task.job_id.clone();
            let needs_weights = sent_versions.get(&job_id) != Some(&queued.weights.version);
            let weights = queued.weights.clone();
            let queued_model = queued.shape.env_model.clone();
            let task = queued.task.clone();
            let task_id = task.task_id;
            self.inflight.insert(task_id, Inflight { worker_id: worker_id.clone(), queued, segments: Vec::new(), _slot: slot });
            if let Some(model) = queued_model.filter(|_| !sent_models.contains(&job_id)) {
                let msg = pb::ServerMessage { msg: Some(pb::server_message::Msg::EnvModel((*model).clone())) };
                if out.send(Ok(msg)).await.is_err() {
                    return;
                }
                sent_models.insert(job_id.clone());
            }
            if needs_weights {
                let msg = pb::ServerMessage { msg: Some(pb::server_message::Msg::Weights((*weights).clone())) };
                if out.send(Ok(msg)).await.is_err() {
                    return;
                }
                sent_versions.insert(job_id, weights.version);
            }
            if out.send(Ok(pb::ServerMessage { msg: Some(pb::server_message::Msg::Task(task)) })).await.is_err() {
                return;
            }
        }
    }

    /// Handles one message from a worker. An error is a protocol violation:
    /// the worker is disconnected with that reason.
    fn on_worker_message(&self, worker_id: &str, msg: pb::WorkerMessage) -> Result<(), Violation> {
        use pb::worker_message::Msg;
        match msg.msg {
            None => Err(Violation("empty message".into())),
            Some(Msg::Hello(_)) => Err(Violation("hello sent twice".into())),
            Some(Msg::Trajectory(t)) => {
                let mut entry =
                    self.inflight.get_mut(&t.task_id).ok_or_else(|| Violation(format!("trajectory for unknown task {}", t.task_id)))?;
                if entry.worker_id != worker_id {
                    return Err(Violation(format!("trajectory for task {} of another worker", t.task_id)));
                }
                // A task's segments are bounded by what it asked for, so a
                // worker cannot grow the server's memory past its tasks.
                let task = &entry.queued.task;
                let expected = entry.segments.len() as u32;
                let max_segments =
                    task.num_envs.saturating_mul(if task.episodes_per_env > 0 { task.episodes_per_env } else { task.steps_per_env });
                if expected >= max_segments {
                    return Err(Violation(format!("task {}: more segments than its {} envs can produce", t.task_id, task.num_envs)));
                }
                let segment = decode_trajectory(t, task, &entry.queued.shape, expected)?;
                if task.episodes_per_env == 0 {
                    let steps: usize = entry.segments.iter().map(Segment::len).sum::<usize>() + segment.len();
                    let budget = task.num_envs as usize * task.steps_per_env as usize;
                    if steps > budget {
                        return Err(Violation(format!("task {}: {steps} env steps sent, the task asked for {budget}", task.task_id)));
                    }
                }
                entry.segments.push(segment);
                Ok(())
            }
            Some(Msg::Done(done)) => {
                let inflight = self.take_inflight(worker_id, done.task_id, "done")?;
                if inflight.segments.len() as u32 != done.segments {
                    return Err(Violation(format!(
                        "task {}: done says {} segments, {} arrived",
                        done.task_id,
                        done.segments,
                        inflight.segments.len()
                    )));
                }
                let steps: u64 = inflight.segments.iter().map(|s| s.len() as u64).sum();
                if steps != done.env_steps {
                    return Err(Violation(format!("task {}: done says {} env steps, segments hold {steps}", done.task_id, done.env_steps)));
                }
                METRICS.tasks_done.inc();
                METRICS.trajectories.inc_by(inflight.segments.len() as u64);
                METRICS.env_steps.inc_by(steps);
                METRICS.policy_age.observe(inflight.queued.queued_at.elapsed().as_secs_f64());
                let result = TaskResult { task_id: done.task_id, segments: inflight.segments };
                let _ = inflight.queued.reply.send(Outcome::Done { index: inflight.queued.index, result });
                Ok(())
            }
            Some(Msg::Failed(failed)) => {
                let inflight = self.take_inflight(worker_id, failed.task_id, "failure")?;
                warn!(task_id = failed.task_id, worker_id, reason = %failed.reason, "task failed on worker");
                let _ = inflight.queued.reply.send(Outcome::Failed { reason: failed.reason });
                Ok(())
            }
        }
    }
}

impl Hub {
    /// Removes task `task_id` from the in-flight table if this worker runs it.
    fn take_inflight(&self, worker_id: &str, task_id: u64, what: &str) -> Result<Inflight, Violation> {
        self.inflight
            .remove_if(&task_id, |_, inflight| inflight.worker_id == worker_id)
            .map(|(_, inflight)| inflight)
            .ok_or_else(|| Violation(format!("{what} for task {task_id} that is not in flight on this worker")))
    }
}

/// Checks a trajectory against its task and turns it into a [`Segment`].
fn decode_trajectory(t: pb::Trajectory, task: &pb::RolloutTask, shape: &TaskShape, expected_index: u32) -> Result<Segment, Violation> {
    let where_ = format!("task {} segment {}", t.task_id, t.segment_index);
    if t.policy_version != task.policy_version {
        return Err(Violation(format!("{where_}: policy version {} but the task is for {}", t.policy_version, task.policy_version)));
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
    let actions = match &shape.action_space {
        Space::Discrete { .. } => {
            if !t.continuous_actions.is_empty() || t.discrete_actions.len() != n {
                return Err(Violation(format!("{where_}: a discrete action space needs {n} discrete_actions and no continuous ones")));
            }
            t.discrete_actions.iter().map(|a| *a as f32).collect()
        }
        Space::Box { .. } => {
            if !t.discrete_actions.is_empty() {
                return Err(Violation(format!("{where_}: a continuous action space takes no discrete_actions")));
            }
            t.continuous_actions
        }
    };
    let segment = Segment {
        env_index: t.env_index,
        observations: t.observations,
        actions,
        log_probs: t.log_probs,
        env_rewards: t.env_rewards,
        final_observation: t.final_observation,
        terminated: t.terminated,
        truncated: t.truncated,
        starts_episode: t.starts_episode,
        episode_metrics: t.episode_metrics.into_iter().collect::<std::collections::BTreeMap<_, _>>().into_iter().collect(),
    };
    segment.validate(shape.obs_dim, &shape.action_space).map_err(|e| Violation(format!("{where_}: {e}")))?;
    Ok(segment)
}

/// What a worker sent that breaks the protocol: its session is ended with this.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct Violation(String);

/// The gRPC face of the hub.
pub(crate) struct RolloutApi {
    pub hub: Arc<Hub>,
}

type ServerStream = Pin<Box<dyn Stream<Item = Result<pb::ServerMessage, Status>> + Send>>;

#[tonic::async_trait]
impl pb::rollout_service_server::RolloutService for RolloutApi {
    type SessionStream = ServerStream;

    async fn session(&self, request: Request<Streaming<pb::WorkerMessage>>) -> Result<Response<Self::SessionStream>, Status> {
        let mut inbound = request.into_inner();
        let hello = match inbound.message().await? {
            Some(pb::WorkerMessage { msg: Some(pb::worker_message::Msg::Hello(h)) }) => h,
            _ => return Err(Status::invalid_argument("hello: the first message on the stream must be a WorkerHello")),
        };
        if hello.slots == 0 || hello.slots > 4096 {
            return Err(Status::invalid_argument(format!("hello.slots: must be in 1..=4096, got {}", hello.slots)));
        }
        let hub = self.hub.clone();
        let worker_id = format!("w{}", hub.next_worker_id.fetch_add(1, Ordering::Relaxed) + 1);
        let info = WorkerInfo { slots: hello.slots };
        hub.workers.insert(worker_id.clone(), info);
        info!(worker_id, name = %hello.name, slots = hello.slots, connected = hub.workers.len(), "worker connected");

        let (out, rx) = mpsc::channel::<Result<pb::ServerMessage, Status>>(64);
        let welcome = pb::ServerMessage { msg: Some(pb::server_message::Msg::Welcome(pb::Welcome { worker_id: worker_id.clone() })) };
        let _ = out.send(Ok(welcome)).await;
        let slots = Arc::new(Semaphore::new(hello.slots as usize));
        let dispatcher = tokio::spawn(hub.clone().dispatch(worker_id.clone(), slots.clone(), out.clone()));

        tokio::spawn(async move {
            let reason = loop {
                match inbound.message().await {
                    Ok(Some(msg)) => {
                        if let Err(Violation(reason)) = hub.on_worker_message(&worker_id, msg) {
                            warn!(worker_id, %reason, "disconnecting worker: protocol violation");
                            let _ = out.send(Err(Status::invalid_argument(reason.clone()))).await;
                            break reason;
                        }
                    }
                    Ok(None) => break "stream closed".to_string(),
                    Err(status) => break format!("stream error: {}", status.message()),
                }
            };
            dispatcher.abort();
            let _ = dispatcher.await;
            slots.close();
            hub.workers.remove(&worker_id);
            hub.requeue_tasks_of(&worker_id);
            info!(worker_id, %reason, connected = hub.workers.len(), "worker disconnected");
        });
        let stream =
            futures::StreamExt::take_until(tokio_stream::wrappers::ReceiverStream::new(rx), self.hub.closing.clone().cancelled_owned());
        Ok(Response::new(Box::pin(stream)))
    }
}
