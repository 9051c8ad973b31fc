//! One job's training loop, run on its own OS thread (tch work is CPU-bound
//! and must not stall the async runtime). Optionally clone the demos first
//! (BC); then each iteration: publish the policy weights, have the workers
//! roll them out, update the learned reward (GAIL, AIRL, GCL) and relabel the
//! samples with it, take the policy optimizer's step, evaluate on the true
//! reward, report. MaxEnt IRL, with known dynamics, runs on its own.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use irl_core::Segment;
use irl_core::demos::Demos;
use irl_core::dynamics::DynamicsModel;
use irl_core::nets::{self, PolicyArch, PolicyNet, ValueNet};
use irl_core::trajectory::mean_episode_metrics;
use irl_proto::v1 as pb;
use serde::Serialize;
use tch::{Device, nn};
use tokio_util::sync::CancellationToken;
use tracing::info;

use crate::algo::bc;
use crate::algo::{Batch, build_optimizer, build_reward_learner};
use crate::checkpoint::{Checkpoints, State};
use crate::hub::{Hub, RunError, TaskShape};
use crate::spec::{AlgoKind, EnvSpec, JobSpec};

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("cancelled")]
    Cancelled,
    /// The server is shutting down: the job's checkpoint is written and it
    /// resumes when a server starts on the same data directory.
    #[error("interrupted by server shutdown")]
    Interrupted,
    #[error("{0}")]
    Failed(String),
}

impl From<RunError> for TrainError {
    fn from(e: RunError) -> Self {
        match e {
            RunError::Cancelled => TrainError::Cancelled,
            other => TrainError::Failed(other.to_string()),
        }
    }
}

fn fail(context: &str, e: impl std::fmt::Display) -> TrainError {
    TrainError::Failed(format!("{context}: {e}"))
}

/// Everything a training loop gets from the job manager.
pub struct JobContext {
    pub id: String,
    pub spec: JobSpec,
    /// Demonstrations; for a dynamics job, the logged episodes.
    pub demos: Option<Demos>,
    /// A learned environment's model, parsed and as workers receive it.
    pub env_model: Option<(Arc<DynamicsModel>, Arc<pb::EnvModel>)>,
    /// The server's wall-time limit per job.
    pub max_wall: Option<Duration>,
    pub dir: PathBuf,
    pub hub: Arc<Hub>,
    pub runtime: tokio::runtime::Handle,
    pub cancel: CancellationToken,
    /// Cancelled when the server shuts down (`cancel` is its child): the
    /// job checkpoints and stops, to resume on the next start.
    pub shutdown: CancellationToken,
    /// Continue from the newest readable checkpoint, if there is one.
    pub resume: bool,
    /// Called with every progress change.
    pub report: Box<dyn Fn(&pb::Progress) + Send>,
}

/// The job's final figures, written to summary.json.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub job_id: String,
    pub algo: String,
    pub env_id: String,
    pub iterations: u64,
    pub env_steps: u64,
    pub wall_seconds: f64,
    pub train_seconds: f64,
    pub expert_return: Option<f64>,
    pub random_return: f64,
    pub final_return_mean: f64,
    pub final_return_std: f64,
    pub final_normalized_return: Option<f64>,
    pub target_reached_env_steps: Option<u64>,
    pub target_reached_train_seconds: Option<f64>,
    /// With `train.keep_best`: the iteration whose policy was kept.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kept_best_iteration: Option<u64>,
    /// Pearson correlation of the learned reward with the true one, where
    /// it is measured.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub learned_reward_correlation: Option<f64>,
    /// EPIC distance (0 = the same reward up to shaping and scale, 1 =
    /// opposite) of the learned reward to the true one, where the
    /// environment's reward is a function of (s, a).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub epic_distance: Option<f64>,
    /// The environment's per-episode metrics (uav-landing: success rate and
    /// touchdown error), averaged over the final evaluation's episodes, and
    /// over the demonstrations'.
    /// Training trajectories accepted, the distinct ones among them, and
    /// the tasks requeued because a worker went away.
    pub trajectories_accepted: u64,
    pub trajectories_distinct: u64,
    pub tasks_reassigned: u64,
    /// The iterations of the checkpoints the job resumed from after server
    /// restarts, in order (empty if it ran uninterrupted).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub resumed_from_iterations: Vec<u64>,
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub final_episode_metrics: BTreeMap<String, f64>,
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub expert_episode_metrics: BTreeMap<String, f64>,
}

/// What a checkpoint holds besides the networks and optimizers: where the
/// job is, and the figures its summary accumulates.
#[derive(Serialize, serde::Deserialize)]
struct Counters {
    progress: pb::Progress,
    /// The policy version last published (versions stay increasing across
    /// restarts, so no worker mistakes new weights for ones it holds).
    version: u64,
    eval_seconds: f64,
    /// The loop ended (limits or target reached); only the final evaluation
    /// is left.
    training_done: bool,
    trajectories_accepted: u64,
    trajectories_distinct: u64,
    /// The kept policy's iteration and evaluation; its weights are the
    /// checkpoint's "best_policy" bytes.
    best: Option<(u64, f64)>,
    eval_episode_metrics: BTreeMap<String, f64>,
    resumed_from_iterations: Vec<u64>,
}

/// The best-evaluated policy so far (`train.keep_best`).
struct BestPolicy {
    iteration: u64,
    eval_return: f64,
    weights: Vec<u8>,
}

/// Network initialization draws from torch's process-wide generator; jobs
/// starting at the same time take turns so each one's seed means something.
static INIT_LOCK: Mutex<()> = Mutex::new(());

/// splitmix64: well-spread seeds from (job seed, iteration, task) tuples.
pub fn mix_seed(parts: &[u64]) -> u64 {
    let mut z = 0x9E37_79B9_7F4A_7C15u64;
    for p in parts {
        z = z.wrapping_add(*p).wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}

/// Mean and population standard deviation (0, 0 for no values).
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

struct Trainer<'a> {
    ctx: &'a JobContext,
    spec: &'a JobSpec,
    shape: Arc<TaskShape>,
    arch: PolicyArch,
    policy_vs: nn::VarStore,
    policy: PolicyNet,
    version: u64,
    published: Option<Arc<pb::PolicyWeights>>,
    progress: pb::Progress,
    started: Instant,
    eval_time: Duration,
    metrics: std::fs::File,
    /// The same rows as TensorBoard scalars (None if the file could not be made).
    events: Option<crate::tensorboard::EventWriter>,
    /// (env steps, train seconds) at the previous row, for the step rate.
    last_row: (u64, f64),
    learned_reward_std: f64,
    /// The environment's per-episode metrics, as `eval_<name>` columns of
    /// metrics.csv, and their means at the last evaluation.
    episode_metric_names: Vec<&'static str>,
    eval_episode_metrics: BTreeMap<String, f64>,
}

pub fn run(ctx: &JobContext) -> Result<(), TrainError> {
    let spec = &ctx.spec;
    if spec.algo == AlgoKind::Maxent {
        return run_maxent(ctx).map(|_| ());
    }
    if spec.algo == AlgoKind::Dynamics {
        return run_dynamics(ctx);
    }
    run_policy_job(ctx).map(|_| ())
}

fn run_policy_job(ctx: &JobContext) -> Result<Summary, TrainError> {
    let spec = &ctx.spec;
    let device = Device::Cpu;
    let model = ctx.env_model.as_ref().map(|(model, _)| model);
    let env = spec.check_model(model).map_err(|e| TrainError::Failed(e.to_string()))?;
    let obs_dim = env.observation_space().flat_dim();
    let action_space = env.action_space().clone();
    // The metrics evaluations report: the evaluation environment's.
    let eval_env = match &spec.eval.env {
        Some(eval_env) => eval_env.make("eval.env", None).map_err(|e| TrainError::Failed(e.to_string()))?,
        None => env,
    };
    let episode_metric_names: Vec<&'static str> = eval_env.episode_metrics().into_iter().map(|(name, _)| name).collect();
    drop(eval_env);
    let arch = PolicyArch {
        obs_dim,
        action_space: action_space.clone(),
        hidden: spec.policy.hidden.clone(),
        activation: spec.policy.activation,
        state_dependent_std: false,
        init_log_std: 0.0,
        normalize_observations: spec.policy.normalize_observations,
    };

    let (policy_vs, policy, value_vs, mut value, mut reward_learner) = {
        let _guard = INIT_LOCK.lock().unwrap_or_else(|p| p.into_inner());
        tch::manual_seed(spec.seed as i64);
        let policy_vs = nn::VarStore::new(device);
        let policy = PolicyNet::new(&policy_vs.root(), &arch);
        let value_vs = nn::VarStore::new(device);
        let value =
            ValueNet::new(&value_vs.root(), obs_dim, &spec.policy.value_hidden, spec.policy.activation, spec.policy.normalize_observations);
        let reward_learner =
            build_reward_learner(spec, obs_dim, &action_space, device, mix_seed(&[spec.seed, 2])).map_err(|e| fail("reward network", e))?;
        (policy_vs, policy, value_vs, value, reward_learner)
    };
    let mut optimizer = build_optimizer(spec, &policy_vs, &value_vs, mix_seed(&[spec.seed, 1])).map_err(|e| fail("optimizer", e))?;
    let expert = ctx.demos.as_ref().map(|d| Batch::from_segments(&d.episodes, obs_dim, &action_space, device));

    let checkpoints = Checkpoints::new(&ctx.dir, spec.train.checkpoints_kept);
    let checkpoint_clock = crate::metrics::CheckpointClock::start(&ctx.id);
    let resumed = if ctx.resume { checkpoints.load_latest(&ctx.id) } else { None };
    let metric_columns: String = episode_metric_names.iter().map(|name| format!(",eval_{name}")).collect();
    let header = format!(
        "iteration,env_steps,wall_seconds,train_seconds,eval_return_mean,eval_return_std,normalized_return,reward_loss,reward_accuracy,learned_reward_mean,policy_loss,value_loss,entropy,approx_kl,clip_fraction,episodes{metric_columns}"
    );
    let metrics = open_metrics(&ctx.dir.join("metrics.csv"), &header, resumed.as_ref().map(|(iteration, _)| *iteration))
        .map_err(|e| fail("metrics.csv", e))?;

    let mut t = Trainer {
        ctx,
        spec,
        shape: Arc::new(TaskShape {
            obs_dim,
            action_space: action_space.clone(),
            env_model: ctx.env_model.as_ref().map(|(_, wire)| wire.clone()),
        }),
        arch,
        policy_vs,
        policy,
        version: 0,
        published: None,
        progress: pb::Progress { max_iterations: spec.train.max_iterations, max_env_steps: spec.train.max_env_steps, ..Default::default() },
        started: Instant::now(),
        eval_time: Duration::ZERO,
        metrics,
        events: match crate::tensorboard::EventWriter::create(&ctx.dir) {
            Ok(w) => Some(w),
            Err(e) => {
                tracing::warn!(job_id = %ctx.id, error = %e, "cannot create the TensorBoard event file; metrics.csv only");
                None
            }
        },
        last_row: (0, 0.0),
        learned_reward_std: 0.0,
        episode_metric_names,
        eval_episode_metrics: BTreeMap::new(),
    };
    let expert_return = spec.eval.expert_return.or(ctx.demos.as_ref().map(Demos::mean_return));
    let mut best: Option<BestPolicy> = None;
    // Every training trajectory accepted, and the distinct (task, env,
    // segment) keys among them: equal unless one was counted twice. Task
    // ids are new every iteration, so keys are counted per iteration and
    // memory stays flat over long jobs.
    let (mut trajectories_accepted, mut trajectories_distinct) = (0u64, 0u64);
    let mut resumed_from_iterations = Vec::new();
    let mut training_done = false;
    let first_iteration = match resumed {
        Some((iteration, state)) => {
            let mut restore = || -> Result<Counters, String> {
                state.load_vars("policy.", &t.policy_vs)?;
                state.load_vars("value.", &value_vs)?;
                optimizer.load_state(&state)?;
                if let Some(learner) = reward_learner.as_mut() {
                    learner.load_state(&state)?;
                }
                state.get("counters")
            };
            let counters = restore().map_err(|e| fail(&format!("resuming from the checkpoint of iteration {iteration}"), e))?;
            if let Some((best_iteration, eval_return)) = counters.best {
                let weights = state.bytes("best_policy").map_err(|e| fail("resuming", e))?.to_vec();
                best = Some(BestPolicy { iteration: best_iteration, eval_return, weights });
            }
            t.progress = counters.progress;
            t.version = counters.version;
            t.eval_time = Duration::from_secs_f64(counters.eval_seconds);
            t.started = Instant::now().checked_sub(Duration::from_secs_f64(t.progress.wall_seconds)).unwrap_or_else(Instant::now);
            t.eval_episode_metrics = counters.eval_episode_metrics;
            t.last_row = (t.progress.env_steps, t.progress.train_seconds);
            trajectories_accepted = counters.trajectories_accepted;
            trajectories_distinct = counters.trajectories_distinct;
            training_done = counters.training_done;
            resumed_from_iterations = counters.resumed_from_iterations;
            resumed_from_iterations.push(iteration);
            info!(job_id = %ctx.id, iteration, env_steps = t.progress.env_steps, "resumed from checkpoint");
            (ctx.report)(&t.progress);
            iteration + 1
        }
        None => {
            if ctx.resume {
                info!(job_id = %ctx.id, "no checkpoint to resume from: the job starts over");
            }
            // The two ends of the normalized return.
            let random_returns = t.evaluate(spec.eval.random_episodes.max(1), mix_seed(&[spec.seed, 3]), true)?;
            t.progress.random_return = mean_std(&random_returns).0;
            t.progress.expert_return = expert_return.unwrap_or(0.0);
            info!(job_id = %ctx.id, random_return = t.progress.random_return, ?expert_return, "training starts");
            if spec.algo == AlgoKind::Bc || spec.bc.warm_start {
                let demos = expert.as_ref().ok_or_else(|| TrainError::Failed("behavioural cloning needs demonstrations".into()))?;
                // Cloning sees only the demos: their statistics start the normalizer.
                t.policy.update_normalizer(&demos.obs);
                value.update_normalizer(&demos.obs);
                let stats =
                    bc::clone_demos(&spec.bc, &t.policy, &t.policy_vs, demos, mix_seed(&[spec.seed, 7])).map_err(TrainError::Failed)?;
                t.published = None;
                t.progress.policy_loss = stats.loss;
                info!(job_id = %ctx.id, loss = stats.loss, accuracy = ?stats.accuracy, "cloned the demonstrations");
            }
            1
        }
    };
    let random_return = t.progress.random_return;
    let normalize = |r: f64| expert_return.map(|e| (r - random_return) / (e - random_return).abs().max(1e-9));

    let eval_seed = mix_seed(&[spec.seed, 4]);
    let tasks_per_iteration = spec.rollout.num_envs / spec.rollout.envs_per_task;
    // Behavioural cloning alone takes no training rollouts.
    let iterations = if spec.algo == AlgoKind::Bc || training_done { 0 } else { spec.train.max_iterations };

    // The whole state at the end of an iteration, for a restarted server.
    macro_rules! checkpoint {
        ($iteration:expr, $training_done:expr) => {{
            let mut state = State::new();
            state.put_vars("policy.", &t.policy_vs);
            state.put_vars("value.", &value_vs);
            optimizer.save_state(&mut state);
            if let Some(learner) = &reward_learner {
                learner.save_state(&mut state);
            }
            if let Some(b) = &best {
                state.put_bytes("best_policy", &b.weights);
            }
            t.tick();
            let counters = Counters {
                progress: t.progress.clone(),
                version: t.version,
                eval_seconds: t.eval_time.as_secs_f64(),
                training_done: $training_done,
                trajectories_accepted,
                trajectories_distinct,
                best: best.as_ref().map(|b| (b.iteration, b.eval_return)),
                eval_episode_metrics: t.eval_episode_metrics.clone(),
                resumed_from_iterations: resumed_from_iterations.clone(),
            };
            state.put("counters", &counters);
            t.metrics.sync_data().map_err(|e| fail("metrics.csv", e))?;
            let writing = Instant::now();
            let path = checkpoints.save($iteration, &state).map_err(|e| fail("writing a checkpoint", e))?;
            checkpoint_clock.checkpointed();
            info!(job_id = %ctx.id, iteration = $iteration, file = %path.display(), ms = writing.elapsed().as_secs_f64() * 1e3, "checkpoint written");
        }};
    }
    // A shutdown while the workers roll out leaves the state at the end of
    // the previous iteration: that is what the checkpoint holds.
    macro_rules! interrupted {
        ($last_complete:expr, $training_done:expr) => {{
            if $last_complete > 0 {
                checkpoint!($last_complete, $training_done);
            }
            return Err(TrainError::Interrupted);
        }};
    }

    for iteration in first_iteration..=iterations {
        if ctx.shutdown.is_cancelled() {
            interrupted!(iteration - 1, false);
        }
        if ctx.cancel.is_cancelled() {
            return Err(TrainError::Cancelled);
        }
        if let Some(limit) = ctx.max_wall.filter(|limit| t.started.elapsed() > *limit) {
            return Err(TrainError::Failed(format!(
                "stopped at iteration {iteration}: the job ran past this server's wall-time limit of {} s (irl-server --max-job-seconds)",
                limit.as_secs()
            )));
        }
        let weights = t.publish()?;
        let tasks = (0..tasks_per_iteration)
            .map(|j| {
                let seed = mix_seed(&[spec.seed, 5, iteration, j as u64]);
                match spec.rollout.episodes_per_env {
                    Some(episodes) => t.task(&spec.env, seed, spec.rollout.envs_per_task, 0, episodes, false, false),
                    None => t.task(&spec.env, seed, spec.rollout.envs_per_task, spec.rollout.steps_per_env, 0, false, false),
                }
            })
            .collect();
        let results = match ctx.runtime.block_on(ctx.hub.run_tasks(tasks, weights, t.shape.clone(), &ctx.cancel)) {
            Err(RunError::Cancelled) if ctx.shutdown.is_cancelled() => interrupted!(iteration - 1, false),
            other => other?,
        };
        let mut keys = std::collections::HashSet::new();
        for r in &results {
            for (k, segment) in r.segments.iter().enumerate() {
                keys.insert((r.task_id, segment.env_index, k as u32));
            }
            trajectories_accepted += r.segments.len() as u64;
        }
        trajectories_distinct += keys.len() as u64;
        let segments: Vec<Segment> = results.into_iter().flat_map(|r| r.segments).collect();
        let episodes_ended = segments.iter().filter(|s| s.terminated || s.truncated).count();
        let batch = Batch::from_segments(&segments, obs_dim, &action_space, device);
        t.progress.env_steps += batch.len() as u64;
        t.progress.iteration = iteration;

        let update_started = Instant::now();
        let (rewards, learned_reward_mean) = match (&mut reward_learner, &expert) {
            (Some(learner), Some(expert)) => {
                let (rewards, stats) = learner.update(expert, &batch, &t.policy).map_err(TrainError::Failed)?;
                t.progress.reward_loss = stats.loss;
                t.progress.reward_accuracy = stats.accuracy;
                let values: Vec<f64> = rewards.iter().map(|r| *r as f64).collect();
                let (mean, std) = mean_std(&values);
                t.learned_reward_std = std;
                (rewards, mean)
            }
            _ => (batch.env_rewards.clone(), 0.0),
        };
        // A learned environment's own reward is its disagreement penalty:
        // IRL's policy optimizes it besides the learned reward.
        let rewards = if reward_learner.is_some() && spec.env.is_learned() {
            rewards.iter().zip(&batch.env_rewards).map(|(r, penalty)| r + penalty).collect()
        } else {
            rewards
        };
        optimizer.set_progress((iteration - 1) as f64 / spec.train.max_iterations as f64);
        let stats = optimizer.update(&t.policy, &value, &batch, &rewards).map_err(TrainError::Failed)?;
        // After the update, so that it saw the normalization its rollouts were sampled under.
        t.policy.update_normalizer(&batch.obs);
        crate::metrics::METRICS.update_seconds.observe(update_started.elapsed().as_secs_f64());
        value.update_normalizer(&batch.obs);
        t.published = None;
        t.progress.policy_loss = stats.policy_loss;
        t.progress.value_loss = stats.value_loss;
        t.progress.entropy = stats.entropy;

        let last = iteration == spec.train.max_iterations || t.progress.env_steps >= spec.train.max_env_steps;
        let mut reached = false;
        // A shutdown during the evaluation skips it: the iteration's update
        // is done, so the checkpoint is of this iteration.
        let segments = if spec.eval.every > 0 && iteration % spec.eval.every == 0 {
            match t.evaluate_segments(spec.eval.episodes, eval_seed, false) {
                Err(TrainError::Cancelled) if ctx.shutdown.is_cancelled() => None,
                other => Some(other?),
            }
        } else {
            None
        };
        if let Some(segments) = segments {
            t.eval_episode_metrics = mean_episode_metrics(&segments);
            let returns: Vec<f64> = segments.iter().map(Segment::env_return).collect();
            let (mean, std) = mean_std(&returns);
            t.progress.has_eval = true;
            t.progress.eval_return_mean = mean;
            t.progress.eval_return_std = std;
            if let Some(target) = spec.train.stop_at_return {
                reached |= mean >= target;
            }
            if spec.train.keep_best && best.as_ref().is_none_or(|b| mean > b.eval_return) {
                let weights = nets::save_vars(&t.policy_vs, HashMap::new()).map_err(|e| fail("policy weights", e))?;
                best = Some(BestPolicy { iteration, eval_return: mean, weights });
            }
            if let Some(norm) = normalize(mean) {
                t.progress.normalized_return = norm;
                // When the target (95% if the job sets none) is first reached.
                let target = spec.train.stop_at_normalized_return.unwrap_or(0.95);
                if norm >= target && t.progress.target_reached_env_steps == 0 {
                    t.progress.target_reached_env_steps = t.progress.env_steps;
                    t.progress.target_reached_train_seconds = t.train_seconds();
                }
                reached |= spec.train.stop_at_normalized_return.is_some_and(|target| norm >= target);
            }
        }
        t.tick();
        t.write_metrics(learned_reward_mean, stats.approx_kl, stats.clip_fraction, episodes_ended)?;
        crate::metrics::METRICS.iterations.inc();
        (ctx.report)(&t.progress);
        if ctx.shutdown.is_cancelled() {
            interrupted!(iteration, reached || last);
        }
        if reached || last {
            break;
        }
        if spec.train.checkpoint_every > 0 && iteration % spec.train.checkpoint_every == 0 {
            checkpoint!(iteration, false);
        }
    }
    let trained_iterations = t.progress.iteration;

    if let Some(b) = &best {
        nets::load_vars(&mut t.policy_vs, &b.weights).map_err(|e| fail("best policy weights", e))?;
        t.published = None;
    }

    // Final evaluation on seeds never seen in training or evaluation.
    let final_segments = match t.evaluate_segments(spec.eval.final_episodes, mix_seed(&[spec.seed, 6]), false) {
        Err(TrainError::Cancelled) if ctx.shutdown.is_cancelled() => interrupted!(trained_iterations, true),
        other => other?,
    };
    let final_returns: Vec<f64> = final_segments.iter().map(Segment::env_return).collect();
    let (mean, std) = mean_std(&final_returns);
    // The learned reward against the true one, on transitions no update saw.
    let (learned_reward_correlation, epic_distance) = match &reward_learner {
        Some(learner) => {
            let held_out = Batch::from_segments(&final_segments, obs_dim, &action_space, device);
            let learned: Vec<f64> = learner.learned_reward(&held_out).into_iter().map(f64::from).collect();
            let truth: Vec<f64> = held_out.env_rewards.iter().map(|r| *r as f64).collect();
            let epic = epic_against_truth(spec, learner.as_ref(), &held_out, obs_dim, &action_space, device)?;
            (Some(crate::algo::pearson(&learned, &truth)), epic)
        }
        None => (None, None),
    };
    t.tick();
    let p = &t.progress;
    let reached = p.target_reached_env_steps > 0;
    let summary = Summary {
        job_id: ctx.id.clone(),
        algo: spec.algo.name().into(),
        env_id: spec.env.id.clone(),
        iterations: p.iteration,
        env_steps: p.env_steps,
        wall_seconds: p.wall_seconds,
        train_seconds: p.train_seconds,
        expert_return,
        random_return,
        final_return_mean: mean,
        final_return_std: std,
        final_normalized_return: normalize(mean),
        target_reached_env_steps: reached.then_some(p.target_reached_env_steps),
        target_reached_train_seconds: reached.then_some(p.target_reached_train_seconds),
        kept_best_iteration: best.as_ref().map(|b| b.iteration),
        learned_reward_correlation: learned_reward_correlation.filter(|c| c.is_finite()),
        epic_distance,
        trajectories_accepted,
        trajectories_distinct,
        tasks_reassigned: ctx.hub.reassigned(&ctx.id),
        resumed_from_iterations,
        final_episode_metrics: mean_episode_metrics(&final_segments),
        expert_episode_metrics: ctx.demos.as_ref().map(|d| mean_episode_metrics(&d.episodes)).unwrap_or_default(),
    };
    (ctx.report)(&t.progress);

    // Artifacts.
    let mut meta = HashMap::new();
    meta.insert("format".to_string(), "irl-policy/1".to_string());
    meta.insert("arch".to_string(), serde_json::to_string(&t.arch).expect("arch serializes"));
    meta.insert("env_id".to_string(), spec.env.id.clone());
    save(&ctx.dir.join("policy.safetensors"), &t.policy_vs, meta)?;
    save(&ctx.dir.join("value.safetensors"), &value_vs, HashMap::new())?;
    if let Some(learner) = &reward_learner {
        let bytes = learner.save().map_err(|e| fail("saving the reward", e))?;
        irl_core::write_atomically(&ctx.dir.join("reward.safetensors"), &bytes).map_err(|e| fail("saving the reward", e))?;
    }
    let json = serde_json::to_string_pretty(&summary).expect("summary serializes");
    irl_core::write_atomically(&ctx.dir.join("summary.json"), json.as_bytes()).map_err(|e| fail("summary.json", e))?;
    info!(job_id = %ctx.id, final_return = mean, normalized = ?summary.final_normalized_return, "training done");
    Ok(summary)
}

/// Fits a dynamics ensemble on the uploaded logs; artifacts:
/// dynamics.safetensors (the model `learned:` environments step),
/// summary.json (held-out errors), metrics.csv (losses per epoch),
/// dynamics_rollouts.csv (logged and predicted states of held-out episodes).
fn run_dynamics(ctx: &JobContext) -> Result<(), TrainError> {
    let spec = &ctx.spec;
    let logs = ctx.demos.as_ref().ok_or_else(|| TrainError::Failed("a dynamics job needs its logs".into()))?;
    let schema = spec.logs.as_ref().ok_or_else(|| TrainError::Failed("a dynamics job needs a [logs] table".into()))?;
    // Columns holding arrays are several state numbers: name them by index.
    let names: Vec<String> =
        if schema.states.len() == logs.obs_dim() { schema.states.clone() } else { (0..logs.obs_dim()).map(|k| format!("s{k}")).collect() };
    let started = Instant::now();
    let mut progress = pb::Progress { max_iterations: spec.dynamics.epochs as u64, ..Default::default() };
    let fit = crate::algo::dynamics::fit(
        &spec.dynamics,
        logs,
        names,
        spec.seed,
        |epoch, train, validation| {
            progress.iteration = epoch as u64;
            progress.reward_loss = train;
            progress.value_loss = validation;
            progress.wall_seconds = started.elapsed().as_secs_f64();
            progress.train_seconds = progress.wall_seconds;
            (ctx.report)(&progress);
        },
        || ctx.cancel.is_cancelled(),
    )
    .map_err(TrainError::Failed)?;
    let Some(mut fit) = fit else { return Err(TrainError::Cancelled) };
    fit.summary.job_id = ctx.id.clone();
    let bytes = fit.model.to_bytes().map_err(|e| fail("dynamics.safetensors", e))?;
    irl_core::write_atomically(&ctx.dir.join("dynamics.safetensors"), &bytes).map_err(|e| fail("dynamics.safetensors", e))?;
    crate::algo::dynamics::write_losses(&ctx.dir.join("metrics.csv"), &fit.losses).map_err(|e| fail("metrics.csv", e))?;
    irl_core::write_atomically(&ctx.dir.join("dynamics_rollouts.csv"), fit.rollouts_csv.as_bytes())
        .map_err(|e| fail("dynamics_rollouts.csv", e))?;
    let json = serde_json::to_string_pretty(&fit.summary).expect("summary serializes");
    irl_core::write_atomically(&ctx.dir.join("summary.json"), json.as_bytes()).map_err(|e| fail("summary.json", e))?;
    info!(job_id = %ctx.id, epochs = fit.summary.epochs, one_step = ?fit.summary.one_step_rmse, rollout = ?fit.summary.rollout_rmse, "dynamics fitted");
    Ok(())
}

/// EPIC distance of the learned reward to the environment's true reward on
/// held-out transitions (at most 500 of them), with D_S 16 of their states
/// and D_A every discrete action or 8 uniform continuous ones. None where the
/// true reward is not a function of (s, a).
fn epic_against_truth(
    spec: &JobSpec,
    learner: &dyn crate::algo::RewardLearner,
    all: &Batch,
    obs_dim: usize,
    action_space: &irl_core::Space,
    device: Device,
) -> Result<Option<f64>, TrainError> {
    use crate::epic::{Coverage, Rows, canonicalize, epic_from_canonical};
    use rand::{Rng, SeedableRng};
    // The true reward is the evaluation environment's (the held-out
    // transitions were sampled there); a learned environment has none.
    let truth = spec.eval.env.as_ref().unwrap_or(&spec.env);
    if truth.is_learned() {
        return Ok(None);
    }
    let env = truth.make("eval.env", None).map_err(|e| TrainError::Failed(e.to_string()))?;
    let act_dim = action_space.flat_dim();
    let probe = (vec![0f32; obs_dim], vec![0f32; act_dim]);
    if env.reward_function(&probe.0, &probe.1).is_none() || all.is_empty() {
        return Ok(None);
    }
    let n = all.len().min(500);
    let stride = (all.len() / n.max(1)).max(1);
    let rows: Vec<usize> = (0..n).map(|i| i * stride).collect();
    let flat = |t: &tch::Tensor| crate::algo::to_vec(t);
    let (obs_all, act_all, next_all, done_all) = (flat(&all.obs), flat(&all.actions), flat(&all.next_obs), flat(&all.dones));
    let pick = |data: &[f32], width: usize, idx: &[usize]| {
        idx.iter().flat_map(|&i| data[i * width..(i + 1) * width].to_vec()).collect::<Vec<f32>>()
    };
    let (obs, actions, next_obs) = (pick(&obs_all, obs_dim, &rows), pick(&act_all, act_dim, &rows), pick(&next_all, obs_dim, &rows));
    let dones: Vec<f32> = rows.iter().map(|&i| done_all[i]).collect();
    let coverage_rows: Vec<usize> = (0..16.min(n)).map(|i| rows[i * n / 16.min(n)]).collect();
    let states = pick(&obs_all, obs_dim, &coverage_rows);
    let action_samples: Vec<f32> = match action_space {
        irl_core::Space::Discrete { n } => (0..*n).map(|a| a as f32).collect(),
        irl_core::Space::Box { low, high } => {
            let mut rng = rand_pcg::Pcg64::seed_from_u64(mix_seed(&[spec.seed, 8]));
            (0..8).flat_map(|_| low.iter().zip(high).map(|(l, h)| rng.random_range(*l..=*h)).collect::<Vec<_>>()).collect()
        }
    };
    let cov = Coverage {
        obs: &obs,
        actions: &actions,
        next_obs: &next_obs,
        dones: &dones,
        states: &states,
        action_samples: &action_samples,
        obs_dim,
        act_dim,
    };
    let gamma = spec.discount();
    let mut learned = |r: &Rows| {
        let batch = Batch::from_rows(&r.obs, &r.actions, obs_dim, action_space, device);
        learner.learned_reward(&batch).into_iter().map(f64::from).collect()
    };
    let mut truth =
        |r: &Rows| r.obs.chunks(obs_dim).zip(r.actions.chunks(act_dim)).map(|(o, a)| env.reward_function(o, a).unwrap_or(0.0)).collect();
    let c_learned = canonicalize(&mut learned, &cov, gamma);
    let c_true = canonicalize(&mut truth, &cov, gamma);
    Ok(epic_from_canonical(&c_learned, &c_true))
}

/// MaxEnt IRL on GridWorld-v0: exact dynamic programming on the server, no
/// rollouts. Writes reward.json (learned and true reward per cell) besides
/// the usual summary.
fn run_maxent(ctx: &JobContext) -> Result<Summary, TrainError> {
    let spec = &ctx.spec;
    let started = Instant::now();
    let grid = irl_core::envs::gridworld_grid(&spec.env.options).map_err(|e| TrainError::Failed(e.to_string()))?;
    // The horizon is the env's TimeLimit, as the registry sets it.
    let env = irl_core::envs::make(&spec.env.id, &spec.env.options).map_err(|e| TrainError::Failed(e.to_string()))?;
    let horizon = env.max_episode_steps().unwrap_or(irl_core::envs::gridworld::MAX_EPISODE_STEPS) as usize;
    let result = crate::algo::maxent::run(&spec.maxent, &grid.transitions(), &grid.true_reward(), horizon, spec.seed);
    let normalized = (result.learned_policy_return - result.random_return) / (result.expert_return - result.random_return).abs().max(1e-9);
    let seconds = started.elapsed().as_secs_f64();
    let progress = pb::Progress {
        iteration: spec.maxent.iterations as u64,
        max_iterations: spec.maxent.iterations as u64,
        has_eval: true,
        eval_return_mean: result.learned_policy_return,
        normalized_return: normalized,
        expert_return: result.expert_return,
        random_return: result.random_return,
        wall_seconds: seconds,
        train_seconds: seconds,
        ..Default::default()
    };
    (ctx.report)(&progress);
    let summary = Summary {
        job_id: ctx.id.clone(),
        algo: spec.algo.name().into(),
        env_id: spec.env.id.clone(),
        iterations: spec.maxent.iterations as u64,
        env_steps: 0,
        wall_seconds: seconds,
        train_seconds: seconds,
        expert_return: Some(result.expert_return),
        random_return: result.random_return,
        final_return_mean: result.learned_policy_return,
        final_return_std: 0.0,
        final_normalized_return: Some(normalized),
        target_reached_env_steps: None,
        target_reached_train_seconds: None,
        kept_best_iteration: None,
        learned_reward_correlation: Some(result.correlation),
        epic_distance: None,
        trajectories_accepted: 0,
        trajectories_distinct: 0,
        tasks_reassigned: 0,
        resumed_from_iterations: Vec::new(),
        final_episode_metrics: BTreeMap::new(),
        expert_episode_metrics: BTreeMap::new(),
    };
    let reward = serde_json::to_string_pretty(&result).expect("serializes");
    irl_core::write_atomically(&ctx.dir.join("reward.json"), reward.as_bytes()).map_err(|e| fail("reward.json", e))?;
    let json = serde_json::to_string_pretty(&summary).expect("summary serializes");
    irl_core::write_atomically(&ctx.dir.join("summary.json"), json.as_bytes()).map_err(|e| fail("summary.json", e))?;
    info!(job_id = %ctx.id, correlation = result.correlation, normalized, "maxent done");
    Ok(summary)
}

/// metrics.csv, ready to append to: a new file with its header, or for a
/// resumed job the old one cut back to the checkpoint's iteration (rows
/// after it are trained again).
fn open_metrics(path: &Path, header: &str, resumed_at: Option<u64>) -> std::io::Result<std::fs::File> {
    let mut kept = format!("{header}\n");
    if let Some(iteration) = resumed_at {
        let old = std::fs::read_to_string(path).unwrap_or_default();
        for row in old.lines().skip(1) {
            match row.split(',').next().and_then(|cell| cell.parse::<u64>().ok()) {
                Some(i) if i <= iteration => kept.extend([row, "\n"]),
                _ => {}
            }
        }
    }
    irl_core::write_atomically(path, kept.as_bytes())?;
    std::fs::OpenOptions::new().append(true).open(path)
}

fn save(path: &Path, vs: &nn::VarStore, meta: HashMap<String, String>) -> Result<(), TrainError> {
    let bytes = nets::save_vars(vs, meta).map_err(|e| fail("saving weights", e))?;
    irl_core::write_atomically(path, &bytes).map_err(|e| fail("saving weights", e))
}

impl Trainer<'_> {
    /// The current policy's weights, as a new version if the policy changed
    /// since they were last published.
    fn publish(&mut self) -> Result<Arc<pb::PolicyWeights>, TrainError> {
        if let Some(weights) = &self.published {
            return Ok(weights.clone());
        }
        self.version += 1;
        let bytes = nets::save_vars(&self.policy_vs, HashMap::new()).map_err(|e| fail("policy weights", e))?;
        let weights = Arc::new(pb::PolicyWeights {
            job_id: self.ctx.id.clone(),
            version: self.version,
            arch_json: serde_json::to_string(&self.arch).expect("arch serializes"),
            safetensors: bytes,
        });
        self.published = Some(weights.clone());
        Ok(weights)
    }

    #[allow(clippy::too_many_arguments)]
    fn task(
        &self,
        env: &EnvSpec,
        seed: u64,
        num_envs: u32,
        steps_per_env: u32,
        episodes_per_env: u32,
        deterministic: bool,
        random_policy: bool,
    ) -> pb::RolloutTask {
        pb::RolloutTask {
            task_id: 0,
            job_id: self.ctx.id.clone(),
            policy_version: self.version,
            env_id: env.id.clone(),
            env_options_json: serde_json::Value::Object(env.options.clone()).to_string(),
            seed,
            num_envs,
            steps_per_env,
            episodes_per_env,
            deterministic,
            random_policy,
        }
    }

    /// Returns of `episodes` whole episodes under the current policy (or the
    /// random one), episode k seeded with `seed + k`.
    fn evaluate(&mut self, episodes: u32, seed: u64, random_policy: bool) -> Result<Vec<f64>, TrainError> {
        Ok(self.evaluate_segments(episodes, seed, random_policy)?.iter().map(Segment::env_return).collect())
    }

    /// The whole episodes of an evaluation.
    fn evaluate_segments(&mut self, episodes: u32, seed: u64, random_policy: bool) -> Result<Vec<Segment>, TrainError> {
        let started = Instant::now();
        let weights = self.publish()?;
        let per_task = self.spec.rollout.envs_per_task.max(1);
        let mut tasks = Vec::new();
        let mut first = 0u32;
        while first < episodes {
            let n = per_task.min(episodes - first);
            let env = self.spec.eval.env.as_ref().unwrap_or(&self.spec.env);
            tasks.push(self.task(env, seed.wrapping_add(first as u64), n, 0, 1, self.spec.eval.deterministic, random_policy));
            first += n;
        }
        let results = self.ctx.runtime.block_on(self.ctx.hub.run_tasks(tasks, weights, self.shape.clone(), &self.ctx.cancel))?;
        self.eval_time += started.elapsed();
        Ok(results.into_iter().flat_map(|r| r.segments).collect())
    }

    fn train_seconds(&self) -> f64 {
        (self.started.elapsed().saturating_sub(self.eval_time)).as_secs_f64()
    }

    fn tick(&mut self) {
        self.progress.wall_seconds = self.started.elapsed().as_secs_f64();
        self.progress.train_seconds = self.train_seconds();
    }

    /// One metrics.csv row; `episodes_ended` counts the episodes that ended
    /// in this iteration's rollouts.
    fn write_metrics(
        &mut self,
        learned_reward_mean: f64,
        approx_kl: f64,
        clip_fraction: f64,
        episodes_ended: usize,
    ) -> Result<(), TrainError> {
        let p = &self.progress;
        let eval = |v: f64| if p.has_eval { format!("{v}") } else { String::new() };
        let metric_cells: String = self
            .episode_metric_names
            .iter()
            .map(|name| format!(",{}", self.eval_episode_metrics.get(*name).map(|v| v.to_string()).unwrap_or_default()))
            .collect();
        writeln!(
            self.metrics,
            "{},{},{:.4},{:.4},{},{},{},{},{},{},{},{},{},{},{},{}{}",
            p.iteration,
            p.env_steps,
            p.wall_seconds,
            p.train_seconds,
            eval(p.eval_return_mean),
            eval(p.eval_return_std),
            eval(p.normalized_return),
            p.reward_loss,
            p.reward_accuracy,
            learned_reward_mean,
            p.policy_loss,
            p.value_loss,
            p.entropy,
            approx_kl,
            clip_fraction,
            episodes_ended,
            metric_cells
        )
        .map_err(|e| fail("metrics.csv", e))?;
        let (steps_before, seconds_before) = self.last_row;
        let rate = (p.env_steps.saturating_sub(steps_before)) as f64 / (p.train_seconds - seconds_before).max(1e-9);
        self.last_row = (p.env_steps, p.train_seconds);
        if let Some(events) = &mut self.events {
            let mut scalars = vec![
                ("reward/loss", p.reward_loss),
                ("reward/accuracy", p.reward_accuracy),
                ("reward/learned_mean", learned_reward_mean),
                ("reward/learned_std", self.learned_reward_std),
                ("policy/loss", p.policy_loss),
                ("policy/value_loss", p.value_loss),
                ("policy/entropy", p.entropy),
                ("policy/approx_kl", approx_kl),
                ("policy/clip_fraction", clip_fraction),
                ("throughput/env_steps_per_second", rate),
                ("iteration", p.iteration as f64),
            ];
            if p.has_eval {
                scalars.extend([
                    ("eval/return_mean", p.eval_return_mean),
                    ("eval/return_std", p.eval_return_std),
                    ("eval/normalized_return", p.normalized_return),
                ]);
            }
            let metric_tags: Vec<(String, f64)> = self.eval_episode_metrics.iter().map(|(name, v)| (format!("eval/{name}"), *v)).collect();
            scalars.extend(metric_tags.iter().map(|(t, v)| (t.as_str(), *v)));
            if let Err(e) = events.scalars(p.env_steps, &scalars) {
                tracing::warn!(job_id = %self.ctx.id, error = %e, "TensorBoard event file: write failed; stopping it");
                self.events = None;
            }
        }
        Ok(())
    }
}
