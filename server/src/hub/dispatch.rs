//! A job's run of tasks (queued, then gathered in order as they come back),
//! and each worker's dispatcher, which feeds it one task per free slot.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;

use irl_core::Segment;
use irl_proto::v1 as pb;
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;
use tonic::Status;

use super::Hub;
use super::live::LiveLink;
use super::queue::Queued;
use super::validate::check_deliverable;
use super::workers::WorkerInfo;
use crate::tasks::{HubTask, RunError, TaskResult, TaskShape};

/// How a task ended, as its job's run hears it.
pub(super) enum Outcome {
    Done { index: usize, result: TaskResult },
    Failed { reason: String },
}

/// A worker's session, as the hub talks to it.
pub(super) type SessionSender = mpsc::Sender<Result<pb::ServerMessage, Status>>;

/// A task a worker holds.
pub(super) struct Inflight {
    pub(super) queued: Queued,
    pub(super) segments: Vec<Segment>,
    /// An actor's segments passed on so far (it keeps none).
    pub(super) streamed: u32,
    pub(super) held: Held,
}

/// Who holds an in-flight task, and until when.
pub(super) struct Held {
    pub(super) worker_id: String,
    pub(super) deadline: Instant,
    pub(super) session: SessionSender,
    pub(super) slot: OwnedSemaphorePermit,
}

/// A task taken back from the worker that ran it (its job stopped, or it
/// ran past its deadline). Until the worker answers it, the slot it holds
/// stays taken: a worker that never answers gets no more work on it.
pub(crate) struct Abandoned {
    pub(super) worker_id: String,
    pub(super) _slot: OwnedSemaphorePermit,
}

/// On the way out of [`Hub::run_tasks`], however it ends: the batch's
/// tasks still queued are dropped and those in flight taken back, so a
/// stopped job holds no worker's slot.
struct TakeBack<'a> {
    hub: &'a Hub,
    reply: mpsc::UnboundedSender<Outcome>,
}

impl Drop for TakeBack<'_> {
    fn drop(&mut self) {
        self.hub.take_back(&self.reply);
    }
}

impl Hub {
    /// Runs `tasks` on whatever workers are connected (waiting for some if
    /// none are) and returns their results in order. However it ends, no
    /// task of these stays with a worker.
    pub(crate) async fn run_tasks(
        &self,
        tasks: Vec<HubTask>,
        weights: Arc<pb::PolicyWeights>,
        shape: Arc<TaskShape>,
        cancel: &CancellationToken,
        deadline: Option<std::time::Instant>,
    ) -> Result<Vec<TaskResult>, RunError> {
        self.note_policy(&weights);
        self.run_queued(tasks, weights, shape, cancel, deadline.map(Instant::from_std), None).await
    }

    /// [`Hub::run_tasks`], each task sent its frames to `live` if given.
    pub(super) async fn run_queued(
        &self,
        tasks: Vec<HubTask>,
        weights: Arc<pb::PolicyWeights>,
        shape: Arc<TaskShape>,
        cancel: &CancellationToken,
        deadline: Option<Instant>,
        live: Option<LiveLink>,
    ) -> Result<Vec<TaskResult>, RunError> {
        check_deliverable(&weights)?;
        let (reply, mut outcomes) = mpsc::unbounded_channel();
        let n = tasks.len();
        let queued = tasks.into_iter().enumerate().map(|(index, HubTask { mut wire, timeout, prefer })| {
            wire.task_id = self.new_task_id();
            let queued = Queued::new(wire, index, (&weights, &shape), &reply, timeout);
            Queued { prefer, live: live.clone(), ..queued }
        });
        // Made before the queue's lock is taken (each parses its options).
        self.queue.push_all(queued.collect::<Vec<_>>());
        let _taken_back_on_exit = TakeBack { hub: self, reply };
        let past_deadline = async {
            match deadline {
                Some(at) => tokio::time::sleep_until(at).await,
                None => std::future::pending().await,
            }
        };
        tokio::pin!(past_deadline);
        let mut results: Vec<Option<TaskResult>> = (0..n).map(|_| None).collect();
        let mut remaining = n;
        while remaining > 0 {
            tokio::select! {
                _ = cancel.cancelled() => return Err(RunError::Cancelled),
                _ = &mut past_deadline => return Err(RunError::PastDeadline),
                outcome = outcomes.recv() => match outcome {
                    Some(Outcome::Done { index, result }) => {
                        if results[index].replace(result).is_none() {
                            remaining -= 1;
                        }
                    }
                    Some(Outcome::Failed { reason }) => return Err(RunError::TaskFailed(reason)),
                    None => unreachable!("TakeBack holds a reply sender"),
                }
            }
        }
        Ok(results.into_iter().map(|r| r.expect("all answered")).collect())
    }

    /// Feeds the queue to one worker: one task per free slot.
    pub(super) async fn dispatch(self: Arc<Self>, worker_id: String, worker: Arc<WorkerInfo>, slots: Arc<Semaphore>, out: SessionSender) {
        let mut sent_versions: HashMap<String, u64> = HashMap::new();
        let mut sent_models: HashSet<String> = HashSet::new();
        loop {
            let Ok(slot) = slots.clone().acquire_owned().await else { return };
            let queued = self.with_newest_weights(self.queue.pop(|q| self.takes(&worker_id, &worker, q)).await);
            // A worker that serves other spaces than the job's is never
            // sent the task: it refused it (and is asked again only after
            // a while, if no other worker takes it).
            if let Some(why) = worker.mismatch(&worker_id, &queued) {
                tracing::warn!(task_id = queued.task.task_id, worker_id, %why, "worker serves other spaces than the job's");
                self.refused(queued, &format!("worker {worker_id} refused it: {why}"));
                continue;
            }
            crate::metrics::METRICS.queue_wait.observe(queued.queued_at.elapsed().as_secs_f64());
            let job_id = queued.task.job_id.clone();
            let needs_weights = sent_versions.get(&job_id) != Some(&queued.weights.version);
            let weights = queued.weights.clone();
            let queued_model = queued.shape.env_model.clone();
            let task = queued.task.clone();
            let held = Held { worker_id: worker_id.clone(), deadline: Instant::now() + queued.timeout, session: out.clone(), slot };
            self.inflight.insert(task.task_id, Inflight { queued, segments: Vec::new(), streamed: 0, held });
            if let Some(model) = queued_model.filter(|_| !sent_models.contains(&job_id)) {
                let msg = pb::ServerMessage { msg: Some(pb::server_message::Msg::EnvModel((*model).clone())) };
                if out.send(Ok(msg)).await.is_err() {
                    return;
                }
                sent_models.insert(job_id.clone());
            }
            if needs_weights {
                // A worker's actors switch to any newer weights it gets
                // (an evaluation's): their trajectories may carry them.
                self.note_sent(&weights);
                crate::metrics::METRICS.weights_sent_bytes.inc_by(weights.safetensors.len() as u64);
                let msg = pb::ServerMessage { msg: Some(pb::server_message::Msg::Weights((*weights).clone())) };
                if out.send(Ok(msg)).await.is_err() {
                    return;
                }
                sent_versions.insert(job_id, weights.version);
            }
            if out.send(Ok(pb::ServerMessage { msg: Some(pb::server_message::Msg::Task(task)) })).await.is_err() {
                return;
            }
        }
    }
}

impl Hub {
    /// Drops the queued tasks answering to `reply` and takes back those in
    /// flight.
    pub(super) fn take_back(&self, reply: &mpsc::UnboundedSender<Outcome>) {
        self.queue.items().retain(|q| !q.reply.same_channel(reply));
        let ours: Vec<u64> = self.inflight.iter().filter(|e| e.queued.reply.same_channel(reply)).map(|e| *e.key()).collect();
        for id in ours {
            if let Some((_, inflight)) = self.inflight.remove(&id) {
                self.abandon(id, inflight.held);
            }
        }
    }

    /// Takes a task back from its worker: the worker is told to stop it,
    /// and its late messages about it are ignored.
    pub(super) fn abandon(&self, task_id: u64, held: Held) {
        let cancel = pb::ServerMessage { msg: Some(pb::server_message::Msg::Cancel(pb::CancelTask { task_id })) };
        // Known as taken back before the worker is told: a worker that
        // answers the Cancel at once (its TaskFailed can arrive before this
        // thread runs on) must find it here, or its answer would be a
        // violation that ends its session.
        let session = held.session.clone();
        self.abandoned.insert(task_id, Abandoned { worker_id: held.worker_id, _slot: held.slot });
        // A full or closed session: the worker is gone or will be dropped by
        // its heartbeat; either way the task is no longer its.
        let _ = session.try_send(Ok(cancel));
    }
}
