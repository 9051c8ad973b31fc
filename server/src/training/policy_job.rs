//! One policy-learning job (RL, GAIL, AIRL, GCL, BC, and the off-policy
//! ones) from start to summary, as a struct that owns all of the job's state
//! and a loop of named phases:
//!
//! ```text
//! restore, or begin (random-policy score, BC warm start)
//! for each iteration:
//!     check limits -> collect -> update reward -> update policy
//!                  (off-policy: learn off policy, [`super::off_policy`])
//!     -> evaluate (when due) -> record -> checkpoint (when due)
//! final evaluation on unseen seeds -> finish (artifacts, summary)
//! ```
//!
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
use irl_spec::{Online, PolicySpec, TrainConfig};
use serde::{Deserialize, Serialize};
use tch::Device;
use tracing::info;

use super::log::{Evaluation, Extra, MetricsLog, MetricsRow};
use super::networks::Networks;
use super::off_policy::OffPolicyLearner;
use super::rollouts::{Acting, Continuation, EnvClock, Published, Rollouts, TaskLength, TaskRequest};
use super::summary::{Epic, ExportedReward, Learner, RewardComparison, Summary, compare_rewards};
use super::{JobContext, TrainError};
use crate::algo::batch::Batch;
use crate::algo::{AlgoError, PolicyOptimizer, PolicyStats, RewardLearner, RewardStats, Shapes, bc, build_optimizer, build_reward_learner};
use crate::checkpoint::{Checkpoints, State};
use crate::metrics::{CheckpointClock, METRICS};
use crate::record::JobProgress;
use crate::tasks::{RunError, TaskShape};

/// What a checkpoint holds besides the networks and optimizers: where the
/// job is, and the figures its summary accumulates.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct Counters {
    progress: JobProgress,
    eval_seconds: f64,
    /// The loop ended (limits or target reached); only the final evaluation is left.
    training_done: bool,
    /// Training trajectories accepted.
    trajectories_accepted: u64,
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
struct Collected {
    batch: Batch,
    episodes_ended: usize,
    /// Off-policy jobs: the policy lag in versions and seconds ([`Extra`]).
    policy_lag: Option<(f64, f64)>,
}

/// The rewards the policy is trained on, and what the reward update did.
struct Learned {
    rewards: Vec<f32>,
    stats: RewardStats,
    mean: f64,
    std: f64,
}

pub(crate) struct PolicyJob<'a> {
    ctx: &'a JobContext,
    spec: &'a PolicySpec,
    online: Option<&'a Online>,
    rollouts: &'a dyn Rollouts,
    shape: Arc<TaskShape>,
    /// The training and evaluation environments' clocks (task deadlines).
    clocks: (EnvClock, EnvClock),
    nets: Networks,
    /// None for BC, which trains no policy by rollouts.
    optimizer: Option<Box<dyn PolicyOptimizer>>,
    reward: Option<Box<dyn RewardLearner>>,
    /// Off-policy jobs: SAC, the replay and the actors.
    off: Option<OffPolicyLearner>,
    expert: Option<Batch>,
    /// Interventions (Pilot) among `expert`: how many stretches.
    joined_interventions: u64,
    expert_return: Option<f64>,
    best: Option<BestPolicy>,
    counters: Counters,
    /// When training started, shifted back by the time a resumed job had
    /// already trained; and the time spent evaluating.
    started: Instant,
    eval_time: Duration,
    /// The environment's per-episode metric names (metrics.csv columns).
    metric_names: Vec<String>,
    log: Option<MetricsLog>,
    checkpoints: Checkpoints,
    checkpoint_clock: CheckpointClock,
    /// Who ran each training task of the last iteration: its next one goes
    /// there (`rollout.continue_episodes`).
    stream_workers: Vec<Option<String>>,
}

impl<'a> PolicyJob<'a> {
    /// Builds the job's environments (to size the networks), networks,
    /// optimizer and learned reward; nothing runs yet.
    pub(crate) fn new(ctx: &'a JobContext, spec: &'a PolicySpec, rollouts: &'a dyn Rollouts) -> Result<Self, TrainError> {
        let device = Device::Cpu;
        let env = spec.check_model(ctx.env_model.as_ref().map(|(model, _)| model))?;
        let (obs_dim, action_space) = (env.observation_space().flat_dim(), env.action_space().clone());
        let eval_env = spec.eval.env.as_ref().map(|e| e.make("eval.env", None)).transpose()?;
        let eval_env = eval_env.as_deref().unwrap_or(env.as_ref());
        let clocks = (EnvClock::of(env.as_ref()), EnvClock::of(eval_env));
        let metric_names = spec.eval_env().metric_names(eval_env);
        let seed = ctx.spec.seed;
        let nets = Networks::new(&spec.policy, obs_dim, &action_space, seed, device, spec.off_policy().is_some());
        let off = match spec.off_policy() {
            Some(o) => Some(OffPolicyLearner::new(o, &nets.policy_vs, &action_space, ctx.demos.as_ref(), (obs_dim, &ctx.dir, seed))?),
            None => None,
        };
        let online = spec.online();
        let optimizer = online.map(|o| build_optimizer(&o.optimizer, &nets.policy_vs, &nets.value_vs, SeedStream::Optimizer.of(seed)));
        let shapes = Shapes { obs_dim, action_space: &action_space, device, gamma: spec.discount() };
        let mut reward_init = rand::SeedableRng::seed_from_u64(SeedStream::RewardInit.of(seed));
        let reward = match online {
            Some(o) => build_reward_learner(&o.reward, &shapes, &mut reward_init, SeedStream::RewardLearner.of(seed))?,
            None => None,
        };
        let expert = ctx.demos.as_ref().map(|d| Batch::from_segments(&d.episodes, obs_dim, &action_space, device));
        let env_model = ctx.env_model.as_ref().map(|(_, wire)| wire.clone());
        let keep = spec.train().map(|t| t.checkpoints_kept).unwrap_or(1);
        Ok(Self {
            ctx,
            spec,
            online,
            rollouts,
            shape: Arc::new(TaskShape { obs_dim, action_space, env_model }),
            clocks,
            nets,
            optimizer,
            reward,
            off,
            expert,
            joined_interventions: 0,
            expert_return: spec.eval.expert_return.or(ctx.demos.as_ref().map(|d| d.mean_return())),
            best: None,
            counters: Counters::default(),
            started: Instant::now(),
            eval_time: Duration::ZERO,
            metric_names,
            log: None,
            checkpoints: Checkpoints::new(&ctx.dir, keep),
            checkpoint_clock: CheckpointClock::start(&ctx.id),
            stream_workers: Vec::new(),
        })
    }

    /// Runs the job to its summary.
    pub(crate) fn run(mut self) -> Result<Summary, TrainError> {
        let _scope = crate::algo::stop::Scope;
        self.install_stop();
        let outcome = self.train().and_then(|()| self.final_evaluation()).map_err(|e| self.stop_reason(e));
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
        if self.counters.progress.iteration == 0 && self.spec.cloning().is_none() {
            return Ok(());
        }
        if let Some(b) = &self.best {
            let weights = b.weights.clone();
            self.nets.load_policy(&weights)?;
        }
        self.nets.write_artifacts(&self.ctx.dir, &self.spec.env.id)?;
        if let Some(bytes) = self.reward_file()? {
            super::write_file(&self.ctx.dir, "reward.safetensors", &bytes)?;
        }
        Ok(())
    }

    /// reward.safetensors, for the jobs that learn a reward.
    fn reward_file(&self) -> Result<Option<Vec<u8>>, TrainError> {
        match (&self.reward, &self.off) {
            (Some(learner), _) => Ok(Some(learner.save()?)),
            (None, Some(off)) => off.reward_file(&self.nets),
            (None, None) => Ok(None),
        }
    }

    /// Every iteration, from the first one not done yet.
    fn train(&mut self) -> Result<(), TrainError> {
        let first = self.restore_or_begin()?;
        for iteration in first..=self.last_iteration() {
            self.check_limits()?;
            let (collected, learned, update) = if self.off.is_some() {
                self.learn_off_policy(iteration)?
            } else {
                let collected = self.collect(iteration)?;
                let learned = self.update_reward(&collected.batch)?;
                let update = self.update_policy(iteration, &collected.batch, &learned.rewards)?;
                (collected, learned, update)
            };
            let evaluation = self.evaluate_if_due(iteration)?;
            if self.record(iteration, &collected, &learned, &update, evaluation)? {
                break;
            }
            self.checkpoint_if_due(iteration)?;
        }
        self.counters.training_done = true;
        Ok(())
    }

    /// The last iteration to train: none for BC or for a resumed job whose
    /// training was done.
    fn last_iteration(&self) -> u64 {
        match self.spec.train() {
            Some(train) if !self.counters.training_done => train.max_iterations,
            _ => 0,
        }
    }

    /// Continues from the newest readable checkpoint, or starts afresh;
    /// returns the first iteration to train.
    fn restore_or_begin(&mut self) -> Result<u64, TrainError> {
        let resumed = if self.ctx.resume { self.checkpoints.load_latest(&self.ctx.id)? } else { None };
        let first = match resumed {
            Some((iteration, state)) => {
                self.restore(&state).map_err(|e| TrainError::Resume { iteration, source: Box::new(e) })?;
                self.counters.resumed_from_iterations.push(iteration);
                info!(job_id = %self.ctx.id, iteration, env_steps = self.counters.progress.env_steps, "resumed from checkpoint");
                iteration + 1
            }
            None => {
                if self.ctx.resume {
                    info!(job_id = %self.ctx.id, "no checkpoint to resume from: the job starts over");
                }
                self.begin()?;
                1
            }
        };
        // A resumed job's clock started earlier: its deadline moved.
        self.install_stop();
        let resumed_at = (first > 1).then_some(first - 1);
        let mut log = MetricsLog::open(&self.ctx.dir, &self.ctx.id, self.metric_names.clone(), resumed_at)?;
        log.set_baseline(self.counters.progress.env_steps, self.counters.progress.train_seconds);
        self.log = Some(log);
        (self.ctx.report)(&self.counters.progress);
        Ok(first)
    }

    /// A fresh start: the random policy's score (the 0 of the normalized
    /// return), and cloning the demos if the job asks for it.
    fn begin(&mut self) -> Result<(), TrainError> {
        let p = &mut self.counters.progress;
        (p.max_iterations, p.max_env_steps) = self.spec.train().map(|t| (t.max_iterations, t.max_env_steps)).unwrap_or((0, 0));
        let episodes = self.spec.eval.random_episodes.max(1);
        let random = self.evaluate_episodes(episodes, SeedStream::RandomPolicyEpisodes.of(self.ctx.spec.seed), Acting::Random)?;
        self.counters.progress.random_return = mean_std(&random.iter().map(Segment::env_return).collect::<Vec<_>>()).0;
        self.counters.progress.expert_return = self.expert_return.unwrap_or(0.0);
        self.counters.progress.has_normalized_return = self.expert_return.is_some();
        info!(job_id = %self.ctx.id, random_return = self.counters.progress.random_return, expert_return = ?self.expert_return, "training starts");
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

    /// Stops a job the server is leaving, the user cancelled or that ran
    /// past the server's time limit.
    fn check_limits(&self) -> Result<(), TrainError> {
        check_limits(self.ctx, self.deadline(), self.counters.progress.iteration)
    }

    /// Lets a cancel or the time limit stop an update of this job's thread
    /// within a gradient step ([`crate::algo::stop`]).
    fn install_stop(&self) {
        let (cancel, shutdown) = (self.ctx.cancel.clone(), self.ctx.shutdown.clone());
        crate::algo::stop::install(crate::algo::stop::Stop { cancel, shutdown, deadline: self.deadline() })
    }

    /// An update stopped mid-way: why (a cancel, or the time limit).
    fn stop_reason(&self, e: TrainError) -> TrainError {
        match e {
            TrainError::Algo(AlgoError::Stopped) => self.check_limits().err().unwrap_or(TrainError::Cancelled),
            e => e,
        }
    }

    /// When the server's wall-time limit ends this job (`--max-job-seconds`),
    /// counting the time a resumed job trained before.
    fn deadline(&self) -> Option<Instant> {
        self.ctx.max_wall.map(|limit| self.started + limit)
    }

    fn wall_time(&self) -> TrainError {
        wall_time(self.ctx, self.counters.progress.iteration)
    }

    /// How long a worker may hold a task of `length` in the training
    /// environment (`eval`: the evaluation one).
    fn task_timeout(&self, length: TaskLength, eval: bool) -> Duration {
        let clock = if eval { self.clocks.1 } else { self.clocks.0 };
        clock.timeout(Duration::from_secs_f64(self.spec.rollout.task_timeout_seconds), length)
    }

    /// Rolls the current policy out on the workers: one iteration's tasks.
    fn collect(&mut self, iteration: u64) -> Result<Collected, TrainError> {
        let length = match self.spec.rollout.episodes_per_env {
            Some(episodes) => TaskLength::Episodes(episodes),
            None => TaskLength::Steps(self.spec.rollout.steps_per_env),
        };
        let results = self.run_tasks(self.training_tasks(iteration, length))?;
        self.stream_workers = results.iter().map(|r| Some(r.worker_id.clone())).collect();
        self.counters.trajectories_accepted += results.iter().map(|r| r.segments.len() as u64).sum::<u64>();
        let segments: Vec<Segment> = results.into_iter().flat_map(|r| r.segments).collect();
        let episodes_ended = segments.iter().filter(|s| s.terminated || s.truncated).count();
        let batch = Batch::from_segments(&segments, self.shape.obs_dim, &self.shape.action_space, Device::Cpu);
        self.counters.progress.env_steps += batch.len() as u64;
        self.counters.progress.iteration = iteration;
        Ok(Collected { batch, episodes_ended, policy_lag: None })
    }

    /// An iteration's training tasks (or an off-policy job's actors, whose
    /// stretches are `length`), seeded by the iteration and the task; with
    /// `rollout.continue_episodes`, each continues its stream's episodes on
    /// the worker that ran the stream last.
    fn training_tasks(&self, iteration: u64, length: TaskLength) -> Vec<TaskRequest> {
        let rollout = &self.spec.rollout;
        let continues = rollout.continue_episodes && self.off.is_none();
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

    /// Runs tasks with the current policy; a shutdown while they run is an
    /// interruption, a user's cancel a cancellation.
    fn run_tasks(&mut self, tasks: Vec<TaskRequest>) -> Result<Vec<crate::tasks::TaskResult>, TrainError> {
        let policy = Published { weights: self.nets.publish(&self.ctx.id)?, shape: self.shape.clone() };
        self.rollouts.run(tasks, &policy, &self.ctx.cancel, self.deadline()).map_err(|e| run_error(self.ctx, e, self.wall_time()))
    }

    /// An off-policy iteration: actors stream in, SAC updates as the data
    /// comes ([`OffPolicyLearner::iterate`]), until an iteration's env steps
    /// have arrived.
    fn learn_off_policy(&mut self, iteration: u64) -> Result<(Collected, Learned, PolicyStats), TrainError> {
        self.start_actors_if_needed(iteration)?;
        let rollout = &self.spec.rollout;
        let steps = rollout.num_envs as u64 * rollout.steps_per_env as u64;
        let started = Instant::now();
        let (rollouts, job_id) = (self.rollouts, self.ctx.id.clone());
        let mut publish = |nets: &mut Networks| -> Result<(), TrainError> {
            rollouts.publish(nets.publish(&job_id)?);
            Ok(())
        };
        let (ctx, deadline, done_iterations) = (self.ctx, self.deadline(), self.counters.progress.iteration);
        let limits = || check_limits(ctx, deadline, done_iterations);
        let off = self.off.as_mut().expect("an off-policy job");
        let done = match off.offline_updates() {
            Some(updates) => off.iterate_offline(&mut self.nets, updates, &limits)?,
            None => off.iterate(&mut self.nets, steps, &mut publish, &limits)?,
        };
        METRICS.update_seconds.observe(started.elapsed().as_secs_f64());
        let batch = Batch::from_segments(&done.segments, self.shape.obs_dim, &self.shape.action_space, Device::Cpu);
        let episodes_ended = done.segments.iter().filter(|s| s.terminated || s.truncated).count();
        self.counters.trajectories_accepted += done.segments.len() as u64;
        let p = &mut self.counters.progress;
        (p.env_steps, p.iteration) = (off.received(), iteration);
        (p.policy_loss, p.value_loss, p.entropy) = (done.stats.actor_loss, done.stats.critic_loss, done.stats.entropy);
        let update = PolicyStats {
            policy_loss: done.stats.actor_loss,
            value_loss: done.stats.critic_loss,
            entropy: done.stats.entropy,
            ..Default::default()
        };
        let stats = off.reward_stats();
        (p.reward_loss, p.reward_accuracy) = (stats.loss, stats.accuracy);
        let learned = Learned { rewards: vec![], stats, mean: 0.0, std: 0.0 };
        Ok((Collected { batch, episodes_ended, policy_lag: done.policy_lag }, learned, update))
    }

    /// The job's actors, on their first iteration here (a new job, or one
    /// this server resumed).
    fn start_actors_if_needed(&mut self, iteration: u64) -> Result<(), TrainError> {
        if self.off.as_ref().is_none_or(|off| off.has_actors() || off.offline_updates().is_some()) {
            return Ok(());
        }
        let tasks = self.training_tasks(iteration, TaskLength::Steps(self.spec.rollout.steps_per_env));
        let policy = Published { weights: self.nets.publish(&self.ctx.id)?, shape: self.shape.clone() };
        let wall_time = self.wall_time();
        let off = self.off.as_mut().expect("checked above");
        // Simulators that step as fast as they can wait for the learner;
        // real-time ones never do.
        let wait = self.clocks.0.pace.is_none();
        let actors = self.rollouts.start_actors(tasks, &policy, off.stream(), wait).map_err(|e| run_error(self.ctx, e, wall_time))?;
        off.set_actors(actors, wait);
        Ok(())
    }

    /// Fits the learned reward to the demos against this batch and
    /// relabels the batch with it; RL keeps the environment's reward.
    fn update_reward(&mut self, batch: &Batch) -> Result<Learned, TrainError> {
        self.join_interventions();
        let (Some(learner), Some(expert)) = (self.reward.as_mut(), self.expert.as_ref()) else {
            return Ok(Learned { rewards: batch.env_rewards.clone(), stats: RewardStats::default(), mean: 0.0, std: 0.0 });
        };
        let (mut rewards, stats) = learner.update(expert, batch, &self.nets.policy)?;
        let values: Vec<f64> = rewards.iter().map(|r| *r as f64).collect();
        let (mean, std) = mean_std(&values);
        // A learned environment's own reward is its disagreement penalty:
        // IRL's policy optimizes it besides the learned reward.
        if self.spec.env.is_learned() {
            rewards.iter_mut().zip(&batch.env_rewards).for_each(|(r, penalty)| *r += penalty);
        }
        self.counters.progress.reward_loss = stats.loss;
        self.counters.progress.reward_accuracy = stats.accuracy;
        Ok(Learned { rewards, stats, mean, std })
    }

    /// Interventions stored since the last iteration join the expert data:
    /// the demos' transitions and theirs, drawn alike (docs/ALGORITHMS.md).
    fn join_interventions(&mut self) {
        let Some(interventions) = &self.ctx.interventions else { return };
        let count = interventions.count();
        if count == self.joined_interventions {
            return;
        }
        let stretches = interventions.stretches();
        let steps: usize = stretches.iter().map(irl_core::Segment::len).sum();
        let mut segments = self.ctx.demos.as_ref().map(|d| d.episodes.clone()).unwrap_or_default();
        segments.extend(stretches);
        self.expert = Some(Batch::from_segments(&segments, self.shape.obs_dim, &self.shape.action_space, Device::Cpu));
        self.joined_interventions = count;
        self.counters.progress.intervention_steps = steps as u64;
        info!(job_id = %self.ctx.id, stretches = count, steps, "interventions joined the expert data");
    }

    /// The policy optimizer's step on the batch and its rewards.
    fn update_policy(&mut self, iteration: u64, batch: &Batch, rewards: &[f32]) -> Result<PolicyStats, TrainError> {
        let (Some(optimizer), Some(online)) = (self.optimizer.as_mut(), self.online) else {
            return Ok(PolicyStats::default());
        };
        let started = Instant::now();
        optimizer.set_progress((iteration - 1) as f64 / online.train.max_iterations as f64);
        let stats = optimizer.update(&self.nets.policy, &self.nets.value, batch, rewards)?;
        // After the update, so that it saw the normalization its rollouts were sampled under.
        self.nets.policy.update_normalizer(&batch.obs);
        self.nets.value.update_normalizer(&batch.obs);
        METRICS.update_seconds.observe(started.elapsed().as_secs_f64());
        self.nets.changed();
        let p = &mut self.counters.progress;
        (p.policy_loss, p.value_loss, p.entropy) = (stats.policy_loss, stats.value_loss, stats.entropy);
        Ok(stats)
    }

    /// The evaluation of this iteration, if one is due (`eval.every`); a
    /// shutdown during it skips it (the iteration's update is done).
    fn evaluate_if_due(&mut self, iteration: u64) -> Result<Option<Evaluation>, TrainError> {
        let every = self.spec.eval.every;
        if every == 0 || !iteration.is_multiple_of(every) {
            return Ok(None);
        }
        let seed = SeedStream::Evaluation.of(self.ctx.spec.seed);
        match self.evaluate_episodes(self.spec.eval.episodes, seed, self.eval_acting()) {
            Ok(segments) => {
                // The reward evaluated with this policy, beside the curves:
                // a running job's reward map (RenderPlot) is drawn from it.
                if let Some(bytes) = self.reward_file()? {
                    super::write_file(&self.ctx.dir, "reward.safetensors", &bytes)?;
                }
                Ok(Some(self.score(&segments)))
            }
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
    fn record(
        &mut self,
        iteration: u64,
        c: &Collected,
        learned: &Learned,
        update: &PolicyStats,
        evaluation: Option<Evaluation>,
    ) -> Result<bool, TrainError> {
        let train = self.spec.train().expect("only jobs with a [train] table iterate");
        let mut reached = false;
        if let Some(e) = &evaluation {
            reached = self.take_evaluation(iteration, e, train)?;
        }
        let row = self.metrics_row(c, learned, update, evaluation.as_ref());
        let extra = Extra { learned_reward_std: learned.std, evaluation: evaluation.as_ref(), policy_lag: c.policy_lag };
        self.log.as_mut().expect("opened when training began").write(&row, extra)?;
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

    fn metrics_row(&mut self, c: &Collected, learned: &Learned, update: &PolicyStats, evaluation: Option<&Evaluation>) -> MetricsRow {
        self.tick();
        let p = &self.counters.progress;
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
            episodes: c.episodes_ended as u64,
        }
    }

    fn train_seconds(&self) -> f64 {
        self.started.elapsed().saturating_sub(self.eval_time).as_secs_f64()
    }

    fn tick(&mut self) {
        self.counters.progress.wall_seconds = self.started.elapsed().as_secs_f64();
        self.counters.progress.train_seconds = self.train_seconds();
    }

    fn checkpoint_if_due(&mut self, iteration: u64) -> Result<(), TrainError> {
        let every = self.spec.train().map(|t| t.checkpoint_every).unwrap_or(0);
        if every > 0 && iteration.is_multiple_of(every) {
            self.checkpoint(iteration)?;
        }
        Ok(())
    }

    /// On shutdown: the checkpoint of the last iteration whose update is
    /// done (none before the first).
    fn checkpoint_completed(&mut self) -> Result<(), TrainError> {
        match self.counters.progress.iteration {
            0 => Ok(()),
            iteration => self.checkpoint(iteration),
        }
    }

    /// The whole state at the end of `iteration`, for a restarted server.
    fn checkpoint(&mut self, iteration: u64) -> Result<(), TrainError> {
        let mut state = State::new();
        self.nets.save_state(&mut state);
        state.put("policy.version", &self.nets.version);
        if let Some(optimizer) = &self.optimizer {
            optimizer.save_state(&mut state);
        }
        if let Some(learner) = &self.reward {
            learner.save_state(&mut state);
        }
        if let Some(off) = &mut self.off {
            // Every transition the checkpoint counts is on disk first.
            let position = off.sync()?;
            state.put("replay.position", &position);
            off.save_state(&mut state);
        }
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

    /// Everything a checkpoint holds, back in place.
    fn restore(&mut self, state: &State) -> Result<(), TrainError> {
        self.nets.load_state(state)?;
        self.nets.version = state.get("policy.version")?;
        if let Some(optimizer) = self.optimizer.as_mut() {
            optimizer.load_state(state)?;
        }
        if let Some(learner) = self.reward.as_mut() {
            learner.load_state(state)?;
        }
        self.counters = state.get("counters")?;
        if let Some(off) = self.off.as_mut() {
            off.load_state(state)?;
            // The log is the count: it holds what came after the checkpoint too.
            self.counters.progress.env_steps = off.received();
        }
        if let Some((iteration, eval_return)) = self.counters.best {
            self.best = Some(BestPolicy { iteration, eval_return, weights: state.bytes("best_policy")?.to_vec() });
        }
        self.eval_time = Duration::from_secs_f64(self.counters.eval_seconds);
        let trained = Duration::from_secs_f64(self.counters.progress.wall_seconds);
        self.started = Instant::now().checked_sub(trained).unwrap_or_else(Instant::now);
        Ok(())
    }

    /// The final evaluation, of the kept best policy if the job keeps one,
    /// on seeds never seen in training or evaluation.
    fn final_evaluation(&mut self) -> Result<Vec<Segment>, TrainError> {
        // The actors' slots are the evaluation's now.
        if let Some(off) = self.off.as_mut() {
            off.stop_actors();
            off.sync()?;
        }
        if let Some(b) = &self.best {
            let weights = b.weights.clone();
            self.nets.load_policy(&weights)?;
        }
        let seed = SeedStream::FinalEvaluation.of(self.ctx.spec.seed);
        self.evaluate_episodes(self.spec.eval.final_episodes, seed, self.eval_acting())
    }

    /// The summary and the artifacts: weights, learned reward, summary.json.
    fn finish(mut self, final_segments: &[Segment]) -> Result<Summary, TrainError> {
        let evaluation = self.score(final_segments);
        let reward_file = self.reward_file()?;
        let held_out = || Batch::from_segments(final_segments, self.shape.obs_dim, &self.shape.action_space, Device::Cpu);
        let (seed, action_space) = (self.ctx.spec.seed, &self.shape.action_space);
        let comparison = match (&self.reward, &reward_file) {
            (Some(learner), _) => compare_rewards(self.spec, seed, &Learner(learner.as_ref()), &held_out(), action_space)?,
            (None, Some(bytes)) => {
                let (_, learned) = LearnedReward::from_bytes(bytes, Device::Cpu).map_err(AlgoError::from)?;
                compare_rewards(self.spec, seed, &ExportedReward(learned), &held_out(), action_space)?
            }
            (None, None) => RewardComparison::default(),
        };
        self.tick();
        let summary = self.summary(evaluation, comparison);
        (self.ctx.report)(&self.counters.progress);
        self.nets.write_artifacts(&self.ctx.dir, &self.spec.env.id)?;
        if let Some(bytes) = &reward_file {
            super::write_file(&self.ctx.dir, "reward.safetensors", bytes)?;
        }
        super::write_summary(&self.ctx.dir, &summary)?;
        info!(job_id = %self.ctx.id, final_return = summary.final_return_mean, normalized = ?summary.final_normalized_return, "training done");
        Ok(summary)
    }

    fn summary(&self, evaluation: Evaluation, comparison: RewardComparison) -> Summary {
        let p = &self.counters.progress;
        let reached = p.target_reached_env_steps > 0;
        Summary {
            job_id: self.ctx.id.clone(),
            algo: self.spec.algo().name().into(),
            env_id: self.spec.env.id.clone(),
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
            replay_transitions: self.off.as_ref().map(OffPolicyLearner::received),
            replay_recovered_transitions: self.off.as_ref().map(OffPolicyLearner::recovered),
            final_episode_metrics: evaluation.episode_metrics,
            expert_episode_metrics: self.ctx.demos.as_ref().map(|d| mean_episode_metrics(&d.episodes)).unwrap_or_default(),
        }
    }
}

/// A job the server is leaving, the user cancelled or that ran past the
/// server's time limit (`deadline`), as the error that stops it.
fn check_limits(ctx: &JobContext, deadline: Option<Instant>, iteration: u64) -> Result<(), TrainError> {
    if ctx.shutdown.is_cancelled() {
        return Err(TrainError::Interrupted);
    }
    if deadline.is_some_and(|at| Instant::now() >= at) {
        return Err(wall_time(ctx, iteration));
    }
    if ctx.cancel.is_cancelled() {
        return Err(TrainError::Cancelled);
    }
    Ok(())
}

/// The wall-time error of a job that finished `iteration` iterations (it
/// was in the next one).
fn wall_time(ctx: &JobContext, iteration: u64) -> TrainError {
    let seconds = ctx.max_wall.map(|l| l.as_secs()).unwrap_or(0);
    TrainError::WallTime { iteration: iteration + 1, seconds }
}

/// Why the job's tasks did not run, as the job's error: a shutdown while
/// they ran is an interruption, a user's cancel a cancellation.
fn run_error(ctx: &JobContext, e: RunError, wall_time: TrainError) -> TrainError {
    match e {
        RunError::Cancelled if ctx.shutdown.is_cancelled() => TrainError::Interrupted,
        RunError::Cancelled => TrainError::Cancelled,
        RunError::PastDeadline => wall_time,
        RunError::TaskFailed(reason) => TrainError::Task(reason),
    }
}

/// Whether an evaluation meets the job's stopping target: its
/// `train.stop_at_return`, or its `train.stop_at_normalized_return` (which
/// needs an expert return to normalize by). A job that sets neither has no
/// target, and never reaches it.
fn reaches_target(train: &irl_spec::TrainConfig, e: &Evaluation) -> bool {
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
        let none = irl_spec::TrainConfig::default();
        assert!(!reaches_target(&none, &e(500.0, Some(1.0))), "a job without a target never reaches one");
        let by_return = irl_spec::TrainConfig { stop_at_return: Some(475.0), ..Default::default() };
        assert!(reaches_target(&by_return, &e(475.0, None)) && !reaches_target(&by_return, &e(474.9, Some(1.0))));
        let by_norm = irl_spec::TrainConfig { stop_at_normalized_return: Some(0.9), ..Default::default() };
        assert!(reaches_target(&by_norm, &e(0.0, Some(0.9))) && !reaches_target(&by_norm, &e(500.0, None)));
    }
}
