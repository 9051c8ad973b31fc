//! The asynchronous learner of the off-policy jobs: actor tasks on the
//! workers step their environments without pause and stream segments in;
//! this loop appends them to the replay log and buffer and takes SAC updates
//! at the job's update-to-data ratio, publishing the actor's weights every
//! `sac.publish_every` updates and whenever it has caught up with the data.
//! Nothing waits for a round: a slow actor (a real-time simulator) delays
//! no update, and the learner does not spin when no data arrives (it
//! blocks on the stream). Actors of simulators without a real-time clock
//! wait after each stretch for the learner's next publish
//! (`RolloutTask.actor_waits`), so that a fast simulator cannot outrun the
//! update-to-data ratio.
//!
//! An "iteration" of an off-policy job is `rollout.num_envs x
//! rollout.steps_per_env` env steps received: the unit of its evaluations,
//! metrics rows and checkpoints, as for the on-policy jobs. This is
//! Stable-Baselines3's `OffPolicyAlgorithm` made asynchronous; what each
//! update optimizes (the environment's reward, SQIL's, DAC's, IQ-Learn's
//! critic loss) is the job's [`OffPolicyObjective`], each in its own file
//! of algo/.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, sync_channel};
use std::time::{Duration, Instant};

use irl_core::demos::Demos;
use irl_core::nets::PolicyNet;
use irl_core::seed::SeedStream;
use irl_core::trajectory::Segment;
use irl_jobfile::{IqMode, OffPolicy, OffPolicyReward};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use tracing::info;

use super::TrainError;
use super::networks::Networks;
use super::policy_job::{Collected, Iteration, JobCore, Learned};
use super::rollouts::TaskLength;
use crate::algo::batch::Batch;
use crate::algo::sac::{Sac, SacStats};
use crate::algo::transferred::Transferred;
use crate::algo::{OffPolicyObjective, PolicyStats, Replay, Shapes, build_off_policy_objective};
use crate::checkpoint::State;
use crate::metrics::METRICS;
use crate::record::PhaseSeconds;
use crate::replay::wal::{LogPosition, ReplayLog};
use crate::replay::{ObsLayout, ReplayBuffer, ReplaySegment};
use crate::tasks::{ActorFleet, ActorSegment};

/// Segments the job's stream holds while its learner is busy (evaluating,
/// checkpointing); more are dropped and counted by the hub.
const STREAM_SEGMENTS: usize = 8192;
/// How long the learner blocks on the stream before looking at its limits.
const IDLE_POLL: Duration = Duration::from_millis(100);
/// The replay log's files rotate at this size when the job says nothing.
const MB: u64 = 1 << 20;

/// What one off-policy iteration's learning did.
#[derive(Default)]
pub(crate) struct OffPolicyIteration {
    pub(crate) segments: Vec<Segment>,
    pub(crate) stats: SacStats,
    pub(crate) updates: u64,
    /// The policy lag, in versions and seconds, averaged over its env steps.
    pub(crate) policy_lag: Option<(f64, f64)>,
    /// Where its time went: taking in segments, updating, waiting for data.
    pub(crate) phases: PhaseSeconds,
}

pub(crate) struct OffPolicyLearner {
    config: OffPolicy,
    sac: Sac,
    /// What each SAC update optimizes (the job's algorithm).
    objective: Box<dyn OffPolicyObjective>,
    buffer: ReplayBuffer,
    log: ReplayLog,
    stream_tx: SyncSender<ActorSegment>,
    stream: Receiver<ActorSegment>,
    actors: Option<Box<dyn ActorFleet>>,
    /// The actors wait for each publish (`RolloutTask.actor_waits`).
    actors_wait: bool,
    obs_dim: usize,
    action_dim: usize,
    /// Env steps received, over the job's life (restored from the log).
    received: u64,
    /// What the log held when this server opened it.
    recovered: u64,
    /// When the recent versions were published, for the policy lag.
    published: VecDeque<(u64, Instant)>,
    last_sync: Instant,
    sample_rng: Pcg64,
    /// Data came since the weights were last published: waiting actors
    /// step on at the next publish, due once the updates caught up.
    unanswered: bool,
}

impl OffPolicyLearner {
    /// SAC over `actor_vs`'s actor with the job's objective, and the replay
    /// buffer rebuilt from the job's log in `dir` (empty for a new job).
    pub(crate) fn new(
        config: &OffPolicy,
        actor_vs: &tch::nn::VarStore,
        shapes: &Shapes,
        (demos, transferred): (Option<&Demos>, Option<Transferred>),
        (dir, seed): (&Path, u64),
    ) -> Result<Self, TrainError> {
        let (obs_dim, action_space) = (shapes.obs_dim, shapes.action_space);
        let objective = build_off_policy_objective(&config.reward, (demos, transferred), shapes, seed)?;
        let mut init = Pcg64::seed_from_u64(SeedStream::ValueInit.of(seed));
        let critic_obs_dim = objective.critic_obs_dim(obs_dim);
        let observations = (critic_obs_dim, shapes.encoder);
        let mut sac = Sac::new(config.sac.clone(), actor_vs, observations, action_space, &mut init, SeedStream::Optimizer.of(seed));
        sac.set_random_shift(shapes.random_shift);
        let action_dim = action_space.flat_dim();
        let layout = ObsLayout::of(shapes.observation_space);
        let mut buffer = ReplayBuffer::with_layout(config.replay.capacity as usize, &layout, action_dim);
        let (log, recovered) = ReplayLog::open(&dir.join("replay"), config.replay.file_mb * MB, (&layout, action_dim))?;
        for segment in &recovered.segments {
            buffer.push(segment);
        }
        let received = log.transitions();
        if received > 0 {
            info!(transitions = received, kept = buffer.len(), torn_bytes = recovered.torn_bytes, "replay rebuilt from its log");
        }
        let (stream_tx, stream) = sync_channel(STREAM_SEGMENTS);
        Ok(Self {
            config: config.clone(),
            sac,
            objective,
            buffer,
            log,
            stream_tx,
            stream,
            actors: None,
            actors_wait: false,
            obs_dim,
            action_dim,
            received,
            recovered: received,
            published: VecDeque::new(),
            last_sync: Instant::now(),
            unanswered: false,
            sample_rng: Pcg64::seed_from_u64(SeedStream::Rollouts.with(seed, &[u64::MAX, received])),
        })
    }

    /// Env steps received so far.
    pub(crate) fn received(&self) -> u64 {
        self.received
    }

    /// Transitions the replay log held when this server opened it (a
    /// resumed job's, recovered from disk).
    pub(crate) fn recovered(&self) -> u64 {
        self.recovered
    }

    /// Stops the actors (the job is over, or leaving).
    pub(crate) fn stop_actors(&mut self) {
        self.actors = None;
    }

    /// One iteration of the job: its actors stream in and SAC updates as
    /// the data comes ([`learn`](Self::learn)), until an iteration's env
    /// steps have arrived; offline IQ-Learn takes its updates on the
    /// demonstrations alone.
    pub(super) fn iterate(&mut self, job: &mut JobCore, iteration: u64) -> Result<Iteration, TrainError> {
        self.start_actors_if_needed(job, iteration)?;
        let rollout = &job.spec.rollout;
        let steps = rollout.num_envs as u64 * rollout.steps_per_env as u64;
        let started = Instant::now();
        let (rollouts, job_id) = (job.rollouts, job.ctx.id.clone());
        let mut publish = |nets: &mut Networks| -> Result<(), TrainError> {
            rollouts.publish(nets.publish(&job_id)?);
            Ok(())
        };
        let (stop, ctx, next_iteration) = (job.stop(), job.ctx, job.counters.progress.iteration + 1);
        let limits = || stop.reason().map_or(Ok(()), |reason| Err(ctx.stopped(reason, next_iteration)));
        let done = match self.offline_updates() {
            Some(updates) => self.learn_offline(&mut job.nets, updates, &limits)?,
            None => self.learn(&mut job.nets, steps, &mut publish, &limits)?,
        };
        METRICS.update_seconds.observe(started.elapsed().as_secs_f64());
        Ok(self.took(job, iteration, done))
    }

    /// An iteration's learning, taken into the job's counters and progress.
    fn took(&self, job: &mut JobCore, iteration: u64, done: OffPolicyIteration) -> Iteration {
        job.phases = PhaseSeconds { evaluation: 0.0, checkpoint: job.phases.checkpoint, ..done.phases };
        let batch = Batch::from_segments(&done.segments, job.shape.obs_dim, &job.shape.action_space, job.ctx.device);
        let episodes_ended = done.segments.iter().filter(|s| s.terminated || s.truncated).count();
        job.counters.trajectories_accepted += done.segments.len() as u64;
        let p = &mut job.counters.progress;
        (p.env_steps, p.iteration) = (self.received, iteration);
        (p.policy_loss, p.value_loss, p.entropy) = (done.stats.actor_loss, done.stats.critic_loss, done.stats.entropy);
        let update = PolicyStats {
            policy_loss: done.stats.actor_loss,
            value_loss: done.stats.critic_loss,
            entropy: done.stats.entropy,
            ..Default::default()
        };
        let stats = self.objective.reward_stats();
        (p.reward_loss, p.reward_accuracy) = (stats.loss, stats.accuracy);
        let collected = Collected { batch, episodes_ended, policy_lag: done.policy_lag };
        Iteration { collected, learned: Learned::env(vec![], stats), update, updates: Some(self.sac.updates()) }
    }

    /// The job's actors, on their first iteration here (a new job, or one
    /// this server resumed).
    fn start_actors_if_needed(&mut self, job: &mut JobCore, iteration: u64) -> Result<(), TrainError> {
        if self.actors.is_some() || self.offline_updates().is_some() {
            return Ok(());
        }
        let tasks = job.training_tasks(iteration, TaskLength::Steps(job.spec.rollout.steps_per_env), false);
        let policy = job.published()?;
        // Simulators that step as fast as they can wait for the learner;
        // real-time ones never do.
        let wait = job.clocks.0.pace.is_none();
        let actors = job.rollouts.start_actors(tasks, &policy, self.stream_tx.clone(), wait).map_err(|e| job.run_error(e))?;
        self.actors = Some(actors);
        self.actors_wait = wait;
        Ok(())
    }

    /// Ingests and updates until `steps` more env steps have arrived.
    /// `publish` is called every `publish_every` updates; `limits` before
    /// each wait, to stop for a cancel, a shutdown or the time limit.
    pub(crate) fn learn(
        &mut self,
        nets: &mut Networks,
        steps: u64,
        publish: &mut dyn FnMut(&mut Networks) -> Result<(), TrainError>,
        limits: &dyn Fn() -> Result<(), TrainError>,
    ) -> Result<OffPolicyIteration, TrainError> {
        let target = self.received + steps;
        let mut out = OffPolicyIteration::default();
        let mut lag = Lag::default();
        let mut clock = PhaseClock::start();
        while self.received < target {
            if let Some(reason) = self.actors.as_mut().and_then(|a| a.failure()) {
                return Err(TrainError::Task(reason));
            }
            while let Ok(s) = self.stream.try_recv() {
                lag.add(self.ingest(s, nets.version, &mut out.segments)?);
            }
            self.sync_if_due()?;
            out.phases.collect += clock.lap();
            if self.updates_owed() > 0 {
                out.stats = self.update(&nets.policy)?;
                out.updates += 1;
                nets.changed();
                // Waiting actors step on at a publish: only once caught up,
                // so that they keep the update-to-data ratio exactly.
                if !self.actors_wait && self.sac.updates().is_multiple_of(self.config.sac.publish_every) {
                    publish(nets)?;
                    self.note_published(nets.version);
                }
                out.phases.policy_update += clock.lap();
                continue;
            }
            if std::mem::take(&mut self.unanswered) {
                publish(nets)?;
                self.note_published(nets.version);
            }
            out.phases.policy_update += clock.lap();
            limits()?;
            let next = self.stream.recv_timeout(IDLE_POLL);
            out.phases.waiting_for_workers += clock.lap();
            match next {
                Ok(s) => lag.add(self.ingest(s, nets.version, &mut out.segments)?),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => unreachable!("the learner holds a sender"),
            }
            out.phases.collect += clock.lap();
        }
        out.policy_lag = lag.mean();
        Ok(out)
    }

    /// Offline IQ-Learn's iteration: `updates` updates on the
    /// demonstrations alone (no actor runs), `limits` checked between them.
    pub(crate) fn learn_offline(
        &mut self,
        nets: &mut Networks,
        updates: u64,
        limits: &dyn Fn() -> Result<(), TrainError>,
    ) -> Result<OffPolicyIteration, TrainError> {
        let mut out = OffPolicyIteration::default();
        let started = Instant::now();
        for _ in 0..updates {
            limits()?;
            out.stats = self.update(&nets.policy)?;
            out.updates += 1;
        }
        nets.changed();
        out.phases.policy_update = started.elapsed().as_secs_f64();
        Ok(out)
    }

    /// Whether the job learns from the demonstrations alone (offline
    /// IQ-Learn): it starts no actors.
    pub(crate) fn offline_updates(&self) -> Option<u64> {
        match &self.config.reward {
            OffPolicyReward::IqLearn(iq) if iq.mode == IqMode::Offline => Some(iq.offline_updates),
            _ => None,
        }
    }

    fn note_published(&mut self, version: u64) {
        if self.published.back().is_none_or(|(v, _)| *v != version) {
            self.published.push_back((version, Instant::now()));
            if self.published.len() > 1024 {
                self.published.pop_front();
            }
        }
    }

    /// One accepted segment: to the log (buffered), the buffer, the counts;
    /// returns how far behind `current` its policy was (versions, seconds
    /// since that version's publication) and its env steps.
    fn ingest(&mut self, s: ActorSegment, current: u64, segments: &mut Vec<Segment>) -> Result<(f64, f64, usize), TrainError> {
        let versions = current.saturating_sub(s.policy_version) as f64;
        METRICS.policy_lag_versions.observe(versions);
        let seconds = match self.published.iter().find(|(v, _)| *v == s.policy_version) {
            Some((_, at)) => s.received_at.saturating_duration_since(*at).as_secs_f64(),
            None => 0.0,
        };
        METRICS.policy_age.observe(seconds);
        let steps = s.segment.len();
        let mut stored = ReplaySegment::from_segment(&s.segment, s.policy_version, self.obs_dim, self.action_dim);
        self.log.append(&mut stored)?;
        self.buffer.push(&stored);
        self.received += s.segment.len() as u64;
        self.unanswered = true;
        segments.push(s.segment);
        Ok((versions, seconds, steps))
    }

    fn sync_if_due(&mut self) -> Result<(), TrainError> {
        if self.last_sync.elapsed().as_secs_f64() >= self.config.replay.sync_seconds {
            self.sync()?;
        }
        Ok(())
    }

    /// Makes every transition received so far durable, and drops the log
    /// files the buffer no longer needs.
    pub(crate) fn sync(&mut self) -> Result<LogPosition, TrainError> {
        let before = self.log.synced().transitions;
        let position = self.log.sync()?;
        METRICS.replay_synced.inc_by(position.transitions - before);
        self.log.compact(self.buffer.oldest_seq())?;
        self.last_sync = Instant::now();
        Ok(position)
    }

    /// Updates due by now: `updates_per_step` per env step past
    /// `learning_starts`, once the buffer holds a batch.
    fn updates_owed(&self) -> u64 {
        let sac = &self.config.sac;
        if self.received < sac.learning_starts || self.buffer.len() < sac.batch_size {
            return 0;
        }
        let due = ((self.received - sac.learning_starts) as f64 * sac.updates_per_step) as u64;
        due.saturating_sub(self.sac.updates())
    }

    /// One SAC update on a minibatch of the replay, as the job's objective
    /// draws and rewards it.
    fn update(&mut self, actor: &PolicyNet) -> Result<SacStats, TrainError> {
        let replay = Replay {
            buffer: &self.buffer,
            rng: &mut self.sample_rng,
            batch_size: self.config.sac.batch_size,
            obs_dim: self.obs_dim,
            action_dim: self.action_dim,
            device: self.sac.device(),
        };
        Ok(self.objective.update(&mut self.sac, actor, replay)?)
    }

    /// reward.safetensors for the jobs that learn a reward (DAC's
    /// discriminator, IQ-Learn's critics with the policy).
    pub(crate) fn reward_file(&self, nets: &Networks) -> Result<Option<Vec<u8>>, TrainError> {
        Ok(self.objective.reward_file(&self.sac, (&nets.arch, &nets.policy_vs))?)
    }

    /// Its state for a checkpoint, every transition the checkpoint counts
    /// on disk first.
    pub(crate) fn save_state(&mut self, state: &mut State) -> Result<(), TrainError> {
        let position = self.sync()?;
        state.put("replay.position", &position);
        self.sac.save_state(state);
        self.objective.save_state(state);
        state.put("replay.sample_rng", &self.sample_rng);
        Ok(())
    }

    pub(crate) fn load_state(&mut self, state: &State) -> Result<(), TrainError> {
        self.sac.load_state(state)?;
        self.objective.load_state(state)?;
        self.sample_rng = state.get("replay.sample_rng")?;
        Ok(())
    }
}

/// Seconds since the last lap: the learner's loop charges each stretch of
/// its time to one phase.
struct PhaseClock(Instant);

impl PhaseClock {
    fn start() -> Self {
        Self(Instant::now())
    }

    fn lap(&mut self) -> f64 {
        let now = Instant::now();
        let seconds = now.duration_since(self.0).as_secs_f64();
        self.0 = now;
        seconds
    }
}

/// Policy lag summed over env steps, for its mean.
#[derive(Default)]
struct Lag {
    versions: f64,
    seconds: f64,
    steps: usize,
}

impl Lag {
    fn add(&mut self, (versions, seconds, steps): (f64, f64, usize)) {
        self.versions += versions * steps as f64;
        self.seconds += seconds * steps as f64;
        self.steps += steps;
    }

    fn mean(&self) -> Option<(f64, f64)> {
        (self.steps > 0).then(|| (self.versions / self.steps as f64, self.seconds / self.steps as f64))
    }
}
