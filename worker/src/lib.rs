//! irl-worker: connects to the learner, receives policy weights and rollout
//! tasks, steps environments with a local copy of the policy on one OS thread
//! per slot, and streams the trajectories back. It holds no state that
//! matters: kill it at any moment and the server hands its tasks to others.

#![warn(missing_docs)]

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc as std_mpsc};
use std::time::Duration;

use irl_core::dynamics::DynamicsModel;
use irl_core::env::Env;
use irl_core::nets::{PolicyArch, TorchPolicy};
use irl_core::packing::{Codec, ObsLayout};
use irl_core::rollout::{self, ActionSource, Budget, EnvCursor, RandomPolicy};
use irl_core::{Segment, Space};
use irl_proto::v1 as pb;
use irl_proto::v1::rollout_service_client::RolloutServiceClient;
use rand::Rng;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use tracing::{Instrument, info, warn};

/// How a worker reaches its learner and how many tasks it runs at once: what
/// `run` takes, from irl-worker's flags or from `irl run`'s embedded workers.
#[derive(Clone, Debug)]
pub struct WorkerConfig {
    /// The learner's URL, e.g. `http://127.0.0.1:50051`.
    pub server: String,
    /// Tasks run at once, one OS thread each.
    pub slots: usize,
    /// Shown in the server's logs.
    pub name: String,
    /// The worker token of a server that checks tokens.
    pub token: Option<String>,
    /// TLS (an https:// server): its CA, and this worker's certificate for
    /// a server that requires mutual TLS.
    pub tls: irl_plumbing::tls::ClientTls,
}

/// Runs until `shutdown` is cancelled, reconnecting with jittered
/// exponential backoff whenever the server goes away.
pub async fn run(config: WorkerConfig, shutdown: CancellationToken) -> anyhow::Result<()> {
    const MIN_BACKOFF: Duration = Duration::from_millis(100);
    const MAX_BACKOFF: Duration = Duration::from_secs(5);
    let mut backoff = MIN_BACKOFF;
    loop {
        let outcome = tokio::select! {
            _ = shutdown.cancelled() => return Ok(()),
            outcome = session(&config).instrument(tracing::info_span!("session", worker = %config.name)) => outcome,
        };
        metrics::WORKER.connected.set(0);
        match outcome {
            Ok(()) => {
                info!(server = %config.server, "server closed the session");
                backoff = MIN_BACKOFF;
            }
            Err(SessionError::Refused(reason)) => {
                warn!(server = %config.server, %reason, "session ended by the server");
                backoff = MIN_BACKOFF;
            }
            Err(SessionError::Unreachable(reason)) => {
                warn!(server = %config.server, %reason, retry_in_ms = backoff.as_millis() as u64, "cannot reach the server");
            }
            // Retrying a refused token only fills the server's log.
            Err(SessionError::Forbidden(reason)) => anyhow::bail!("{}: {reason}", config.server),
        }
        let jitter = rand::rng().random_range(0.5..1.5);
        tokio::select! {
            _ = shutdown.cancelled() => return Ok(()),
            _ = tokio::time::sleep(backoff.mul_f64(jitter)) => {}
        }
        backoff = (backoff * 2).min(MAX_BACKOFF);
    }
}

#[derive(Debug)]
enum SessionError {
    /// Never got a session: connection refused, bad address...
    Unreachable(String),
    /// Had a session, and the server ended it with an error.
    Refused(String),
    /// The server refused the token.
    Forbidden(String),
}

/// A task, the policy it runs, the dynamics model of its environment if
/// that is a learned one, and the flag that stops it.
struct Work {
    task: pb::RolloutTask,
    weights: Arc<pb::PolicyWeights>,
    model: Option<Arc<DynamicsModel>>,
    stop: Arc<AtomicBool>,
    /// The newest weights of every job, for actor tasks to switch to.
    latest: LatestWeights,
    /// A live task's controls: the person's action while they hold them.
    control: Option<Control>,
}

/// A slot's policy copy: the job and version it holds.
type PolicyCache = Option<(String, u64, TorchPolicy)>;

/// The action of a live task's newest LiveControl that says take; None
/// while the policy flies.
type Control = Arc<Mutex<Option<Vec<f32>>>>;

/// The newest policy weights received for each job, and how many Weights
/// messages of the job came so far (a waiting actor steps on at the next).
type LatestWeights = Arc<Mutex<HashMap<String, (Arc<pb::PolicyWeights>, u64)>>>;

/// The tasks this session has been given and not yet answered, each with
/// the flag that stops it: set by the server's CancelTask (its job stopped,
/// or the task ran past its deadline), and for all of them when the session
/// ends, so slots let go at once instead of finishing work nobody reads.
#[derive(Clone, Default)]
struct Running(Arc<Mutex<HashMap<u64, Arc<AtomicBool>>>>);

impl Running {
    fn start(&self, task_id: u64) -> Arc<AtomicBool> {
        let flag = Arc::new(AtomicBool::new(false));
        self.0.lock().unwrap_or_else(|p| p.into_inner()).insert(task_id, flag.clone());
        flag
    }

    fn finish(&self, task_id: u64) {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).remove(&task_id);
    }

    /// Stops one task; a task already answered is not here, and is ignored.
    fn stop(&self, task_id: u64) {
        if let Some(flag) = self.0.lock().unwrap_or_else(|p| p.into_inner()).get(&task_id) {
            flag.store(true, Ordering::Relaxed);
        }
    }

    fn is_running(&self, task_id: u64) -> bool {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).contains_key(&task_id)
    }

    fn stop_all(&self) {
        self.0.lock().unwrap_or_else(|p| p.into_inner()).values().for_each(|f| f.store(true, Ordering::Relaxed));
    }
}

/// Stops a session's tasks however the session ends, its future dropped by
/// a shutdown too: an off-policy actor waiting for the learner's next
/// weights would otherwise wait for ever, and its slot's handle on the
/// stream to the server would keep that stream open, and the server's
/// graceful shutdown waiting on it (`irl run`'s Ctrl-C hung so).
struct StopOnDrop(Running);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        self.0.stop_all();
    }
}

/// What a task stopped by the server answers: the server ignores it, and
/// it frees the slot the server keeps counted until the worker answers.
const STOPPED: &str = "stopped: the server took the task back";

/// A client of the server's RolloutService, with the worker's token.
type Client =
    RolloutServiceClient<tonic::service::interceptor::InterceptedService<tonic::transport::Channel, irl_plumbing::auth::BearerToken>>;

async fn connect(config: &WorkerConfig) -> Result<Client, SessionError> {
    let endpoint = config
        .tls
        .endpoint(&config.server)
        .map_err(|e| SessionError::Forbidden(e.to_string()))?
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true)
        // Heartbeats to the server: a server that stops answering ends the
        // session, and the worker reconnects (with backoff) to its successor.
        .http2_keep_alive_interval(Duration::from_secs(10))
        .keep_alive_timeout(Duration::from_secs(20))
        .keep_alive_while_idle(true);
    let channel = endpoint.connect().await.map_err(|e| SessionError::Unreachable(irl_plumbing::root_cause(&e)))?;
    metrics::WORKER.connected.set(1);
    let token =
        irl_plumbing::auth::BearerToken::new(config.token.as_deref()).map_err(|e| SessionError::Forbidden(format!("--token-file: {e}")))?;
    Ok(RolloutServiceClient::with_interceptor(channel, token)
        .max_decoding_message_size(irl_proto::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(irl_proto::MAX_MESSAGE_BYTES))
}

/// The registry's ids, and every learned environment (its model comes
/// with the job).
fn served_env_ids() -> Vec<String> {
    let mut ids: Vec<String> = irl_core::envs::list().iter().map(|e| e.id.to_string()).collect();
    ids.push(format!("{}*", irl_core::envs::learned::PREFIX));
    ids
}

/// A space as the hello describes it: a frame's bounds, mostly one number
/// for all its pixels, are sent once.
fn describe_space(space: &Space) -> pb::SpaceDescription {
    match space {
        Space::Discrete { n } => pb::SpaceDescription { discrete_n: *n as u32, ..Default::default() },
        Space::Box { low, high, .. } if space.is_vector() => {
            pb::SpaceDescription { low: low.clone(), high: high.clone(), ..Default::default() }
        }
        Space::Box { low, high, shape, dtype } => {
            let once = |b: &[f32]| if b.iter().all(|x| *x == b[0]) { b[..1].to_vec() } else { b.to_vec() };
            let shape = shape.iter().map(|d| *d as u32).collect();
            pb::SpaceDescription { low: once(low), high: once(high), shape, dtype: dtype.name().into(), ..Default::default() }
        }
        Space::Dict { spaces } => {
            pb::SpaceDescription { entries: spaces.iter().map(|(k, s)| (k.clone(), describe_space(s))).collect(), ..Default::default() }
        }
    }
}

/// A registered environment's spaces as the hello describes them.
fn describe_env(env: &irl_core::envs::EnvInfo) -> pb::EnvDescription {
    pb::EnvDescription {
        env_id: env.id.to_string(),
        observation_space: Some(describe_space(&env.observation_space)),
        action_space: Some(describe_space(&env.action_space)),
    }
}

async fn session(config: &WorkerConfig) -> Result<(), SessionError> {
    let mut client = connect(config).await?;
    let (out, out_rx) = mpsc::channel::<pb::WorkerMessage>(1024);
    let hello = pb::WorkerHello {
        name: config.name.clone(),
        slots: config.slots as u32,
        env_ids: served_env_ids(),
        version: env!("CARGO_PKG_VERSION").into(),
        envs: irl_core::envs::list().iter().map(describe_env).collect(),
        compressions: vec![Codec::Zstd.name().into()],
    };
    out.send(pb::WorkerMessage { msg: Some(pb::worker_message::Msg::Hello(hello)) }).await.expect("receiver alive");
    let mut inbound = client
        .session(tokio_stream::wrappers::ReceiverStream::new(out_rx))
        .await
        .map_err(|s| match s.code() {
            tonic::Code::Unauthenticated | tonic::Code::PermissionDenied => SessionError::Forbidden(s.message().to_string()),
            _ => SessionError::Unreachable(s.message().to_string()),
        })?
        .into_inner();
    // The server answers the hello with a Welcome, which names the
    // compression of packed camera frames.
    let codec = match inbound.message().await {
        Ok(Some(pb::ServerMessage { msg: Some(pb::server_message::Msg::Welcome(w)) })) => {
            info!(worker_id = %w.worker_id, slots = config.slots, compression = %w.compression, "connected to the learner");
            Codec::from_name(&w.compression).map_err(|e| SessionError::Refused(format!("welcome: {e}")))?
        }
        Ok(_) => return Err(SessionError::Refused("the learner's first message was not a Welcome".into())),
        Err(status) => return Err(SessionError::Refused(status.message().to_string())),
    };

    // Slot threads share one work queue; each keeps its own policy copy.
    let (work_tx, work_rx) = std_mpsc::channel::<Work>();
    let work_rx = Arc::new(Mutex::new(work_rx));
    let running = Running::default();
    let _stop_on_drop = StopOnDrop(running.clone());
    let kept = KeptEnvs::default();
    let slots: Vec<_> = (0..config.slots)
        .map(|i| {
            let (rx, out, running, kept) = (work_rx.clone(), (out.clone(), codec), running.clone(), kept.clone());
            std::thread::Builder::new()
                .name(format!("slot-{i}"))
                .spawn(move || slot_loop(rx, out, running, kept))
                .expect("spawn slot thread")
        })
        .collect();

    let mut received = Received {
        out,
        work: work_tx,
        running: running.clone(),
        weights: LatestWeights::default(),
        models: HashMap::new(),
        controls: HashMap::new(),
    };
    let result = loop {
        match inbound.message().await {
            Ok(Some(pb::ServerMessage { msg: Some(msg) })) => received.take(msg, config.slots).await,
            Ok(Some(_)) => {}
            Ok(None) => break Ok(()),
            Err(status) => break Err(SessionError::Refused(status.message().to_string())),
        }
    };
    drop(_stop_on_drop);
    drop(received);
    // Slots let go of their stopped tasks; their answers go nowhere, which
    // is fine: the server requeues whatever was in flight on this session.
    tokio::task::spawn_blocking(move || slots.into_iter().for_each(|s| drop(s.join()))).await.ok();
    result
}

/// What a session has received: the policy weights and dynamics models of
/// its jobs, and where to send tasks.
struct Received {
    out: mpsc::Sender<pb::WorkerMessage>,
    work: std_mpsc::Sender<Work>,
    running: Running,
    weights: LatestWeights,
    /// A bad model fails the job's tasks with the reason, not the session.
    models: HashMap<String, Result<Arc<DynamicsModel>, String>>,
    /// The controls of the live tasks running, by task id.
    controls: HashMap<u64, Control>,
}

impl Received {
    async fn take(&mut self, msg: pb::server_message::Msg, slots: usize) {
        use pb::server_message::Msg;
        match msg {
            Msg::Welcome(w) => warn!(worker_id = %w.worker_id, slots, "a second Welcome: ignored"),
            Msg::Weights(w) => {
                let mut latest = self.weights.lock().unwrap_or_else(|p| p.into_inner());
                let received = latest.get(&w.job_id).map_or(0, |(_, n)| *n) + 1;
                latest.insert(w.job_id.clone(), (Arc::new(w), received));
            }
            Msg::Cancel(cancel) => {
                self.running.stop(cancel.task_id);
                self.controls.remove(&cancel.task_id);
            }
            Msg::Control(c) => {
                if let Some(control) = self.controls.get(&c.task_id) {
                    *control.lock().unwrap_or_else(|p| p.into_inner()) = c.take.then_some(c.action);
                }
            }
            Msg::EnvModel(m) => {
                let model = DynamicsModel::from_bytes(&m.safetensors).map(Arc::new).map_err(|e| e.to_string());
                self.models.insert(m.job_id, model);
            }
            Msg::Task(task) => {
                let task_id = task.task_id;
                if let Err(reason) = self.start(task) {
                    let failed = pb::TaskFailed { task_id, reason, ..Default::default() };
                    let _ = self.out.send(pb::WorkerMessage { msg: Some(pb::worker_message::Msg::Failed(failed)) }).await;
                }
            }
        }
    }

    /// Hands a task to the slots, with its policy and model; or why not.
    fn start(&mut self, task: pb::RolloutTask) -> Result<(), String> {
        // An actor starts with its task's version or any newer one.
        let weights = self
            .weights
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&task.job_id)
            .map(|(w, _)| w)
            .filter(|w| w.version == task.policy_version || (task.actor && w.version > task.policy_version))
            .ok_or_else(|| format!("no weights for job {} version {}", task.job_id, task.policy_version))?
            .clone();
        let model = match self.models.get(&task.job_id) {
            Some(Ok(model)) if task.env_id.starts_with(irl_core::envs::learned::PREFIX) => Some(model.clone()),
            Some(Err(e)) if task.env_id.starts_with(irl_core::envs::learned::PREFIX) => return Err(e.clone()),
            _ => None,
        };
        let stop = self.running.start(task.task_id);
        // Controls of live tasks that ended are dropped with the next one.
        self.controls.retain(|id, _| self.running.is_running(*id));
        let control = task.live.then(|| self.controls.entry(task.task_id).or_default().clone());
        self.work.send(Work { task, weights, model, stop, latest: self.weights.clone(), control }).expect("slot threads alive");
        Ok(())
    }
}

/// One slot: takes tasks one at a time and runs each until it is done or
/// stopped. A task that panics fails alone: the slot clears what the task
/// may have left half-built (its policy and environments) and goes on.
fn slot_loop(
    work: Arc<Mutex<std_mpsc::Receiver<Work>>>,
    (out, codec): (mpsc::Sender<pb::WorkerMessage>, Codec),
    running: Running,
    kept: KeptEnvs,
) {
    let mut policy_cache: Option<(String, u64, TorchPolicy)> = None;
    let mut env_cache: HashMap<EnvKey, Vec<Box<dyn Env>>> = HashMap::new();
    loop {
        let next = work.lock().unwrap_or_else(|p| p.into_inner()).recv();
        let Ok(Work { task, weights, model, stop, latest, control }) = next else { return };
        let task_id = task.task_id;
        let started = std::time::Instant::now();
        let slot = Slot { policy_cache: &mut policy_cache, env_cache: &mut env_cache, kept: &kept, out: &out, codec };
        let ran = catch_panic(|| run_task(&task, &weights, (&latest, control.as_ref()), model.as_ref(), &stop, slot));
        running.finish(task_id);
        if let Err(TaskError::Panicked(_)) = &ran {
            policy_cache = None;
            env_cache.clear();
        }
        let msg = match ran {
            Ok(done) => {
                metrics::WORKER.tasks.inc();
                metrics::WORKER.env_steps.inc_by(done.env_steps);
                metrics::WORKER.task_seconds.observe(started.elapsed().as_secs_f64());
                pb::worker_message::Msg::Done(done)
            }
            Err(e) => {
                if !matches!(e, TaskError::Stopped) {
                    warn!(task_id, reason = %e, "task failed");
                }
                pb::worker_message::Msg::Failed(pb::TaskFailed { task_id, reason: e.to_string(), kind: e.kind().into() })
            }
        };
        if out.blocking_send(pb::WorkerMessage { msg: Some(msg) }).is_err() {
            return;
        }
    }
}

/// Why a task could not be run: sent to the server as TaskFailed's reason.
#[derive(Debug, thiserror::Error)]
enum TaskError {
    /// This worker cannot run the task at all (the environment with these
    /// options, a policy that does not fit it): another worker should.
    #[error("{0}")]
    Unsupported(String),
    /// Running it failed (the environment's error, a bad message).
    #[error("{0}")]
    Refused(String),
    #[error("{STOPPED}")]
    Stopped,
    #[error("the worker panicked running this task: {0}")]
    Panicked(String),
}

impl TaskError {
    fn kind(&self) -> pb::FailureKind {
        match self {
            TaskError::Unsupported(_) => pb::FailureKind::Unsupported,
            TaskError::Stopped => pb::FailureKind::Stopped,
            TaskError::Refused(_) | TaskError::Panicked(_) => pb::FailureKind::Unspecified,
        }
    }
}

/// `run`, with a panic turned into [`TaskError::Panicked`] carrying its
/// message (a bug in an environment must not take the other slots and the
/// session down with it).
fn catch_panic<T>(run: impl FnOnce() -> Result<T, TaskError>) -> Result<T, TaskError> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(run)).unwrap_or_else(|panic| {
        let message = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic without a message".into());
        Err(TaskError::Panicked(message))
    })
}

/// Environments are kept between tasks by (id, options), and by job for
/// learned ones (two jobs may name different models alike).
type EnvKey = (String, String, Option<String>);

/// What a slot keeps between tasks, and where it sends.
struct Slot<'a> {
    policy_cache: &'a mut Option<(String, u64, TorchPolicy)>,
    env_cache: &'a mut HashMap<EnvKey, Vec<Box<dyn Env>>>,
    kept: &'a KeptEnvs,
    out: &'a mpsc::Sender<pb::WorkerMessage>,
    /// How packed camera frames are compressed (the Welcome's choice).
    codec: Codec,
}

/// An environment stream of a job (`RolloutTask.env_stream`), with the
/// environments' identity.
type StreamKey = (String, u64, EnvKey);

/// Streams kept at most; the oldest goes first (its next task resets).
const KEPT_STREAMS: usize = 64;

/// The environments on-policy tasks left mid-episode, by stream, for the
/// stream's next task on this worker (any slot). A session's own: a worker
/// that reconnects starts its streams anew.
#[derive(Clone, Default)]
struct KeptEnvs(Arc<Mutex<KeptInner>>);

type KeptSet = (Vec<Box<dyn Env>>, EnvCursor);

#[derive(Default)]
struct KeptInner {
    order: VecDeque<StreamKey>,
    sets: HashMap<StreamKey, KeptSet>,
}

impl KeptEnvs {
    fn take(&self, key: &StreamKey) -> Option<KeptSet> {
        let mut inner = self.0.lock().unwrap_or_else(|p| p.into_inner());
        inner.order.retain(|k| k != key);
        inner.sets.remove(key)
    }

    fn put(&self, key: StreamKey, set: KeptSet) {
        let mut inner = self.0.lock().unwrap_or_else(|p| p.into_inner());
        while inner.order.len() >= KEPT_STREAMS {
            let Some(oldest) = inner.order.pop_front() else { break };
            inner.sets.remove(&oldest);
        }
        inner.order.push_back(key.clone());
        inner.sets.insert(key, set);
    }
}

fn run_task(
    task: &pb::RolloutTask,
    weights: &Arc<pb::PolicyWeights>,
    (latest, control): (&LatestWeights, Option<&Control>),
    model: Option<&Arc<DynamicsModel>>,
    stop: &AtomicBool,
    slot: Slot<'_>,
) -> Result<pb::TaskDone, TaskError> {
    let options: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&task.env_options_json).map_err(|e| TaskError::Unsupported(format!("env_options_json: {e}")))?;
    let key = (task.env_id.clone(), task.env_options_json.clone(), model.map(|_| task.job_id.clone()));
    let budget = match (task.steps_per_env, task.episodes_per_env) {
        (s, 0) if s > 0 => Budget::StepsPerEnv(s),
        (0, e) if e > 0 && !task.actor => Budget::EpisodesPerEnv(e),
        _ => return Err(TaskError::Refused("exactly one of steps_per_env and episodes_per_env must be positive (actors: steps)".into())),
    };
    if task.env_stream > 0 && !task.actor && matches!(budget, Budget::StepsPerEnv(_)) {
        return run_continuing(task, weights, (key, &options, model), budget, stop, slot);
    }
    let envs = slot.env_cache.entry(key).or_default();
    while envs.len() < task.num_envs as usize {
        envs.push(make_env(task, &options, model)?);
    }
    let envs = &mut envs[..task.num_envs as usize];
    let mut sender = SegmentSender::new(task, slot.out, Wire::of(envs[0].as_ref(), slot.codec));
    if task.actor {
        return run_actor(task, weights, latest, envs, stop, slot.policy_cache, &mut sender);
    }
    if let Some(control) = control.filter(|_| task.live) {
        return run_live(task, weights, envs, stop, (slot.policy_cache, control, slot.out), &mut sender);
    }

    let mut random;
    let policy: &mut dyn ActionSource = if task.random_policy {
        random = RandomPolicy::new(envs[0].action_space().clone(), task.seed);
        &mut random
    } else {
        let policy = cached_policy(slot.policy_cache, weights, envs[0].as_ref(), task.task_id)?;
        policy.configure(task.seed, task.deterministic);
        policy
    };
    let failed = sender.failed_flag();
    let stopped = || failed.get() || stop.load(Ordering::Relaxed);
    let steps = rollout::run_until(envs, task.seed, budget, policy, &mut |segment| sender.send(segment, task.policy_version), &stopped)
        .map_err(|e| TaskError::Refused(e.to_string()))?;
    sender.finish(steps)
}

/// One environment of the task's id and options (a learned one steps
/// `model`); one this worker cannot make fails the task as unsupported.
fn make_env(
    task: &pb::RolloutTask,
    options: &serde_json::Map<String, serde_json::Value>,
    model: Option<&Arc<DynamicsModel>>,
) -> Result<Box<dyn Env>, TaskError> {
    irl_core::envs::make_with_model(&task.env_id, options, model).map_err(|e| TaskError::Unsupported(e.to_string()))
}

/// An on-policy task of an environment stream: it continues the episodes
/// the stream's last task on this worker left (or starts them, seeded, if
/// this worker holds none), and keeps the environments for the next one.
fn run_continuing(
    task: &pb::RolloutTask,
    weights: &Arc<pb::PolicyWeights>,
    (env_key, options, model): (EnvKey, &serde_json::Map<String, serde_json::Value>, Option<&Arc<DynamicsModel>>),
    budget: Budget,
    stop: &AtomicBool,
    slot: Slot<'_>,
) -> Result<pb::TaskDone, TaskError> {
    let key = (task.job_id.clone(), task.env_stream, env_key);
    let (mut envs, mut cursor) = match slot.kept.take(&key).filter(|(envs, _)| envs.len() == task.num_envs as usize) {
        Some(set) => set,
        None => {
            let mut envs = (0..task.num_envs).map(|_| make_env(task, options, model)).collect::<Result<Vec<_>, _>>()?;
            let cursor = EnvCursor::reset(&mut envs, task.seed);
            (envs, cursor)
        }
    };
    let Some(first) = envs.first() else { return Err(TaskError::Refused("num_envs must be positive".into())) };
    let mut sender = SegmentSender::new(task, slot.out, Wire::of(first.as_ref(), slot.codec));
    let policy = cached_policy(slot.policy_cache, weights, first.as_ref(), task.task_id)?;
    policy.configure(task.seed, task.deterministic);
    let failed = sender.failed_flag();
    let stopped = || failed.get() || stop.load(Ordering::Relaxed);
    let steps =
        rollout::continue_until(&mut envs, &mut cursor, budget, policy, &mut |segment| sender.send(segment, task.policy_version), &stopped)
            .map_err(|e| TaskError::Refused(e.to_string()))?;
    if steps.is_some() {
        slot.kept.put(key, (envs, cursor));
    }
    sender.finish(steps)
}

/// An actor task: stretches of `steps_per_env` steps that continue their
/// episodes, each with the newest weights of the job received, until the
/// server stops it.
fn run_actor(
    task: &pb::RolloutTask,
    first: &Arc<pb::PolicyWeights>,
    latest: &LatestWeights,
    envs: &mut [Box<dyn Env>],
    stop: &AtomicBool,
    policy_cache: &mut Option<(String, u64, TorchPolicy)>,
    sender: &mut SegmentSender<'_>,
) -> Result<pb::TaskDone, TaskError> {
    let mut cursor = rollout::EnvCursor::reset(envs, task.seed);
    let mut weights = first.clone();
    let mut configured = None;
    let mut seen = received_weights(latest, &task.job_id).map_or(0, |(_, n)| n);
    loop {
        if let Some((newer, _)) = received_weights(latest, &task.job_id).filter(|(w, _)| w.version > weights.version) {
            weights = newer;
        }
        let policy = cached_policy(policy_cache, &weights, envs[0].as_ref(), task.task_id)?;
        if configured != Some(weights.version) {
            // Each version samples its own stream (the same seed again
            // would repeat the last version's noise).
            policy.configure(task.seed ^ weights.version.wrapping_mul(0x9E37_79B9_7F4A_7C15), false);
            configured = Some(weights.version);
        }
        let failed = sender.failed_flag();
        let stopped = || failed.get() || stop.load(Ordering::Relaxed);
        let budget = Budget::StepsPerEnv(task.steps_per_env);
        let version = weights.version;
        let ran = rollout::continue_until(envs, &mut cursor, budget, policy, &mut |segment| sender.send(segment, version), &stopped)
            .map_err(|e| TaskError::Refused(e.to_string()))?;
        match ran {
            Some(steps) => metrics::WORKER.env_steps.inc_by(steps),
            None => return sender.finish(None),
        }
        if task.actor_waits {
            seen = wait_for_weights(latest, &task.job_id, seen, stop).ok_or(TaskError::Stopped)?;
        }
    }
}

/// A live task: one episode of one environment, paced by its clock (or by
/// `live_step_seconds`), with a LiveFrame before every step and the
/// person's action at the steps they hold the controls.
fn run_live(
    task: &pb::RolloutTask,
    weights: &Arc<pb::PolicyWeights>,
    envs: &mut [Box<dyn Env>],
    stop: &AtomicBool,
    (policy_cache, control, out): (&mut PolicyCache, &Control, &mpsc::Sender<pb::WorkerMessage>),
    sender: &mut SegmentSender<'_>,
) -> Result<pb::TaskDone, TaskError> {
    if task.num_envs != 1 || task.episodes_per_env != 1 {
        return Err(TaskError::Refused("a live task runs one environment for one episode".into()));
    }
    let action_space = envs[0].action_space().clone();
    let policy = cached_policy(policy_cache, weights, envs[0].as_ref(), task.task_id)?;
    policy.configure(task.seed, task.deterministic);
    let pace = (task.live_step_seconds > 0.0).then(|| Duration::from_secs_f64(task.live_step_seconds.min(10.0)));
    let mut live = LiveSource { policy, control, out, task_id: task.task_id, action_space, step: 0, pace, due: None, stop };
    let failed = sender.failed_flag();
    let stopped = || failed.get() || stop.load(Ordering::Relaxed);
    let steps = rollout::run_until(
        envs,
        task.seed,
        Budget::EpisodesPerEnv(1),
        &mut live,
        &mut |segment| sender.send(segment, task.policy_version),
        &stopped,
    )
    .map_err(|e| TaskError::Refused(e.to_string()))?;
    sender.finish(steps)
}

/// The policy of a live task, overridden by the person while they hold the
/// controls; it reports every step to the server before it is taken.
struct LiveSource<'a> {
    policy: &'a mut TorchPolicy,
    control: &'a Control,
    out: &'a mpsc::Sender<pb::WorkerMessage>,
    task_id: u64,
    action_space: Space,
    step: u32,
    /// Pacing of an environment without a clock: each step due `pace`
    /// after the last.
    pace: Option<Duration>,
    due: Option<std::time::Instant>,
    stop: &'a AtomicBool,
}

impl LiveSource<'_> {
    fn wait_for_the_step(&mut self) {
        let Some(pace) = self.pace else { return };
        let due = *self.due.get_or_insert_with(std::time::Instant::now);
        while !self.stop.load(Ordering::Relaxed) {
            let now = std::time::Instant::now();
            if now >= due {
                break;
            }
            std::thread::sleep((due - now).min(Duration::from_millis(50)));
        }
        self.due = Some(due.max(std::time::Instant::now() - pace) + pace);
    }

    /// The person's action, if they hold the controls and it fits the space.
    fn held(&self, act_dim: usize) -> Option<Vec<f32>> {
        let held = self.control.lock().unwrap_or_else(|p| p.into_inner()).clone()?;
        let fits = held.len() == act_dim
            && match &self.action_space {
                Space::Discrete { n } => held[0].fract() == 0.0 && held[0] >= 0.0 && (held[0] as usize) < *n,
                _ => held.iter().all(|v| v.is_finite()),
            };
        fits.then_some(held)
    }
}

impl ActionSource for LiveSource<'_> {
    fn act(&mut self, observations: &[f32], n: usize, actions: &mut [f32], log_probs: &mut [f32]) {
        self.wait_for_the_step();
        self.policy.act(observations, n, actions, log_probs);
        let human = match self.held(actions.len()) {
            Some(held) => {
                actions.copy_from_slice(&held);
                true
            }
            None => false,
        };
        let frame =
            pb::LiveFrame { task_id: self.task_id, step: self.step, observation: observations.to_vec(), action: actions.to_vec(), human };
        // A session that has gone away stops the task by itself.
        let _ = self.out.blocking_send(pb::WorkerMessage { msg: Some(pb::worker_message::Msg::Frame(frame)) });
        self.step += 1;
    }
}

fn received_weights(latest: &LatestWeights, job_id: &str) -> Option<(Arc<pb::PolicyWeights>, u64)> {
    latest.lock().unwrap_or_else(|p| p.into_inner()).get(job_id).map(|(w, n)| (w.clone(), *n))
}

/// Waits until a Weights message of the job after the `seen`-th arrives;
/// its count, or None if the task is stopped first.
fn wait_for_weights(latest: &LatestWeights, job_id: &str, seen: u64, stop: &AtomicBool) -> Option<u64> {
    loop {
        if stop.load(Ordering::Relaxed) {
            return None;
        }
        if let Some((_, n)) = received_weights(latest, job_id).filter(|(_, n)| *n > seen) {
            return Some(n);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The slot's policy for `weights`, built once per version, if it fits the
/// environment (one for another would write past the action buffers).
fn cached_policy<'a>(
    cache: &'a mut Option<(String, u64, TorchPolicy)>,
    weights: &pb::PolicyWeights,
    env: &dyn Env,
    task_id: u64,
) -> Result<&'a mut TorchPolicy, TaskError> {
    let fresh = !matches!(cache, Some((job, version, _)) if *job == weights.job_id && *version == weights.version);
    if fresh {
        let arch: PolicyArch = serde_json::from_str(&weights.arch_json).map_err(|e| TaskError::Refused(format!("arch_json: {e}")))?;
        let policy =
            TorchPolicy::from_weights(&arch, &weights.safetensors, tch::Device::Cpu).map_err(|e| TaskError::Refused(e.to_string()))?;
        *cache = Some((weights.job_id.clone(), weights.version, policy));
    }
    let (_, _, policy) = cache.as_mut().expect("filled above");
    policy
        .arch()
        .check_fits(env.observation_space(), env.action_space())
        .map_err(|e| TaskError::Unsupported(format!("task {task_id}: {e}")))?;
    Ok(policy)
}

/// Sends a task's segments as trajectories, numbered; the first that cannot
/// be sent (too large, or the session is gone) stops the task.
struct SegmentSender<'a> {
    task: &'a pb::RolloutTask,
    out: &'a mpsc::Sender<pb::WorkerMessage>,
    wire: Wire,
    segments: u32,
    error: Option<TaskError>,
    /// Set with `error`, for the rollout's stop check to read while the
    /// sender is borrowed by its sink.
    failed: std::rc::Rc<std::cell::Cell<bool>>,
}

impl<'a> SegmentSender<'a> {
    fn new(task: &'a pb::RolloutTask, out: &'a mpsc::Sender<pb::WorkerMessage>, wire: Wire) -> Self {
        Self { task, out, wire, segments: 0, error: None, failed: Default::default() }
    }

    fn failed_flag(&self) -> std::rc::Rc<std::cell::Cell<bool>> {
        self.failed.clone()
    }

    fn send(&mut self, segment: Segment, policy_version: u64) {
        if self.failed.get() {
            return;
        }
        let trajectory = encode_segment(segment, self.task, (self.segments, policy_version), &self.wire);
        let msg = pb::WorkerMessage { msg: Some(pb::worker_message::Msg::Trajectory(trajectory)) };
        self.segments += 1;
        if let Err(e) = check_sendable(&msg, self.segments).and_then(|()| self.out.blocking_send(msg).map_err(|_| TaskError::Stopped)) {
            self.error = Some(e);
            self.failed.set(true);
        }
    }

    /// The task's answer once its rollout returned `steps` (None: stopped).
    fn finish(&mut self, steps: Option<u64>) -> Result<pb::TaskDone, TaskError> {
        match (self.error.take(), steps) {
            (Some(e), _) => Err(e),
            (None, None) => Err(TaskError::Stopped),
            (None, Some(steps)) => Ok(pb::TaskDone { task_id: self.task.task_id, segments: self.segments, env_steps: steps }),
        }
    }
}

/// A trajectory too large for one gRPC message would end the session when
/// sent (and the server would hand the task to the next worker, to end
/// that one too): the task fails instead, saying so.
fn check_sendable(msg: &pb::WorkerMessage, index: u32) -> Result<(), TaskError> {
    match irl_proto::oversized_mb(msg) {
        Some(mb) => Err(TaskError::Refused(format!(
            "segment {index} is a {mb} MB message, over the {} MB limit: shorten the episodes (env max_episode_steps)",
            irl_proto::MAX_MESSAGE_BYTES >> 20
        ))),
        None => Ok(()),
    }
}

/// How a task's segments go on the wire: the action space (discrete
/// actions travel as integers) and, for observations with camera frames,
/// their packed layout and its compression.
struct Wire {
    action_space: Space,
    packing: Option<(ObsLayout, Codec)>,
}

impl Wire {
    fn of(env: &dyn Env, codec: Codec) -> Self {
        let layout = ObsLayout::of(env.observation_space());
        Self { action_space: env.action_space().clone(), packing: layout.has_bytes().then_some((layout, codec)) }
    }
}

fn encode_segment(mut s: Segment, task: &pb::RolloutTask, (index, policy_version): (u32, u64), wire: &Wire) -> pb::Trajectory {
    let (continuous_actions, discrete_actions) = match wire.action_space {
        Space::Discrete { .. } => (vec![], s.actions.iter().map(|a| *a as i64).collect()),
        _ => (std::mem::take(&mut s.actions), vec![]),
    };
    let (packed_observations, compression) = match &wire.packing {
        Some((layout, codec)) => {
            let mut packed = Vec::with_capacity((s.log_probs.len() + 1) * layout.bytes_per_observation());
            layout.encode_into(&std::mem::take(&mut s.observations), &mut packed);
            layout.encode_into(&std::mem::take(&mut s.final_observation), &mut packed);
            (codec.compress(packed), codec.name().to_string())
        }
        None => (Vec::new(), String::new()),
    };
    pb::Trajectory {
        task_id: task.task_id,
        policy_version,
        env_index: s.env_index,
        segment_index: index,
        length: s.log_probs.len() as u32,
        observations: s.observations,
        continuous_actions,
        discrete_actions,
        log_probs: s.log_probs,
        env_rewards: s.env_rewards,
        final_observation: s.final_observation,
        terminated: s.terminated,
        truncated: s.truncated,
        starts_episode: s.starts_episode,
        episode_metrics: s.episode_metrics.into_iter().collect(),
        packed_observations,
        compression,
    }
}

/// The worker's Prometheus metrics (`irl-worker --metrics-listen ADDR`).
pub mod metrics {
    use std::sync::LazyLock;

    use prometheus::{Histogram, HistogramOpts, IntCounter, IntGauge, Registry};

    /// The worker's metrics, `irl_worker_*`, in a registry of their own:
    /// process-wide, so the workers `irl run` embeds all count into one set.
    pub struct WorkerMetrics {
        registry: Registry,
        /// `irl_worker_tasks_total`: rollout tasks completed (failed and
        /// stopped ones are not counted).
        pub tasks: IntCounter,
        /// `irl_worker_env_steps_total`: environment steps of the tasks
        /// completed, and of each stretch an actor task completes.
        pub env_steps: IntCounter,
        /// `irl_worker_task_seconds`: seconds from a slot taking a task to its
        /// completion; buckets from 1 ms, doubling to about 33 s.
        pub task_seconds: Histogram,
        /// `irl_worker_connected`: 1 from the moment the channel to the server
        /// connects until the session ends, 0 otherwise.
        pub connected: IntGauge,
    }

    /// The process's one set of worker metrics, made and registered on first
    /// use.
    pub static WORKER: LazyLock<WorkerMetrics> = LazyLock::new(|| {
        let registry = Registry::new();
        let tasks = IntCounter::new("irl_worker_tasks_total", "Rollout tasks completed").expect("valid metric");
        let env_steps = IntCounter::new("irl_worker_env_steps_total", "Environment steps simulated").expect("valid metric");
        let buckets = prometheus::exponential_buckets(0.001, 2.0, 16).expect("valid buckets");
        let task_seconds = Histogram::with_opts(
            HistogramOpts::new("irl_worker_task_seconds", "Seconds from a task's start to its last trajectory").buckets(buckets),
        )
        .expect("valid metric");
        let connected = IntGauge::new("irl_worker_connected", "1 while a session with the server is open").expect("valid metric");
        for m in [
            Box::new(tasks.clone()) as Box<dyn prometheus::core::Collector>,
            Box::new(env_steps.clone()),
            Box::new(task_seconds.clone()),
            Box::new(connected.clone()),
        ] {
            registry.register(m).expect("registered once");
        }
        WorkerMetrics { registry, tasks, env_steps, task_seconds, connected }
    });

    /// The metrics as they stand, in Prometheus' text exposition format: what
    /// `GET /metrics` answers.
    pub fn render() -> String {
        let mut out = String::new();
        prometheus::TextEncoder::new().encode_utf8(&WORKER.registry.gather(), &mut out).expect("text encoding");
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panicking_task_fails_with_its_message_and_the_slot_goes_on() {
        let panicked = catch_panic::<()>(|| panic!("env exploded at step {}", 7));
        assert!(matches!(&panicked, Err(TaskError::Panicked(m)) if m == "env exploded at step 7"), "{panicked:?}");
        let text = panicked.unwrap_err().to_string();
        assert_eq!(text, "the worker panicked running this task: env exploded at step 7");
        assert_eq!(catch_panic(|| Ok(3)).unwrap(), 3);
    }

    #[test]
    fn a_frames_bounds_are_described_once_and_a_vectors_in_full() {
        let spaces = [("camera".to_string(), Space::image(2, 3, 1)), ("state".to_string(), Space::vector(vec![-1.0, 0.0], vec![1.0; 2]))];
        let described = describe_space(&Space::Dict { spaces: spaces.into_iter().collect() });
        let camera = &described.entries["camera"];
        assert_eq!((camera.low.as_slice(), camera.high.as_slice(), camera.shape.as_slice()), (&[0.0][..], &[255.0][..], &[2, 3, 1][..]));
        assert_eq!(camera.dtype, "uint8");
        let state = &described.entries["state"];
        assert_eq!((state.low.as_slice(), state.shape.len(), state.dtype.as_str()), (&[-1.0, 0.0][..], 0, ""));
    }

    #[test]
    fn a_stop_reaches_only_a_task_still_running() {
        let running = Running::default();
        let (a, b) = (running.start(1), running.start(2));
        running.stop(1);
        running.stop(99);
        assert!(a.load(Ordering::Relaxed) && !b.load(Ordering::Relaxed));
        running.finish(2);
        running.stop_all();
        assert!(!b.load(Ordering::Relaxed), "a finished task is not stopped again");
    }

    #[test]
    fn a_trajectory_over_the_message_limit_fails_its_task() {
        let big = pb::Trajectory { observations: vec![0.0; irl_proto::MAX_MESSAGE_BYTES / 4 + 1], ..Default::default() };
        let msg = pb::WorkerMessage { msg: Some(pb::worker_message::Msg::Trajectory(big)) };
        let refused = check_sendable(&msg, 3).unwrap_err().to_string();
        assert!(refused.contains("segment 3") && refused.contains("max_episode_steps"), "{refused}");
    }
}
