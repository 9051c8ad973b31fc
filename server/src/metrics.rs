//! The registry of the server's Prometheus metrics (`irl-server
//! --metrics-listen ADDR`, text format at `/metrics`). Counters and
//! histograms are updated where things happen (the hub, the training
//! loops); gauges of state (jobs by state, workers, queue depths,
//! checkpoint age) are set at scrape time by `services::prometheus`, which
//! reads the hub and the jobs: this module reads neither, so every layer
//! may count here.

use std::sync::LazyLock;

use prometheus::{Histogram, HistogramOpts, IntCounter, IntGauge, IntGaugeVec, Opts, Registry};

pub(crate) struct ServerMetrics {
    pub registry: Registry,
    pub jobs: IntGaugeVec,
    pub workers: IntGauge,
    pub worker_slots: IntGauge,
    pub tasks_queued: IntGauge,
    pub tasks_in_flight: IntGauge,
    pub tasks_done: IntCounter,
    pub tasks_reassigned: IntCounter,
    pub trajectories: IntCounter,
    pub weights_sent_bytes: IntCounter,
    pub actor_segments_dropped: IntCounter,
    pub replay_synced: IntCounter,
    pub env_steps: IntCounter,
    /// Seconds from a policy's publication to a trajectory of it arriving.
    pub policy_age: Histogram,
    /// Seconds from a task's queueing to its dispatch to a worker.
    pub queue_wait: Histogram,
    pub policy_lag_versions: Histogram,
    /// Seconds of one learner update (reward and policy) per iteration.
    pub update_seconds: Histogram,
    pub iterations: IntCounter,
    pub checkpoints: IntCounter,
    /// Seconds since the oldest running job's newest checkpoint.
    pub checkpoint_age: prometheus::Gauge,
}

fn counter(registry: &Registry, name: &str, help: &str) -> IntCounter {
    let c = IntCounter::new(name, help).expect("valid metric");
    registry.register(Box::new(c.clone())).expect("registered once");
    c
}

fn gauge(registry: &Registry, name: &str, help: &str) -> IntGauge {
    let g = IntGauge::new(name, help).expect("valid metric");
    registry.register(Box::new(g.clone())).expect("registered once");
    g
}

fn histogram(registry: &Registry, name: &str, help: &str, buckets: Vec<f64>) -> Histogram {
    let h = Histogram::with_opts(HistogramOpts::new(name, help).buckets(buckets)).expect("valid metric");
    registry.register(Box::new(h.clone())).expect("registered once");
    h
}

/// The process-wide metrics (one server per process; tests that embed
/// several share them, which only sums their counts).
pub(crate) static METRICS: LazyLock<ServerMetrics> = LazyLock::new(|| {
    let r = Registry::new();
    let jobs = IntGaugeVec::new(Opts::new("irl_jobs", "Jobs by state"), &["state"]).expect("valid metric");
    r.register(Box::new(jobs.clone())).expect("registered once");
    let checkpoint_age = prometheus::Gauge::new(
        "irl_checkpoint_age_seconds",
        "Seconds since the newest checkpoint of the running job that checkpointed longest ago (0: none running)",
    )
    .expect("valid metric");
    r.register(Box::new(checkpoint_age.clone())).expect("registered once");
    let seconds = prometheus::exponential_buckets(0.001, 2.0, 16).expect("valid buckets");
    ServerMetrics {
        workers: gauge(&r, "irl_workers_connected", "Rollout workers connected"),
        worker_slots: gauge(&r, "irl_worker_slots", "Task slots of the connected workers"),
        tasks_queued: gauge(&r, "irl_tasks_queued", "Rollout tasks waiting for a slot"),
        tasks_in_flight: gauge(&r, "irl_tasks_in_flight", "Rollout tasks running on workers"),
        tasks_done: counter(&r, "irl_tasks_done_total", "Rollout tasks completed"),
        tasks_reassigned: counter(&r, "irl_tasks_reassigned_total", "Tasks requeued because their worker went away"),
        trajectories: counter(&r, "irl_trajectories_total", "Trajectory segments accepted from workers"),
        weights_sent_bytes: counter(
            &r,
            "irl_weights_sent_bytes_total",
            "Bytes of policy weights sent to workers (each worker gets each version its tasks need once)",
        ),
        actor_segments_dropped: counter(
            &r,
            "irl_actor_segments_dropped_total",
            "Actor segments dropped because their job's stream was full (its learner fell behind)",
        ),
        replay_synced: counter(
            &r,
            "irl_replay_synced_transitions_total",
            "Off-policy transitions written to replay logs and fsynced by this server (durable from then on)",
        ),
        env_steps: counter(&r, "irl_env_steps_total", "Environment steps received from workers (training and evaluation)"),
        policy_age: histogram(
            &r,
            "irl_policy_age_seconds",
            "Seconds from a task's queueing (right after its policy version is published) to its completion: the age of the policy behind arriving trajectories",
            seconds.clone(),
        ),
        queue_wait: histogram(
            &r,
            "irl_task_queue_wait_seconds",
            "Seconds from a rollout task's queueing (or requeueing's first queueing) to its dispatch to a worker",
            prometheus::exponential_buckets(0.0001, 2.0, 20).expect("valid buckets"),
        ),
        policy_lag_versions: histogram(
            &r,
            "irl_policy_lag_versions",
            "Off-policy jobs: how many versions the policy behind an arriving actor segment was behind the learner's",
            vec![0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0],
        ),
        update_seconds: histogram(&r, "irl_learner_update_seconds", "Seconds of one learner update (reward and policy)", seconds),
        iterations: counter(&r, "irl_iterations_total", "Training iterations completed, over all jobs"),
        checkpoints: counter(&r, "irl_checkpoints_total", "Checkpoints written"),
        checkpoint_age,
        jobs,
        registry: r,
    }
});

/// Each running policy job's last checkpoint (or start), for
/// irl_checkpoint_age_seconds; the guard removes the job when it ends.
static CHECKPOINTED: LazyLock<dashmap::DashMap<String, std::time::Instant>> = LazyLock::new(Default::default);

pub(crate) struct CheckpointClock(String);

impl CheckpointClock {
    pub(crate) fn start(job_id: &str) -> Self {
        CHECKPOINTED.insert(job_id.to_string(), std::time::Instant::now());
        Self(job_id.to_string())
    }

    pub(crate) fn checkpointed(&self) {
        METRICS.checkpoints.inc();
        CHECKPOINTED.insert(self.0.clone(), std::time::Instant::now());
    }
}

impl Drop for CheckpointClock {
    fn drop(&mut self) {
        CHECKPOINTED.remove(&self.0);
    }
}

/// Seconds since the newest checkpoint of the running job that
/// checkpointed longest ago (0: none running), for irl_checkpoint_age_seconds.
pub(crate) fn oldest_checkpoint_age() -> f64 {
    CHECKPOINTED.iter().map(|e| e.value().elapsed().as_secs_f64()).fold(0.0, f64::max)
}
