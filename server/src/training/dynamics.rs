//! A dynamics job: fits an ensemble on the uploaded logs. Artifacts:
//! dynamics.safetensors (the model `learned:` environments step),
//! summary.json (held-out errors), metrics.csv (losses per epoch),
//! dynamics_rollouts.csv (logged and predicted states of held-out episodes).

use std::time::Instant;

use irl_jobfile::DynamicsSpec;
use tracing::info;

use super::{JobContext, TrainError, write_file, write_summary};
use crate::algo::stop::StopReason;
use crate::record::JobProgress;

pub(crate) fn run(ctx: &JobContext, spec: &DynamicsSpec) -> Result<(), TrainError> {
    let logs = ctx.demos.get().ok_or(TrainError::Missing("a dynamics job needs its logs"))?;
    let logs = logs.as_ref();
    // Columns holding arrays are several state numbers: name them by index.
    let schema = &spec.logs;
    let names: Vec<String> =
        if schema.states.len() == logs.obs_dim() { schema.states.clone() } else { (0..logs.obs_dim()).map(|k| format!("s{k}")).collect() };
    let started = Instant::now();
    let mut progress = JobProgress { max_iterations: spec.dynamics.epochs as u64, ..Default::default() };
    let report = |epoch: usize, train: f64, validation: f64| {
        progress.iteration = epoch as u64;
        progress.reward_loss = train;
        progress.value_loss = validation;
        progress.wall_seconds = started.elapsed().as_secs_f64();
        progress.train_seconds = progress.wall_seconds;
        (ctx.report)(&progress);
    };
    let limits = ctx.stop(std::time::Instant::now());
    let fit = crate::algo::dynamics::fit(&spec.dynamics, logs, names, ctx.spec.seed, report, || limits.reason().is_some())?;
    let Some(mut fit) = fit else {
        return Err(ctx.stopped(limits.reason().unwrap_or(StopReason::Cancelled), progress.iteration + 1));
    };
    fit.summary.job_id = ctx.id.clone();
    let model = fit.model.to_bytes().map_err(|e| TrainError::Algo(crate::algo::AlgoError::NoData(format!("dynamics.safetensors: {e}"))))?;
    write_file(&ctx.dir, "dynamics.safetensors", &model)?;
    let metrics = ctx.dir.join("metrics.csv");
    crate::algo::dynamics::write_losses(&metrics, &fit.losses).map_err(|source| TrainError::Write {
        what: "metrics",
        path: metrics,
        source,
    })?;
    write_file(&ctx.dir, "dynamics_rollouts.csv", fit.rollouts_csv.as_bytes())?;
    write_summary(&ctx.dir, &fit.summary)?;
    info!(job_id = %ctx.id, epochs = fit.summary.epochs, one_step = ?fit.summary.one_step_rmse, rollout = ?fit.summary.rollout_rmse, "dynamics fitted");
    Ok(())
}
