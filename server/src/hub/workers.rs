//! The registry's entries: what a connected worker said in its hello (the
//! hello checked and bounded), what it serves, and why it refuses a task.

use std::collections::HashMap;
use std::sync::atomic::{AtomicI64, AtomicU64};
use std::sync::{Mutex, PoisonError};

use irl_core::Space;
use irl_core::space::InvalidSpace;
use irl_proto::v1 as pb;
use tokio::time::Instant;
use tonic::Status;

use super::queue::Queued;
use crate::tasks::unix_ms;

/// Bounds on a hello: what a worker may make the server hold for it.
const MAX_SLOTS: u32 = 4096;
/// Compressions a hello may offer (one is known today).
const MAX_COMPRESSIONS: usize = 8;
const MAX_ENV_IDS: usize = 1024;
const MAX_ID_CHARS: usize = 256;
/// Numbers in an element of a described space: what a job may declare.
const MAX_DESCRIBED_DIM: usize = irl_jobfile::tables::MAX_DECLARED_DIM;

/// What `irl-server` knows about a connected worker: what it serves, and
/// what it said it cannot run.
#[derive(Debug)]
pub(crate) struct WorkerInfo {
    pub slots: u32,
    /// The worker's own name and release, as its hello says.
    pub(super) name: String,
    pub(super) version: String,
    pub(super) connected_unix_ms: i64,
    /// When it last sent a message.
    pub(super) last_seen_unix_ms: AtomicI64,
    pub(super) serves: Vec<String>,
    /// Spaces by env id, for the envs whose spaces the worker described.
    spaces: HashMap<String, (Space, Space)>,
    /// Reasons by [`super::queue::EnvOfTask::key`], for the environments
    /// (with options) this worker answered FAILURE_KIND_UNSUPPORTED, and
    /// when it last did.
    pub(super) cannot: Mutex<HashMap<String, (String, Instant)>>,
    /// Tasks it answered with a TaskDone the hub accepted.
    pub(super) tasks_done: AtomicU64,
}

impl WorkerInfo {
    /// A worker as its hello describes it, or why the hello is refused.
    pub(super) fn from_hello(hello: &pb::WorkerHello) -> Result<Self, Status> {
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
        if hello.compressions.len() > MAX_COMPRESSIONS {
            return Err(Status::invalid_argument(format!(
                "hello.compressions: at most {MAX_COMPRESSIONS}, got {}",
                hello.compressions.len()
            )));
        }
        let spaces = described_spaces(hello)?;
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

    /// Why a worker never takes a task: it does not serve its env id.
    pub(super) fn refusal(&self, q: &Queued) -> Option<String> {
        (!self.serves(&q.task.env_id)).then(|| format!("it serves {}", self.serves.join(", ")))
    }

    /// Why a worker that serves a task's env would refuse the task: it
    /// said it cannot run the env (with these options), or it described
    /// other spaces than the job declares. Such a task goes to other
    /// workers first; asked again, it counts as refused again.
    pub(super) fn objection(&self, worker_id: &str, q: &Queued) -> Option<String> {
        if let Some((reason, _)) = self.cannot().get(&q.env.key) {
            return Some(format!("it cannot: {reason}"));
        }
        self.mismatch(worker_id, q)
    }

    /// How the spaces this worker described for a task's env differ from
    /// the job's, naming the first dimension that differs.
    pub(super) fn mismatch(&self, worker_id: &str, q: &Queued) -> Option<String> {
        let env = q.task.env_id.as_str();
        // Described spaces are those of the environment made without
        // options: a task with options (LunarLander's continuous = true)
        // may have others, which the worker checks itself.
        let (obs, act) = self.spaces.get(env).filter(|_| q.env.plain)?;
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
        // Only an external environment's bounds are the job's word: a
        // built-in's come from the environment itself, and a learned
        // model's (a job trained in a model, evaluated in the real
        // environment) from its logs, which the worker's clipping governs.
        if env.starts_with(irl_core::envs::external::PREFIX) { bounds_mismatch(worker_id, act, want_act) } else { None }
    }

    pub(super) fn serves(&self, env: &str) -> bool {
        self.serves.iter().any(|id| match id.strip_suffix('*') {
            Some(prefix) => env.starts_with(prefix),
            None => id == env,
        })
    }

    /// The environments it said it cannot run (a poisoned lock is taken
    /// over: each change is one insert).
    pub(super) fn cannot(&self) -> std::sync::MutexGuard<'_, HashMap<String, (String, Instant)>> {
        self.cannot.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Notes that it cannot run a task's environment, saying `reason`.
    pub(super) fn note_cannot(&self, q: &Queued, reason: &str) {
        self.cannot().insert(q.env.key.clone(), (reason.to_string(), Instant::now()));
    }

    /// When it last said it cannot run a task's environment, if it did.
    pub(super) fn refused_at(&self, q: &Queued) -> Option<Instant> {
        self.cannot().get(&q.env.key).map(|(_, at)| *at)
    }
}

/// The first action dimension whose bounds in the job reach outside those
/// the worker serves (a policy acting within the job's bounds would send
/// actions the environment does not take); None if all fit.
fn bounds_mismatch(worker_id: &str, served: &Space, declared: &Space) -> Option<String> {
    let (Space::Box { low, high, .. }, Space::Box { low: want_low, high: want_high, .. }) = (served, declared) else { return None };
    let slack = |x: f32| 1e-6 * x.abs().max(1.0);
    (0..low.len().min(want_low.len())).find_map(|i| {
        let inside = want_low[i] >= low[i] - slack(low[i]) && want_high[i] <= high[i] + slack(high[i]);
        (!inside).then(|| {
            format!(
                "action[{i}]: the job declares [{}, {}], worker {worker_id} serves [{}, {}]",
                want_low[i], want_high[i], low[i], high[i]
            )
        })
    })
}

/// The spaces of a hello's env descriptions, by env id, each checked.
fn described_spaces(hello: &pb::WorkerHello) -> Result<HashMap<String, (Space, Space)>, Status> {
    if hello.envs.len() > hello.env_ids.len() {
        return Err(Status::invalid_argument("hello.envs: more descriptions than env_ids"));
    }
    let mut spaces = HashMap::new();
    for (i, d) in hello.envs.iter().enumerate() {
        let space = |s: &Option<pb::SpaceDescription>, what: &str| {
            space_of(s.as_ref(), what == "action_space").map_err(|e| Status::invalid_argument(format!("hello.envs[{i}].{what}: {e}")))
        };
        if !hello.env_ids.contains(&d.env_id) {
            return Err(Status::invalid_argument(format!("hello.envs[{i}]: '{}' is not one of env_ids", d.env_id)));
        }
        spaces.insert(d.env_id.clone(), (space(&d.observation_space, "observation_space")?, space(&d.action_space, "action_space")?));
    }
    Ok(spaces)
}

/// A space as a worker describes it.
fn space_of(d: Option<&pb::SpaceDescription>, of_actions: bool) -> Result<Space, InvalidSpace> {
    let space = read_space(d.ok_or_else(|| InvalidSpace("missing".into()))?, 0)?;
    match of_actions {
        true => space.validate_action(MAX_DESCRIBED_DIM)?,
        false => space.validate(MAX_DESCRIBED_DIM)?,
    }
    Ok(space)
}

/// The numbers a box's description holds (its shape's product, or its
/// bounds' count); None if that overflows.
fn described_elements(d: &pb::SpaceDescription) -> Option<usize> {
    match d.shape.is_empty() {
        true => Some(d.low.len().max(d.high.len()).max(1)),
        false => d.shape.iter().try_fold(1usize, |n, x| n.checked_mul(*x as usize)),
    }
}

/// The space a description says, its sizes bounded before anything is
/// allocated for them (a dict's entries are read one level deep).
fn read_space(d: &pb::SpaceDescription, depth: usize) -> Result<Space, InvalidSpace> {
    if !d.entries.is_empty() {
        if depth > 0 || d.entries.len() > 64 {
            return Err(InvalidSpace("entries: a dict of at most 64 boxes, not nested".into()));
        }
        // Counted before any entry's bounds are expanded.
        let elements =
            d.entries.values().try_fold(0usize, |n, s| n.checked_add(described_elements(s)?).filter(|n| *n <= MAX_DESCRIBED_DIM));
        if elements.is_none() {
            return Err(InvalidSpace(format!("entries: more than {MAX_DESCRIBED_DIM} numbers in all")));
        }
        let read = |(k, s): (&String, &pb::SpaceDescription)| {
            Ok((k.clone(), read_space(s, 1).map_err(|e| InvalidSpace(format!("entries['{k}']: {e}")))?))
        };
        return Ok(Space::Dict { spaces: d.entries.iter().map(read).collect::<Result<_, InvalidSpace>>()? });
    }
    if d.discrete_n > 0 {
        return Ok(Space::Discrete { n: d.discrete_n as usize });
    }
    let dtype = match d.dtype.as_str() {
        "" | "float32" => irl_core::space::Dtype::Float32,
        "uint8" => irl_core::space::Dtype::Uint8,
        other => return Err(InvalidSpace(format!("dtype '{other}': float32 or uint8"))),
    };
    if d.shape.is_empty() {
        return Ok(Space::Box { shape: vec![d.low.len()], low: d.low.clone(), high: d.high.clone(), dtype });
    }
    let shape: Vec<usize> = d.shape.iter().map(|x| *x as usize).collect();
    let elements = shape.iter().try_fold(1usize, |n, x| n.checked_mul(*x).filter(|n| *n <= MAX_DESCRIBED_DIM));
    let elements = elements.ok_or_else(|| InvalidSpace(format!("shape {shape:?}: more than {MAX_DESCRIBED_DIM} numbers")))?;
    let expand = |b: &[f32], name: &str| match b.len() {
        1 => Ok(vec![b[0]; elements]),
        n if n == elements => Ok(b.to_vec()),
        n => Err(InvalidSpace(format!("{name}: {n} bounds for shape {shape:?}"))),
    };
    Ok(Space::Box { low: expand(&d.low, "low")?, high: expand(&d.high, "high")?, shape: shape.clone(), dtype })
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
