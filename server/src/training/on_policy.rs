//! The on-policy jobs' learning step (RL with REINFORCE, A2C, PPO or TRPO;
//! GAIL, AIRL, GCL): each iteration rolls the current policy out on the
//! workers, fits the learned reward to the demonstrations against those
//! rollouts and relabels them with it, then takes the policy optimizer's
//! step on them, as Stable-Baselines3's `OnPolicyAlgorithm` does
//! (collect_rollouts, then train):
//!
//! ```text
//! collect -> update reward -> update policy
//! ```

use std::time::Instant;

use irl_core::Segment;
use irl_core::seed::SeedStream;
use irl_core::stats::mean_std;
use irl_jobfile::Online;
use tracing::info;

use super::TrainError;
use super::networks::Networks;
use super::policy_job::{Collected, Iteration, JobCore, Learned};
use super::rollouts::TaskLength;
use crate::algo::batch::Batch;
use crate::algo::transferred::Transferred;
use crate::algo::{PolicyOptimizer, PolicyStats, RewardLearner, RewardStats, Shapes, build_optimizer, build_reward_learner};
use crate::checkpoint::State;
use crate::metrics::METRICS;

/// What an on-policy job learns with.
pub(crate) struct OnPolicy {
    optimizer: Box<dyn PolicyOptimizer>,
    /// None for RL, which trains on the environment's reward.
    reward: Option<Box<dyn RewardLearner>>,
    /// For the optimizers' schedules: the fraction of training done.
    max_iterations: u64,
    /// Interventions (Pilot) among the job's expert data: how many stretches.
    joined_interventions: u64,
}

impl OnPolicy {
    /// The job's policy optimizer over `nets` and its learned reward, if
    /// it learns one, each from its own seed stream of `seed`.
    pub(crate) fn new(
        online: &Online,
        nets: &Networks,
        shapes: &Shapes,
        (seed, transferred): (u64, Option<Transferred>),
    ) -> Result<Self, TrainError> {
        let optimizer = build_optimizer(&online.optimizer, &nets.policy_vs, &nets.value_vs, SeedStream::Optimizer.of(seed));
        let mut reward_init = rand::SeedableRng::seed_from_u64(SeedStream::RewardInit.of(seed));
        let reward = build_reward_learner(&online.reward, shapes, (&mut reward_init, SeedStream::RewardLearner.of(seed)), transferred)?;
        Ok(Self { optimizer, reward, max_iterations: online.train.max_iterations, joined_interventions: 0 })
    }

    /// One iteration, phase by phase; each phase's seconds go to the
    /// iteration's row.
    pub(super) fn iterate(&mut self, job: &mut JobCore, iteration: u64) -> Result<Iteration, TrainError> {
        let started = Instant::now();
        let collected = collect(job, iteration)?;
        job.phases.collect = started.elapsed().as_secs_f64();
        let started = Instant::now();
        let learned = self.update_reward(job, &collected.batch)?;
        job.phases.reward_update = started.elapsed().as_secs_f64();
        let started = Instant::now();
        let update = self.update_policy(job, iteration, &collected.batch, &learned.rewards)?;
        job.phases.policy_update = started.elapsed().as_secs_f64();
        Ok(Iteration { collected, learned, update, updates: None })
    }

    /// Fits the learned reward to the demos against this batch and
    /// relabels the batch with it; RL keeps the environment's reward.
    fn update_reward(&mut self, job: &mut JobCore, batch: &Batch) -> Result<Learned, TrainError> {
        self.join_interventions(job);
        // A transferred reward learns nothing and needs no demonstrations.
        if let Some(fixed) = self.reward.as_ref().filter(|r| !r.learns()) {
            let rewards = fixed.learned_reward(batch);
            let (mean, std) = mean_std(&rewards.iter().map(|r| *r as f64).collect::<Vec<_>>());
            return Ok(Learned { rewards, stats: RewardStats::default(), mean, std });
        }
        let (Some(learner), Some(expert)) = (self.reward.as_mut(), job.expert.as_ref()) else {
            return Ok(Learned::env(batch.env_rewards.clone(), RewardStats::default()));
        };
        let (mut rewards, stats) = learner.update(expert, batch, &job.nets.policy)?;
        let values: Vec<f64> = rewards.iter().map(|r| *r as f64).collect();
        let (mean, std) = mean_std(&values);
        // A learned environment's own reward is its disagreement penalty:
        // IRL's policy optimizes it besides the learned reward.
        if job.spec.env.is_learned() {
            rewards.iter_mut().zip(&batch.env_rewards).for_each(|(r, penalty)| *r += penalty);
        }
        job.counters.progress.reward_loss = stats.loss;
        job.counters.progress.reward_accuracy = stats.accuracy;
        Ok(Learned { rewards, stats, mean, std })
    }

    /// Interventions stored since the last iteration join the expert data:
    /// the demos' transitions and theirs, drawn alike (docs/ALGORITHMS.md).
    fn join_interventions(&mut self, job: &mut JobCore) {
        let Some(interventions) = &job.ctx.interventions else { return };
        let count = interventions.count();
        if count == self.joined_interventions {
            return;
        }
        let stretches = interventions.stretches();
        let steps: usize = stretches.iter().map(Segment::len).sum();
        // The demos' rows of the expert batch (the job let go of their
        // episodes), then all the stretches.
        let joined = Batch::from_segments(&stretches, job.shape.obs_dim, &job.shape.action_space, job.ctx.device);
        job.expert = Some(match &job.expert {
            Some(expert) => expert.keep_then(job.demo_segments, &joined),
            None => joined,
        });
        self.joined_interventions = count;
        job.counters.progress.intervention_steps = steps as u64;
        info!(job_id = %job.ctx.id, stretches = count, steps, "interventions joined the expert data");
    }

    /// The policy optimizer's step on the batch and its rewards.
    fn update_policy(&mut self, job: &mut JobCore, iteration: u64, batch: &Batch, rewards: &[f32]) -> Result<PolicyStats, TrainError> {
        let started = Instant::now();
        self.optimizer.set_progress((iteration - 1) as f64 / self.max_iterations as f64);
        let nets = &mut job.nets;
        let stats = self.optimizer.update(&nets.policy, &nets.value, batch, rewards)?;
        // After the update, so that it saw the normalization its rollouts were sampled under.
        nets.policy.update_normalizer(&batch.obs);
        nets.value.update_normalizer(&batch.obs);
        METRICS.update_seconds.observe(started.elapsed().as_secs_f64());
        nets.changed();
        let p = &mut job.counters.progress;
        (p.policy_loss, p.value_loss, p.entropy) = (stats.policy_loss, stats.value_loss, stats.entropy);
        Ok(stats)
    }

    /// reward.safetensors, for the jobs that learn a reward.
    pub(super) fn reward_file(&self) -> Result<Option<Vec<u8>>, TrainError> {
        Ok(self.reward.as_ref().map(|learner| learner.save()).transpose()?)
    }

    pub(super) fn reward_learner(&self) -> Option<&dyn RewardLearner> {
        self.reward.as_deref()
    }

    pub(super) fn save_state(&self, state: &mut State) {
        self.optimizer.save_state(state);
        if let Some(learner) = &self.reward {
            learner.save_state(state);
        }
    }

    pub(super) fn load_state(&mut self, state: &State) -> Result<(), TrainError> {
        self.optimizer.load_state(state)?;
        if let Some(learner) = self.reward.as_mut() {
            learner.load_state(state)?;
        }
        Ok(())
    }
}

/// Rolls the current policy out on the workers: one iteration's tasks.
fn collect(job: &mut JobCore, iteration: u64) -> Result<Collected, TrainError> {
    let rollout = &job.spec.rollout;
    let length = match rollout.episodes_per_env {
        Some(episodes) => TaskLength::Episodes(episodes),
        None => TaskLength::Steps(rollout.steps_per_env),
    };
    let tasks = job.training_tasks(iteration, length, rollout.continue_episodes);
    let results = job.run_tasks(tasks)?;
    job.stream_workers = results.iter().map(|r| Some(r.worker_id.clone())).collect();
    job.counters.trajectories_accepted += results.iter().map(|r| r.segments.len() as u64).sum::<u64>();
    let segments: Vec<Segment> = results.into_iter().flat_map(|r| r.segments).collect();
    let episodes_ended = segments.iter().filter(|s| s.terminated || s.truncated).count();
    let batch = Batch::from_segments(&segments, job.shape.obs_dim, &job.shape.action_space, job.ctx.device);
    job.counters.progress.env_steps += batch.len() as u64;
    job.counters.progress.iteration = iteration;
    Ok(Collected { batch, episodes_ended, policy_lag: None })
}
