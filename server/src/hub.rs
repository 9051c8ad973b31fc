//! The worker registry and the scheduler.
//!
//! Every connected worker has one bidirectional stream (RolloutService) and a
//! number of slots. Jobs put rollout tasks on one shared queue; each worker's
//! dispatcher takes a task whenever one of its slots is free, sends the
//! policy weights first if that worker has not got that version yet, and
//! keeps the task in flight until its TaskDone arrives. A worker that
//! disconnects has its in-flight tasks put back at the head of the queue, so
//! another worker runs them: workers hold nothing that matters.
//!
//! Every bound a worker could otherwise break holds here: a task in flight
//! past its deadline is taken back (CancelTask) and tried elsewhere; a task
//! that fails, times out or loses its worker too often fails its job with
//! the reason instead of going round for ever; a job that stops (cancelled,
//! failed, out of time) takes its tasks back from the workers at once; and
//! an answer that delivers less than its task asked for is a violation.

use std::collections::{HashMap, VecDeque};
use std::pin::Pin;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dashmap::DashMap;
use futures::Stream;
use irl_core::{Segment, Space};
use irl_proto::v1 as pb;
use tokio::sync::{Notify, OwnedSemaphorePermit, Semaphore, mpsc};
use tokio_util::sync::CancellationToken;
use tonic::{Request, Response, Status, Streaming};
use tracing::{info, warn};

use crate::metrics::METRICS;

mod actors;
pub(crate) mod live;
pub(crate) use actors::{ActorFleet, ActorSegment};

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
    pub segments: Vec<Segment>,
    /// Who ran it (a later task of its environment stream prefers it).
    pub worker_id: String,
}

#[derive(Debug, thiserror::Error)]
pub(crate) enum RunError {
    #[error("cancelled")]
    Cancelled,
    /// The job's wall-time deadline passed while its tasks ran.
    #[error("past the job's deadline")]
    PastDeadline,
    #[error("a worker could not run the task: {0}")]
    TaskFailed(String),
}

/// Tries of one task, by kind of miss, and how many of each its job
/// tolerates: a TaskFailed or a missed deadline is likely the task's own
/// fault and fails the job on the third; a worker that went away (killed,
/// restarted) is not, and fails it only on the tenth.
#[derive(Clone, Copy, Debug, Default)]
struct Misses {
    failed: u32,
    lost: u32,
}

const MAX_FAILURES: u32 = 3;
const MAX_LOSSES: u32 = 10;

/// How often in-flight tasks are checked against their deadlines.
const DEADLINE_CHECK: Duration = Duration::from_millis(250);

/// One task a job asks for: what the worker gets, and how long it may take
/// once a worker has it.
#[derive(Clone, Debug)]
pub(crate) struct HubTask {
    pub(crate) wire: pb::RolloutTask,
    pub(crate) timeout: Duration,
    /// The worker to run it while that worker is connected (it holds the
    /// task's environments, `RolloutTask.env_stream`); others take it only
    /// after [`AFFINITY_WAIT`] in the queue.
    pub(crate) prefer: Option<String>,
}

/// A worker that sent a job a trajectory this recently counts as its
/// (JobInfo.workers).
const WORKED_RECENTLY: Duration = Duration::from_secs(10);

/// How long a task waits for its preferred worker's free slot before any
/// worker may take it (its episodes then start anew there).
const AFFINITY_WAIT: Duration = Duration::from_secs(2);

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
    queued_at: Instant,
    timeout: Duration,
    misses: Misses,
    /// Workers this task failed on: it goes to another worker first.
    failed_on: Vec<String>,
    /// Its environment as workers make it ([`EnvOfTask`]), worked out once
    /// for the scheduler's every look at the queue.
    env: EnvOfTask,
    /// An actor's: where its segments go as they arrive ([`actors`]).
    stream: Option<std::sync::mpsc::SyncSender<ActorSegment>>,
    /// [`HubTask::prefer`].
    prefer: Option<String>,
    /// A live task's: where its frames go, and whose controls it obeys.
    live: Option<live::LiveLink>,
}

/// A task's environment as a worker makes it.
#[derive(Clone, Debug)]
struct EnvOfTask {
    /// Its id and options: what a worker that cannot run it is refused.
    key: String,
    /// Made with no option but the time limit: the spaces a worker
    /// described (made without options) are the task's.
    plain: bool,
}

impl EnvOfTask {
    fn of(task: &pb::RolloutTask) -> Self {
        let options = serde_json::from_str::<serde_json::Map<String, serde_json::Value>>(&task.env_options_json);
        let plain = options.is_ok_and(|o| o.keys().all(|k| k == "max_episode_steps"));
        // A live task is its own kind: a worker that cannot run one (the
        // Python SDK's) still runs the job's other tasks.
        let live = if task.live { " (live)" } else { "" };
        Self { key: format!("{} {}{live}", task.env_id, task.env_options_json), plain }
    }
}

/// A worker's session, as the hub talks to it.
type SessionSender = mpsc::Sender<Result<pb::ServerMessage, Status>>;

struct Inflight {
    queued: Queued,
    segments: Vec<Segment>,
    /// An actor's segments passed on so far (it keeps none).
    streamed: u32,
    held: Held,
}

/// Who holds an in-flight task, and until when.
struct Held {
    worker_id: String,
    deadline: Instant,
    session: SessionSender,
    slot: OwnedSemaphorePermit,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Miss {
    /// The worker said it failed, or did not finish in time.
    Failed,
    /// The worker went away.
    Lost,
}

/// On the way out of [`Hub::run_tasks`], however it ends: the batch's
/// tasks still queued are dropped and those in flight taken back, so a
/// stopped job holds no worker's slot.
struct TakeBack<'a> {
    hub: &'a Hub,
    reply: mpsc::UnboundedSender<Outcome>,
}

impl Drop for TakeBack<'_> {
    fn drop(&mut self) {
        self.hub.take_back(&self.reply);
    }
}

/// A task taken back from the worker that ran it (its job stopped, or it
/// ran past its deadline). Until the worker answers it, the slot it holds
/// stays taken: a worker that never answers gets no more work on it.
struct Abandoned {
    worker_id: String,
    _slot: OwnedSemaphorePermit,
}

/// What `irl-server` knows about a connected worker: what it serves, and
/// what it said it cannot run.
#[derive(Debug)]
pub(crate) struct WorkerInfo {
    pub slots: u32,
    /// The worker's own name and release, as its hello says.
    name: String,
    version: String,
    connected_unix_ms: i64,
    /// When it last sent a message.
    last_seen_unix_ms: AtomicI64,
    serves: Vec<String>,
    /// Spaces by env id, for the envs whose spaces the worker described.
    spaces: HashMap<String, (Space, Space)>,
    /// Reasons by [`env_key`], for the environments (with options) this
    /// worker answered FAILURE_KIND_UNSUPPORTED.
    cannot: Mutex<HashMap<String, String>>,
    /// Tasks it answered with a TaskDone the hub accepted.
    tasks_done: AtomicU64,
}

/// Why a worker does not take a task; None if it would.
impl WorkerInfo {
    fn refusal(&self, q: &Queued) -> Option<String> {
        let env = q.task.env_id.as_str();
        if !self.serves(env) {
            return Some(format!("it serves {}", self.serves.join(", ")));
        }
        if let Some(reason) = self.cannot.lock().unwrap().get(&q.env.key) {
            return Some(format!("it cannot: {reason}"));
        }
        // Described spaces are those of the environment made without
        // options: a task with options (LunarLander's continuous = true)
        // may have others, which the worker checks itself.
        if let Some((obs, act)) = self.spaces.get(env).filter(|_| q.env.plain) {
            let (want_obs, want_act) = (q.shape.obs_dim, &q.shape.action_space);
            let same_act = act.is_discrete() == want_act.is_discrete() && act.encoded_dim() == want_act.encoded_dim();
            if obs.flat_dim() != want_obs || !same_act {
                return Some(format!(
                    "it serves {env} with {}-number observations and {} actions, the job has {want_obs} and {}",
                    obs.flat_dim(),
                    act.describe(),
                    want_act.describe()
                ));
            }
        }
        None
    }

    fn serves(&self, env: &str) -> bool {
        self.serves.iter().any(|id| match id.strip_suffix('*') {
            Some(prefix) => env.starts_with(prefix),
            None => id == env,
        })
    }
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

    /// The first task a worker `takes` whose job still waits for it (a
    /// cancelled job's tasks are dropped here). Tasks it does not take stay
    /// queued, in order, for other workers.
    async fn pop(&self, takes: impl Fn(&Queued) -> bool) -> Queued {
        loop {
            let changed = self.changed.notified();
            {
                let mut items = self.items.lock().unwrap();
                items.retain(|q| !q.reply.is_closed());
                if let Some(at) = items.iter().position(&takes) {
                    return items.remove(at).expect("position is in range");
                }
            }
            // A task waiting for its preferred worker is anyone's after
            // AFFINITY_WAIT: look again then even if nothing changed.
            let _ = tokio::time::timeout(AFFINITY_WAIT, changed).await;
        }
    }
}

#[derive(Default)]
pub(crate) struct Hub {
    workers: DashMap<String, Arc<WorkerInfo>>,
    queue: TaskQueue,
    inflight: DashMap<u64, Inflight>,
    abandoned: DashMap<u64, Abandoned>,
    next_task_id: AtomicU64,
    next_worker_id: AtomicU64,
    /// Tasks handed to another worker after theirs went away, per job.
    reassigned: DashMap<String, u64>,
    /// The newest weights of each job that runs actors.
    latest: DashMap<String, Arc<pb::PolicyWeights>>,
    /// When each worker last sent a job a trajectory, by (job, worker).
    worked_for: DashMap<(String, String), Instant>,
    /// The newest policy each job sent out, for its live episodes.
    policies: DashMap<String, Arc<pb::PolicyWeights>>,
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
    /// none are) and returns their results in order. However it ends, no
    /// task of these stays with a worker.
    pub(crate) async fn run_tasks(
        &self,
        tasks: Vec<HubTask>,
        weights: Arc<pb::PolicyWeights>,
        shape: Arc<TaskShape>,
        cancel: &CancellationToken,
        deadline: Option<Instant>,
    ) -> Result<Vec<TaskResult>, RunError> {
        self.note_policy(&weights);
        self.run_queued(tasks, weights, shape, cancel, deadline, None).await
    }

    /// [`Hub::run_tasks`], each task sent its frames to `live` if given.
    async fn run_queued(
        &self,
        tasks: Vec<HubTask>,
        weights: Arc<pb::PolicyWeights>,
        shape: Arc<TaskShape>,
        cancel: &CancellationToken,
        deadline: Option<Instant>,
        live: Option<live::LiveLink>,
    ) -> Result<Vec<TaskResult>, RunError> {
        check_deliverable(&weights)?;
        let (reply, mut outcomes) = mpsc::unbounded_channel();
        let n = tasks.len();
        for (index, HubTask { mut wire, timeout, prefer }) in tasks.into_iter().enumerate() {
            wire.task_id = self.new_task_id();
            let (weights, shape, reply) = (weights.clone(), shape.clone(), reply.clone());
            let queued_at = Instant::now();
            let env = EnvOfTask::of(&wire);
            self.queue.push_back(Queued {
                task: wire,
                index,
                weights,
                shape,
                reply,
                queued_at,
                timeout,
                misses: Misses::default(),
                failed_on: vec![],
                env,
                stream: None,
                prefer,
                live: live.clone(),
            });
        }
        let _taken_back_on_exit = TakeBack { hub: self, reply };
        let past_deadline = async {
            match deadline {
                Some(at) => tokio::time::sleep_until(at.into()).await,
                None => std::future::pending().await,
            }
        };
        tokio::pin!(past_deadline);
        let mut results: Vec<Option<TaskResult>> = (0..n).map(|_| None).collect();
        let mut remaining = n;
        while remaining > 0 {
            tokio::select! {
                _ = cancel.cancelled() => return Err(RunError::Cancelled),
                _ = &mut past_deadline => return Err(RunError::PastDeadline),
                outcome = outcomes.recv() => match outcome {
                    Some(Outcome::Done { index, result }) => {
                        if results[index].replace(result).is_none() {
                            remaining -= 1;
                        }
                    }
                    Some(Outcome::Failed { reason }) => return Err(RunError::TaskFailed(reason)),
                    None => unreachable!("TakeBack holds a reply sender"),
                }
            }
        }
        Ok(results.into_iter().map(|r| r.expect("all answered")).collect())
    }

    fn new_task_id(&self) -> u64 {
        self.next_task_id.fetch_add(1, Ordering::Relaxed) + 1
    }

    /// Drops the queued tasks answering to `reply` and takes back those in
    /// flight.
    fn take_back(&self, reply: &mpsc::UnboundedSender<Outcome>) {
        self.queue.items.lock().unwrap().retain(|q| !q.reply.same_channel(reply));
        let ours: Vec<u64> = self.inflight.iter().filter(|e| e.queued.reply.same_channel(reply)).map(|e| *e.key()).collect();
        for id in ours {
            if let Some((_, inflight)) = self.inflight.remove(&id) {
                self.abandon(id, inflight.held);
            }
        }
    }

    /// Takes a task back from its worker: the worker is told to stop it,
    /// and its late messages about it are ignored.
    fn abandon(&self, task_id: u64, held: Held) {
        let cancel = pb::ServerMessage { msg: Some(pb::server_message::Msg::Cancel(pb::CancelTask { task_id })) };
        // A full or closed session: the worker is gone or will be dropped by
        // its heartbeat; either way the task is no longer its.
        let _ = held.session.try_send(Ok(cancel));
        self.abandoned.insert(task_id, Abandoned { worker_id: held.worker_id, _slot: held.slot });
    }

    /// Puts a task that missed (`failed` or `lost`) on `worker_id` back at
    /// the head of the queue under a new id, or fails its job once it has
    /// missed too often.
    fn retry(&self, mut queued: Queued, missed: Miss, worker_id: &str, reason: &str) {
        let old_id = queued.task.task_id;
        if missed == Miss::Failed {
            queued.failed_on.push(worker_id.to_string());
        }
        let (count, max, what) = match missed {
            Miss::Failed => (&mut queued.misses.failed, MAX_FAILURES, "failed or timed out"),
            Miss::Lost => (&mut queued.misses.lost, MAX_LOSSES, "lost its worker"),
        };
        *count += 1;
        if *count >= max {
            let reason = format!("task {old_id} {what} {max} times; the last time: {reason}");
            let _ = queued.reply.send(Outcome::Failed { reason });
            return;
        }
        if missed == Miss::Lost {
            *self.reassigned.entry(queued.task.job_id.clone()).or_default() += 1;
            METRICS.tasks_reassigned.inc();
        }
        self.requeue(queued);
    }

    /// Puts a task back at the head of the queue under a new id (answers
    /// about the old one are then not mistaken for it).
    fn requeue(&self, mut queued: Queued) {
        queued.task.task_id = self.new_task_id();
        self.queue.push_front(queued);
    }

    /// Takes back every in-flight task past its deadline and tries it
    /// elsewhere; runs until the server shuts down.
    pub(crate) async fn enforce_deadlines(self: Arc<Self>) {
        let mut tick = tokio::time::interval(DEADLINE_CHECK);
        loop {
            tokio::select! {
                _ = self.closing.cancelled() => return,
                _ = tick.tick() => {}
            }
            let now = Instant::now();
            let overdue: Vec<u64> = self.inflight.iter().filter(|e| e.held.deadline <= now).map(|e| *e.key()).collect();
            for id in overdue {
                let Some((_, Inflight { queued, held, .. })) = self.inflight.remove_if(&id, |_, i| i.held.deadline <= now) else {
                    continue;
                };
                let reason = format!("worker {} did not finish it within {:.0} s", held.worker_id, queued.timeout.as_secs_f64());
                warn!(task_id = id, worker_id = %held.worker_id, "task past its deadline: taken back");
                let worker_id = held.worker_id.clone();
                self.abandon(id, held);
                self.retry(queued, Miss::Failed, &worker_id, &reason);
            }
        }
    }

    /// (connected workers, their slots, tasks queued, tasks in flight), for
    /// the metrics.
    pub(crate) fn load(&self) -> (usize, u64, usize, usize) {
        let slots = self.workers.iter().map(|w| w.slots as u64).sum();
        (self.workers.len(), slots, self.queue.items.lock().unwrap().len(), self.inflight.len())
    }

    /// How many workers work for `job_id`: hold one of its tasks now, or
    /// sent it a trajectory within WORKED_RECENTLY (a job between two
    /// iterations holds no task, yet its workers are its).
    pub(crate) fn workers_running(&self, job_id: &str) -> u32 {
        self.worked_for.retain(|_, at| at.elapsed() < WORKED_RECENTLY * 6);
        let mut holders: std::collections::HashSet<String> =
            self.inflight.iter().filter(|t| t.queued.task.job_id == job_id).map(|t| t.held.worker_id.clone()).collect();
        let recent = self.worked_for.iter().filter(|e| e.key().0 == job_id && e.value().elapsed() < WORKED_RECENTLY);
        holders.extend(recent.filter(|e| self.workers.contains_key(&e.key().1)).map(|e| e.key().1.clone()));
        holders.len() as u32
    }

    /// The connected workers, in the order they connected (ListWorkers).
    pub(crate) fn workers(&self) -> Vec<pb::WorkerStatus> {
        let mut busy: HashMap<String, u32> = HashMap::new();
        for task in self.inflight.iter() {
            *busy.entry(task.held.worker_id.clone()).or_default() += 1;
        }
        let mut workers: Vec<pb::WorkerStatus> = self
            .workers
            .iter()
            .map(|w| pb::WorkerStatus {
                worker_id: w.key().clone(),
                name: w.name.clone(),
                version: w.version.clone(),
                slots: w.slots,
                busy_slots: busy.get(w.key()).copied().unwrap_or(0),
                env_ids: w.serves.clone(),
                tasks_done: w.tasks_done.load(Ordering::Relaxed),
                connected_unix_ms: w.connected_unix_ms,
                last_seen_unix_ms: w.last_seen_unix_ms.load(Ordering::Relaxed),
            })
            .collect();
        workers.sort_by_key(|w| (w.connected_unix_ms, w.worker_id[1..].parse::<u64>().unwrap_or(0)));
        workers
    }

    /// Why `job_id` cannot progress right now, if it cannot: it has tasks
    /// queued and no connected worker would take them.
    pub(crate) fn waiting_for(&self, job_id: &str) -> Option<String> {
        let items = self.queue.items.lock().unwrap();
        let queued = items.iter().find(|q| q.task.job_id == job_id && !q.reply.is_closed())?;
        if self.workers.is_empty() {
            return Some("waiting for workers: none is connected".to_string());
        }
        let mut refusals = Vec::new();
        let mut takers = Vec::new();
        for worker in self.workers.iter() {
            match worker.refusal(queued) {
                None => takers.push((worker.key().clone(), worker.slots)),
                Some(why) => refusals.push(format!("{}: {why}", worker.key())),
            }
        }
        if !takers.is_empty() {
            return self.held_by_own_actors(job_id, &takers);
        }
        refusals.sort();
        let env = &queued.task.env_id;
        let what = if self.workers.iter().any(|w| w.serves(env)) { "can run" } else { "serves" };
        Some(format!("waiting for a worker that {what} {env} (connected: {})", refusals.join("; ")))
    }

    /// Why a job's task waits although workers would take it: the job's own
    /// actors hold every slot of theirs (an off-policy job's evaluations
    /// need a slot beyond its actors). None otherwise: some slot runs other
    /// work (another job's, or this job's own evaluation), which ends.
    fn held_by_own_actors(&self, job_id: &str, takers: &[(String, u32)]) -> Option<String> {
        let busy = |worker: &str| {
            self.inflight.iter().filter(|e| e.held.worker_id == worker).count()
                + self.abandoned.iter().filter(|a| a.worker_id == worker).count()
        };
        if takers.iter().any(|(worker, slots)| busy(worker) < *slots as usize) {
            return None;
        }
        let actors = self.inflight.iter().filter(|e| e.queued.stream.is_some() && e.queued.task.job_id == job_id).count();
        let slots: u32 = takers.iter().map(|(_, slots)| slots).sum();
        (actors > 0 && actors >= slots as usize).then(|| {
            format!(
                "waiting for a free slot: its {actors} actor task(s) run while all {slots} slot(s) of the workers that can run this \
                 task are busy, and its evaluations need one more (connect a worker, or give one more --slots)"
            )
        })
    }

    /// Ends every worker session (server shutdown).    /// Ends every worker session (server shutdown).
    pub(crate) fn close_sessions(&self) {
        self.closing.cancel();
    }

    /// Tasks of `job_id` requeued because their worker went away.
    pub(crate) fn reassigned(&self, job_id: &str) -> u64 {
        self.reassigned.get(job_id).map(|n| *n).unwrap_or(0)
    }

    /// Puts a disconnected worker's in-flight tasks back on the queue, and
    /// forgets the tasks it had been told to stop.
    fn requeue_tasks_of(&self, worker_id: &str, why: &str) {
        self.abandoned.retain(|_, a| a.worker_id != worker_id);
        let ids: Vec<u64> = self.inflight.iter().filter(|e| e.held.worker_id == worker_id).map(|e| *e.key()).collect();
        for id in ids {
            if let Some((_, inflight)) = self.inflight.remove(&id) {
                info!(task_id = id, worker_id, "requeueing task of a disconnected worker");
                self.retry(inflight.queued, Miss::Lost, worker_id, &format!("worker {worker_id}: {why}"));
            }
        }
    }

    /// Whether a worker takes a queued task: one it serves, and not one
    /// that failed on it while another connected worker could take it.
    fn takes(&self, worker_id: &str, worker: &WorkerInfo, q: &Queued) -> bool {
        if worker.refusal(q).is_some() {
            return false;
        }
        let failed_here = q.failed_on.iter().any(|w| w == worker_id);
        if failed_here && self.workers.iter().any(|w| !q.failed_on.contains(w.key()) && w.refusal(q).is_none()) {
            return false;
        }
        // Another worker holds its environments: it waits a while for that one.
        let preferred_elsewhere = q.prefer.as_deref().is_some_and(|p| p != worker_id && self.workers.contains_key(p));
        !preferred_elsewhere || q.queued_at.elapsed() >= AFFINITY_WAIT
    }

    /// Feeds the queue to one worker: one task per free slot.
    async fn dispatch(self: Arc<Self>, worker_id: String, worker: Arc<WorkerInfo>, slots: Arc<Semaphore>, out: SessionSender) {
        let mut sent_versions: HashMap<String, u64> = HashMap::new();
        let mut sent_models: std::collections::HashSet<String> = Default::default();
        loop {
            let Ok(slot) = slots.clone().acquire_owned().await else { return };
            let queued = self.with_newest_weights(self.queue.pop(|q| self.takes(&worker_id, &worker, q)).await);
            let job_id = queued.task.job_id.clone();
            let needs_weights = sent_versions.get(&job_id) != Some(&queued.weights.version);
            let weights = queued.weights.clone();
            let queued_model = queued.shape.env_model.clone();
            let task = queued.task.clone();
            let task_id = task.task_id;
            let held = Held { worker_id: worker_id.clone(), deadline: Instant::now() + queued.timeout, session: out.clone(), slot };
            self.inflight.insert(task_id, Inflight { queued, segments: Vec::new(), streamed: 0, held });
            if let Some(model) = queued_model.filter(|_| !sent_models.contains(&job_id)) {
                let msg = pb::ServerMessage { msg: Some(pb::server_message::Msg::EnvModel((*model).clone())) };
                if out.send(Ok(msg)).await.is_err() {
                    return;
                }
                sent_models.insert(job_id.clone());
            }
            if needs_weights {
                // A worker's actors switch to any newer weights it gets
                // (an evaluation's): their trajectories may carry them.
                self.note_sent(&weights);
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
            Some(Msg::Trajectory(t)) if self.was_taken_from(worker_id, t.task_id) => Ok(()),
            Some(Msg::Frame(f)) if self.was_taken_from(worker_id, f.task_id) => Ok(()),
            Some(Msg::Frame(frame)) => self.on_live_frame(worker_id, frame),
            Some(Msg::Done(pb::TaskDone { task_id, .. }) | Msg::Failed(pb::TaskFailed { task_id, .. }))
                if self.abandoned.remove_if(&task_id, |_, a| a.worker_id == worker_id).is_some() =>
            {
                Ok(())
            }
            Some(Msg::Trajectory(t)) => {
                let mut entry =
                    self.inflight.get_mut(&t.task_id).ok_or_else(|| Violation(format!("trajectory for unknown task {}", t.task_id)))?;
                if entry.held.worker_id != worker_id {
                    return Err(Violation(format!("trajectory for task {} of another worker", t.task_id)));
                }
                self.worked_for.insert((entry.queued.task.job_id.clone(), worker_id.to_string()), Instant::now());
                if entry.queued.stream.is_some() {
                    return self.on_actor_trajectory(&mut entry, t);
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
                let segment = decode_trajectory(t, task, &entry.queued.shape, expected, task.policy_version)?;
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
                if inflight.queued.stream.is_some() {
                    let reason = format!("task {}: an actor task sends no TaskDone", done.task_id);
                    self.retry(inflight.queued, Miss::Failed, worker_id, &format!("worker {worker_id}: {reason}"));
                    return Err(Violation(reason));
                }
                // A refused answer ends the session; its task goes to
                // another worker (a try that failed).
                if let Err(Violation(reason)) = check_done(&done, &inflight.queued.task, &inflight.segments) {
                    self.retry(inflight.queued, Miss::Failed, worker_id, &format!("worker {worker_id}: {reason}"));
                    return Err(Violation(reason));
                }
                let steps: u64 = inflight.segments.iter().map(|s| s.len() as u64).sum();
                METRICS.tasks_done.inc();
                if let Some(worker) = self.workers.get(worker_id) {
                    worker.tasks_done.fetch_add(1, Ordering::Relaxed);
                }
                METRICS.trajectories.inc_by(inflight.segments.len() as u64);
                METRICS.env_steps.inc_by(steps);
                METRICS.policy_age.observe(inflight.queued.queued_at.elapsed().as_secs_f64());
                let result = TaskResult { segments: inflight.segments, worker_id: worker_id.to_string() };
                let _ = inflight.queued.reply.send(Outcome::Done { index: inflight.queued.index, result });
                Ok(())
            }
            Some(Msg::Failed(failed)) => self.on_failed(worker_id, failed),
        }
    }
}

impl Hub {
    /// A worker's TaskFailed: the task goes back on the queue, counted as
    /// the kind of failure says.
    fn on_failed(&self, worker_id: &str, failed: pb::TaskFailed) -> Result<(), Violation> {
        let inflight = self.take_inflight(worker_id, failed.task_id, "failure")?;
        let reason = format!("worker {worker_id}: {}", failed.reason);
        match failed.kind() {
            pb::FailureKind::Unsupported => {
                warn!(task_id = failed.task_id, worker_id, reason = %failed.reason, "worker cannot run this environment");
                if let Some(worker) = self.workers.get(worker_id) {
                    worker.cannot.lock().unwrap().insert(inflight.queued.env.key.clone(), failed.reason.clone());
                }
                self.requeue(inflight.queued);
            }
            // A worker that stops a task it was not told to stop is going
            // away (its own shutdown).
            pb::FailureKind::Stopped => self.retry(inflight.queued, Miss::Lost, worker_id, &reason),
            pb::FailureKind::Unspecified => {
                warn!(task_id = failed.task_id, worker_id, reason = %failed.reason, "task failed on worker");
                self.retry(inflight.queued, Miss::Failed, worker_id, &reason);
            }
        }
        Ok(())
    }

    /// Whether `task_id` was taken back from this worker (its late
    /// trajectories are dropped, not a violation).
    fn was_taken_from(&self, worker_id: &str, task_id: u64) -> bool {
        self.abandoned.get(&task_id).is_some_and(|a| a.worker_id == worker_id)
    }

    /// Removes task `task_id` from the in-flight table if this worker runs it.
    fn take_inflight(&self, worker_id: &str, task_id: u64, what: &str) -> Result<Inflight, Violation> {
        self.inflight
            .remove_if(&task_id, |_, inflight| inflight.held.worker_id == worker_id)
            .map(|(_, inflight)| inflight)
            .ok_or_else(|| Violation(format!("{what} for task {task_id} that is not in flight on this worker")))
    }
}

/// A TaskDone must count what arrived, and deliver all its task asked for.
fn check_done(done: &pb::TaskDone, task: &pb::RolloutTask, segments: &[Segment]) -> Result<(), Violation> {
    if segments.len() as u32 != done.segments {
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
fn check_complete(task: &pb::RolloutTask, segments: &[Segment]) -> Result<(), Violation> {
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

/// Policy weights a worker could not receive fail the job at once, saying
/// why, instead of dropping every worker that tries to take them.
fn check_deliverable(weights: &pb::PolicyWeights) -> Result<(), RunError> {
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
fn decode_trajectory(
    t: pb::Trajectory,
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

/// Bounds on a hello: what a worker may make the server hold for it.
const MAX_SLOTS: u32 = 4096;
const MAX_ENV_IDS: usize = 1024;
const MAX_ID_CHARS: usize = 256;
const MAX_DESCRIBED_DIM: usize = 4096;

impl WorkerInfo {
    /// A worker as its hello describes it, or why the hello is refused.
    fn from_hello(hello: &pb::WorkerHello) -> Result<Self, Status> {
        if hello.slots == 0 || hello.slots > MAX_SLOTS {
            return Err(Status::invalid_argument(format!("hello.slots: must be in 1..={MAX_SLOTS}, got {}", hello.slots)));
        }
        check_version(&hello.version)?;
        let ids = &hello.env_ids;
        if ids.is_empty() || ids.len() > MAX_ENV_IDS {
            return Err(Status::invalid_argument(format!(
                "hello.env_ids: a worker serves 1..={MAX_ENV_IDS} environments, got {}",
                ids.len()
            )));
        }
        if let Some(bad) = ids.iter().find(|id| id.is_empty() || id.chars().count() > MAX_ID_CHARS) {
            return Err(Status::invalid_argument(format!("hello.env_ids: '{bad}' is not an id of 1..={MAX_ID_CHARS} characters")));
        }
        if hello.envs.len() > ids.len() {
            return Err(Status::invalid_argument("hello.envs: more descriptions than env_ids"));
        }
        let mut spaces = HashMap::new();
        for (i, d) in hello.envs.iter().enumerate() {
            let space = |s: &Option<pb::SpaceDescription>, what: &str| {
                space_of(s.as_ref()).map_err(|e| Status::invalid_argument(format!("hello.envs[{i}].{what}: {e}")))
            };
            if !ids.contains(&d.env_id) {
                return Err(Status::invalid_argument(format!("hello.envs[{i}]: '{}' is not one of env_ids", d.env_id)));
            }
            spaces.insert(d.env_id.clone(), (space(&d.observation_space, "observation_space")?, space(&d.action_space, "action_space")?));
        }
        let name: String = hello.name.chars().take(MAX_ID_CHARS).collect();
        let version: String = hello.version.chars().take(MAX_ID_CHARS).collect();
        let now = unix_ms();
        Ok(Self {
            slots: hello.slots,
            name,
            version,
            connected_unix_ms: now,
            last_seen_unix_ms: AtomicI64::new(now),
            serves: ids.clone(),
            spaces,
            cannot: Mutex::default(),
            tasks_done: AtomicU64::new(0),
        })
    }
}

/// Milliseconds since the Unix epoch, now.
pub(crate) fn unix_ms() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}

/// A space as a worker describes it.
fn space_of(d: Option<&pb::SpaceDescription>) -> Result<Space, irl_core::space::InvalidSpace> {
    let d = d.ok_or_else(|| irl_core::space::InvalidSpace("missing".into()))?;
    let space = match d.discrete_n {
        0 => Space::Box { low: d.low.clone(), high: d.high.clone() },
        n => Space::Discrete { n: n as usize },
    };
    space.validate(MAX_DESCRIBED_DIM)?;
    Ok(space)
}

/// A worker of another major.minor release than the server's speaks
/// another protocol revision: refused. A version that is not `x.y.z`
/// (a test harness, a home-made worker) is let in.
fn check_version(theirs: &str) -> Result<(), Status> {
    let release = |v: &str| {
        let mut parts = v.split('.').map(|p| p.parse::<u64>().ok());
        Some((parts.next()??, parts.next()??))
    };
    let ours = env!("CARGO_PKG_VERSION");
    match (release(theirs), release(ours)) {
        (Some(a), Some(b)) if a != b => Err(Status::failed_precondition(format!(
            "hello.version: this worker is irl {theirs} and the server irl {ours}: run a worker of the server's release ({}.{}.x)",
            b.0, b.1
        ))),
        _ => Ok(()),
    }
}

/// What a worker sent that breaks the protocol: its session is ended with this.
#[derive(Debug, PartialEq, thiserror::Error)]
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
        let info = Arc::new(WorkerInfo::from_hello(&hello)?);
        let hub = self.hub.clone();
        let worker_id = format!("w{}", hub.next_worker_id.fetch_add(1, Ordering::Relaxed) + 1);
        hub.workers.insert(worker_id.clone(), info.clone());
        info!(worker_id, name = %hello.name, slots = hello.slots, version = %hello.version, serves = %info.serves.join(","), connected = hub.workers.len(), "worker connected");

        let (out, rx) = mpsc::channel::<Result<pb::ServerMessage, Status>>(64);
        let welcome = pb::ServerMessage { msg: Some(pb::server_message::Msg::Welcome(pb::Welcome { worker_id: worker_id.clone() })) };
        let _ = out.send(Ok(welcome)).await;
        let slots = Arc::new(Semaphore::new(hello.slots as usize));
        let info_seen = info.clone();
        let dispatcher = tokio::spawn(hub.clone().dispatch(worker_id.clone(), info, slots.clone(), out.clone()));

        tokio::spawn(async move {
            let reason = loop {
                match inbound.message().await {
                    Ok(Some(msg)) => {
                        info_seen.last_seen_unix_ms.store(unix_ms(), Ordering::Relaxed);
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
            let tasks_done = hub.workers.remove(&worker_id).map(|(_, w)| w.tasks_done.load(Ordering::Relaxed)).unwrap_or(0);
            hub.requeue_tasks_of(&worker_id, &reason);
            // A task held back from the worker it failed on, for this one,
            // may now go back to it.
            hub.queue.changed.notify_waiters();
            info!(worker_id, %reason, tasks_done, connected = hub.workers.len(), "worker disconnected");
        });
        let stream =
            futures::StreamExt::take_until(tokio_stream::wrappers::ReceiverStream::new(rx), self.hub.closing.clone().cancelled_owned());
        Ok(Response::new(Box::pin(stream)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hello(env_ids: &[&str], envs: Vec<pb::EnvDescription>) -> pb::WorkerHello {
        let env_ids = env_ids.iter().map(|s| s.to_string()).collect();
        pb::WorkerHello { name: "w".into(), slots: 2, env_ids, version: env!("CARGO_PKG_VERSION").into(), envs }
    }

    fn queued(env_id: &str, obs_dim: usize, action_space: Space) -> Queued {
        let (reply, _) = mpsc::unbounded_channel();
        let task = pb::RolloutTask { env_id: env_id.into(), env_options_json: "{}".into(), ..Default::default() };
        let env = EnvOfTask::of(&task);
        Queued {
            task,
            index: 0,
            weights: Arc::new(pb::PolicyWeights::default()),
            shape: Arc::new(TaskShape { obs_dim, action_space, env_model: None }),
            reply,
            queued_at: Instant::now(),
            timeout: Duration::from_secs(1),
            misses: Misses::default(),
            failed_on: vec![],
            env,
            stream: None,
            prefer: None,
            live: None,
        }
    }

    fn description(env_id: &str, obs_dim: usize, n: u32) -> pb::EnvDescription {
        let obs = pb::SpaceDescription { discrete_n: 0, low: vec![f32::NEG_INFINITY; obs_dim], high: vec![f32::INFINITY; obs_dim] };
        let act = pb::SpaceDescription { discrete_n: n, ..Default::default() };
        pb::EnvDescription { env_id: env_id.into(), observation_space: Some(obs), action_space: Some(act) }
    }

    /// A segment of `len` steps in env `env`, ending its episode or not.
    fn segment(env: u32, len: usize, ends: bool) -> Segment {
        Segment { env_index: env, log_probs: vec![0.0; len], terminated: ends, ..Default::default() }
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
    fn a_worker_takes_only_the_envs_it_serves_with_the_sizes_it_described() {
        let worker = WorkerInfo::from_hello(&hello(&["CartPole-v1", "learned:*"], vec![description("CartPole-v1", 4, 2)])).unwrap();
        assert_eq!(worker.refusal(&queued("CartPole-v1", 4, Space::Discrete { n: 2 })), None);
        assert_eq!(worker.refusal(&queued("learned:model.safetensors", 3, Space::Discrete { n: 2 })), None);
        let lunar = worker.refusal(&queued("LunarLander-v3", 8, Space::Discrete { n: 4 })).unwrap();
        assert_eq!(lunar, "it serves CartPole-v1, learned:*");
        let sizes = worker.refusal(&queued("CartPole-v1", 5, Space::Discrete { n: 2 })).unwrap();
        assert!(sizes.contains("4-number observations") && sizes.contains("the job has 5"), "{sizes}");
        // Options may change the spaces (LunarLander's continuous = true):
        // the worker, not its description, says whether it can.
        let mut with_options = queued("CartPole-v1", 5, Space::Discrete { n: 2 });
        with_options.task.env_options_json = r#"{"max_episode_steps":50,"sutton_barto_reward":true}"#.into();
        with_options.env = EnvOfTask::of(&with_options.task);
        assert_eq!(worker.refusal(&with_options), None);

        let task = queued("CartPole-v1", 4, Space::Discrete { n: 2 });
        worker.cannot.lock().unwrap().insert(task.env.key.clone(), "no such option".into());
        assert_eq!(worker.refusal(&task).as_deref(), Some("it cannot: no such option"));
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
        let info = |ids: &[&str]| Arc::new(WorkerInfo::from_hello(&hello(ids, vec![])).unwrap());
        let (a, b) = (info(&["CartPole-v1"]), info(&["Pendulum-v1"]));
        hub.workers.insert("a".into(), a.clone());
        hub.workers.insert("b".into(), b.clone());
        let mut task = queued("CartPole-v1", 4, Space::Discrete { n: 2 });
        task.failed_on.push("a".into());
        // b does not serve CartPole: a gets it again.
        assert!(hub.takes("a", &a, &task));
        let c = info(&["CartPole-v1"]);
        hub.workers.insert("c".into(), c.clone());
        assert!(!hub.takes("a", &a, &task) && hub.takes("c", &c, &task) && !hub.takes("b", &b, &task));
    }

    /// `task` in flight on `worker`, holding one of `slots`.
    fn in_flight(hub: &Hub, worker: &str, task: Queued, slots: &Arc<tokio::sync::Semaphore>) {
        let (session, _) = mpsc::channel(1);
        let slot = slots.clone().try_acquire_owned().unwrap();
        let held = Held { worker_id: worker.into(), deadline: Instant::now(), session, slot };
        let id = hub.new_task_id();
        hub.inflight.insert(id, Inflight { queued: task, segments: vec![], streamed: 0, held });
    }

    #[test]
    fn a_job_blames_its_actors_only_when_they_hold_every_slot() {
        let hub = Hub::default();
        hub.workers.insert("w".into(), Arc::new(WorkerInfo::from_hello(&hello(&["Pendulum-v1"], vec![])).unwrap()));
        let slots = Arc::new(tokio::sync::Semaphore::new(2));
        // The job waits for its tasks' replies as long as it runs.
        let (reply, _replies) = mpsc::unbounded_channel();
        let job_task = || {
            let mut q = Queued { reply: reply.clone(), ..queued("Pendulum-v1", 3, Space::Box { low: vec![-2.0], high: vec![2.0] }) };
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

    #[test]
    fn a_task_waits_a_moment_for_the_worker_that_holds_its_environments() {
        let hub = Hub::default();
        let info = || Arc::new(WorkerInfo::from_hello(&hello(&["CartPole-v1"], vec![])).unwrap());
        let (a, b) = (info(), info());
        hub.workers.insert("a".into(), a.clone());
        hub.workers.insert("b".into(), b.clone());
        let mut task = queued("CartPole-v1", 4, Space::Discrete { n: 2 });
        task.prefer = Some("a".into());
        assert!(hub.takes("a", &a, &task) && !hub.takes("b", &b, &task), "a holds its stream: b waits");
        // After AFFINITY_WAIT in the queue anyone may run it (from a reset).
        task.queued_at = Instant::now() - AFFINITY_WAIT;
        assert!(hub.takes("b", &b, &task));
        // A preferred worker that went away holds nothing back.
        task.queued_at = Instant::now();
        hub.workers.remove("a");
        assert!(hub.takes("b", &b, &task));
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
        hub.workers.insert("w1".into(), Arc::new(WorkerInfo::from_hello(&hello(&["CartPole-v1"], vec![])).unwrap()));
        assert_eq!(
            hub.waiting_for("job-1").as_deref(),
            Some("waiting for a worker that serves LunarLander-v3 (connected: w1: it serves CartPole-v1)")
        );
        hub.workers.insert("w2".into(), Arc::new(WorkerInfo::from_hello(&hello(&["LunarLander-v3"], vec![])).unwrap()));
        assert_eq!(hub.waiting_for("job-1"), None);
    }
}
