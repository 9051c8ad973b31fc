//! A MaxEnt IRL job on GridWorld-v0: exact dynamic programming on the
//! server, no rollouts. Writes reward.json (learned and true reward per
//! cell) beside the usual summary.

use std::time::Instant;

use irl_jobfile::MaxentSpec;
use tracing::info;

use super::summary::Summary;
use super::{JobContext, TrainError, write_file, write_summary};
use crate::algo::stop::StopReason;
use crate::record::JobProgress;

pub(crate) fn run(ctx: &JobContext, spec: &MaxentSpec) -> Result<(), TrainError> {
    let started = Instant::now();
    let grid = irl_core::envs::gridworld_grid(&spec.env.options).map_err(|e| irl_jobfile::SpecError::new("env", e.to_string()))?;
    // The horizon is the env's TimeLimit, as the registry sets it.
    let env = spec.env.make("env", None)?;
    let horizon = env.max_episode_steps().unwrap_or(irl_core::envs::gridworld::MAX_EPISODE_STEPS) as usize;
    let limits = ctx.stop(std::time::Instant::now());
    let stop = || limits.reason().is_some();
    let Some(result) = crate::algo::maxent::run(&spec.maxent, &grid.transitions(), &grid.true_reward(), horizon, ctx.spec.seed, &stop)
    else {
        return Err(ctx.stopped(limits.reason().unwrap_or(StopReason::Cancelled), 1));
    };
    let normalized = (result.learned_policy_return - result.random_return) / (result.expert_return - result.random_return).abs().max(1e-9);
    let seconds = started.elapsed().as_secs_f64();
    let iterations = spec.maxent.iterations as u64;
    let progress = JobProgress {
        iteration: iterations,
        max_iterations: iterations,
        has_eval: true,
        eval_return_mean: result.learned_policy_return,
        normalized_return: normalized,
        expert_return: result.expert_return,
        random_return: result.random_return,
        has_normalized_return: true,
        wall_seconds: seconds,
        train_seconds: seconds,
        ..Default::default()
    };
    (ctx.report)(&progress);
    let summary = Summary {
        job_id: ctx.id.clone(),
        algo: "maxent".into(),
        env_id: spec.env.id.clone(),
        iterations,
        wall_seconds: seconds,
        train_seconds: seconds,
        expert_return: Some(result.expert_return),
        random_return: result.random_return,
        final_return_mean: result.learned_policy_return,
        final_normalized_return: Some(normalized),
        learned_reward_correlation: Some(result.correlation),
        ..Default::default()
    };
    write_file(&ctx.dir, "reward.json", serde_json::to_string_pretty(&result).expect("serializes").as_bytes())?;
    write_summary(&ctx.dir, &summary)?;
    info!(job_id = %ctx.id, correlation = result.correlation, normalized, "maxent done");
    Ok(())
}
