//! One job's training, on its own OS thread (tch work is CPU-bound and must
//! not stall the async runtime): [`policy_job`] for the jobs that learn a
//! policy by acting (RL, GAIL, AIRL, GCL, BC), [`maxent`] and [`dynamics`]
//! for the ones that run on the server alone.

pub(crate) mod dynamics;
pub(crate) mod log;
pub(crate) mod maxent;
pub(crate) mod networks;
pub(crate) mod off_policy;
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
use irl_proto::v1 as pb;
use irl_spec::{JobKind, JobSpec, SpecError};
use tokio_util::sync::CancellationToken;

use crate::algo::AlgoError;
use crate::checkpoint::CheckpointError;
use crate::record::JobProgress;
pub(crate) use rollouts::Rollouts;

/// Everything a training job gets from the job manager.
pub(crate) struct JobContext {
    pub(crate) id: String,
    pub(crate) spec: JobSpec,
    /// Demonstrations; for a dynamics job, the logged episodes.
    pub(crate) demos: Option<Demos>,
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
    /// Called with every progress change.
    pub(crate) report: Box<dyn Fn(&JobProgress) + Send>,
    /// What people flew of it (Pilot): joins the expert data as it grows.
    pub(crate) interventions: Option<Arc<crate::interventions::Interventions>>,
}

/// When a job that runs on the server alone (MaxEnt, dynamics) must stop,
/// and why it did: those have no checkpoints, so a shutdown stops them too
/// (they start over on the next server).
pub(crate) struct ServerSideStop<'a> {
    ctx: &'a JobContext,
    deadline: Option<std::time::Instant>,
}

impl<'a> ServerSideStop<'a> {
    /// The job's limits, its wall time counted from now.
    pub(crate) fn start(ctx: &'a JobContext) -> Self {
        Self { ctx, deadline: ctx.max_wall.map(|limit| std::time::Instant::now() + limit) }
    }

    fn past_deadline(&self) -> bool {
        self.deadline.is_some_and(|at| std::time::Instant::now() >= at)
    }

    /// Whether the job should stop now (cancel, shutdown, time limit).
    pub(crate) fn now(&self) -> bool {
        self.ctx.cancel.is_cancelled() || self.past_deadline()
    }

    /// Why it stopped, in `iteration`.
    pub(crate) fn reason(&self, iteration: u64) -> TrainError {
        match (self.ctx.shutdown.is_cancelled(), self.past_deadline()) {
            (true, _) => TrainError::Interrupted,
            (false, true) => TrainError::WallTime { iteration, seconds: self.ctx.max_wall.unwrap_or_default().as_secs() },
            (false, false) => TrainError::Cancelled,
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
    Replay(#[from] crate::replay::log::ReplayLogError),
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
