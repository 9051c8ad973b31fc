//! How a training job gets experience: it asks for rollout tasks, each a
//! number of environments stepped with one published policy, and gets their
//! segments back in order. The worker hub answers in the service; an
//! in-process fake answers in the unit tests of the training loop.

use std::sync::Arc;
use std::time::{Duration, Instant};

use irl_core::Env;
use irl_jobfile::EnvSpec;
use irl_proto::v1 as pb;
use tokio_util::sync::CancellationToken;

use crate::tasks::{ActorFleet, ActorSegment, RunError, TaskResult, TaskShape};

/// How long a task runs each of its environments.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum TaskLength {
    /// This many steps per environment; an episode cut at the end is sent
    /// as a segment with neither flag set.
    Steps(u32),
    /// This many whole episodes per environment.
    Episodes(u32),
}

/// How the task's actions are chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Acting {
    /// Sampled from the policy (training rollouts).
    Sample,
    /// The policy's most likely action (evaluations).
    Deterministic,
    /// Uniformly at random, ignoring the policy (the baseline score).
    Random,
}

/// One rollout task a job asks for.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct TaskRequest {
    pub(crate) env: EnvSpec,
    /// Environment i is reset with seed + i; the policy's sampling is seeded with it too.
    pub(crate) seed: u64,
    pub(crate) num_envs: u32,
    pub(crate) length: TaskLength,
    pub(crate) acting: Acting,
    /// How long a worker may hold it ([`EnvClock::timeout`]).
    pub(crate) timeout: Duration,
    /// Worker affinity (`rollout.continue_episodes`): the task's environment
    /// stream, and the worker that ran its last task.
    pub(crate) continues: Option<Continuation>,
}

/// An on-policy task that continues its stream's episodes where the worker
/// that holds them left them (`RolloutTask.env_stream`).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Continuation {
    /// 1, 2, ...: the task's index in the iteration, plus one.
    pub(crate) stream: u64,
    pub(crate) worker: Option<String>,
}

/// What an environment's clock asks of a task's wall time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct EnvClock {
    /// Wall time per step of a real-time environment (none: as fast as the
    /// CPU goes).
    pub(crate) pace: Option<Duration>,
    /// Steps an episode takes at most.
    pub(crate) episode_steps: u32,
}

impl EnvClock {
    pub(crate) fn of(env: &dyn Env) -> Self {
        Self { pace: env.real_time_step(), episode_steps: env.max_episode_steps().unwrap_or(u32::MAX) }
    }

    /// `slack` beyond twice the wall time a task of `length` needs on this
    /// clock (its environments step together, so one environment's steps).
    pub(crate) fn timeout(&self, slack: Duration, length: TaskLength) -> Duration {
        let steps = match length {
            TaskLength::Steps(n) => n as u64,
            TaskLength::Episodes(n) => n as u64 * self.episode_steps as u64,
        };
        let needed = self.pace.map(|p| p.as_secs_f64() * steps as f64).unwrap_or(0.0);
        slack + Duration::try_from_secs_f64(2.0 * needed).unwrap_or(Duration::MAX / 4)
    }
}

impl TaskRequest {
    /// The task as the protocol carries it (the hub gives it its id).
    pub(crate) fn to_wire(&self, job_id: &str, policy_version: u64) -> pb::RolloutTask {
        let (steps_per_env, episodes_per_env) = match self.length {
            TaskLength::Steps(n) => (n, 0),
            TaskLength::Episodes(n) => (0, n),
        };
        pb::RolloutTask {
            task_id: 0,
            job_id: job_id.to_string(),
            policy_version,
            env_id: self.env.served_id().to_string(),
            env_options_json: serde_json::Value::Object(self.env.options.clone()).to_string(),
            seed: self.seed,
            num_envs: self.num_envs,
            steps_per_env,
            episodes_per_env,
            deterministic: self.acting == Acting::Deterministic,
            random_policy: self.acting == Acting::Random,
            actor: false,
            actor_waits: false,
            env_stream: self.continues.as_ref().map_or(0, |c| c.stream),
            live: false,
            live_step_seconds: 0.0,
        }
    }
}

/// A published policy: its weights (with the job and the version) and what
/// every trajectory of its tasks must look like.
#[derive(Clone)]
pub(crate) struct Published {
    pub(crate) weights: Arc<pb::PolicyWeights>,
    pub(crate) shape: Arc<TaskShape>,
}

/// Runs rollout tasks for a training job.
pub(crate) trait Rollouts: Sync {
    /// Runs `tasks` with `policy` and returns their results in the order
    /// asked; `RunError::Cancelled` once `cancel` fires, `PastDeadline` at
    /// `deadline`.
    fn run(
        &self,
        tasks: Vec<TaskRequest>,
        policy: &Published,
        cancel: &CancellationToken,
        deadline: Option<Instant>,
    ) -> Result<Vec<TaskResult>, RunError>;

    /// Tasks of `job_id` handed to another worker after theirs went away.
    fn reassigned(&self, job_id: &str) -> u64;

    /// Starts `tasks` as actors of `policy` (off-policy jobs), their
    /// segments streamed into `stream`; dropping the fleet stops them.
    /// `wait`: they wait for the learner after each stretch
    /// (`RolloutTask.actor_waits`).
    fn start_actors(
        &self,
        _tasks: Vec<TaskRequest>,
        _policy: &Published,
        _stream: std::sync::mpsc::SyncSender<ActorSegment>,
        _wait: bool,
    ) -> Result<Box<dyn ActorFleet>, RunError> {
        Err(RunError::TaskFailed("these rollouts run no actor tasks".into()))
    }

    /// New weights for the job's running actors.
    fn publish(&self, _weights: Arc<pb::PolicyWeights>) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_carry_their_length_and_acting_on_the_wire() {
        let options = serde_json::from_str(r#"{"max_episode_steps": 50}"#).unwrap();
        let env = EnvSpec { id: "CartPole-v1".into(), options, ..Default::default() };
        let timeout = Duration::from_secs(1);
        let eval = TaskRequest {
            env: env.clone(),
            seed: 9,
            num_envs: 4,
            length: TaskLength::Episodes(1),
            acting: Acting::Deterministic,
            timeout,
            continues: None,
        };
        let wire = eval.to_wire("job-000001", 3);
        assert_eq!((wire.steps_per_env, wire.episodes_per_env, wire.deterministic, wire.random_policy), (0, 1, true, false));
        assert_eq!((wire.policy_version, wire.seed, wire.env_options_json.as_str()), (3, 9, r#"{"max_episode_steps":50}"#));
        let continues = Some(Continuation { stream: 2, worker: Some("w1".into()) });
        let train = TaskRequest { env, seed: 1, num_envs: 4, length: TaskLength::Steps(256), acting: Acting::Random, timeout, continues };
        let wire = train.to_wire("job-000001", 3);
        assert_eq!((wire.steps_per_env, wire.episodes_per_env, wire.deterministic, wire.random_policy), (256, 0, false, true));
        assert_eq!(wire.env_stream, 2, "a continuing task names its stream");
    }

    #[test]
    fn a_real_time_task_may_take_twice_its_clock_plus_the_slack() {
        let slack = Duration::from_secs(10);
        let clock = EnvClock { pace: Some(Duration::from_millis(100)), episode_steps: 300 };
        // 256 steps of 0.1 s: 25.6 s, twice that plus 10 s.
        assert_eq!(clock.timeout(slack, TaskLength::Steps(256)).as_millis(), 61_200);
        // Two episodes of up to 300 steps: 60 s, twice that plus 10 s.
        assert_eq!(clock.timeout(slack, TaskLength::Episodes(2)).as_secs(), 130);
        let simulator = EnvClock { pace: None, episode_steps: 500 };
        assert_eq!(simulator.timeout(slack, TaskLength::Episodes(1000)), slack);
    }
}
