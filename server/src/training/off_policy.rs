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
//! metrics rows and checkpoints, as for the on-policy jobs.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, sync_channel};
use std::time::{Duration, Instant};

use irl_core::Space;
use irl_core::demos::Demos;
use irl_core::nets::{PolicyNet, RewardArch};
use irl_core::seed::SeedStream;
use irl_core::trajectory::Segment;
use irl_spec::{IqLearnConfig, IqMode, OffPolicy, OffPolicyReward};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use tch::{Device, Tensor};
use tracing::info;

use super::TrainError;
use super::networks::Networks;
use crate::algo::dac::{AbsorbingRows, Dac, DacInput, absorbing_rows};
use crate::algo::iq_learn;
use crate::algo::sac::{Sac, SacBatch, SacStats};
use crate::algo::{AlgoError, RewardStats};
use crate::checkpoint::State;
use crate::metrics::METRICS;
use crate::replay::log::{LogPosition, ReplayLog};
use crate::replay::{ReplayBuffer, ReplaySegment, Transitions};
use crate::tasks::{ActorFleet, ActorSegment};

/// Segments the job's stream holds while its learner is busy (evaluating,
/// checkpointing); more are dropped and counted by the hub.
const STREAM_SEGMENTS: usize = 8192;
/// How long the learner blocks on the stream before looking at its limits.
const IDLE_POLL: Duration = Duration::from_millis(100);
/// The replay log's files rotate at this size when the job says nothing.
const MB: u64 = 1 << 20;

/// What one off-policy iteration did.
pub(crate) struct OffPolicyIteration {
    pub(crate) segments: Vec<Segment>,
    pub(crate) stats: SacStats,
    pub(crate) updates: u64,
    /// The policy lag, in versions and seconds, averaged over its env steps.
    pub(crate) policy_lag: Option<(f64, f64)>,
}

pub(crate) struct OffPolicyLearner {
    config: OffPolicy,
    sac: Sac,
    buffer: ReplayBuffer,
    /// SQIL and DAC: the demonstrations' transitions.
    demos: Option<ReplayBuffer>,
    /// DAC's discriminator, and its last step's figures.
    dac: Option<Dac>,
    reward_stats: RewardStats,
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
    /// SAC over `actor_vs`'s actor, and the replay buffer rebuilt from the
    /// job's log in `dir` (empty for a new job).
    pub(crate) fn new(
        config: &OffPolicy,
        actor_vs: &tch::nn::VarStore,
        action_space: &Space,
        demos: Option<&Demos>,
        (obs_dim, dir, seed): (usize, &Path, u64),
    ) -> Result<Self, TrainError> {
        let mut init = Pcg64::seed_from_u64(SeedStream::ValueInit.of(seed));
        // DAC's critics take the absorbing-state flag as a last input.
        let critic_obs_dim = obs_dim + usize::from(matches!(config.reward, OffPolicyReward::Dac(_)));
        let sac = Sac::new(config.sac.clone(), actor_vs, critic_obs_dim, action_space, &mut init, SeedStream::Optimizer.of(seed));
        let action_dim = action_space.flat_dim();
        let mut buffer = ReplayBuffer::new(config.replay.capacity as usize, obs_dim, action_dim);
        let (log, recovered) = ReplayLog::open(&dir.join("replay"), config.replay.file_mb * MB)?;
        for segment in &recovered.segments {
            buffer.push(segment);
        }
        let received = log.transitions();
        if received > 0 {
            info!(transitions = received, kept = buffer.len(), torn_bytes = recovered.torn_bytes, "replay rebuilt from its log");
        }
        let (stream_tx, stream) = sync_channel(STREAM_SEGMENTS);
        let demos = match (&config.reward, demos) {
            (OffPolicyReward::Env, _) => None,
            (_, Some(d)) => Some(demo_buffer(d, obs_dim, action_dim)),
            (_, None) => return Err(TrainError::Missing("this algorithm learns from demonstrations: the job has none")),
        };
        let dac = match &config.reward {
            OffPolicyReward::Dac(c) => {
                let mut init = Pcg64::seed_from_u64(SeedStream::RewardInit.of(seed));
                Some(Dac::new(c.clone(), obs_dim, action_space, Device::Cpu, &mut init, SeedStream::RewardLearner.of(seed)))
            }
            _ => None,
        };
        Ok(Self {
            config: config.clone(),
            sac,
            buffer,
            demos,
            dac,
            reward_stats: RewardStats::default(),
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

    pub(crate) fn has_actors(&self) -> bool {
        self.actors.is_some()
    }

    /// Where the actors' segments go, to start them.
    pub(crate) fn stream(&self) -> SyncSender<ActorSegment> {
        self.stream_tx.clone()
    }

    /// The running actors, and whether they wait for each publish.
    pub(crate) fn set_actors(&mut self, actors: Box<dyn ActorFleet>, wait: bool) {
        self.actors = Some(actors);
        self.actors_wait = wait;
    }

    /// Stops the actors (the job is over, or leaving).
    pub(crate) fn stop_actors(&mut self) {
        self.actors = None;
    }

    /// Ingests and updates until `steps` more env steps have arrived.
    /// `publish` is called every `publish_every` updates; `limits` before
    /// each wait, to stop for a cancel, a shutdown or the time limit.
    pub(crate) fn iterate(
        &mut self,
        nets: &mut Networks,
        steps: u64,
        publish: &mut dyn FnMut(&mut Networks) -> Result<(), TrainError>,
        limits: &dyn Fn() -> Result<(), TrainError>,
    ) -> Result<OffPolicyIteration, TrainError> {
        let target = self.received + steps;
        let mut out = OffPolicyIteration { segments: Vec::new(), stats: SacStats::default(), updates: 0, policy_lag: None };
        let mut lag = Lag::default();
        while self.received < target {
            if let Some(reason) = self.actors.as_mut().and_then(|a| a.failure()) {
                return Err(TrainError::Task(reason));
            }
            while let Ok(s) = self.stream.try_recv() {
                lag.add(self.ingest(s, nets.version, &mut out.segments)?);
            }
            self.sync_if_due()?;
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
                continue;
            }
            if std::mem::take(&mut self.unanswered) {
                publish(nets)?;
                self.note_published(nets.version);
            }
            limits()?;
            match self.stream.recv_timeout(IDLE_POLL) {
                Ok(s) => lag.add(self.ingest(s, nets.version, &mut out.segments)?),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => unreachable!("the learner holds a sender"),
            }
        }
        out.policy_lag = lag.mean();
        Ok(out)
    }

    /// Offline IQ-Learn's iteration: `updates` updates on the
    /// demonstrations alone (no actor runs), `limits` checked between them.
    pub(crate) fn iterate_offline(
        &mut self,
        nets: &mut Networks,
        updates: u64,
        limits: &dyn Fn() -> Result<(), TrainError>,
    ) -> Result<OffPolicyIteration, TrainError> {
        let mut out = OffPolicyIteration { segments: Vec::new(), stats: SacStats::default(), updates: 0, policy_lag: None };
        for _ in 0..updates {
            limits()?;
            out.stats = self.update(&nets.policy)?;
            out.updates += 1;
        }
        nets.changed();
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

    /// One SAC update on a minibatch of the replay, with the job's reward:
    /// the environment's, SQIL's labels (and demo rows), or DAC's
    /// discriminator (after its own step on demo rows against these); or
    /// IQ-Learn's update, whose critic loss replaces the TD loss.
    fn update(&mut self, actor: &PolicyNet) -> Result<SacStats, TrainError> {
        let batch = match &self.config.reward {
            OffPolicyReward::Env => self.env_batch(),
            OffPolicyReward::Sqil(sqil) => self.sqil_batch(sqil.demo_rows(self.config.sac.batch_size)),
            OffPolicyReward::Dac(dac) => self.dac_batch(dac.update_every)?,
            OffPolicyReward::IqLearn(iq) => {
                let iq = iq.clone();
                return self.iq_learn_update(actor, &iq);
            }
        };
        Ok(self.sac.update(actor, &batch)?)
    }

    /// `n` demonstration rows.
    fn sample_demos(&mut self, n: usize) -> Transitions {
        let demos = self.demos.as_ref().expect("a job that learns from demonstrations has them (checked in new)");
        demos.sample(&mut self.sample_rng, n)
    }

    fn env_batch(&mut self) -> SacBatch {
        let sampled = self.buffer.sample(&mut self.sample_rng, self.config.sac.batch_size);
        let rewards = Tensor::from_slice(&sampled.env_rewards);
        self.tensors(&sampled).with_rewards(rewards)
    }

    /// Replay rows rewarded 0 and `from_demos` demo rows rewarded 1.
    fn sqil_batch(&mut self, from_demos: usize) -> SacBatch {
        let mut t = self.buffer.sample(&mut self.sample_rng, self.config.sac.batch_size - from_demos);
        t.env_rewards.iter_mut().for_each(|r| *r = 0.0);
        let mut d = self.sample_demos(from_demos);
        d.env_rewards.iter_mut().for_each(|r| *r = 1.0);
        t.extend(d);
        let rewards = Tensor::from_slice(&t.env_rewards);
        self.tensors(&t).with_rewards(rewards)
    }

    /// Replay rows with the absorbing state, rewarded by the discriminator
    /// after its step (every `update_every` updates) on demo rows against
    /// them.
    fn dac_batch(&mut self, update_every: u64) -> Result<SacBatch, TrainError> {
        let (n, obs_dim, action_dim) = (self.config.sac.batch_size, self.obs_dim, self.action_dim);
        let t = flagged_tensors(&absorbing_rows(&self.buffer.sample(&mut self.sample_rng, n), obs_dim, action_dim), action_dim);
        if self.sac.updates().is_multiple_of(update_every) {
            let sampled = self.sample_demos(n);
            let d = flagged_tensors(&absorbing_rows(&sampled, obs_dim, action_dim), action_dim);
            let dac = self.dac.as_mut().expect("a DAC job has its discriminator");
            self.reward_stats = dac.update(&d.input(), &t.input())?;
        }
        let rewards = self.dac.as_ref().expect("a DAC job has its discriminator").reward(&t.obs, &t.actions);
        Ok(SacBatch {
            terminals: rewards.zeros_like(),
            rewards,
            obs: t.obs,
            actions: t.actions,
            next_obs: t.next_obs,
            policy_rows: Some(t.real),
        })
    }

    /// IQ-Learn's update on replay rows (online) and demo rows.
    fn iq_learn_update(&mut self, actor: &PolicyNet, iq: &IqLearnConfig) -> Result<SacStats, TrainError> {
        let n = self.config.sac.batch_size;
        let from_demos = iq.demo_rows(n);
        let mut t = self.buffer.sample(&mut self.sample_rng, n - from_demos);
        let replay_rows = t.env_rewards.len();
        t.extend(self.sample_demos(from_demos));
        let mut expert = vec![0f32; replay_rows];
        expert.resize(t.env_rewards.len(), 1.0);
        let expert = Tensor::from_slice(&expert);
        let batch = self.tensors(&t).with_rewards(expert.zeros_like());
        let loss = |sac: &mut Sac, actor: &PolicyNet, b: &SacBatch, alpha: f64| iq_learn::critic_loss(iq, sac, actor, b, &expert, alpha);
        Ok(self.sac.update_with_critic_loss(actor, &batch, loss)?)
    }

    /// Sampled rows as tensors (the rewards are the caller's).
    fn tensors(&self, t: &Transitions) -> Rows {
        let n = t.env_rewards.len() as i64;
        let rows = |v: &[f32], width: usize| Tensor::from_slice(v).view([n, width as i64]).to_device(Device::Cpu);
        Rows {
            obs: rows(&t.obs, self.obs_dim),
            actions: rows(&t.actions, self.action_dim),
            next_obs: rows(&t.next_obs, self.obs_dim),
            terminals: Tensor::from_slice(&t.terminals),
        }
    }

    /// reward.safetensors for the jobs that learn a reward: DAC's
    /// discriminator, or IQ-Learn's critics with the policy (`policy.*`)
    /// whose soft value its reward uses.
    pub(crate) fn reward_file(&self, nets: &Networks) -> Result<Option<Vec<u8>>, TrainError> {
        match &self.config.reward {
            OffPolicyReward::Dac(_) => Ok(Some(self.dac.as_ref().expect("a DAC job has its discriminator").save()?)),
            OffPolicyReward::IqLearn(_) => {
                let arch = RewardArch::IqLearn {
                    obs_dim: self.obs_dim,
                    action_space: nets.arch.action_space.clone(),
                    critic_hidden: self.sac.critic_hidden().to_vec(),
                    policy: nets.arch.clone(),
                    gamma: self.sac.gamma(),
                    temperature: self.sac.temperature(),
                };
                let mut vars = self.sac.critic_variables();
                vars.extend(nets.policy_vs.variables().into_iter().map(|(name, t)| (format!("policy.{name}"), t)));
                let bytes = irl_core::nets::save_tensors(&vars, irl_core::nets::reward_metadata(&arch)).map_err(AlgoError::from)?;
                Ok(Some(bytes))
            }
            OffPolicyReward::Env | OffPolicyReward::Sqil(_) => Ok(None),
        }
    }

    /// The discriminator's last step (DAC), for progress and metrics.
    pub(crate) fn reward_stats(&self) -> RewardStats {
        self.reward_stats
    }

    pub(crate) fn save_state(&self, state: &mut State) {
        self.sac.save_state(state);
        if let Some(dac) = &self.dac {
            dac.save_state(state);
        }
        state.put("replay.sample_rng", &self.sample_rng);
    }

    pub(crate) fn load_state(&mut self, state: &State) -> Result<(), TrainError> {
        self.sac.load_state(state)?;
        if let Some(dac) = self.dac.as_mut() {
            dac.load_state(state)?;
        }
        self.sample_rng = state.get("replay.sample_rng")?;
        Ok(())
    }
}

/// The demonstrations as replay transitions (their rewards are set per
/// minibatch).
fn demo_buffer(demos: &Demos, obs_dim: usize, action_dim: usize) -> ReplayBuffer {
    let steps: usize = demos.episodes.iter().map(Segment::len).sum();
    let mut buffer = ReplayBuffer::new(steps.max(1), obs_dim, action_dim);
    let mut seq = 0;
    for episode in &demos.episodes {
        let mut segment = ReplaySegment::from_segment(episode, 0, obs_dim, action_dim);
        segment.seq = seq;
        seq += segment.len() as u64;
        buffer.push(&segment);
    }
    buffer
}

/// Sampled transitions as tensors, without their rewards.
struct Rows {
    obs: Tensor,
    actions: Tensor,
    next_obs: Tensor,
    terminals: Tensor,
}

impl Rows {
    fn with_rewards(self, rewards: Tensor) -> SacBatch {
        SacBatch { obs: self.obs, actions: self.actions, rewards, next_obs: self.next_obs, terminals: self.terminals, policy_rows: None }
    }
}

/// DAC's rows with the absorbing flag, as tensors.
struct FlaggedRows {
    obs: Tensor,
    actions: Tensor,
    next_obs: Tensor,
    real: Tensor,
}

impl FlaggedRows {
    fn input(&self) -> DacInput<'_> {
        DacInput { obs: &self.obs, actions: &self.actions, real: &self.real }
    }
}

fn flagged_tensors(rows: &AbsorbingRows, action_dim: usize) -> FlaggedRows {
    let n = (rows.actions.len() / action_dim.max(1)) as i64;
    FlaggedRows {
        obs: Tensor::from_slice(&rows.obs).view([n, -1]),
        actions: Tensor::from_slice(&rows.actions).view([n, action_dim as i64]),
        next_obs: Tensor::from_slice(&rows.next_obs).view([n, -1]),
        real: Tensor::from_slice(&rows.real),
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
