//! Actor tasks, for off-policy jobs: long-lived tasks that step their
//! environments until the job takes them back, their segments streamed to
//! the job as they arrive instead of gathered into one answer.
//!
//! An actor is queued, dispatched, retried and taken back like any task
//! (slots, routing, failures, lost workers); what differs:
//! - each trajectory goes to the job's stream at once (the task keeps no
//!   segments), and renews the task's deadline: an actor is late when it
//!   has sent nothing for its timeout, not when it runs long;
//! - it sends no TaskDone (one is a violation);
//! - [`Hub::publish`] sends a job's new weights to the workers running its
//!   actors, which switch to them between stretches; a requeued actor starts
//!   with the newest. Its trajectories carry the version that acted, from
//!   its task's up to the newest published.
//!
//! The stream is bounded: a segment arriving while the job's stream is full
//! (its learner stopped draining it) is dropped and counted
//! (irl_actor_segments_dropped_total), so no worker can grow the server's
//! memory past it.

use std::sync::Arc;
use std::sync::mpsc::{SyncSender, TrySendError};

use irl_proto::v1 as pb;
use tokio::sync::mpsc;
use tokio::time::Instant;
use tracing::warn;

use super::Hub;
use super::dispatch::{Inflight, Outcome};
use super::queue::Queued;
use super::validate::{Violation, check_deliverable, decode_trajectory};
use crate::metrics::METRICS;
use crate::tasks::{ActorFleet, ActorSegment, HubTask, RunError, TaskShape};

/// The hub's [`ActorFleet`].
pub(crate) struct Actors {
    hub: Arc<Hub>,
    job_id: String,
    reply: mpsc::UnboundedSender<Outcome>,
    outcomes: mpsc::UnboundedReceiver<Outcome>,
}

impl ActorFleet for Actors {
    fn failure(&mut self) -> Option<String> {
        match self.outcomes.try_recv() {
            Ok(Outcome::Failed { reason }) => Some(reason),
            _ => None,
        }
    }
}

impl Drop for Actors {
    fn drop(&mut self) {
        self.hub.take_back(&self.reply);
        self.hub.latest.remove(&self.job_id);
    }
}

impl Hub {
    /// Queues `tasks` as actors of `weights`' job, streaming their segments
    /// into `stream`.
    pub(crate) fn start_actors(
        self: &Arc<Self>,
        tasks: Vec<HubTask>,
        weights: Arc<pb::PolicyWeights>,
        shape: Arc<TaskShape>,
        stream: SyncSender<ActorSegment>,
    ) -> Result<Actors, RunError> {
        check_deliverable(&weights)?;
        self.latest.insert(weights.job_id.clone(), weights.clone());
        let (reply, outcomes) = mpsc::unbounded_channel();
        for (index, HubTask { mut wire, timeout, .. }) in tasks.into_iter().enumerate() {
            wire.task_id = self.new_task_id();
            wire.actor = true;
            let queued = Queued::new(wire, index, (&weights, &shape), &reply, timeout);
            self.queue.push_back(Queued { stream: Some(stream.clone()), ..queued });
        }
        Ok(Actors { hub: self.clone(), job_id: weights.job_id.clone(), reply, outcomes })
    }

    /// New weights for a job's actors (or the same again: waiting actors
    /// step on at every Weights message): those running get them now, those
    /// queued start with them.
    pub(crate) fn publish(&self, weights: Arc<pb::PolicyWeights>) {
        let job_id = weights.job_id.clone();
        self.latest.insert(job_id.clone(), weights.clone());
        let msg = pb::ServerMessage { msg: Some(pb::server_message::Msg::Weights((*weights).clone())) };
        let mut told = std::collections::HashSet::new();
        for entry in self.inflight.iter().filter(|e| e.queued.stream.is_some() && e.queued.task.job_id == job_id) {
            // One copy per worker; a full session is one whose worker is
            // behind, and gets the next version instead.
            if told.insert(entry.held.worker_id.clone()) && entry.held.session.try_send(Ok(msg.clone())).is_ok() {
                crate::metrics::METRICS.weights_sent_bytes.inc_by(weights.safetensors.len() as u64);
            }
        }
    }

    /// Weights sent to a worker for any task of a job that runs actors: the
    /// newest its actors may act with.
    pub(super) fn note_sent(&self, weights: &Arc<pb::PolicyWeights>) {
        if let Some(mut newest) = self.latest.get_mut(&weights.job_id)
            && newest.version < weights.version
        {
            *newest = weights.clone();
        }
    }

    /// An actor about to be dispatched starts with its job's newest weights.
    pub(super) fn with_newest_weights(&self, mut queued: Queued) -> Queued {
        if queued.stream.is_some()
            && let Some(newest) = self.latest.get(&queued.task.job_id).filter(|w| w.version > queued.weights.version)
        {
            queued.weights = newest.clone();
            queued.task.policy_version = newest.version;
        }
        queued
    }

    /// A trajectory of an actor: checked, then on to its job's stream.
    pub(super) fn on_actor_trajectory(&self, entry: &mut Inflight, t: pb::Trajectory) -> Result<(), Violation> {
        let newest = self.latest.get(&entry.queued.task.job_id).map_or(entry.queued.task.policy_version, |w| w.version);
        let version = t.policy_version;
        if version < entry.queued.task.policy_version || version > newest {
            let (task, first) = (t.task_id, entry.queued.task.policy_version);
            return Err(Violation(format!("task {task}: policy version {version}, outside the versions {first}..={newest} it was sent")));
        }
        let expected = entry.streamed;
        let segment = decode_trajectory(t, &entry.queued.task, &entry.queued.shape, expected, version)?;
        if segment.len() > entry.queued.task.steps_per_env as usize {
            return Err(Violation(format!(
                "task {}: a segment of {} steps, past its stretches of {}",
                entry.queued.task.task_id,
                segment.len(),
                entry.queued.task.steps_per_env
            )));
        }
        entry.streamed += 1;
        entry.held.deadline = Instant::now() + entry.queued.timeout;
        METRICS.trajectories.inc();
        METRICS.env_steps.inc_by(segment.len() as u64);
        let stream = entry.queued.stream.as_ref().expect("an actor has a stream");
        let streamed = ActorSegment { segment, policy_version: version, received_at: std::time::Instant::now() };
        match stream.try_send(streamed) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                METRICS.actor_segments_dropped.inc();
                warn!(task_id = entry.queued.task.task_id, "actor segment dropped: its job's stream is full (the learner fell behind)");
            }
            // The job ended; its actors are being taken back.
            Err(TrySendError::Disconnected(_)) => {}
        }
        Ok(())
    }
}
