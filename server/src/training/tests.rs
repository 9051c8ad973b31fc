//! The training loop against in-process rollouts: the same environments and
//! policy copies a worker runs (irl_core::rollout, TorchPolicy), without a
//! server or a network, and with faults to inject.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use irl_core::arch::PolicyArch;
use irl_core::nets::TorchPolicy;
use irl_core::rollout::{self, ActionSource, Budget, RandomPolicy};
use irl_spec::JobSpec;
use tokio_util::sync::CancellationToken;

use super::rollouts::{Acting, Published, Rollouts, TaskLength, TaskRequest};
use super::{JobContext, TrainError};
use crate::algo::AlgoError;
use crate::record::JobProgress;
use crate::tasks::{RunError, TaskResult};

/// What the fake does at one call (0-based) of `run`.
#[derive(Default)]
struct Faults {
    /// Cancel this token when the call of this number starts (a user's
    /// cancel, or a server shutdown, arriving while workers roll out).
    cancel_at_call: Option<(usize, CancellationToken)>,
    /// Fail the call of this number as a worker would (TaskFailed).
    fail_at_call: Option<usize>,
    /// Multiply every environment reward by this (1 if 0).
    reward_scale: f32,
}

/// One call of `run`: what was asked, with which policy weights.
struct Call {
    tasks: Vec<TaskRequest>,
    weights: Vec<u8>,
}

#[derive(Default)]
struct FakeRollouts {
    faults: Faults,
    calls: Mutex<Vec<Call>>,
}

impl FakeRollouts {
    fn with(faults: Faults) -> Self {
        Self { faults, calls: Mutex::default() }
    }

    fn run_task(&self, task: &TaskRequest, policy: &mut TorchPolicy) -> Vec<irl_core::Segment> {
        let mut envs: Vec<_> = (0..task.num_envs).map(|_| task.env.make("env", None).expect("the spec's env builds")).collect();
        let budget = match task.length {
            TaskLength::Steps(n) => Budget::StepsPerEnv(n),
            TaskLength::Episodes(n) => Budget::EpisodesPerEnv(n),
        };
        let mut random = RandomPolicy::new(envs[0].action_space().clone(), task.seed);
        let actor: &mut dyn ActionSource = match task.acting {
            Acting::Random => &mut random,
            acting => {
                policy.configure(task.seed, acting == Acting::Deterministic);
                policy
            }
        };
        let mut segments = Vec::new();
        rollout::run(&mut envs, task.seed, budget, actor, &mut |s| segments.push(s)).expect("rollouts run");
        let scale = if self.faults.reward_scale == 0.0 { 1.0 } else { self.faults.reward_scale };
        segments.iter_mut().for_each(|s| s.env_rewards.iter_mut().for_each(|r| *r *= scale));
        segments
    }

    /// The calls that were training rollouts (sampled actions).
    fn training_calls(&self) -> usize {
        self.calls.lock().unwrap().iter().filter(|c| c.tasks[0].acting == Acting::Sample).count()
    }
}

impl Rollouts for FakeRollouts {
    fn run(
        &self,
        tasks: Vec<TaskRequest>,
        policy: &Published,
        cancel: &CancellationToken,
        deadline: Option<std::time::Instant>,
    ) -> Result<Vec<TaskResult>, RunError> {
        let n = {
            let mut calls = self.calls.lock().unwrap();
            calls.push(Call { tasks: tasks.clone(), weights: policy.weights.safetensors.clone() });
            calls.len() - 1
        };
        if let Some((_, token)) = self.faults.cancel_at_call.as_ref().filter(|(at, _)| *at == n) {
            token.cancel();
        }
        if cancel.is_cancelled() {
            return Err(RunError::Cancelled);
        }
        if deadline.is_some_and(|at| std::time::Instant::now() >= at) {
            return Err(RunError::PastDeadline);
        }
        if self.faults.fail_at_call == Some(n) {
            return Err(RunError::TaskFailed("the simulator crashed".into()));
        }
        let arch: PolicyArch = serde_json::from_str(&policy.weights.arch_json).expect("arch JSON");
        let mut torch = TorchPolicy::from_weights(&arch, &policy.weights.safetensors, tch::Device::Cpu).expect("weights load");
        Ok(tasks.iter().map(|t| TaskResult { segments: self.run_task(t, &mut torch), worker_id: "in-process".into() }).collect())
    }

    fn reassigned(&self, _job_id: &str) -> u64 {
        0
    }
}

/// PPO on CartPole's true reward, small enough to take a second.
const RL: &str = r#"
algo = "rl"
seed = 4
[env]
id = "CartPole-v1"
[rollout]
num_envs = 4
steps_per_env = 128
envs_per_task = 2
[train]
max_iterations = 6
checkpoint_every = 2
[eval]
episodes = 4
every = 1
final_episodes = 4
random_episodes = 4
[ppo]
learning_rate = 0.001
epochs = 4
minibatch_size = 128
"#;

struct Job {
    dir: PathBuf,
    shutdown: CancellationToken,
    cancel: CancellationToken,
    progress: std::sync::Arc<Mutex<Vec<JobProgress>>>,
    /// Removes `dir` when dropped.
    owns_dir: bool,
}

impl Job {
    fn new(label: &str) -> Self {
        tch::set_num_threads(1);
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
        let dir = std::env::temp_dir().join(format!("irl-training-{label}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let shutdown = CancellationToken::new();
        Self { dir, cancel: shutdown.child_token(), shutdown, progress: Default::default(), owns_dir: true }
    }

    /// The same job directory under a new server (fresh tokens).
    fn restarted(&self) -> Self {
        let shutdown = CancellationToken::new();
        Self { dir: self.dir.clone(), cancel: shutdown.child_token(), shutdown, progress: Default::default(), owns_dir: false }
    }

    fn context(&self, spec: &str, resume: bool) -> JobContext {
        let progress = self.progress.clone();
        JobContext {
            id: "job-test".into(),
            spec: JobSpec::parse(spec).unwrap(),
            demos: None,
            env_model: None,
            max_wall: None,
            dir: self.dir.clone(),
            cancel: self.cancel.clone(),
            shutdown: self.shutdown.clone(),
            resume,
            report: Box::new(move |p| progress.lock().unwrap().push(*p)),
            interventions: None,
        }
    }

    fn run(&self, spec: &str, resume: bool, rollouts: &FakeRollouts) -> Result<(), TrainError> {
        super::run(&self.context(spec, resume), rollouts)
    }

    /// A column of metrics.csv, row by row.
    fn column(&self, name: &str) -> Vec<String> {
        read_column(&self.dir, name)
    }

    fn summary(&self) -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(self.dir.join("summary.json")).unwrap()).unwrap()
    }

    fn checkpoints(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(self.dir.join("checkpoints"))
            .map(|d| d.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect())
            .unwrap_or_default();
        names.sort();
        names
    }
}

impl Drop for Job {
    fn drop(&mut self) {
        if self.owns_dir {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// The largest difference between the tensors of two weight files, by name.
fn max_difference(a: &[u8], b: &[u8]) -> String {
    let (a, b) = (irl_core::safetensors_io::TensorFile::parse(a).unwrap(), irl_core::safetensors_io::TensorFile::parse(b).unwrap());
    a.names()
        .iter()
        .map(|name| {
            let (x, y) = (a.f32(name).unwrap().1, b.f32(name).unwrap().1);
            let d = x.iter().zip(&y).map(|(p, q)| (p - q).abs()).fold(0f32, f32::max);
            format!("{name}: {d}")
        })
        .collect::<Vec<_>>()
        .join(", ")
}

fn read_column(dir: &Path, name: &str) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let index = lines.next().unwrap().split(',').position(|c| c == name).unwrap_or_else(|| panic!("no column {name}"));
    lines.map(|l| l.split(',').nth(index).unwrap().to_string()).collect()
}

#[test]
fn trains_and_evaluates_at_the_configured_cadence() {
    let job = Job::new("cadence");
    let rollouts = FakeRollouts::default();
    job.run(&RL.replace("every = 1", "every = 2"), false, &rollouts).unwrap();
    assert_eq!(job.column("iteration"), ["1", "2", "3", "4", "5", "6"]);
    let evaluated: Vec<bool> = job.column("eval_return_mean").iter().map(|c| !c.is_empty()).collect();
    assert_eq!(evaluated, [false, true, false, true, false, true], "evaluations only where they happened");
    let steps: Vec<u64> = job.column("env_steps").iter().map(|c| c.parse().unwrap()).collect();
    assert_eq!(steps, [512, 1024, 1536, 2048, 2560, 3072]);
    // Calls: the random policy's score, 6 iterations, 3 evaluations, the final one.
    let calls = rollouts.calls.lock().unwrap().len();
    assert_eq!((calls, rollouts.training_calls()), (1 + 6 + 3 + 1, 6));
    let summary = job.summary();
    assert_eq!((summary["iterations"].as_u64(), summary["env_steps"].as_u64()), (Some(6), Some(3072)));
    assert!(summary["final_return_mean"].as_f64().unwrap() > summary["random_return"].as_f64().unwrap(), "{summary}");
    assert_eq!(job.checkpoints(), ["iter-000002.ckpt", "iter-000004.ckpt"], "every 2 iterations but the last");
    assert!(job.dir.join("policy.safetensors").is_file() && job.dir.join("value.safetensors").is_file());
}

#[test]
fn a_resumed_job_continues_exactly_where_the_interrupted_one_stopped() {
    // Undisturbed.
    let whole = Job::new("whole");
    whole.run(RL, false, &FakeRollouts::default()).unwrap();
    // The server shuts down while iteration 4's rollouts run (calls: random
    // score, then per iteration rollouts + evaluation: call 7 is iteration 4's).
    let cut = Job::new("cut");
    let shutdown = FakeRollouts::with(Faults { cancel_at_call: Some((7, cut.shutdown.clone())), ..Default::default() });
    assert!(matches!(cut.run(RL, false, &shutdown), Err(TrainError::Interrupted)));
    assert_eq!(cut.checkpoints(), ["iter-000002.ckpt", "iter-000003.ckpt"], "the last complete iteration is checkpointed");
    assert!(cut.dir.join("policy.safetensors").is_file(), "the policy so far is left beside the curves");
    // The next server resumes it from iteration 3.
    let resumed = cut.restarted();
    resumed.run(RL, true, &FakeRollouts::default()).unwrap();
    assert_eq!(resumed.summary()["resumed_from_iterations"], serde_json::json!([3]));
    for column in ["iteration", "env_steps", "eval_return_mean", "policy_loss", "value_loss"] {
        assert_eq!(resumed.column(column), whole.column(column), "{column}");
    }
    let weights = |j: &Job| std::fs::read(j.dir.join("policy.safetensors")).unwrap();
    assert!(
        weights(&resumed) == weights(&whole),
        "the same final policy, to the bit: {}",
        max_difference(&weights(&resumed), &weights(&whole))
    );
}

#[test]
fn a_cancel_during_rollouts_stops_the_job_without_a_checkpoint() {
    let job = Job::new("cancel");
    let rollouts = FakeRollouts::with(Faults { cancel_at_call: Some((5, job.cancel.clone())), ..Default::default() });
    assert!(matches!(job.run(&RL.replace("checkpoint_every = 2", "checkpoint_every = 0"), false, &rollouts), Err(TrainError::Cancelled)));
    assert_eq!(job.column("iteration"), ["1", "2"], "iteration 3's rollouts were cancelled");
    assert!(job.checkpoints().is_empty(), "a cancelled job leaves no checkpoint to resume");
    assert!(!job.dir.join("summary.json").exists());
    // ... but it leaves the policy it had, to export.
    assert!(job.dir.join("policy.safetensors").is_file() && job.dir.join("value.safetensors").is_file());
}

#[test]
fn keep_best_ends_with_the_best_evaluated_policy() {
    let job = Job::new("best");
    let rollouts = FakeRollouts::default();
    job.run(&RL.replace("[train]", "[train]\nkeep_best = true"), false, &rollouts).unwrap();
    let returns: Vec<f64> = job.column("eval_return_mean").iter().map(|c| c.parse().unwrap()).collect();
    let best = (0..returns.len()).fold(0, |b, i| if returns[i] > returns[b] { i } else { b });
    assert_eq!(job.summary()["kept_best_iteration"].as_u64(), Some(best as u64 + 1), "{returns:?}");
    // The final evaluation ran the weights of the best iteration's evaluation.
    let calls = rollouts.calls.lock().unwrap();
    let evaluations: Vec<&Call> = calls.iter().filter(|c| c.tasks[0].acting == Acting::Deterministic).collect();
    assert_eq!(evaluations.len(), 6 + 1);
    assert!(evaluations[6].weights == evaluations[best].weights, "final evaluation of iteration {}'s policy", best + 1);
    assert!(std::fs::read(job.dir.join("policy.safetensors")).is_ok_and(|b| !b.is_empty()));
}

#[test]
fn a_diverging_loss_fails_the_job_naming_it() {
    let job = Job::new("diverge");
    let rollouts = FakeRollouts::with(Faults { reward_scale: f32::MAX, ..Default::default() });
    match job.run(RL, false, &rollouts) {
        Err(TrainError::Algo(AlgoError::Diverged { what, .. })) => assert_eq!(what, "ppo loss"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_failed_task_and_the_time_limit_fail_the_job_saying_why() {
    let job = Job::new("task-failed");
    let rollouts = FakeRollouts::with(Faults { fail_at_call: Some(2), ..Default::default() });
    let e = job.run(RL, false, &rollouts).unwrap_err();
    assert_eq!(e.to_string(), "a worker could not run a task: the simulator crashed");
    let job = Job::new("wall");
    let mut ctx = job.context(RL, false);
    ctx.max_wall = Some(std::time::Duration::ZERO);
    let e = super::run(&ctx, &FakeRollouts::default()).unwrap_err();
    assert!(matches!(e, TrainError::WallTime { iteration: 1, seconds: 0 }), "{e}");
    assert!(e.to_string().contains("irl-server --max-job-seconds"), "{e}");
}
