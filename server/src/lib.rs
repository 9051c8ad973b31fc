//! irl-server: the learner. It owns the networks and the job state; rollout
//! workers connect to it and run the tasks it hands out.
//!
//! Its public surface is what its binary and the embedded mode of `irl run`
//! need: [`serve`], [`serve_with_options`] and their options (and, hidden,
//! the entry points of the fuzz targets). Inside, in layers from the bottom
//! up (no module imports one above it; `tests/layering.rs` checks it):
//!
//! 1. The vocabulary: `tasks` (what a job asks of the workers and what comes
//!    back), `record` (a job's record and progress), `checkpoint` (a job's
//!    state between iterations, on disk), `store` (the durable job store:
//!    SQLite, content-addressed uploads), `replay` (the off-policy replay
//!    buffer and its log), `metrics` (the Prometheus registry),
//!    `interventions` (what people flew of a job), `tensorboard` (event
//!    files), `export` and `figures` (a job's artifacts and plots, read back).
//! 2. `algo`: the algorithms, and `optim` the Adam they share.
//! 3. Side by side: `hub` (the worker registry, the scheduler and
//!    RolloutService) and `training` (one job's training, a struct of named
//!    phases, which asks for rollouts through `training::rollouts::Rollouts`).
//! 4. `jobs`: the job manager.
//! 5. The faces: `services` (JobService, the Prometheus page), `pilot`
//!    (JobService.Pilot sessions), `console` (the web console), `auth`
//!    (tokens by role), `listener` (bounded connections), and this file.

#![warn(missing_docs)]

mod algo;
mod auth;
mod checkpoint;
mod console;
mod export;
mod figures;
mod hub;
mod interventions;
mod jobs;
mod listener;
mod metrics;
mod optim;
mod pilot;
mod record;
mod replay;
mod services;
mod store;
mod tasks;
mod tensorboard;
mod training;

/// Entry points of the fuzz targets (`tests/fuzz`); not an API.
#[doc(hidden)]
pub mod fuzz {
    /// Any bytes as a task and a worker's trajectory for it, through the
    /// hub's validators: refused or accepted, never a panic.
    pub fn hub_messages(data: &[u8]) {
        crate::hub::fuzz_one(data)
    }

    /// Any bytes as a checkpoint: refused or read, never a panic; one
    /// read writes back to the same bytes.
    pub fn checkpoint(data: &[u8]) {
        if let Ok(state) = crate::checkpoint::State::from_bytes(data) {
            let again = crate::checkpoint::State::from_bytes(&state.to_bytes()).expect("a read checkpoint writes and reads again");
            assert_eq!(again.to_bytes(), state.to_bytes());
        }
    }
}

use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;

use irl_proto::MAX_MESSAGE_BYTES;
use irl_proto::v1::job_service_server::JobServiceServer;
use irl_proto::v1::rollout_service_server::RolloutServiceServer;
use tokio::net::TcpListener;

pub use auth::{TokenError, Tokens};
use hub::Hub;
use jobs::JobManager;
pub use jobs::Limits;

/// The names the health service reports on ("" is the whole server).
const HEALTH_SERVICES: [&str; 3] = ["", "irl.v1.JobService", "irl.v1.RolloutService"];

/// How long a shutdown waits for running jobs to write their checkpoints.
const SHUTDOWN_GRACE: std::time::Duration = std::time::Duration::from_secs(20);

/// What `irl-server`'s flags set: who may call, and what it refuses.
#[derive(Clone, Debug, Default)]
pub struct ServerOptions {
    /// Who may call: the client and worker tokens (default: none, an open
    /// server).
    pub tokens: Tokens,
    /// What the server refuses to take on; its `max_message_bytes` is
    /// ignored, replaced by `max_message_bytes` below (or its default).
    pub limits: Limits,
    /// Heartbeat interval (a silent peer is dropped after twice this);
    /// None: 10 s.
    pub heartbeat: Option<std::time::Duration>,
    /// Largest gRPC message accepted; None: irl_proto::MAX_MESSAGE_BYTES.
    pub max_message_bytes: Option<usize>,
    /// TLS; None: plaintext (loopback).
    pub tls: Option<ServerTls>,
    /// Resume the data directory's interrupted jobs on start (irl-server
    /// does; the embedded server of `irl run` marks them failed instead).
    pub resume_jobs: bool,
    /// Where to serve Prometheus metrics (`GET /metrics`); None: nowhere.
    pub metrics_listen: Option<std::net::SocketAddr>,
    /// Where to serve the web console; None: nowhere.
    pub http_listen: Option<std::net::SocketAddr>,
    /// Where a job that does not say (`[learner] device`) trains; checked
    /// by `irl-server` before it listens.
    pub device: irl_core::device::DeviceChoice,
}

/// The server's TLS material, PEM bytes.
#[derive(Clone)]
pub struct ServerTls {
    /// The server's certificate chain, shown to clients, workers and the web
    /// console.
    pub cert: Vec<u8>,
    /// The private key of `cert`.
    pub key: Vec<u8>,
    /// Mutual TLS for workers: RolloutService calls must come with a
    /// client certificate signed by this CA (clients of JobService may
    /// present none and are held to their token).
    pub worker_ca: Option<Vec<u8>>,
}

/// Never prints the private key.
impl std::fmt::Debug for ServerTls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ServerTls")
            .field("cert_bytes", &self.cert.len())
            .field("mutual_tls", &self.worker_ca.is_some())
            .finish_non_exhaustive()
    }
}

/// Serves JobService and RolloutService on `listener` until `shutdown`
/// resolves, without tokens and with the default limits (the embedded mode
/// of `irl run`, on loopback).
pub async fn serve(listener: TcpListener, data_dir: PathBuf, shutdown: impl Future<Output = ()> + Send + 'static) -> anyhow::Result<()> {
    serve_with_options(listener, data_dir, ServerOptions::default(), shutdown).await
}

/// [`serve`] with `irl-server`'s options.
pub async fn serve_with_options(
    listener: TcpListener,
    data_dir: PathBuf,
    options: ServerOptions,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    options.tokens.validate()?;
    let hub = Hub::new();
    tokio::spawn(hub.clone().enforce_deadlines());
    let limits = Limits { max_message_bytes: options.max_message_bytes.unwrap_or(MAX_MESSAGE_BYTES), ..options.limits };
    let max_connections = listener::connection_limit(limits.max_connections);
    if max_connections < limits.max_connections {
        tracing::warn!(max_connections, "the file-descriptor limit (ulimit -n) lowers --max-connections");
    }
    let jobs =
        JobManager::open(hub.clone(), data_dir, tokio::runtime::Handle::current(), (limits.clone(), options.device), options.resume_jobs)?;
    let heartbeat = options.heartbeat.unwrap_or(std::time::Duration::from_secs(10));
    if let Some(addr) = options.metrics_listen {
        let listener = TcpListener::bind(addr).await.map_err(|e| anyhow::anyhow!("--metrics-listen {addr}: {e}"))?;
        tracing::info!(addr = %listener.local_addr()?, "metrics at /metrics");
        let (hub, jobs) = (hub.clone(), jobs.clone());
        tokio::spawn(irl_plumbing::metrics_http::serve(listener, Arc::new(move || services::prometheus::render(&hub, &jobs))));
    }
    let job_api =
        services::JobApi { jobs: jobs.clone(), exports: Default::default(), figures: Default::default(), pilots: Default::default() };
    if let Some(addr) = options.http_listen {
        let listener = TcpListener::bind(addr).await.map_err(|e| anyhow::anyhow!("--http-listen {addr}: {e}"))?;
        let scheme = if options.tls.is_some() { "https" } else { "http" };
        tracing::info!("web console at {scheme}://{}/", listener.local_addr()?);
        let console =
            console::Console::new(job_api.clone(), options.tokens.clone(), options.tls.is_some(), jobs.closing(), limits.max_upload_bytes);
        let tls = options.tls.clone();
        tokio::spawn(async move {
            if let Err(e) = console::serve(listener, console, tls.as_ref()).await {
                tracing::error!(error = %e, "the web console stopped");
            }
        });
    }
    serve_with(
        listener::incoming(listener, max_connections),
        hub,
        jobs,
        job_api,
        options.tokens,
        heartbeat,
        options.max_message_bytes.unwrap_or(MAX_MESSAGE_BYTES),
        options.tls,
        shutdown,
    )
    .await
}

#[allow(clippy::too_many_arguments)]
async fn serve_with(
    incoming: tokio_stream::wrappers::ReceiverStream<std::io::Result<listener::Bounded>>,
    hub: Arc<Hub>,
    jobs: Arc<JobManager>,
    job_api: services::JobApi,
    tokens: Tokens,
    heartbeat: std::time::Duration,
    max_message_bytes: usize,
    tls: Option<ServerTls>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let require_worker_cert = tls.as_ref().is_some_and(|t| t.worker_ca.is_some());
    let closing = hub.clone();
    let stopping = jobs.clone();
    let client_tokens = tokens.clone();
    // A client's largest message is an old client's unary SubmitJob: its
    // uploads and a job file. One over the upload limit is refused by the
    // codec from its length prefix, before it is buffered.
    let job_decoding = max_message_bytes.min(jobs.max_upload_bytes().saturating_add(1 << 20));
    let job_api = JobServiceServer::new(job_api).max_decoding_message_size(job_decoding).max_encoding_message_size(MAX_MESSAGE_BYTES);
    let job_api = tonic::service::interceptor::InterceptedService::new(job_api, move |r: tonic::Request<()>| {
        client_tokens.check(&r, auth::Role::Client).map(|_| r)
    });
    let rollout_api = RolloutServiceServer::new(hub::RolloutApi { hub })
        .max_decoding_message_size(max_message_bytes)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let rollout_api = tonic::service::interceptor::InterceptedService::new(rollout_api, move |r: tonic::Request<()>| {
        // rustls has verified any certificate presented against the worker
        // CA; here it must have been presented at all.
        if require_worker_cert && r.peer_certs().is_none_or(|certs| certs.is_empty()) {
            return Err(tonic::Status::unauthenticated(
                "this server requires mutual TLS of workers: give irl-worker --tls-cert and --tls-key, a certificate signed by the server's --tls-client-ca",
            ));
        }
        tokens.check(&r, auth::Role::Worker).map(|_| r)
    });
    // grpc.health.v1, open to all (probes carry no tokens): "" and both
    // services serve until shutdown begins.
    let (health, health_service) = tonic_health::server::health_reporter();
    for service in HEALTH_SERVICES {
        health.set_service_status(service, tonic_health::ServingStatus::Serving).await;
    }
    // Shutdown: NotServing at once (no new traffic), every running job
    // checkpoints and stops (its state stays "running" in the store, to
    // resume on the next start), then the worker sessions end and workers
    // reconnect to the next server.
    let shutdown = async move {
        shutdown.await;
        for service in HEALTH_SERVICES {
            health.set_service_status(service, tonic_health::ServingStatus::NotServing).await;
        }
        let _ = tokio::task::spawn_blocking(move || stopping.shutdown(SHUTDOWN_GRACE)).await;
        closing.close_sessions();
    };
    // Heartbeats: HTTP/2 pings both ways. A worker that stops answering
    // (hung, frozen, its host gone without a FIN) loses its session after
    // the timeout, and its in-flight tasks go to other workers.
    let mut builder = tonic::transport::Server::builder();
    if let Some(tls) = tls {
        let mut config = tonic::transport::ServerTlsConfig::new().identity(tonic::transport::Identity::from_pem(tls.cert, tls.key));
        if let Some(ca) = tls.worker_ca {
            config = config.client_ca_root(tonic::transport::Certificate::from_pem(ca)).client_auth_optional(true);
        }
        builder = builder.tls_config(config)?;
    }
    builder
        .http2_keepalive_interval(Some(heartbeat))
        .http2_keepalive_timeout(Some(heartbeat * 2))
        .add_service(health_service)
        .add_service(job_api)
        .add_service(rollout_api)
        .serve_with_incoming_shutdown(incoming, shutdown)
        .await?;
    Ok(())
}
