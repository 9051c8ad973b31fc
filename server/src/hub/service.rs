//! The gRPC face of the hub: RolloutService.Session, one bidirectional
//! stream per worker. The hello registers the worker; its dispatcher feeds
//! it tasks; each of its messages goes through the protocol's state
//! machine; when the stream ends, its tasks go back on the queue.

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::Ordering;

use futures::Stream;
use irl_core::packing::Codec;
use irl_proto::v1 as pb;
use tokio::sync::{Semaphore, mpsc};
use tonic::{Request, Response, Status, Streaming};
use tracing::{info, warn};

use super::Hub;
use super::queue::Miss;
use super::validate::Violation;
use super::workers::WorkerInfo;
use crate::tasks::unix_ms;

/// The gRPC face of the hub.
pub(crate) struct RolloutApi {
    pub hub: Arc<Hub>,
}

type ServerStream = Pin<Box<dyn Stream<Item = Result<pb::ServerMessage, Status>> + Send>>;

#[tonic::async_trait]
impl pb::rollout_service_server::RolloutService for RolloutApi {
    type SessionStream = ServerStream;

    async fn session(&self, request: Request<Streaming<pb::WorkerMessage>>) -> Result<Response<Self::SessionStream>, Status> {
        let mut inbound = request.into_inner();
        let hello = match inbound.message().await? {
            Some(pb::WorkerMessage { msg: Some(pb::worker_message::Msg::Hello(h)) }) => h,
            _ => return Err(Status::invalid_argument("hello: the first message on the stream must be a WorkerHello")),
        };
        let info = Arc::new(WorkerInfo::from_hello(&hello)?);
        let hub = self.hub.clone();
        let worker_id = format!("w{}", hub.next_worker_id.fetch_add(1, Ordering::Relaxed) + 1);
        hub.workers.insert(worker_id.clone(), info.clone());
        info!(worker_id, name = %hello.name, slots = hello.slots, version = %hello.version, serves = %info.serves.join(","), connected = hub.workers.len(), "worker connected");

        let (out, rx) = mpsc::channel::<Result<pb::ServerMessage, Status>>(64);
        // Packed camera frames are compressed if the worker can.
        let compression = if hello.compressions.iter().any(|c| c == Codec::Zstd.name()) { Codec::Zstd } else { Codec::None };
        let welcome = pb::Welcome { worker_id: worker_id.clone(), compression: compression.name().into() };
        let welcome = pb::ServerMessage { msg: Some(pb::server_message::Msg::Welcome(welcome)) };
        let _ = out.send(Ok(welcome)).await;
        let slots = Arc::new(Semaphore::new(hello.slots as usize));
        let dispatcher = tokio::spawn(hub.clone().dispatch(worker_id.clone(), info.clone(), slots.clone(), out.clone()));

        tokio::spawn(async move {
            let reason = loop {
                match inbound.message().await {
                    Ok(Some(msg)) => {
                        info.last_seen_unix_ms.store(unix_ms(), Ordering::Relaxed);
                        if let Err(Violation(reason)) = hub.on_worker_message(&worker_id, msg) {
                            warn!(worker_id, %reason, "disconnecting worker: protocol violation");
                            let _ = out.send(Err(Status::invalid_argument(reason.clone()))).await;
                            break reason;
                        }
                    }
                    Ok(None) => break "stream closed".to_string(),
                    Err(status) => break format!("stream error: {}", status.message()),
                }
            };
            dispatcher.abort();
            let _ = dispatcher.await;
            slots.close();
            hub.disconnected(&worker_id, &reason);
        });
        let stream =
            futures::StreamExt::take_until(tokio_stream::wrappers::ReceiverStream::new(rx), self.hub.closing.clone().cancelled_owned());
        Ok(Response::new(Box::pin(stream)))
    }
}

impl Hub {
    /// A worker's session ended (`reason`): it leaves the registry, and its
    /// tasks go back on the queue.
    pub(super) fn disconnected(&self, worker_id: &str, reason: &str) {
        let tasks_done = self.workers.remove(worker_id).map(|(_, w)| w.tasks_done.load(Ordering::Relaxed)).unwrap_or(0);
        self.requeue_tasks_of(worker_id, reason);
        // A task held back from the worker it failed on, for this one,
        // may now go back to it.
        self.queue.changed.notify_waiters();
        info!(worker_id, %reason, tasks_done, connected = self.workers.len(), "worker disconnected");
    }

    /// Puts a disconnected worker's in-flight tasks back on the queue, and
    /// forgets the tasks it had been told to stop.
    pub(super) fn requeue_tasks_of(&self, worker_id: &str, why: &str) {
        self.abandoned.retain(|_, a| a.worker_id != worker_id);
        let ids: Vec<u64> = self.inflight.iter().filter(|e| e.held.worker_id == worker_id).map(|e| *e.key()).collect();
        for id in ids {
            if let Some((_, inflight)) = self.inflight.remove(&id) {
                info!(task_id = id, worker_id, "requeueing task of a disconnected worker");
                self.retry(inflight.queued, Miss::Lost, worker_id, &format!("worker {worker_id}: {why}"));
            }
        }
    }
}
