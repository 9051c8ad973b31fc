//! One policy-learning job (RL, GAIL, AIRL, GCL, BC, and the off-policy
//! ones) from start to summary: [`PolicyJob`] is the job's [`Mode`] (how it
//! learns, each mode holding what it needs) beside its [`JobCore`] (what
//! every mode shares: networks, counters, evaluations, curves), and a loop
//! of named phases:
//!
//! ```text
//! restore, or begin (random-policy score, BC warm start)
//! for each iteration:
//!     check limits -> learn (the mode's: on-policy collect -> update reward
//!                    -> update policy, [`super::on_policy`]; off-policy
//!                    actors -> replay -> SAC, [`super::off_policy`])
//!     -> evaluate (when due) -> record -> checkpoint (when due)
//! final evaluation on unseen seeds -> finish (artifacts, summary)
//! ```
//!
//! A BC job has no iteration: it clones the demonstrations when it begins.
//! A server shutdown at any phase ends the job with
//! [`TrainError::Interrupted`] after a checkpoint of the last iteration
//! whose update is complete; the next server resumes from it.

use std::sync::Arc;
use std::time::{Duration, Instant};

use irl_core::Segment;
use irl_core::nets::LearnedReward;
use irl_core::seed::SeedStream;
use irl_core::stats::mean_std;
use irl_core::trajectory::mean_episode_metrics;
use irl_jobfile::{Method, PolicySpec, TrainConfig};
use serde::{Deserialize, Serialize};
use tch::Device;
use tracing::info;

use super::metrics_csv::{Evaluation, Extra, MetricsLog, MetricsRow};
use super::networks::Networks;
use super::off_policy::OffPolicyLearner;
use super::on_policy::OnPolicy;
use super::rollouts::{Acting, Continuation, EnvClock, Published, Rollouts, TaskLength, TaskRequest};
use super::summary::{Epic, ExportedReward, Learner, RewardComparison, Summary, compare_rewards};
use super::{JobContext, TrainError};
use crate::algo::batch::Batch;
use crate::algo::stop::{Stop, StopReason};
use crate::algo::transferred::{RewardedJob, Transferred};
use crate::algo::{AlgoError, PolicyStats, RewardLearner, RewardStats, Shapes, bc};
use crate::checkpoint::{Checkpoints, State};
use crate::metrics::{CheckpointClock, METRICS};
use crate::record::{JobProgress, PhaseSeconds};
use crate::tasks::{RunError, TaskShape};

/// What a checkpoint holds besides the networks and optimizers: where the
/// job is, and the figures its summary accumulates.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub(super) struct Counters {
    pub(super) progress: JobProgress,
    eval_seconds: f64,
    /// The loop ended (limits or target reached); only the final evaluation is left.
    training_done: bool,
    /// Training trajectories accepted.
    pub(super) trajectories_accepted: u64,
    /// The kept policy's iteration and evaluation; its weights are the
    /// checkpoint's "best_policy" bytes.
    best: Option<(u64, f64)>,
    resumed_from_iterations: Vec<u64>,
}

/// The best-evaluated policy so far (`train.keep_best`).
struct BestPolicy {
    iteration: u64,
    eval_return: f64,
    weights: Vec<u8>,
}

/// One iteration's experience.
pub(super) struct Collected {
    pub(super) batch: Batch,
    pub(super) episodes_ended: usize,
    /// Off-policy jobs: the policy lag in versions and seconds ([`Extra`]).
    pub(super) policy_lag: Option<(f64, f64)>,
}

/// The rewards the policy is trained on, and what the reward update did.
pub(super) struct Learned {
    pub(super) rewards: Vec<f32>,
    pub(super) stats: RewardStats,
    pub(super) mean: f64,
    pub(super) std: f64,
}

impl Learned {
    /// The environment's rewards, nothing learned.
    pub(super) fn env(rewards: Vec<f32>, stats: RewardStats) -> Self {
        Self { rewards, stats, mean: 0.0, std: 0.0 }
    }
}

/// What one iteration's learning did, whatever the mode.
pub(super) struct Iteration {
    pub(super) collected: Collected,
    pub(super) learned: Learned,
    pub(super) update: PolicyStats,
    /// Off-policy jobs: the learner's SAC updates so far.
    pub(super) updates: Option<u64>,
}

/// How the job learns: each mode holds what it needs and nothing else.
pub(super) enum Mode {
    /// Behavioural cloning: the demonstrations are cloned when the job
    /// begins ([`JobCore::begin`]); no iteration follows.
    Cloning,
    /// Rounds of rollouts, each trained on once ([`OnPolicy`]).
    OnPolicy(OnPolicy),
    /// Actors streaming into a replay, SAC updating as the data comes
    /// ([`OffPolicyLearner`]).
    OffPolicy(Box<OffPolicyLearner>),
}

/// The reward an `algo = "rl"` job with `[reward] from` trains on: the
/// other job's reward.safetensors, which the job manager copied into this
/// job's directory as its own reward.safetensors at submit (so a resumed
/// job reads the same file, and its export holds the reward it trained on).
fn transferred_reward(ctx: &JobContext, spec: &PolicySpec, shapes: &Shapes) -> Result<Option<Transferred>, TrainError> {
    let Some(from) = spec.transferred_reward() else { return Ok(None) };
    let path = ctx.dir.join(TRANSFERRED_REWARD_FILE);
    let file = std::fs::read(&path).map_err(|e| AlgoError::NoData(format!("[reward] from: cannot read {}: {e}", path.display())))?;
    let job = RewardedJob { obs_dim: shapes.obs_dim, action_space: shapes.action_space, gamma: shapes.gamma, device: shapes.device };
    Ok(Some(Transferred::new(file, from, &job)?))
}

/// Where a job with `[reward] from` keeps the reward it trains on.
pub(crate) const TRANSFERRED_REWARD_FILE: &str = "reward.safetensors";

impl Mode {
    fn new(ctx: &JobContext, spec: &PolicySpec, nets: &Networks, shapes: &Shapes) -> Result<Self, TrainError> {
        let seed = ctx.spec.seed;
        let transferred = transferred_reward(ctx, spec, shapes)?;
        Ok(match &spec.method {
            Method::Bc(_) => Mode::Cloning,
            Method::Online(online) => Mode::OnPolicy(OnPolicy::new(online, nets, shapes, (seed, transferred))?),
            Method::OffPolicy(off) => {
                let demos = ctx.demos.get();
                let learner = OffPolicyLearner::new(off, &nets.policy_vs, shapes, (demos.as_deref(), transferred), (&ctx.dir, seed))?;
                Mode::OffPolicy(Box::new(learner))
            }
        })
    }

    /// Its learners' state, for a checkpoint (an off-policy job's replay
    /// is made durable first).
    fn save_state(&mut self, state: &mut State) -> Result<(), TrainError> {
        match self {
            Mode::Cloning => Ok(()),
            Mode::OnPolicy(on) => {
                on.save_state(state);
                Ok(())
            }
            Mode::OffPolicy(off) => off.save_state(state),
        }
    }

    fn load_state(&mut self, state: &State, counters: &mut Counters) -> Result<(), TrainError> {
        match self {
            Mode::Cloning => Ok(()),
            Mode::OnPolicy(on) => on.load_state(state),
            Mode::OffPolicy(off) => {
                off.load_state(state)?;
                // The log is the count: it holds what came after the checkpoint too.
                counters.progress.env_steps = off.received();
                Ok(())
            }
        }
    }

    /// reward.safetensors, for the jobs that learn a reward.
    fn reward_file(&self, nets: &Networks) -> Result<Option<Vec<u8>>, TrainError> {
        match self {
            Mode::Cloning => Ok(None),
            Mode::OnPolicy(on) => on.reward_file(),
            Mode::OffPolicy(off) => off.reward_file(nets),
        }
    }

    /// The learned reward itself, where the job has one to ask.
    fn reward_learner(&self) -> Option<&dyn RewardLearner> {
        match self {
            Mode::OnPolicy(on) => on.reward_learner(),
            Mode::Cloning | Mode::OffPolicy(_) => None,
        }
    }
}

/// What every mode shares: the job's context, environments, networks,
/// counters, evaluations, curves and checkpoints.
pub(super) struct JobCore<'a> {
    pub(super) ctx: &'a JobContext,
    pub(super) spec: &'a PolicySpec,
    pub(super) rollouts: &'a dyn Rollouts,
    pub(super) shape: Arc<TaskShape>,
    /// The training and evaluation environments' clocks (task deadlines).
    pub(super) clocks: (EnvClock, EnvClock),
    pub(super) nets: Networks,
    /// The demonstrations (with the interventions joined so far), as the
    /// on-policy rewards and cloning take them.
    pub(super) expert: Option<Batch>,
    /// How many of `expert`'s segments are the demos' episodes (the
    /// interventions joined so far follow them).
    pub(super) demo_segments: usize,
    expert_return: Option<f64>,
    /// The demos' mean per-episode metrics (summary.json), taken before
    /// the demos are released.
    expert_episode_metrics: std::collections::BTreeMap<String, f64>,
    best: Option<BestPolicy>,
    pub(super) counters: Counters,
    /// When training started, shifted back by the time a resumed job had
    /// already trained; and the time spent evaluating.
    started: Instant,
    eval_time: Duration,
    /// Where this iteration's time went so far (its row's `*_seconds`).
    pub(super) phases: PhaseSeconds,
    /// The last iteration whose row is written (the one clients were told
    /// of): a stop names the iteration after it, the one it cut short,
    /// whatever the counters of that iteration already say.
    recorded: u64,
    /// The environment's per-episode metric names (metrics.csv columns).
    metric_names: Vec<String>,
    log: Option<MetricsLog>,
    checkpoints: Checkpoints,
    checkpoint_clock: CheckpointClock,
    /// Who ran each training task of the last iteration: its next one goes
    /// there (`rollout.continue_episodes`).
    pub(super) stream_workers: Vec<Option<String>>,
}

pub(crate) struct PolicyJob<'a> {
    mode: Mode,
    job: JobCore<'a>,
}

/// What a policy job keeps of its demos: the expert batch (for the jobs
/// that read one: learned on-policy rewards, cloning), its count of demo
/// segments, and the demos' mean return and per-episode metrics. The demos
/// are taken out of the job's context and emptied into the batch: nothing
/// reads their episodes again (interventions join the batch's rows), so the
/// job keeps its demos once, as tensors (docs/DEMOS.md).
fn take_expert(
    ctx: &JobContext,
    spec: &PolicySpec,
    obs_dim: usize,
    action_space: &irl_core::Space,
    device: Device,
) -> (Option<Batch>, usize, Option<f64>, std::collections::BTreeMap<String, f64>) {
    let Some(demos) = ctx.demos.take() else { return (None, 0, None, Default::default()) };
    let (mean_return, metrics, segments) = (demos.mean_return(), mean_episode_metrics(&demos.episodes), demos.episodes.len());
    let wants_expert = spec.online().is_some_and(|o| !matches!(o.reward, irl_jobfile::Reward::Env)) || spec.cloning().is_some();
    let expert = wants_expert.then(|| Batch::from_owned_segments(demos.episodes, obs_dim, action_space, device));
    crate::algo::batch::give_back_freed_memory();
    (expert, segments, Some(mean_return), metrics)
}

impl<'a> PolicyJob<'a> {
    /// Builds the job's environments (to size the networks), networks and
    /// mode; nothing runs yet.
    pub(crate) fn new(ctx: &'a JobContext, spec: &'a PolicySpec, rollouts: &'a dyn Rollouts) -> Result<Self, TrainError> {
        let device = ctx.device;
        let env = spec.check_model(ctx.env_model.as_ref().map(|(model, _)| model))?;
        let (obs_dim, action_space) = (env.observation_space().flat_dim(), env.action_space().clone());
        let eval_env = spec.eval.env.as_ref().map(|e| e.make("eval.env", None)).transpose()?;
        let eval_env = eval_env.as_deref().unwrap_or(env.as_ref());
        let clocks = (EnvClock::of(env.as_ref()), EnvClock::of(eval_env));
        let metric_names = spec.eval_env().metric_names(eval_env);
        let encoder = spec.policy.encoder.for_space(env.observation_space())?;
        let observations = (obs_dim, encoder.as_ref());
        let nets = Networks::new(&spec.policy, observations, &action_space, ctx.spec.seed, (device, spec.off_policy().is_some()));
        let observation_space = env.observation_space();
        let shapes = Shapes {
            observation_space,
            obs_dim,
            encoder: encoder.as_ref(),
            random_shift: spec.policy.random_shift,
            action_space: &action_space,
            device,
            gamma: spec.discount(),
        };
        let mode = Mode::new(ctx, spec, &nets, &shapes)?;
        let (expert, demo_segments, expert_return, expert_episode_metrics) = take_expert(ctx, spec, obs_dim, &action_space, device);
        let expert_return = spec.eval.expert_return.or(expert_return);
        let env_model = ctx.env_model.as_ref().map(|(_, wire)| wire.clone());
        let keep = spec.train().map(|t| t.checkpoints_kept).unwrap_or(1);
        let job = JobCore {
            ctx,
            spec,
            rollouts,
            shape: Arc::new(TaskShape::new(observation_space, action_space, env_model)),
            clocks,
            nets,
            expert,
            demo_segments,
            expert_return,
            expert_episode_metrics,
            best: None,
            counters: Counters::default(),
            started: Instant::now(),
            eval_time: Duration::ZERO,
            phases: PhaseSeconds::default(),
            recorded: 0,
            metric_names,
            log: None,
            checkpoints: Checkpoints::new(&ctx.dir, keep),
            checkpoint_clock: CheckpointClock::start(&ctx.id),
            stream_workers: Vec::new(),
        };
        Ok(Self { mode, job })
    }

    /// Runs the job to its summary.
    pub(crate) fn run(mut self) -> Result<Summary, TrainError> {
        let _scope = crate::algo::stop::Scope;
        self.job.install_stop();
        let outcome = self.train().and_then(|()| self.final_evaluation()).map_err(|e| self.job.stop_reason(e));
        match outcome {
            Ok(final_segments) => self.finish(&final_segments),
            Err(TrainError::Interrupted) => {
                self.checkpoint_completed()?;
                self.write_partial_artifacts()?;
                Err(TrainError::Interrupted)
            }
            Err(e @ (TrainError::Cancelled | TrainError::WallTime { .. })) => {
                self.write_partial_artifacts()?;
                Err(e)
            }
            Err(e) => Err(e),
        }
    }

    /// A job stopped before its end (cancelled, out of wall time, or
    /// interrupted by a shutdown) still leaves what it has: its policy (the kept best one if
    /// the job keeps one), value network and learned reward, beside its
    /// curves. A job that resumes and finishes overwrites them.
    fn write_partial_artifacts(&mut self) -> Result<(), TrainError> {
        let job = &mut self.job;
        if job.counters.progress.iteration == 0 && job.spec.cloning().is_none() {
            return Ok(());
        }
        if let Some(b) = &job.best {
            let weights = b.weights.clone();
            job.nets.load_policy(&weights)?;
        }
        job.nets.write_artifacts(&job.ctx.dir, &job.spec.env.id)?;
        if let Some(bytes) = self.mode.reward_file(&job.nets)? {
            super::write_file(&job.ctx.dir, "reward.safetensors", &bytes)?;
        }
        Ok(())
    }

    /// Every iteration, from the first one not done yet.
    fn train(&mut self) -> Result<(), TrainError> {
        let first = self.restore_or_begin()?;
        for iteration in first..=self.job.last_iteration() {
            self.job.check_limits()?;
            let before = self.state_before_update();
            let done = match &mut self.mode {
                Mode::OnPolicy(on) => on.iterate(&mut self.job, iteration),
                Mode::OffPolicy(off) => off.iterate(&mut self.job, iteration),
                // No iteration: a BC job's last_iteration is 0.
                Mode::Cloning => break,
            };
            let done = match done {
                Ok(done) => done,
                Err(e) => return Err(self.put_back_if_cut_short(e, before)?),
            };
            let evaluation = self.evaluate_if_due(iteration)?;
            if self.job.record(iteration, &done, evaluation)? {
                break;
            }
            self.checkpoint_if_due(iteration)?;
        }
        self.job.counters.training_done = true;
        Ok(())
    }

    /// What an on-policy iteration's update starts from (its networks, its
    /// learners, the counters): a shutdown that cuts the update short puts
    /// it back, so that the checkpoint it writes is the last whole
    /// iteration's. Off-policy updates stop between minibatches, BC has no
    /// iteration: none.
    fn state_before_update(&mut self) -> Option<(State, Counters)> {
        let Mode::OnPolicy(on) = &self.mode else { return None };
        let mut state = State::new();
        self.job.nets.save_state(&mut state);
        on.save_state(&mut state);
        Some((state, self.job.counters.clone()))
    }

    /// `e` stopped the iteration; if it was a shutdown in the middle of an
    /// update, the state from before it is back in place.
    fn put_back_if_cut_short(&mut self, e: TrainError, before: Option<(State, Counters)>) -> Result<TrainError, TrainError> {
        let cut_short = matches!(e, TrainError::Algo(AlgoError::Stopped)) && self.job.ctx.shutdown.is_cancelled();
        if let (true, Some((state, mut counters))) = (cut_short, before) {
            // The published versions only ever increase: the weights put
            // back are republished under a new one.
            self.job.nets.load_state(&state)?;
            self.mode.load_state(&state, &mut counters)?;
            self.job.counters = counters;
            info!(job_id = %self.job.ctx.id, iteration = self.job.counters.progress.iteration, "a shutdown stopped the update: back to the last whole iteration");
        }
        Ok(e)
    }

    /// Continues from the newest readable checkpoint, or starts afresh;
    /// returns the first iteration to train.
    fn restore_or_begin(&mut self) -> Result<u64, TrainError> {
        let (ctx, checkpoints) = (self.job.ctx, &self.job.checkpoints);
        let resumed = if ctx.resume { checkpoints.load_latest(&ctx.id)? } else { None };
        let first = match resumed {
            Some((iteration, state)) => {
                self.restore(&state).map_err(|e| TrainError::Resume { iteration, source: Box::new(e) })?;
                self.job.counters.resumed_from_iterations.push(iteration);
                info!(job_id = %ctx.id, iteration, env_steps = self.job.counters.progress.env_steps, "resumed from checkpoint");
                iteration + 1
            }
            None => {
                if ctx.resume {
                    info!(job_id = %ctx.id, "no checkpoint to resume from: the job starts over");
                }
                self.job.begin()?;
                1
            }
        };
        self.job.recorded = first - 1;
        self.job.open_metrics(first)?;
        Ok(first)
    }

    /// The evaluation of this iteration, if one is due (`eval.every`), with
    /// the reward it was evaluated with beside the curves: a running job's
    /// reward map (RenderPlot) is drawn from it.
    fn evaluate_if_due(&mut self, iteration: u64) -> Result<Option<Evaluation>, TrainError> {
        if !self.job.evaluation_due(iteration) {
            return Ok(None);
        }
        let started = Instant::now();
        let evaluation = self.job.evaluate()?;
        if evaluation.is_some()
            && let Some(bytes) = self.mode.reward_file(&self.job.nets)?
        {
            super::write_file(&self.job.ctx.dir, "reward.safetensors", &bytes)?;
        }
        self.job.phases.evaluation = started.elapsed().as_secs_f64();
        Ok(evaluation)
    }

    fn checkpoint_if_due(&mut self, iteration: u64) -> Result<(), TrainError> {
        let every = self.job.spec.train().map(|t| t.checkpoint_every).unwrap_or(0);
        if every > 0 && iteration.is_multiple_of(every) {
            let started = Instant::now();
            self.checkpoint(iteration)?;
            // The next iteration's row counts it: this one's is written.
            self.job.phases.checkpoint = started.elapsed().as_secs_f64();
        }
        Ok(())
    }

    /// On shutdown: the checkpoint of the last iteration whose update is
    /// done (none before the first).
    fn checkpoint_completed(&mut self) -> Result<(), TrainError> {
        match self.job.counters.progress.iteration {
            0 => Ok(()),
            iteration => self.checkpoint(iteration),
        }
    }

    /// The whole state at the end of `iteration`, for a restarted server.
    fn checkpoint(&mut self, iteration: u64) -> Result<(), TrainError> {
        let mut state = State::new();
        self.job.nets.save_state(&mut state);
        state.put("policy.version", &self.job.nets.version);
        self.mode.save_state(&mut state)?;
        self.job.checkpoint(iteration, state)
    }

    /// Everything a checkpoint holds, back in place.
    fn restore(&mut self, state: &State) -> Result<(), TrainError> {
        self.job.nets.load_state(state)?;
        self.job.nets.version = state.get("policy.version")?;
        let mut counters: Counters = state.get("counters")?;
        self.mode.load_state(state, &mut counters)?;
        self.job.restore(state, counters)
    }

    /// The final evaluation, of the kept best policy if the job keeps one,
    /// on seeds never seen in training or evaluation.
    fn final_evaluation(&mut self) -> Result<Vec<Segment>, TrainError> {
        // The actors' slots are the evaluation's now.
        if let Mode::OffPolicy(off) = &mut self.mode {
            off.stop_actors();
            off.sync()?;
        }
        let job = &mut self.job;
        if let Some(b) = &job.best {
            let weights = b.weights.clone();
            job.nets.load_policy(&weights)?;
        }
        let seed = SeedStream::FinalEvaluation.of(job.ctx.spec.seed);
        job.evaluate_episodes(job.spec.eval.final_episodes, seed, job.eval_acting())
    }

    /// The summary and the artifacts: weights, learned reward, summary.json.
    fn finish(mut self, final_segments: &[Segment]) -> Result<Summary, TrainError> {
        let evaluation = self.job.score(final_segments);
        let reward_file = self.mode.reward_file(&self.job.nets)?;
        let comparison = self.compare_rewards(final_segments, reward_file.as_deref())?;
        let job = &mut self.job;
        job.tick();
        let replay = match &self.mode {
            Mode::OffPolicy(off) => Some((off.received(), off.recovered())),
            _ => None,
        };
        let summary = job.summary(evaluation, comparison, replay);
        (job.ctx.report)(&job.counters.progress);
        job.nets.write_artifacts(&job.ctx.dir, &job.spec.env.id)?;
        if let Some(bytes) = &reward_file {
            super::write_file(&job.ctx.dir, "reward.safetensors", bytes)?;
        }
        super::write_summary(&job.ctx.dir, &summary)?;
        info!(job_id = %job.ctx.id, final_return = summary.final_return_mean, normalized = ?summary.final_normalized_return, "training done");
        Ok(summary)
    }

    /// The learned reward against the true one on the final evaluation's
    /// episodes (held out from training): the learner itself, or the
    /// reward file it exports.
    fn compare_rewards(&self, final_segments: &[Segment], reward_file: Option<&[u8]>) -> Result<RewardComparison, TrainError> {
        let job = &self.job;
        let held_out = || Batch::from_segments(final_segments, job.shape.obs_dim, &job.shape.action_space, job.ctx.device);
        let (spec, seed, action_space) = (job.spec, job.ctx.spec.seed, &job.shape.action_space);
        Ok(match (self.mode.reward_learner(), reward_file) {
            (Some(learner), _) => compare_rewards(spec, seed, &Learner(learner), &held_out(), action_space)?,
            (None, Some(bytes)) => {
                let (_, learned) = LearnedReward::from_bytes(bytes, job.ctx.device).map_err(AlgoError::from)?;
                compare_rewards(spec, seed, &ExportedReward(learned), &held_out(), action_space)?
            }
            (None, None) => RewardComparison::default(),
        })
    }
}

impl JobCore<'_> {
    /// The last iteration to train: none for BC or for a resumed job whose
    /// training was done.
    fn last_iteration(&self) -> u64 {
        match self.spec.train() {
            Some(train) if !self.counters.training_done => train.max_iterations,
            _ => 0,
        }
    }

    /// metrics.csv from `first` on (a resumed job's, cut back to its
    /// checkpoint), and the first report.
    fn open_metrics(&mut self, first: u64) -> Result<(), TrainError> {
        // A resumed job's clock started earlier: its deadline moved.
        self.install_stop();
        let resumed_at = (first > 1).then_some(first - 1);
        let mut log = MetricsLog::open(&self.ctx.dir, &self.ctx.id, self.metric_names.clone(), resumed_at)?;
        if resumed_at.is_some() {
            log.set_baseline(self.counters.progress.env_steps, self.counters.progress.train_seconds);
        }
        self.log = Some(log);
        (self.ctx.report)(&self.counters.progress);
        Ok(())
    }

    /// A fresh start: the random policy's score (the 0 of the normalized
    /// return), and cloning the demos if the job asks for it.
    fn begin(&mut self) -> Result<(), TrainError> {
        let p = &mut self.counters.progress;
        (p.max_iterations, p.max_env_steps) = self.spec.train().map(|t| (t.max_iterations, t.max_env_steps)).unwrap_or((0, 0));
        self.counters.progress.random_return = self.random_return()?;
        self.counters.progress.expert_return = self.expert_return.unwrap_or(0.0);
        self.counters.progress.has_normalized_return = self.expert_return.is_some();
        let device = irl_core::device::device_name(self.ctx.device);
        info!(job_id = %self.ctx.id, %device, random_return = self.counters.progress.random_return, expert_return = ?self.expert_return, "training starts");
        if let Some(config) = self.spec.cloning() {
            let demos = self.expert.as_ref().ok_or(TrainError::Missing("behavioural cloning needs demonstrations"))?;
            // Cloning sees only the demos: their statistics start the normalizer.
            self.nets.policy.update_normalizer(&demos.obs);
            self.nets.value.update_normalizer(&demos.obs);
            let seed = SeedStream::Cloning.of(self.ctx.spec.seed);
            let stats = bc::clone_demos(config, &self.nets.policy, &self.nets.policy_vs, demos, seed)?;
            self.nets.changed();
            self.counters.progress.policy_loss = stats.loss;
            info!(job_id = %self.ctx.id, loss = stats.loss, accuracy = ?stats.accuracy, "cloned the demonstrations");
        }
        Ok(())
    }

    /// The random policy's mean return on the evaluation environment: kept
    /// by the server once measured for this environment, episode count and
    /// seed (training/baselines.rs), measured otherwise.
    fn random_return(&mut self) -> Result<f64, TrainError> {
        let episodes = self.spec.eval.random_episodes.max(1);
        let seed = SeedStream::RandomPolicyEpisodes.of(self.ctx.spec.seed);
        let env = self.spec.eval_env().clone();
        if let Some(kept) = self.ctx.baselines.as_ref().and_then(|b| b.get(&env, episodes, seed)) {
            info!(job_id = %self.ctx.id, random_return = kept, episodes, "the random policy's score, measured before on this server");
            return Ok(kept);
        }
        let random = self.evaluate_episodes(episodes, seed, Acting::Random)?;
        let measured = mean_std(&random.iter().map(Segment::env_return).collect::<Vec<_>>()).0;
        if let Some(baselines) = &self.ctx.baselines {
            baselines.put(&env, episodes, seed, measured);
        }
        Ok(measured)
    }

    /// When and why this job must stop (cancel, shutdown, the server's
    /// wall-time limit counting the time a resumed job trained before).
    pub(super) fn stop(&self) -> Stop {
        self.ctx.stop(self.started)
    }

    /// Stops a job the server is leaving, the user cancelled or that ran
    /// past the server's time limit: the error it ends with, in the
    /// iteration after the last one done.
    pub(super) fn check_limits(&self) -> Result<(), TrainError> {
        match self.stop().reason() {
            Some(reason) => Err(self.stopped(reason)),
            None => Ok(()),
        }
    }

    fn stopped(&self, reason: StopReason) -> TrainError {
        self.ctx.stopped(reason, self.recorded + 1)
    }

    /// Lets a cancel or the time limit stop an update of this job's thread
    /// within a gradient step ([`crate::algo::stop`]).
    fn install_stop(&self) {
        crate::algo::stop::install(self.stop())
    }

    /// An update stopped mid-way: why (a cancel, or the time limit).
    fn stop_reason(&self, e: TrainError) -> TrainError {
        match e {
            TrainError::Algo(AlgoError::Stopped) => self.stopped(self.stop().reason().unwrap_or(StopReason::Cancelled)),
            e => e,
        }
    }

    /// Why the job's tasks did not run, as the job's error: a shutdown while
    /// they ran is an interruption, a user's cancel a cancellation.
    pub(super) fn run_error(&self, e: RunError) -> TrainError {
        match e {
            RunError::Cancelled if self.ctx.shutdown.is_cancelled() => self.stopped(StopReason::Shutdown),
            RunError::Cancelled => self.stopped(StopReason::Cancelled),
            RunError::PastDeadline => self.stopped(StopReason::WallTime),
            RunError::TaskFailed(reason) => TrainError::Task(reason),
        }
    }

    /// How long a worker may hold a task of `length` in the training
    /// environment (`eval`: the evaluation one).
    fn task_timeout(&self, length: TaskLength, eval: bool) -> Duration {
        let clock = if eval { self.clocks.1 } else { self.clocks.0 };
        clock.timeout(Duration::from_secs_f64(self.spec.rollout.task_timeout_seconds), length)
    }

    /// An iteration's training tasks (or an off-policy job's actors, whose
    /// stretches are `length`), seeded by the iteration and the task; with
    /// `continues`, each continues its stream's episodes on the worker that
    /// ran the stream last.
    pub(super) fn training_tasks(&self, iteration: u64, length: TaskLength, continues: bool) -> Vec<TaskRequest> {
        let rollout = &self.spec.rollout;
        (0..rollout.tasks_per_iteration())
            .map(|j| TaskRequest {
                env: self.spec.env.clone(),
                seed: SeedStream::Rollouts.with(self.ctx.spec.seed, &[iteration, j as u64]),
                num_envs: rollout.envs_per_task,
                length,
                acting: Acting::Sample,
                timeout: self.task_timeout(length, false),
                continues: continues
                    .then(|| Continuation { stream: j as u64 + 1, worker: self.stream_workers.get(j as usize).cloned().flatten() }),
            })
            .collect()
    }

    /// The current policy as workers get it.
    pub(super) fn published(&mut self) -> Result<Published, TrainError> {
        Ok(Published { weights: self.nets.publish(&self.ctx.id)?, shape: self.shape.clone() })
    }

    /// Runs tasks with the current policy; a shutdown while they run is an
    /// interruption, a user's cancel a cancellation.
    pub(super) fn run_tasks(&mut self, tasks: Vec<TaskRequest>) -> Result<Vec<crate::tasks::TaskResult>, TrainError> {
        let policy = self.published()?;
        let deadline = self.stop().deadline;
        self.rollouts.run(tasks, &policy, &self.ctx.cancel, deadline).map_err(|e| self.run_error(e))
    }

    /// Whether `iteration` evaluates (`eval.every`).
    fn evaluation_due(&self, iteration: u64) -> bool {
        let every = self.spec.eval.every;
        every > 0 && iteration.is_multiple_of(every)
    }

    /// The evaluation of this iteration; a shutdown during it skips it
    /// (the iteration's update is done).
    fn evaluate(&mut self) -> Result<Option<Evaluation>, TrainError> {
        let seed = SeedStream::Evaluation.of(self.ctx.spec.seed);
        match self.evaluate_episodes(self.spec.eval.episodes, seed, self.eval_acting()) {
            Ok(segments) => Ok(Some(self.score(&segments))),
            Err(TrainError::Interrupted) => Ok(None),
            Err(e) => Err(e),
        }
    }

    fn eval_acting(&self) -> Acting {
        if self.spec.eval.deterministic { Acting::Deterministic } else { Acting::Sample }
    }

    /// Whole episodes of the current policy (or the random one) in the
    /// evaluation environment, episode k seeded with `seed + k`.
    fn evaluate_episodes(&mut self, episodes: u32, seed: u64, acting: Acting) -> Result<Vec<Segment>, TrainError> {
        let started = Instant::now();
        let per_task = self.spec.rollout.envs_per_task.max(1);
        let tasks = (0..episodes)
            .step_by(per_task as usize)
            .map(|first| TaskRequest {
                env: self.spec.eval_env().clone(),
                seed: seed.wrapping_add(first as u64),
                num_envs: per_task.min(episodes - first),
                length: TaskLength::Episodes(1),
                acting,
                timeout: self.task_timeout(TaskLength::Episodes(1), true),
                continues: None,
            })
            .collect();
        let results = self.run_tasks(tasks);
        self.eval_time += started.elapsed();
        Ok(results?.into_iter().flat_map(|r| r.segments).collect())
    }

    /// An evaluation's figures from its episodes.
    fn score(&self, segments: &[Segment]) -> Evaluation {
        let returns: Vec<f64> = segments.iter().map(Segment::env_return).collect();
        let (return_mean, return_std) = mean_std(&returns);
        Evaluation {
            return_mean,
            return_std,
            normalized_return: self.normalize(return_mean),
            episode_metrics: mean_episode_metrics(segments),
        }
    }

    /// (return - random) / (expert - random), when there is an expert.
    fn normalize(&self, ret: f64) -> Option<f64> {
        let random = self.counters.progress.random_return;
        self.expert_return.map(|e| (ret - random) / (e - random).abs().max(1e-9))
    }

    /// Takes in the iteration's evaluation (best policy, target, progress),
    /// writes its metrics row and reports; returns whether training stops.
    fn record(&mut self, iteration: u64, done: &Iteration, evaluation: Option<Evaluation>) -> Result<bool, TrainError> {
        let Some(train) = self.spec.train() else { return Ok(true) };
        let mut reached = false;
        if let Some(e) = &evaluation {
            reached = self.take_evaluation(iteration, e, train)?;
        }
        self.counters.progress.phases = std::mem::take(&mut self.phases);
        self.recorded = iteration;
        let row = self.metrics_row(done, evaluation.as_ref());
        let extra = Extra { learned_reward_std: done.learned.std, evaluation: evaluation.as_ref(), policy_lag: done.collected.policy_lag };
        if let Some(log) = &mut self.log {
            log.write(&row, extra)?;
        }
        METRICS.iterations.inc();
        (self.ctx.report)(&self.counters.progress);
        let last = iteration == train.max_iterations || self.counters.progress.env_steps >= train.max_env_steps;
        Ok(reached || last)
    }

    /// An evaluation's effect on the job: its progress, the kept best
    /// policy, and whether it reached the job's stopping target.
    fn take_evaluation(&mut self, iteration: u64, e: &Evaluation, train: &TrainConfig) -> Result<bool, TrainError> {
        let train_seconds = self.train_seconds();
        let p = &mut self.counters.progress;
        (p.has_eval, p.eval_return_mean, p.eval_return_std) = (true, e.return_mean, e.return_std);
        if let Some(norm) = e.normalized_return {
            p.normalized_return = norm;
        }
        let reached = reaches_target(train, e);
        // When the job's stopping target was first met: null in the
        // summary of a job that sets none, or never met it.
        if reached && p.target_reached_env_steps == 0 {
            p.target_reached_env_steps = p.env_steps;
            p.target_reached_train_seconds = train_seconds;
        }
        if train.keep_best && self.best.as_ref().is_none_or(|b| e.return_mean > b.eval_return) {
            self.best = Some(BestPolicy { iteration, eval_return: e.return_mean, weights: self.nets.policy_bytes()? });
        }
        Ok(reached)
    }

    fn metrics_row(&mut self, done: &Iteration, evaluation: Option<&Evaluation>) -> MetricsRow {
        self.tick();
        let (p, learned, update) = (&self.counters.progress, &done.learned, &done.update);
        MetricsRow {
            iteration: p.iteration,
            env_steps: p.env_steps,
            wall_seconds: p.wall_seconds,
            train_seconds: p.train_seconds,
            eval_return_mean: evaluation.map(|e| e.return_mean),
            eval_return_std: evaluation.map(|e| e.return_std),
            normalized_return: evaluation.and_then(|e| e.normalized_return),
            reward_loss: learned.stats.loss,
            reward_accuracy: learned.stats.accuracy,
            learned_reward_mean: learned.mean,
            policy_loss: update.policy_loss,
            value_loss: update.value_loss,
            entropy: update.entropy,
            approx_kl: update.approx_kl,
            clip_fraction: update.clip_fraction,
            episodes: done.collected.episodes_ended as u64,
            collect_seconds: p.phases.collect,
            reward_update_seconds: p.phases.reward_update,
            policy_update_seconds: p.phases.policy_update,
            evaluation_seconds: p.phases.evaluation,
            checkpoint_seconds: p.phases.checkpoint,
            waiting_for_workers_seconds: p.phases.waiting_for_workers,
            updates: done.updates,
            // The metrics log measures it, from its previous row.
            updates_per_second: None,
        }
    }

    fn train_seconds(&self) -> f64 {
        self.started.elapsed().saturating_sub(self.eval_time).as_secs_f64()
    }

    fn tick(&mut self) {
        self.counters.progress.wall_seconds = self.started.elapsed().as_secs_f64();
        self.counters.progress.train_seconds = self.train_seconds();
    }

    /// Writes `state` (the networks' and the mode's) with the job's own
    /// counters and kept policy as the checkpoint of `iteration`.
    fn checkpoint(&mut self, iteration: u64, mut state: State) -> Result<(), TrainError> {
        if let Some(b) = &self.best {
            state.put_bytes("best_policy", &b.weights);
        }
        self.tick();
        self.counters.eval_seconds = self.eval_time.as_secs_f64();
        self.counters.best = self.best.as_ref().map(|b| (b.iteration, b.eval_return));
        state.put("counters", &self.counters);
        if let Some(log) = &mut self.log {
            log.sync()?;
        }
        let writing = Instant::now();
        let path = self.checkpoints.save(iteration, &state)?;
        self.checkpoint_clock.checkpointed();
        info!(job_id = %self.ctx.id, iteration, file = %path.display(), ms = writing.elapsed().as_secs_f64() * 1e3, "checkpoint written");
        Ok(())
    }

    /// The job's own part of a checkpoint, back in place.
    fn restore(&mut self, state: &State, counters: Counters) -> Result<(), TrainError> {
        self.counters = counters;
        if let Some((iteration, eval_return)) = self.counters.best {
            self.best = Some(BestPolicy { iteration, eval_return, weights: state.bytes("best_policy")?.to_vec() });
        }
        self.eval_time = Duration::from_secs_f64(self.counters.eval_seconds);
        let trained = Duration::from_secs_f64(self.counters.progress.wall_seconds);
        self.started = Instant::now().checked_sub(trained).unwrap_or_else(Instant::now);
        Ok(())
    }

    /// summary.json's figures; `replay`: an off-policy job's transitions
    /// received and recovered from its log.
    fn summary(&self, evaluation: Evaluation, comparison: RewardComparison, replay: Option<(u64, u64)>) -> Summary {
        let p = &self.counters.progress;
        let reached = p.target_reached_env_steps > 0;
        Summary {
            job_id: self.ctx.id.clone(),
            algo: self.spec.algo().name().into(),
            env_id: self.spec.env.id.clone(),
            device: irl_core::device::device_name(self.ctx.device),
            iterations: p.iteration,
            env_steps: p.env_steps,
            wall_seconds: p.wall_seconds,
            train_seconds: p.train_seconds,
            expert_return: self.expert_return,
            random_return: p.random_return,
            final_return_mean: evaluation.return_mean,
            final_return_std: evaluation.return_std,
            final_normalized_return: evaluation.normalized_return,
            target_reached_env_steps: reached.then_some(p.target_reached_env_steps),
            target_reached_train_seconds: reached.then_some(p.target_reached_train_seconds),
            kept_best_iteration: self.best.as_ref().map(|b| b.iteration),
            reward_from: self.spec.transferred_reward().map(|from| from.source().to_string()),
            learned_reward_correlation: comparison.correlation,
            epic_distance: match comparison.epic {
                Epic::Distance(d) => Some(d),
                _ => None,
            },
            epic_not_measured: match comparison.epic {
                Epic::NotMeasured(why) => Some(why),
                _ => None,
            },
            trajectories_accepted: self.counters.trajectories_accepted,
            tasks_reassigned: self.rollouts.reassigned(&self.ctx.id),
            resumed_from_iterations: self.counters.resumed_from_iterations.clone(),
            replay_transitions: replay.map(|(received, _)| received),
            replay_recovered_transitions: replay.map(|(_, recovered)| recovered),
            final_episode_metrics: evaluation.episode_metrics,
            expert_episode_metrics: self.expert_episode_metrics.clone(),
        }
    }
}

/// Whether an evaluation meets the job's stopping target: its
/// `train.stop_at_return`, or its `train.stop_at_normalized_return` (which
/// needs an expert return to normalize by). A job that sets neither has no
/// target, and never reaches it.
fn reaches_target(train: &irl_jobfile::TrainConfig, e: &Evaluation) -> bool {
    let by_return = train.stop_at_return.is_some_and(|target| e.return_mean >= target);
    let by_normalized = matches!((train.stop_at_normalized_return, e.normalized_return), (Some(target), Some(n)) if n >= target);
    by_return || by_normalized
}

#[cfg(test)]
mod target_tests {
    use super::*;

    #[test]
    fn the_target_is_the_jobs_own_stopping_rule_or_none() {
        let e = |return_mean, normalized_return| Evaluation {
            return_mean,
            return_std: 0.0,
            normalized_return,
            episode_metrics: Default::default(),
        };
        let none = irl_jobfile::TrainConfig::default();
        assert!(!reaches_target(&none, &e(500.0, Some(1.0))), "a job without a target never reaches one");
        let by_return = irl_jobfile::TrainConfig { stop_at_return: Some(475.0), ..Default::default() };
        assert!(reaches_target(&by_return, &e(475.0, None)) && !reaches_target(&by_return, &e(474.9, Some(1.0))));
        let by_norm = irl_jobfile::TrainConfig { stop_at_normalized_return: Some(0.9), ..Default::default() };
        assert!(reaches_target(&by_norm, &e(0.0, Some(0.9))) && !reaches_target(&by_norm, &e(500.0, None)));
    }
}
