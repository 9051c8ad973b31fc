//! `irl-load`: many fake rollout workers in one process, for the hub's
//! scale test (`bench/load.py`, docs/BENCHMARKS.md "The hub's scale").
//!
//! Each fake worker holds one RolloutService session, as `irl-worker` does,
//! and answers every task with trajectories of the shape the task asks for
//! (CartPole-v1's by default: 4 numbers an observation, 2 actions), made
//! from a fixed pattern instead of a simulator: what is measured is the
//! server's cost of dispatching tasks and taking in their segments, not an
//! environment's. `--step-micros` makes each env step cost that long (a
//! sleep, not CPU), to stand for a simulator.
//!
//! It is bounded: loopback servers only, at most 2,000 workers of at most
//! 64 slots, at most an hour. At the end it prints one JSON line: sessions
//! that connected, tasks answered, trajectories and their bytes, env steps,
//! and the sessions that ended in an error (with the first error).

use std::collections::HashSet;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Parser;
use irl_proto::v1 as pb;
use irl_proto::v1::rollout_service_client::RolloutServiceClient;
use pb::server_message::Msg as ServerMsg;
use pb::worker_message::Msg as WorkerMsg;
use prost::Message;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

const MAX_WORKERS: usize = 2000;
const MAX_SLOTS: u32 = 64;
const MAX_SECONDS: u64 = 3600;

/// Fake rollout workers against a loopback irl-server: they answer every
/// task at once with trajectories of its shape, and report what they sent.
#[derive(Parser, Debug, Clone)]
#[command(version)]
struct Args {
    /// The server (loopback only).
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    server: String,
    /// Fake workers (sessions), at most 2,000.
    #[arg(long, default_value_t = 10)]
    workers: usize,
    /// Slots of each worker, at most 64.
    #[arg(long, default_value_t = 4)]
    slots: u32,
    /// How long the workers stay connected, at most 3,600.
    #[arg(long, default_value_t = 30)]
    seconds: u64,
    /// The workers connect evenly over this many seconds.
    #[arg(long, default_value_t = 2.0)]
    ramp_seconds: f64,
    /// The environment id the workers serve.
    #[arg(long, default_value = "CartPole-v1")]
    env: String,
    /// Numbers in one observation of that environment.
    #[arg(long, default_value_t = 4)]
    obs_dim: usize,
    /// Its discrete actions (0: a continuous action of --act-dim numbers).
    #[arg(long, default_value_t = 2)]
    actions: u32,
    /// A continuous action's numbers (with --actions 0).
    #[arg(long, default_value_t = 1)]
    act_dim: usize,
    /// Steps of every episode of an episodes task.
    #[arg(long, default_value_t = 20)]
    episode_steps: u32,
    /// Wall-clock cost of one env step, in microseconds (a sleep).
    #[arg(long, default_value_t = 0)]
    step_micros: u64,
}

impl Args {
    fn check(&self) -> anyhow::Result<()> {
        let uri: tonic::transport::Uri = self.server.parse().with_context(|| format!("--server {}", self.server))?;
        let host = uri.host().unwrap_or_default();
        let loopback = host == "localhost" || host.trim_matches(['[', ']']).parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback());
        if !loopback {
            bail!("--server {}: loopback servers only (127.0.0.1, localhost, [::1])", self.server);
        }
        if self.workers == 0 || self.workers > MAX_WORKERS {
            bail!("--workers: must be in 1..={MAX_WORKERS}, got {}", self.workers);
        }
        if self.slots == 0 || self.slots > MAX_SLOTS {
            bail!("--slots: must be in 1..={MAX_SLOTS}, got {}", self.slots);
        }
        if self.seconds == 0 || self.seconds > MAX_SECONDS {
            bail!("--seconds: must be in 1..={MAX_SECONDS}, got {}", self.seconds);
        }
        if self.episode_steps == 0 || self.obs_dim == 0 || (self.actions == 0 && self.act_dim == 0) {
            bail!("--episode-steps, --obs-dim and --act-dim must be positive");
        }
        Ok(())
    }
}

/// What every worker sent, summed.
#[derive(Default)]
struct Stats {
    connected: AtomicU64,
    tasks: AtomicU64,
    trajectories: AtomicU64,
    trajectory_bytes: AtomicU64,
    env_steps: AtomicU64,
    cancelled: AtomicU64,
    errors: AtomicU64,
    first_error: Mutex<Option<String>>,
}

impl Stats {
    fn error(&self, e: &anyhow::Error) {
        self.errors.fetch_add(1, Ordering::Relaxed);
        self.first_error.lock().unwrap_or_else(PoisonError::into_inner).get_or_insert_with(|| format!("{e:#}"));
    }

    fn report(&self, args: &Args, seconds: f64) -> serde_json::Value {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        serde_json::json!({
            "workers": args.workers,
            "slots": args.slots,
            "seconds": seconds,
            "connected": get(&self.connected),
            "tasks": get(&self.tasks),
            "trajectories": get(&self.trajectories),
            "trajectory_bytes": get(&self.trajectory_bytes),
            "env_steps": get(&self.env_steps),
            "cancelled": get(&self.cancelled),
            "errors": get(&self.errors),
            "first_error": self.first_error.lock().unwrap_or_else(PoisonError::into_inner).clone(),
        })
    }
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    args.check()?;
    let (args, stats, stop) = (Arc::new(args), Arc::new(Stats::default()), CancellationToken::new());
    let started = Instant::now();
    let gap = Duration::from_secs_f64(args.ramp_seconds.max(0.0) / args.workers as f64);
    let mut sessions = Vec::with_capacity(args.workers);
    for i in 0..args.workers {
        let (args, stats, stop) = (args.clone(), stats.clone(), stop.clone());
        sessions.push(tokio::spawn(async move {
            if let Err(e) = fake_worker(i, &args, &stats, &stop).await {
                stats.error(&e);
            }
        }));
        tokio::time::sleep(gap).await;
    }
    tokio::time::sleep_until((started + Duration::from_secs(args.seconds)).into()).await;
    stop.cancel();
    for s in sessions {
        let _ = s.await;
    }
    println!("{}", stats.report(&args, started.elapsed().as_secs_f64()));
    Ok(())
}

fn hello(i: usize, args: &Args) -> pb::WorkerMessage {
    let hello = pb::WorkerHello {
        name: format!("load-{i}"),
        slots: args.slots,
        env_ids: vec![args.env.clone()],
        version: env!("CARGO_PKG_VERSION").into(),
        ..Default::default()
    };
    pb::WorkerMessage { msg: Some(WorkerMsg::Hello(hello)) }
}

/// Tasks this worker holds and has not answered yet.
type Running = Arc<Mutex<HashSet<u64>>>;

fn holds(running: &Running, task_id: u64) -> bool {
    running.lock().unwrap_or_else(PoisonError::into_inner).contains(&task_id)
}

fn let_go(running: &Running, task_id: u64) -> bool {
    running.lock().unwrap_or_else(PoisonError::into_inner).remove(&task_id)
}

/// One fake worker's session, until `stop` or the server ends it.
async fn fake_worker(i: usize, args: &Arc<Args>, stats: &Arc<Stats>, stop: &CancellationToken) -> anyhow::Result<()> {
    let channel = tonic::transport::Endpoint::from_shared(args.server.clone())?
        .tcp_nodelay(true)
        .connect_timeout(Duration::from_secs(10))
        .connect()
        .await
        .with_context(|| format!("worker {i}: connecting to {}", args.server))?;
    let mut client = RolloutServiceClient::new(channel)
        .max_decoding_message_size(irl_proto::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(irl_proto::MAX_MESSAGE_BYTES);
    let (out, out_rx) = mpsc::channel::<pb::WorkerMessage>(1024);
    out.send(hello(i, args)).await?;
    let mut inbound = client.session(tokio_stream::wrappers::ReceiverStream::new(out_rx)).await?.into_inner();
    stats.connected.fetch_add(1, Ordering::Relaxed);
    let running = Running::default();
    loop {
        let message = tokio::select! {
            _ = stop.cancelled() => return Ok(()),
            m = inbound.message() => m.with_context(|| format!("worker {i}: the session"))?,
        };
        match message.and_then(|m| m.msg) {
            None => return Ok(()),
            Some(ServerMsg::Task(task)) => {
                running.lock().unwrap_or_else(PoisonError::into_inner).insert(task.task_id);
                tokio::spawn(answer(task, out.clone(), running.clone(), args.clone(), stats.clone()));
            }
            Some(ServerMsg::Cancel(c)) if let_go(&running, c.task_id) => {
                stats.cancelled.fetch_add(1, Ordering::Relaxed);
                let failed = pb::TaskFailed { task_id: c.task_id, reason: "stopped".into(), kind: pb::FailureKind::Stopped.into() };
                let _ = out.send(pb::WorkerMessage { msg: Some(WorkerMsg::Failed(failed)) }).await;
            }
            Some(_) => {}
        }
    }
}

/// Sends a task's segments and its TaskDone, unless it is taken back first.
async fn answer(task: pb::RolloutTask, out: mpsc::Sender<pb::WorkerMessage>, running: Running, args: Arc<Args>, stats: Arc<Stats>) {
    let segments = segments_of(&task, &args);
    let steps: u64 = segments.iter().map(|s| s.length as u64).sum();
    if args.step_micros > 0 {
        tokio::time::sleep(Duration::from_micros(args.step_micros.saturating_mul(steps))).await;
    }
    let count = segments.len() as u32;
    for trajectory in segments {
        if !holds(&running, task.task_id) {
            return;
        }
        stats.trajectories.fetch_add(1, Ordering::Relaxed);
        stats.trajectory_bytes.fetch_add(trajectory.encoded_len() as u64, Ordering::Relaxed);
        if out.send(pb::WorkerMessage { msg: Some(WorkerMsg::Trajectory(trajectory)) }).await.is_err() {
            return;
        }
    }
    if !let_go(&running, task.task_id) {
        return;
    }
    stats.tasks.fetch_add(1, Ordering::Relaxed);
    stats.env_steps.fetch_add(steps, Ordering::Relaxed);
    let done = pb::TaskDone { task_id: task.task_id, segments: count, env_steps: steps };
    let _ = out.send(pb::WorkerMessage { msg: Some(WorkerMsg::Done(done)) }).await;
}

/// The trajectories a task asks for: every env's steps as one segment cut
/// by the task, or its episodes, each ended by its terminal state.
fn segments_of(task: &pb::RolloutTask, args: &Args) -> Vec<pb::Trajectory> {
    let (per_env, length, terminated) = match task.episodes_per_env {
        0 => (1, task.steps_per_env, false),
        episodes => (episodes, args.episode_steps, true),
    };
    let mut segments = Vec::with_capacity((task.num_envs * per_env) as usize);
    for env_index in 0..task.num_envs {
        for k in 0..per_env {
            let segment_index = segments.len() as u32;
            let mut t = trajectory(task, args, length);
            t.env_index = env_index;
            t.segment_index = segment_index;
            t.terminated = terminated;
            t.starts_episode = terminated || k == 0;
            segments.push(t);
        }
    }
    segments
}

/// A segment of `length` steps of a fixed pattern, within CartPole's
/// bounds (and any box's that holds [-0.05, 0.05]).
fn trajectory(task: &pb::RolloutTask, args: &Args, length: u32) -> pb::Trajectory {
    let n = length as usize;
    let pattern = |count: usize| (0..count).map(|j| ((j % 11) as f32 - 5.0) * 0.01).collect::<Vec<f32>>();
    let (discrete_actions, continuous_actions, log_prob) = if args.actions > 0 {
        ((0..n).map(|j| (j as u32 % args.actions) as i64).collect(), vec![], -(args.actions as f32).ln())
    } else {
        (vec![], pattern(n * args.act_dim), -0.9 * args.act_dim as f32)
    };
    pb::Trajectory {
        task_id: task.task_id,
        policy_version: task.policy_version,
        length,
        observations: pattern(n * args.obs_dim),
        continuous_actions,
        discrete_actions,
        log_probs: vec![log_prob; n],
        env_rewards: vec![1.0; n],
        final_observation: pattern(args.obs_dim),
        ..Default::default()
    }
}
