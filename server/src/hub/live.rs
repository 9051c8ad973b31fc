//! Live tasks (`RolloutTask.live`): one episode of a job's policy that a
//! person watches and may fly (JobService.Pilot). The hub routes, retries
//! and takes them back like any episode task; besides, it passes each
//! LiveFrame on to the session that asked for the task, renews the task's
//! deadline with it, and sends that session's controls to the worker.

use std::sync::Arc;

use irl_proto::v1 as pb;
use tokio::sync::mpsc;
use tokio::sync::mpsc::error::TrySendError;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

use super::Hub;
use super::validate::Violation;
use crate::tasks::{HubTask, RunError, TaskResult, TaskShape};

/// Where a live task's frames go, and the Pilot session it belongs to.
#[derive(Clone, Debug)]
pub(crate) struct LiveLink {
    pub(crate) session: u64,
    pub(crate) frames: mpsc::Sender<pb::LiveFrame>,
}

impl Hub {
    /// Runs one live task to its end: its frames go to `link` as they come;
    /// its result is the episode's segment.
    pub(crate) async fn run_live(
        &self,
        task: HubTask,
        weights: Arc<pb::PolicyWeights>,
        shape: Arc<TaskShape>,
        link: LiveLink,
        cancel: &CancellationToken,
    ) -> Result<TaskResult, RunError> {
        let mut results = self.run_queued(vec![task], weights, shape, cancel, None, Some(link)).await?;
        Ok(results.remove(0))
    }

    /// The newest policy a job has sent out (its live episodes fly it).
    pub(crate) fn newest_policy(&self, job_id: &str) -> Option<Arc<pb::PolicyWeights>> {
        self.policies.get(job_id).map(|w| w.clone())
    }

    /// Keeps `weights` as its job's newest if they are.
    pub(super) fn note_policy(&self, weights: &Arc<pb::PolicyWeights>) {
        let mut entry = self.policies.entry(weights.job_id.clone()).or_insert_with(|| weights.clone());
        if weights.version > entry.version {
            *entry = weights.clone();
        }
    }

    /// Sends a Pilot session's controls to the worker running its live
    /// task; false if none runs one now (between two episodes, say).
    pub(crate) fn control(&self, session: u64, take: bool, action: &[f32]) -> bool {
        let held = self.inflight.iter().find(|t| t.queued.live.as_ref().is_some_and(|l| l.session == session));
        let Some(task) = held else { return false };
        let control = pb::LiveControl { task_id: task.queued.task.task_id, take, action: action.to_vec() };
        let message = pb::ServerMessage { msg: Some(pb::server_message::Msg::Control(control)) };
        task.held.session.try_send(Ok(message)).is_ok()
    }

    /// A frame of a live task this worker runs: passed on to its session.
    pub(super) fn on_live_frame(&self, worker_id: &str, frame: pb::LiveFrame) -> Result<(), Violation> {
        let mut entry =
            self.inflight.get_mut(&frame.task_id).ok_or_else(|| Violation(format!("frame for unknown task {}", frame.task_id)))?;
        if entry.held.worker_id != worker_id {
            return Err(Violation(format!("frame for task {} of another worker", frame.task_id)));
        }
        let Some(link) = entry.queued.live.clone() else {
            return Err(Violation(format!("task {}: a frame, but it is not a live task", frame.task_id)));
        };
        let (obs_dim, act_dim) = (entry.queued.shape.obs_dim, entry.queued.shape.action_space.flat_dim());
        if frame.observation.len() != obs_dim || frame.action.len() != act_dim {
            return Err(Violation(format!(
                "task {}: a frame of {} observation and {} action numbers, the job has {obs_dim} and {act_dim}",
                frame.task_id,
                frame.observation.len(),
                frame.action.len()
            )));
        }
        entry.held.deadline = Instant::now() + entry.queued.timeout;
        match link.frames.try_send(frame) {
            Ok(()) | Err(TrySendError::Closed(_)) => Ok(()),
            // The session reads every frame; one that fell this far behind
            // misses some (they are a view, and the episode itself comes
            // with the task's result).
            Err(TrySendError::Full(_)) => Ok(()),
        }
    }
}
