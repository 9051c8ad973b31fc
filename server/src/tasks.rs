//! The task vocabulary the server's layers share: what a job asks of the
//! workers (a task, the shape its trajectories must have), what comes back
//! (results, actor segments), and how a run of tasks can fail.
//!
//! It sits at the bottom of the server (see `tests/layering.rs`): the hub,
//! which runs tasks on workers, and the training loops, which ask for them
//! through `training::rollouts::Rollouts`, both speak it and neither has to
//! know the other.

use std::sync::Arc;
use std::time::{Duration, Instant};

use irl_core::packing::ObsLayout;
use irl_core::{Segment, Space};
use irl_proto::v1 as pb;

/// What every trajectory of a task must look like, and what a worker needs
/// besides the policy to run it.
#[derive(Clone, Debug)]
pub(crate) struct TaskShape {
    pub obs_dim: usize,
    pub action_space: Space,
    /// Observations with camera frames: the layout in which workers may
    /// send them packed (`Trajectory.packed_observations`).
    pub packing: Option<ObsLayout>,
    /// The dynamics model of a learned environment, sent to each worker
    /// once per job before its first task.
    pub env_model: Option<Arc<pb::EnvModel>>,
}

impl TaskShape {
    /// The shape of tasks in an environment of these spaces: workers pack
    /// its observations if they hold camera frames.
    pub(crate) fn new(observation_space: &Space, action_space: Space, env_model: Option<Arc<pb::EnvModel>>) -> Self {
        let packing = Some(ObsLayout::of(observation_space)).filter(ObsLayout::has_bytes);
        Self { obs_dim: observation_space.flat_dim(), action_space, packing, env_model }
    }
}

/// The result of one task, in the order the job listed its tasks.
#[derive(Debug)]
pub(crate) struct TaskResult {
    pub segments: Vec<Segment>,
    /// Who ran it (a later task of its environment stream prefers it).
    pub worker_id: String,
}

/// Why a run of tasks ended without all its results.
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

/// One task a job asks for: what the worker gets, and how long it may take
/// once a worker has it.
#[derive(Clone, Debug)]
pub(crate) struct HubTask {
    pub(crate) wire: pb::RolloutTask,
    pub(crate) timeout: Duration,
    /// The worker to run it while that worker is connected (it holds the
    /// task's environments, `RolloutTask.env_stream`); others take it only
    /// after a short wait in the queue.
    pub(crate) prefer: Option<String>,
}

/// One segment of an actor (a long-lived task of an off-policy job), as its
/// job receives it.
#[derive(Debug)]
pub(crate) struct ActorSegment {
    pub(crate) segment: Segment,
    /// The policy version that chose its actions.
    pub(crate) policy_version: u64,
    pub(crate) received_at: Instant,
}

/// A job's actors as its training loop sees them; dropping it takes them all
/// back from their workers (and drops those still queued).
pub(crate) trait ActorFleet: Send {
    /// Why an actor gave up (it failed or lost its worker too often), if
    /// one did: the job fails with it.
    fn failure(&mut self) -> Option<String>;
}

/// Milliseconds since the Unix epoch, now.
pub(crate) fn unix_ms() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}
