//! The protocol's state machine on the server's side: each message a worker
//! sends, checked against the tasks it holds. A message that breaks the
//! protocol is a [`Violation`]: the worker's session ends with it.

use std::sync::atomic::Ordering;

use irl_core::Segment;
use irl_proto::v1 as pb;
use tokio::time::Instant;
use tracing::warn;

use super::Hub;
use super::dispatch::{Inflight, Outcome};
use super::queue::Miss;
use super::validate::{Violation, check_done, check_segment_budget, decode_trajectory};
use crate::metrics::METRICS;
use crate::tasks::TaskResult;

impl Hub {
    /// Handles one message from a worker. An error is a protocol violation:
    /// the worker is disconnected with that reason.
    pub(super) fn on_worker_message(&self, worker_id: &str, msg: pb::WorkerMessage) -> Result<(), Violation> {
        use pb::worker_message::Msg;
        match msg.msg {
            None => Err(Violation("empty message".into())),
            Some(Msg::Hello(_)) => Err(Violation("hello sent twice".into())),
            Some(Msg::Trajectory(t)) if self.was_taken_from(worker_id, t.task_id) => Ok(()),
            Some(Msg::Frame(f)) if self.was_taken_from(worker_id, f.task_id) => Ok(()),
            Some(Msg::Frame(frame)) => {
                let task_id = frame.task_id;
                self.on_live_frame(worker_id, frame).inspect_err(|v| self.blame(worker_id, task_id, v))
            }
            Some(Msg::Done(pb::TaskDone { task_id, .. }) | Msg::Failed(pb::TaskFailed { task_id, .. }))
                if self.abandoned.remove_if(&task_id, |_, a| a.worker_id == worker_id).is_some() =>
            {
                Ok(())
            }
            Some(Msg::Trajectory(t)) => {
                let task_id = t.task_id;
                self.on_trajectory(worker_id, t).inspect_err(|v| self.blame(worker_id, task_id, v))
            }
            Some(Msg::Done(done)) => self.on_done(worker_id, done),
            Some(Msg::Failed(failed)) => self.on_failed(worker_id, failed),
        }
    }

    /// A violation about a task this worker holds (a NaN, a wrong length)
    /// counts as a failed try of that task: a worker that keeps sending
    /// such, reconnecting each time, fails the job on the third try with
    /// what it did, instead of holding it for ever.
    fn blame(&self, worker_id: &str, task_id: u64, Violation(reason): &Violation) {
        if let Ok(inflight) = self.take_inflight(worker_id, task_id, "violation") {
            self.retry(inflight.queued, Miss::Failed, worker_id, &format!("worker {worker_id} was disconnected: {reason}"));
        }
    }

    /// A trajectory of a task this worker runs: checked, then kept with the
    /// task (or streamed on, for an actor).
    fn on_trajectory(&self, worker_id: &str, t: pb::Trajectory) -> Result<(), Violation> {
        let mut entry = self.inflight.get_mut(&t.task_id).ok_or_else(|| Violation(format!("trajectory for unknown task {}", t.task_id)))?;
        if entry.held.worker_id != worker_id {
            return Err(Violation(format!("trajectory for task {} of another worker", t.task_id)));
        }
        self.worked_for.insert((entry.queued.task.job_id.clone(), worker_id.to_string()), Instant::now());
        if entry.queued.stream.is_some() {
            return self.on_actor_trajectory(&mut entry, t);
        }
        let task = &entry.queued.task;
        let expected = entry.segments.len() as u32;
        check_segment_budget(task, expected)?;
        let segment = decode_trajectory(t, task, &entry.queued.shape, expected, task.policy_version)?;
        if task.episodes_per_env == 0 {
            let steps: usize = entry.segments.iter().map(Segment::len).sum::<usize>() + segment.len();
            let budget = task.num_envs as usize * task.steps_per_env as usize;
            if steps > budget {
                return Err(Violation(format!("task {}: {steps} env steps sent, the task asked for {budget}", task.task_id)));
            }
        }
        entry.segments.push(segment);
        Ok(())
    }

    /// A TaskDone: checked against what arrived, then the task's result
    /// goes to its job.
    fn on_done(&self, worker_id: &str, done: pb::TaskDone) -> Result<(), Violation> {
        let inflight = self.take_inflight(worker_id, done.task_id, "done")?;
        if inflight.queued.stream.is_some() {
            let reason = format!("task {}: an actor task sends no TaskDone", done.task_id);
            self.retry(inflight.queued, Miss::Failed, worker_id, &format!("worker {worker_id} was disconnected: {reason}"));
            return Err(Violation(reason));
        }
        // A refused answer ends the session; its task goes to
        // another worker (a try that failed).
        if let Err(Violation(reason)) = check_done(&done, &inflight.queued.task, &inflight.segments) {
            self.retry(inflight.queued, Miss::Failed, worker_id, &format!("worker {worker_id} was disconnected: {reason}"));
            return Err(Violation(reason));
        }
        self.accept(worker_id, inflight);
        Ok(())
    }

    /// A task done as asked: counted, and its result sent to its job.
    fn accept(&self, worker_id: &str, inflight: Inflight) {
        let steps: u64 = inflight.segments.iter().map(|s| s.len() as u64).sum();
        // Its workers do their job again: what went wrong before is over.
        self.troubles.remove(&inflight.queued.task.job_id);
        METRICS.tasks_done.inc();
        if let Some(worker) = self.workers.get(worker_id) {
            worker.tasks_done.fetch_add(1, Ordering::Relaxed);
        }
        METRICS.trajectories.inc_by(inflight.segments.len() as u64);
        METRICS.env_steps.inc_by(steps);
        METRICS.policy_age.observe(inflight.queued.queued_at.elapsed().as_secs_f64());
        let result = TaskResult { segments: inflight.segments, worker_id: worker_id.to_string() };
        let _ = inflight.queued.reply.send(Outcome::Done { index: inflight.queued.index, result });
    }

    /// A worker's TaskFailed: the task goes back on the queue, counted as
    /// the kind of failure says.
    fn on_failed(&self, worker_id: &str, failed: pb::TaskFailed) -> Result<(), Violation> {
        let inflight = self.take_inflight(worker_id, failed.task_id, "failure")?;
        let reason = format!("worker {worker_id}: {}", failed.reason);
        match failed.kind() {
            pb::FailureKind::Unsupported => {
                warn!(task_id = failed.task_id, worker_id, reason = %failed.reason, "worker cannot run this environment");
                if let Some(worker) = self.workers.get(worker_id) {
                    worker.note_cannot(&inflight.queued, &failed.reason);
                }
                self.refused(inflight.queued, &format!("worker {worker_id} cannot run it: {}", failed.reason));
            }
            // A worker that stops a task it was not told to stop is going
            // away (its own shutdown).
            pb::FailureKind::Stopped => self.retry(inflight.queued, Miss::Lost, worker_id, &reason),
            pb::FailureKind::Unspecified => {
                warn!(task_id = failed.task_id, worker_id, reason = %failed.reason, "task failed on worker");
                self.retry(inflight.queued, Miss::Failed, worker_id, &reason);
            }
        }
        Ok(())
    }

    /// Whether `task_id` was taken back from this worker (its late
    /// trajectories are dropped, not a violation).
    fn was_taken_from(&self, worker_id: &str, task_id: u64) -> bool {
        self.abandoned.get(&task_id).is_some_and(|a| a.worker_id == worker_id)
    }

    /// Removes task `task_id` from the in-flight table if this worker runs it.
    fn take_inflight(&self, worker_id: &str, task_id: u64, what: &str) -> Result<Inflight, Violation> {
        self.inflight
            .remove_if(&task_id, |_, inflight| inflight.held.worker_id == worker_id)
            .map(|(_, inflight)| inflight)
            .ok_or_else(|| Violation(format!("{what} for task {task_id} that is not in flight on this worker")))
    }
}
