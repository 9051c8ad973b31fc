//! The worker registry and the scheduler.
//!
//! Every connected worker has one bidirectional stream (RolloutService) and a
//! number of slots. Jobs put rollout tasks on one shared queue; each worker's
//! dispatcher takes a task whenever one of its slots is free, sends the
//! policy weights first if that worker has not got that version yet, and
//! keeps the task in flight until its TaskDone arrives. A worker that
//! disconnects has its in-flight tasks put back at the head of the queue, so
//! another worker runs them: workers hold nothing that matters.
//!
//! Every bound a worker could otherwise break holds here: a task in flight
//! past its deadline is taken back (CancelTask) and tried elsewhere; a task
//! that fails, times out, breaks the protocol, is refused or loses its
//! worker too often fails its job with the reason instead of going round
//! for ever; a job that stops (cancelled, failed, out of time) takes its
//! tasks back from the workers at once; and an answer that delivers less
//! than its task asked for is a violation.
//!
//! The parts, each in its file:
//! - [`queue`]: the shared queue, and its policies: retry (how many misses
//!   of each kind a task may have), deadlines, affinity (which worker takes
//!   which task).
//! - [`workers`]: the registry's entries, the hello checks, and why a
//!   worker refuses a task.
//! - [`dispatch`]: a job's run of tasks, and each worker's dispatcher.
//! - [`protocol`]: the state machine of a worker's messages.
//! - [`validate`]: pure checks of what a worker sends against its task.
//! - [`status`]: what the UI and the metrics read (load, what a job waits for).
//! - [`service`]: the gRPC RolloutService.
//! - [`actors`] and [`live`]: the two kinds of long-lived tasks.
//!
//! The hub's clock is tokio's (`tokio::time::Instant`), so that its
//! scheduling tests run on paused time.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use dashmap::DashMap;
use irl_proto::v1 as pb;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

mod actors;
mod dispatch;
pub(crate) mod live;
mod protocol;
mod queue;
mod service;
mod status;
#[cfg(test)]
mod tests;
mod validate;
mod workers;

pub(crate) use service::RolloutApi;
pub(crate) use validate::fuzz_one;

use dispatch::{Abandoned, Inflight};
use queue::TaskQueue;
use workers::WorkerInfo;

#[derive(Default)]
pub(crate) struct Hub {
    workers: DashMap<String, Arc<WorkerInfo>>,
    queue: TaskQueue,
    inflight: DashMap<u64, Inflight>,
    abandoned: DashMap<u64, Abandoned>,
    next_task_id: AtomicU64,
    next_worker_id: AtomicU64,
    /// Tasks handed to another worker after theirs went away, per job.
    reassigned: DashMap<String, u64>,
    /// The newest weights of each job that runs actors.
    latest: DashMap<String, Arc<pb::PolicyWeights>>,
    /// When each worker last sent a job a trajectory, by (job, worker).
    worked_for: DashMap<(String, String), Instant>,
    /// The newest policy each job sent out, for its live episodes.
    policies: DashMap<String, Arc<pb::PolicyWeights>>,
    /// What a job's workers last did wrong with its tasks (a violation, a
    /// failure, a refusal), until one of its tasks is done again: its
    /// status says so ([`Hub::waiting_for`]).
    troubles: DashMap<String, String>,
    /// Cancelled when the server shuts down: every session's stream to its
    /// worker ends, so workers let go (and reconnect to the next server)
    /// instead of holding the shutdown open.
    closing: CancellationToken,
}

impl Hub {
    pub(crate) fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    fn new_task_id(&self) -> u64 {
        self.next_task_id.fetch_add(1, Ordering::Relaxed) + 1
    }

    /// Ends every worker session (server shutdown).
    pub(crate) fn close_sessions(&self) {
        self.closing.cancel();
    }

    /// Forgets what the hub keeps of a job that ended: its newest policy
    /// and what its workers did.
    pub(crate) fn forget_job(&self, job_id: &str) {
        self.policies.remove(job_id);
        self.troubles.remove(job_id);
    }
}
