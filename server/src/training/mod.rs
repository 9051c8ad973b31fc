//! One job's training, on its own OS thread (tch work is CPU-bound and must
//! not stall the async runtime):
//!
//! - [`policy_job`]: the jobs that learn a policy (RL, GAIL, AIRL, GCL, BC,
//!   SQIL, DAC, IQ-Learn), a loop of named phases whose learning step is
//!   its mode's: [`on_policy`] (rounds of rollouts, each trained on once)
//!   or [`off_policy`] (actors streaming into a replay, SAC updating as the
//!   data comes); BC clones the demonstrations and trains no iteration.
//! - [`networks`]: a policy job's policy and value networks and their
//!   published copies; [`rollouts`]: how it gets experience (the
//!   [`Rollouts`] seam, the hub's or a test's); [`metrics_csv`]: its curves
//!   (metrics.csv and TensorBoard); [`summary`]: summary.json and the
//!   learned reward's comparison with the true one.
//! - [`maxent`] and [`dynamics`]: the jobs that run on the server alone.

pub(crate) mod baselines;
pub(crate) mod dynamics;
pub(crate) mod maxent;
pub(crate) mod metrics_csv;
pub(crate) mod networks;
pub(crate) mod off_policy;
pub(crate) mod on_policy;
pub(crate) mod policy_job;
pub(crate) mod rollouts;
pub(crate) mod summary;
#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use irl_core::demos::Demos;
use irl_core::dynamics::DynamicsModel;
use irl_jobfile::{JobKind, JobSpec, SpecError};
use irl_proto::v1 as pb;
use tokio_util::sync::CancellationToken;

use crate::algo::AlgoError;
use crate::algo::stop::{Stop, StopReason};
use crate::checkpoint::CheckpointError;
use crate::record::JobProgress;
pub(crate) use policy_job::TRANSFERRED_REWARD_FILE;
pub(crate) use rollouts::Rollouts;

/// Everything a training job gets from the job manager.
pub(crate) struct JobContext {
    pub(crate) id: String,
    pub(crate) spec: JobSpec,
    /// Demonstrations; for a dynamics job, the logged episodes.
    pub(crate) demos: DemoSlot,
    /// A learned environment's model, parsed and as workers receive it.
    pub(crate) env_model: Option<(Arc<DynamicsModel>, Arc<pb::EnvModel>)>,
    /// The server's wall-time limit per job.
    pub(crate) max_wall: Option<Duration>,
    pub(crate) dir: PathBuf,
    pub(crate) cancel: CancellationToken,
    /// Cancelled when the server shuts down (`cancel` is its child): the
    /// job checkpoints and stops, to resume on the next start.
    pub(crate) shutdown: CancellationToken,
    /// Continue from the newest readable checkpoint, if there is one.
    pub(crate) resume: bool,
    /// Where a policy job's networks and batches live (`[learner] device`
    /// or `irl-server --device`, resolved): every tensor of its training is
    /// made there; what goes to workers and files is moved to the CPU.
    pub(crate) device: tch::Device,
    /// Called with every progress change.
    pub(crate) report: Box<dyn Fn(&JobProgress) + Send>,
    /// What people flew of it (Pilot): joins the expert data as it grows.
    pub(crate) interventions: Option<Arc<crate::interventions::Interventions>>,
    /// The server's random-policy scores, measured once per environment,
    /// episodes and seed (None: measured by every job).
    pub(crate) baselines: Option<baselines::Baselines>,
}

/// A job's demonstrations, which a policy job lets go of once it holds them
/// as its expert tensors (and nothing else will read the episodes again):
/// the server then keeps its demos once (docs/DEMOS.md).
#[derive(Default)]
pub(crate) struct DemoSlot(std::sync::Mutex<Option<Arc<Demos>>>);

impl DemoSlot {
    pub(crate) fn new(demos: Option<Demos>) -> Self {
        Self(std::sync::Mutex::new(demos.map(Arc::new)))
    }

    /// The demos, unless there are none or they were released.
    pub(crate) fn get(&self) -> Option<Arc<Demos>> {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Takes the demos out: the job's own if nothing else holds them
    /// (what [`crate::algo::batch::Batch::from_owned_segments`] empties),
    /// else a copy.
    fn take(&self) -> Option<Demos> {
        let demos = self.0.lock().unwrap_or_else(|e| e.into_inner()).take()?;
        Some(Arc::try_unwrap(demos).unwrap_or_else(|shared| (*shared).clone()))
    }
}

impl JobContext {
    /// The job's [`Stop`], its wall-time limit counted from `started`
    /// (a resumed job's clock started before this server's).
    pub(crate) fn stop(&self, started: std::time::Instant) -> Stop {
        Stop { cancel: self.cancel.clone(), shutdown: self.shutdown.clone(), deadline: self.max_wall.map(|limit| started + limit) }
    }

    /// The error a job stopped for `reason` in `iteration` ends with.
    pub(crate) fn stopped(&self, reason: StopReason, iteration: u64) -> TrainError {
        match reason {
            StopReason::Shutdown => TrainError::Interrupted,
            StopReason::WallTime => TrainError::WallTime { iteration, seconds: self.max_wall.unwrap_or_default().as_secs() },
            StopReason::Cancelled => TrainError::Cancelled,
        }
    }
}

/// Why a job stopped before its end.
#[derive(Debug, thiserror::Error)]
pub(crate) enum TrainError {
    #[error("cancelled")]
    Cancelled,
    /// The server is shutting down: the job's checkpoint is written and it
    /// resumes when a server starts on the same data directory.
    #[error("interrupted by server shutdown")]
    Interrupted,
    /// The learning itself failed: a diverging loss, data it cannot train on.
    #[error("{0}")]
    Algo(#[from] AlgoError),
    /// The server could not write one of the job's files.
    #[error("cannot write the {what} file {}: {source}", path.display())]
    Write { what: &'static str, path: PathBuf, source: std::io::Error },
    #[error("checkpoint: {0}")]
    Checkpoint(#[from] CheckpointError),
    #[error("resuming from the checkpoint of iteration {iteration}: {source}")]
    Resume { iteration: u64, source: Box<TrainError> },
    #[error("a worker could not run a task: {0}")]
    Task(String),
    /// The job's environment cannot be built (its spec was checked at
    /// submission; this is a model or an environment that changed since).
    #[error("{0}")]
    Spec(#[from] SpecError),
    #[error(
        "stopped at iteration {iteration}: the job ran past this server's wall-time limit of {seconds} s (irl-server --max-job-seconds)"
    )]
    WallTime { iteration: u64, seconds: u64 },
    #[error("{0}")]
    Missing(&'static str),
    #[error("{0}")]
    Replay(#[from] crate::replay::wal::ReplayLogError),
}

/// Runs the job to its end.
pub(crate) fn run(ctx: &JobContext, rollouts: &dyn Rollouts) -> Result<(), TrainError> {
    match &ctx.spec.kind {
        JobKind::Policy(spec) => policy_job::PolicyJob::new(ctx, spec, rollouts)?.run().map(drop),
        JobKind::Maxent(spec) => maxent::run(ctx, spec),
        JobKind::Dynamics(spec) => dynamics::run(ctx, spec),
    }
}

/// Writes `bytes` to `dir/name` atomically.
pub(crate) fn write_file(dir: &Path, name: &'static str, bytes: &[u8]) -> Result<(), TrainError> {
    let path = dir.join(name);
    irl_core::write_atomically(&path, bytes).map_err(|source| TrainError::Write { what: name, path, source })
}

/// summary.json.
pub(crate) fn write_summary(dir: &Path, summary: &impl serde::Serialize) -> Result<(), TrainError> {
    write_file(dir, "summary.json", serde_json::to_string_pretty(summary).expect("summaries serialize").as_bytes())
}
