//! The training loop's [`Rollouts`] on the worker hub: the one place the
//! two side-by-side layers meet, in the jobs layer that builds both (the
//! training loop knows only the trait, the hub only the task vocabulary).

use std::sync::Arc;
use std::time::Instant;

use irl_proto::v1 as pb;
use tokio_util::sync::CancellationToken;

use crate::hub::Hub;
use crate::tasks::{ActorFleet, ActorSegment, HubTask, RunError, TaskResult};
use crate::training::rollouts::{Published, Rollouts, TaskRequest};

/// The service's rollouts: the worker hub, from the job's own thread.
pub(crate) struct HubRollouts {
    pub(crate) hub: Arc<Hub>,
    pub(crate) runtime: tokio::runtime::Handle,
}

/// The task as the hub queues it: on the wire, with its deadline and its
/// preferred worker (a continuing stream's).
fn to_hub(task: &TaskRequest, weights: &pb::PolicyWeights) -> HubTask {
    HubTask {
        wire: task.to_wire(&weights.job_id, weights.version),
        timeout: task.timeout,
        prefer: task.continues.as_ref().and_then(|c| c.worker.clone()),
    }
}

impl Rollouts for HubRollouts {
    fn run(
        &self,
        tasks: Vec<TaskRequest>,
        policy: &Published,
        cancel: &CancellationToken,
        deadline: Option<Instant>,
    ) -> Result<Vec<TaskResult>, RunError> {
        let wire = tasks.iter().map(|t| to_hub(t, &policy.weights)).collect();
        self.runtime.block_on(self.hub.run_tasks(wire, policy.weights.clone(), policy.shape.clone(), cancel, deadline))
    }

    fn reassigned(&self, job_id: &str) -> u64 {
        self.hub.reassigned(job_id)
    }

    fn start_actors(
        &self,
        tasks: Vec<TaskRequest>,
        policy: &Published,
        stream: std::sync::mpsc::SyncSender<ActorSegment>,
        wait: bool,
    ) -> Result<Box<dyn ActorFleet>, RunError> {
        let wire = tasks
            .iter()
            .map(|t| {
                let task = to_hub(t, &policy.weights);
                HubTask { wire: pb::RolloutTask { actor_waits: wait, ..task.wire }, ..task }
            })
            .collect();
        Ok(Box::new(self.hub.start_actors(wire, policy.weights.clone(), policy.shape.clone(), stream)?))
    }

    fn publish(&self, weights: Arc<pb::PolicyWeights>) {
        self.hub.publish(weights);
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use irl_jobfile::EnvSpec;

    use super::*;
    use crate::training::rollouts::{Acting, Continuation, TaskLength};

    #[test]
    fn a_continuing_task_prefers_its_streams_worker() {
        let env = EnvSpec { id: "CartPole-v1".into(), ..Default::default() };
        let task = |continues| TaskRequest {
            env: env.clone(),
            seed: 1,
            num_envs: 4,
            length: TaskLength::Steps(256),
            acting: Acting::Sample,
            timeout: Duration::from_secs(1),
            continues,
        };
        let weights = pb::PolicyWeights { job_id: "job-000001".into(), version: 3, ..Default::default() };
        let continuing = to_hub(&task(Some(Continuation { stream: 2, worker: Some("w1".into()) })), &weights);
        assert_eq!((continuing.wire.env_stream, continuing.prefer.as_deref()), (2, Some("w1")));
        assert_eq!(continuing.timeout, Duration::from_secs(1));
        let fresh = to_hub(&task(None), &weights);
        assert_eq!((fresh.wire.env_stream, fresh.prefer), (0, None));
    }
}
