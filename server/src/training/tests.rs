//! The training loop against in-process rollouts: the same environments and
//! policy copies a worker runs (irl_core::rollout, TorchPolicy), without a
//! server or a network, and with faults to inject.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use irl_core::arch::PolicyArch;
use irl_core::nets::TorchPolicy;
use irl_core::rollout::{self, ActionSource, Budget, RandomPolicy};
use irl_jobfile::JobSpec;
use irl_proto::v1 as pb;
use tokio_util::sync::CancellationToken;

use super::rollouts::{Acting, Published, Rollouts, TaskLength, TaskRequest};
use super::{JobContext, TrainError};
use crate::algo::AlgoError;
use crate::record::JobProgress;
use crate::tasks::{ActorFleet, ActorSegment, RunError, TaskResult};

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
    /// Cancel this token this long after the call of this number started
    /// (a shutdown arriving during the update that follows it).
    cancel_after_call: Option<(usize, Duration, CancellationToken)>,
    /// Cancel this token once the actors have streamed this many segments
    /// (a cancel, or a shutdown, arriving while an off-policy job learns).
    cancel_after_segments: Option<(usize, CancellationToken)>,
    /// The call of this number takes this long after its deadline check
    /// (rollouts that end past the job's time limit).
    slow_call: Option<(usize, Duration)>,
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
    /// The newest weights published to the actors, and who waits for them.
    published: Arc<(Mutex<Option<Arc<pb::PolicyWeights>>>, Condvar)>,
    /// Segments the actors streamed.
    streamed: Arc<AtomicUsize>,
    /// How many times actors were started.
    fleets: AtomicUsize,
}

/// One task's segments, its environments stepped by `policy` (or at random).
fn run_task(task: &TaskRequest, policy: &mut TorchPolicy, reward_scale: f32) -> Vec<irl_core::Segment> {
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
    let scale = if reward_scale == 0.0 { 1.0 } else { reward_scale };
    segments.iter_mut().for_each(|s| s.env_rewards.iter_mut().for_each(|r| *r *= scale));
    segments
}

fn torch_policy(weights: &pb::PolicyWeights) -> TorchPolicy {
    let arch: PolicyArch = serde_json::from_str(&weights.arch_json).expect("arch JSON");
    TorchPolicy::from_weights(&arch, &weights.safetensors, tch::Device::Cpu).expect("weights load")
}

/// An off-policy job's actors, in one thread: each round runs every task
/// once with the newest weights (seeded by the task and the round) and
/// streams its segments; actors that wait do so until the next publish.
struct FakeActors {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl ActorFleet for FakeActors {
    fn failure(&mut self) -> Option<String> {
        None
    }
}

impl Drop for FakeActors {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        self.thread.take().map(|t| t.join());
    }
}

/// What an actor thread needs from its [`FakeRollouts`].
struct ActorLoop {
    tasks: Vec<TaskRequest>,
    weights: Arc<pb::PolicyWeights>,
    stream: SyncSender<ActorSegment>,
    wait: bool,
    stop: Arc<AtomicBool>,
    published: Arc<(Mutex<Option<Arc<pb::PolicyWeights>>>, Condvar)>,
    streamed: Arc<AtomicUsize>,
    cancel_after: Option<(usize, CancellationToken)>,
    reward_scale: f32,
}

impl ActorLoop {
    fn run(mut self) {
        let mut policy = torch_policy(&self.weights);
        for round in 0u64.. {
            for task in &self.tasks {
                let task = TaskRequest { seed: task.seed.wrapping_add(round), ..task.clone() };
                for segment in run_task(&task, &mut policy, self.reward_scale) {
                    if self.stop.load(Ordering::SeqCst) {
                        return;
                    }
                    let sent = ActorSegment { segment, policy_version: self.weights.version, received_at: Instant::now() };
                    if let Err(TrySendError::Disconnected(_)) = self.stream.try_send(sent) {
                        return;
                    }
                    let streamed = self.streamed.fetch_add(1, Ordering::SeqCst) + 1;
                    if let Some((_, token)) = self.cancel_after.as_ref().filter(|(after, _)| streamed >= *after) {
                        token.cancel();
                    }
                }
            }
            if !self.newer_weights() {
                return;
            }
            policy = torch_policy(&self.weights);
        }
    }

    /// Takes the newest published weights (waiting for new ones if the
    /// actors wait); false once the fleet is stopped.
    fn newer_weights(&mut self) -> bool {
        let (lock, published) = &*self.published;
        let mut latest = lock.lock().unwrap();
        loop {
            if self.stop.load(Ordering::SeqCst) {
                return false;
            }
            match latest.as_ref() {
                Some(w) if w.version > self.weights.version => {
                    self.weights = w.clone();
                    return true;
                }
                _ if !self.wait => return true,
                _ => latest = published.wait_timeout(latest, Duration::from_millis(20)).unwrap().0,
            }
        }
    }
}

impl FakeRollouts {
    fn with(faults: Faults) -> Self {
        Self { faults, ..Default::default() }
    }

    fn run_task(&self, task: &TaskRequest, policy: &mut TorchPolicy) -> Vec<irl_core::Segment> {
        run_task(task, policy, self.faults.reward_scale)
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
            calls.push(Call { tasks: tasks.clone(), weights: policy.weights.safetensors.to_vec() });
            calls.len() - 1
        };
        if let Some((_, token)) = self.faults.cancel_at_call.as_ref().filter(|(at, _)| *at == n) {
            token.cancel();
        }
        if let Some((_, after, token)) = self.faults.cancel_after_call.clone().filter(|(at, _, _)| *at == n) {
            std::thread::spawn(move || {
                std::thread::sleep(after);
                token.cancel();
            });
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
        if let Some((_, slow)) = self.faults.slow_call.filter(|(at, _)| *at == n) {
            std::thread::sleep(slow);
        }
        let mut torch = torch_policy(&policy.weights);
        Ok(tasks.iter().map(|t| TaskResult { segments: self.run_task(t, &mut torch), worker_id: "in-process".into() }).collect())
    }

    fn reassigned(&self, _job_id: &str) -> u64 {
        0
    }

    fn start_actors(
        &self,
        tasks: Vec<TaskRequest>,
        policy: &Published,
        stream: SyncSender<ActorSegment>,
        wait: bool,
    ) -> Result<Box<dyn ActorFleet>, RunError> {
        self.fleets.fetch_add(1, Ordering::SeqCst);
        let stop = Arc::new(AtomicBool::new(false));
        let actors = ActorLoop {
            tasks,
            weights: policy.weights.clone(),
            stream,
            wait,
            stop: stop.clone(),
            published: self.published.clone(),
            streamed: self.streamed.clone(),
            cancel_after: self.faults.cancel_after_segments.clone(),
            reward_scale: self.faults.reward_scale,
        };
        Ok(Box::new(FakeActors { stop, thread: Some(std::thread::spawn(move || actors.run())) }))
    }

    fn publish(&self, weights: Arc<pb::PolicyWeights>) {
        let (lock, published) = &*self.published;
        *lock.lock().unwrap() = Some(weights);
        published.notify_all();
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
            demos: Default::default(),
            env_model: None,
            max_wall: None,
            dir: self.dir.clone(),
            cancel: self.cancel.clone(),
            shutdown: self.shutdown.clone(),
            resume,
            device: tch::Device::Cpu,
            report: Box::new(move |p| progress.lock().unwrap().push(*p)),
            interventions: None,
            baselines: None,
        }
    }

    fn run(&self, spec: &str, resume: bool, rollouts: &FakeRollouts) -> Result<(), TrainError> {
        super::run(&self.context(spec, resume), rollouts)
    }

    /// `run` of a fresh job on a server whose random-policy scores are kept in `cache`.
    fn run_cached(&self, spec: &str, cache: &std::path::Path, rollouts: &FakeRollouts) -> Result<(), TrainError> {
        let ctx = JobContext { baselines: Some(super::baselines::Baselines::new(cache.to_path_buf())), ..self.context(spec, false) };
        super::run(&ctx, rollouts)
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
fn the_random_policys_score_is_measured_once_per_env_episodes_and_seed() {
    let cache = Job::new("baselines");
    let one_iteration = RL.replace("max_iterations = 6", "max_iterations = 1");
    let random_calls = |rollouts: &FakeRollouts| {
        rollouts.calls.lock().unwrap().iter().filter(|c| c.tasks.iter().all(|t| t.acting == Acting::Random)).count()
    };
    let (first, measured) = (Job::new("baseline-first"), FakeRollouts::default());
    first.run_cached(&one_iteration, &cache.dir, &measured).unwrap();
    assert_eq!(random_calls(&measured), 1);
    let (second, kept) = (Job::new("baseline-second"), FakeRollouts::default());
    second.run_cached(&one_iteration, &cache.dir, &kept).unwrap();
    assert_eq!(random_calls(&kept), 0, "the second job of that env and seed measured it again");
    assert_eq!(first.summary()["random_return"], second.summary()["random_return"]);
    let (other, reseeded) = (Job::new("baseline-seed"), FakeRollouts::default());
    other.run_cached(&one_iteration.replace("seed = 4", "seed = 5"), &cache.dir, &reseeded).unwrap();
    assert_eq!(random_calls(&reseeded), 1, "another seed gets other episodes");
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
    // The limit passes while iteration 1's rollouts run (call 1; call 0 is
    // the random policy's score): its update stops, and the message names
    // iteration 1, the one cut short, as the progress (0 done) implies.
    let job = Job::new("wall-update");
    let mut ctx = job.context(RL, false);
    ctx.max_wall = Some(Duration::from_millis(300));
    let slow = FakeRollouts::with(Faults { slow_call: Some((1, Duration::from_millis(400))), ..Default::default() });
    let e = super::run(&ctx, &slow).unwrap_err();
    assert!(matches!(e, TrainError::WallTime { iteration: 1, .. }), "{e}");
    assert!(job.progress.lock().unwrap().iter().all(|p| p.iteration == 0), "no iteration was reported done");
}

/// Each metrics.csv row's phase seconds, and the wall time since the row before.
fn phases_and_wall(job: &Job) -> Vec<([f64; 6], f64)> {
    let number = |column: &str| -> Vec<f64> { job.column(column).iter().map(|c| c.parse().unwrap()).collect() };
    let names = [
        "collect_seconds",
        "reward_update_seconds",
        "policy_update_seconds",
        "evaluation_seconds",
        "checkpoint_seconds",
        "waiting_for_workers_seconds",
    ];
    let columns: Vec<Vec<f64>> = names.iter().map(|n| number(n)).collect();
    let wall = number("wall_seconds");
    (0..wall.len())
        .map(|i| {
            let phases = std::array::from_fn(|k| columns[k][i]);
            (phases, wall[i] - if i == 0 { 0.0 } else { wall[i - 1] })
        })
        .collect()
}

#[test]
fn each_row_says_where_its_iterations_time_went_and_no_more_than_it_took() {
    let job = Job::new("phases");
    job.run(&RL.replace("every = 1", "every = 2"), false, &FakeRollouts::default()).unwrap();
    let rows = phases_and_wall(&job);
    assert_eq!(rows.len(), 6);
    for (i, ([collect, reward, policy, evaluation, checkpoint, waiting], wall)) in rows.iter().copied().enumerate() {
        let iteration = i + 1;
        assert!(collect > 0.0 && policy > 0.0, "iteration {iteration}: {:?}", rows[i]);
        assert!(reward < policy, "RL learns no reward, it copies the env's: {reward}");
        assert_eq!(waiting, 0.0, "an on-policy job's rollouts are its collect");
        assert_eq!(evaluation > 0.0, iteration % 2 == 0, "evaluated every 2: iteration {iteration}");
        // Checkpoints after iterations 2 and 4 are counted in the next row.
        assert_eq!(checkpoint > 0.0, iteration == 3 || iteration == 5, "iteration {iteration}: {checkpoint}");
        let sum = collect + reward + policy + evaluation + checkpoint + waiting;
        assert!(sum <= wall + 1e-6, "iteration {iteration}: phases {sum} s of {wall} s");
    }
    // The progress report carries the last row's.
    let last = *job.progress.lock().unwrap().last().unwrap();
    assert_eq!(last.phases.collect.to_string(), job.column("collect_seconds")[5]);
    assert_eq!(last.to_wire().policy_update_seconds.to_string(), job.column("policy_update_seconds")[5]);
}

/// SAC on CartPole's true reward: actors stream 200 env steps an iteration.
const SAC: &str = r#"
algo = "rl"
optimizer = "sac"
seed = 2
[env]
id = "CartPole-v1"
[rollout]
num_envs = 2
envs_per_task = 1
steps_per_env = 100
[train]
max_iterations = 5
checkpoint_every = 1
checkpoints_kept = 10
[eval]
episodes = 2
every = 1
final_episodes = 2
random_episodes = 2
[sac]
learning_starts = 100
batch_size = 32
critic_hidden = [32]
updates_per_step = 0.5
[replay]
sync_seconds = 0.05
"#;

/// What a checkpoint of an off-policy job says of its replay and SAC.
fn replay_and_updates(job: &Job, iteration: u64) -> (u64, u64) {
    let state = crate::checkpoint::Checkpoints::new(&job.dir, 10).load_latest("job-test").unwrap().unwrap();
    assert_eq!(state.0, iteration, "the newest checkpoint");
    let position: crate::replay::wal::LogPosition = state.1.get("replay.position").unwrap();
    (position.transitions, state.1.get("sac.updates").unwrap())
}

#[test]
fn an_off_policy_job_resumes_mid_job_with_its_replay_and_its_updates() {
    // The server shuts down during iteration 3's evaluation (calls: the
    // random score, then one evaluation an iteration).
    let cut = Job::new("off-cut");
    let shutdown = FakeRollouts::with(Faults { cancel_at_call: Some((3, cut.shutdown.clone())), ..Default::default() });
    assert!(matches!(cut.run(SAC, false, &shutdown), Err(TrainError::Interrupted)));
    assert_eq!(cut.column("iteration"), ["1", "2", "3"]);
    let (transitions, updates) = replay_and_updates(&cut, 3);
    assert!(transitions >= 600 && updates > 0, "{transitions} transitions, {updates} updates");
    // A sound record of another job's width at the log's end: the next
    // server cuts it off as a torn tail instead of panicking on it.
    append_foreign_record(&cut.dir.join("replay"));
    let resumed = cut.restarted();
    let rollouts = FakeRollouts::default();
    resumed.run(SAC, true, &rollouts).unwrap();
    let summary = resumed.summary();
    assert_eq!(summary["resumed_from_iterations"], serde_json::json!([3]));
    assert_eq!(summary["replay_recovered_transitions"].as_u64(), Some(transitions), "every synced transition, none foreign");
    assert_eq!(resumed.column("iteration"), ["1", "2", "3", "4", "5"]);
    let steps: Vec<u64> = resumed.column("env_steps").iter().map(|c| c.parse().unwrap()).collect();
    assert!(steps[3] >= transitions + 200 && steps[4] >= steps[3] + 200, "the replay's count goes on: {steps:?} from {transitions}");
    // Iteration 4's checkpoint: SAC's update count went on from iteration 3's.
    let (after, updates_after) = replay_and_updates(&resumed, 4);
    assert!(after >= transitions + 200, "{after}");
    assert!(updates_after > updates && updates_after <= updates + (after - transitions) / 2 + 1, "{updates} -> {updates_after}");
    assert_eq!(rollouts.fleets.load(Ordering::SeqCst), 1, "the resumed job started its actors once");
}

/// A CRC-valid replay record whose observations are one wider than the job's.
fn append_foreign_record(replay_dir: &Path) {
    let newest = std::fs::read_dir(replay_dir).unwrap().flatten().map(|e| e.path()).max().unwrap();
    let (obs_dim, len) = (5usize, 2usize);
    let segment = crate::replay::ReplaySegment {
        seq: 1 << 40,
        obs_dim: obs_dim as u32,
        action_dim: 1,
        observations: vec![0.0; obs_dim * len],
        final_observation: vec![0.0; obs_dim],
        actions: vec![0.0; len],
        env_rewards: vec![1.0; len],
        ..Default::default()
    };
    let payload = segment.encode(&crate::replay::ObsLayout::floats(obs_dim));
    let mut record = (payload.len() as u32).to_le_bytes().to_vec();
    record.extend_from_slice(&crc32c::crc32c(&payload).to_le_bytes());
    record.extend_from_slice(&payload);
    use std::io::Write;
    std::fs::OpenOptions::new().append(true).open(newest).unwrap().write_all(&record).unwrap();
}

#[test]
fn a_cancel_while_an_off_policy_job_learns_stops_it_and_its_actors() {
    let job = Job::new("off-cancel");
    let rollouts = FakeRollouts::with(Faults { cancel_after_segments: Some((20, job.cancel.clone())), ..Default::default() });
    let started = Instant::now();
    assert!(matches!(job.run(SAC, false, &rollouts), Err(TrainError::Cancelled)));
    let rows = job.column("iteration").len();
    assert!(rows < 5, "it stopped before its end: {rows} rows in {:?}", started.elapsed());
    assert!(job.checkpoints().len() <= rows, "no checkpoint after the cancel");
    assert!(!job.dir.join("summary.json").exists());
    // Its actors were taken back: nothing streams any more.
    let streamed = rollouts.streamed.load(Ordering::SeqCst);
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(rollouts.streamed.load(Ordering::SeqCst), streamed);
}

#[test]
fn an_off_policy_job_that_keeps_its_best_ends_with_the_best_evaluated_policy() {
    let job = Job::new("off-best");
    let rollouts = FakeRollouts::default();
    job.run(&SAC.replace("[train]", "[train]\nkeep_best = true"), false, &rollouts).unwrap();
    let returns: Vec<f64> = job.column("eval_return_mean").iter().map(|c| c.parse().unwrap()).collect();
    let best = (0..returns.len()).fold(0, |b, i| if returns[i] > returns[b] { i } else { b });
    assert_eq!(job.summary()["kept_best_iteration"].as_u64(), Some(best as u64 + 1), "{returns:?}");
    let calls = rollouts.calls.lock().unwrap();
    let evaluations: Vec<&Call> = calls.iter().filter(|c| c.tasks[0].acting == Acting::Deterministic).collect();
    assert_eq!(evaluations.len(), 5 + 1);
    assert!(evaluations[5].weights == evaluations[best].weights, "final evaluation of iteration {}'s policy", best + 1);
    // The learner's time: taking in data, updating, and waiting for the actors.
    for ([collect, reward, policy, evaluation, checkpoint, waiting], wall) in phases_and_wall(&job) {
        assert!(collect > 0.0 && policy > 0.0 && evaluation > 0.0 && reward == 0.0, "{collect} {policy} {evaluation}");
        assert!(collect + policy + evaluation + checkpoint + waiting <= wall + 1e-6);
    }
}

/// The policy's weights in the newest checkpoint, and its iteration.
fn checkpointed_policy(dir: &Path) -> (u64, Vec<(String, Vec<f32>)>) {
    let (iteration, state) = crate::checkpoint::Checkpoints::new(dir, 10).load_latest("job-test").unwrap().unwrap();
    (iteration, state.tensors_under("policy."))
}

#[test]
fn a_shutdown_stops_a_long_update_and_checkpoints_the_last_whole_iteration() {
    // Two iterations, checkpointed; the server shuts down in iteration 3's rollouts.
    let job = Job::new("shutdown-update");
    let spec = RL.replace("checkpoint_every = 2", "checkpoint_every = 1");
    let shutdown = FakeRollouts::with(Faults { cancel_at_call: Some((5, job.shutdown.clone())), ..Default::default() });
    assert!(matches!(job.run(&spec, false, &shutdown), Err(TrainError::Interrupted)));
    let (iteration, policy) = checkpointed_policy(&job.dir);
    assert_eq!(iteration, 2);
    // The next server resumes it with an update of ~1M gradient steps
    // (minutes), and shuts down half a second into it (call 0: iteration
    // 3's rollouts).
    let long = spec.replace("epochs = 4\nminibatch_size = 128", "epochs = 1950\nminibatch_size = 1");
    let resumed = job.restarted();
    let rollouts = FakeRollouts::with(Faults {
        cancel_after_call: Some((0, Duration::from_millis(500), resumed.shutdown.clone())),
        ..Default::default()
    });
    let started = Instant::now();
    let outcome = resumed.run(&long, true, &rollouts);
    let took = started.elapsed();
    assert!(matches!(outcome, Err(TrainError::Interrupted)), "resumable, not cancelled: {outcome:?}");
    assert!(took < Duration::from_secs(30), "the update stopped at the shutdown: {took:?}");
    // The checkpoint it wrote is iteration 2's, whole: not half an update.
    let (after, weights) = checkpointed_policy(&resumed.dir);
    assert_eq!(after, 2);
    assert!(weights == policy, "the policy of the last whole iteration");
    assert_eq!(resumed.column("iteration"), ["1", "2"]);
    // A third server finishes it.
    let last = resumed.restarted();
    last.run(&spec, true, &FakeRollouts::default()).unwrap();
    assert_eq!(last.summary()["resumed_from_iterations"], serde_json::json!([2, 2]));
}
