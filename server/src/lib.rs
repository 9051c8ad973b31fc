//! irl-server: the learner. It owns the networks and the job state; rollout
//! workers connect to it and run the tasks it hands out.
//!
//! - [`spec`]: the job file.
//! - [`jobs`]: the job manager and JobService.
//! - [`hub`]: the worker registry, the scheduler and RolloutService.
//! - [`trainer`]: one job's training loop.
//! - [`algo`]: the algorithms (PPO, GAIL).

pub mod algo;
pub mod auth;
pub mod epic;
pub mod hub;
pub mod jobs;
pub mod spec;
pub mod trainer;

use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;

use irl_proto::v1::job_service_server::JobServiceServer;
use irl_proto::v1::rollout_service_server::RolloutServiceServer;
use irl_proto::MAX_MESSAGE_BYTES;
use tokio::net::TcpListener;

pub use hub::Hub;
pub use jobs::JobManager;

/// Serves JobService and RolloutService on `listener` until `shutdown`
/// resolves, without tokens (the embedded mode of `irl run`, on loopback).
pub async fn serve(listener: TcpListener, data_dir: PathBuf, shutdown: impl Future<Output = ()> + Send + 'static) -> anyhow::Result<()> {
    serve_with_tokens(listener, data_dir, auth::Tokens::default(), shutdown).await
}

/// [`serve`], each call checked against `tokens` (`irl-server`).
pub async fn serve_with_tokens(listener: TcpListener, data_dir: PathBuf, tokens: auth::Tokens, shutdown: impl Future<Output = ()> + Send + 'static) -> anyhow::Result<()> {
    tokens.validate().map_err(|e| anyhow::anyhow!(e))?;
    let hub = Hub::new();
    let jobs = JobManager::new(hub.clone(), data_dir, tokio::runtime::Handle::current())?;
    serve_with(listener, hub, jobs, tokens, shutdown).await
}

pub async fn serve_with(
    listener: TcpListener,
    hub: Arc<Hub>,
    jobs: Arc<JobManager>,
    tokens: auth::Tokens,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let client_tokens = tokens.clone();
    let job_api = JobServiceServer::new(jobs::JobApi { jobs })
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let job_api = tonic::service::interceptor::InterceptedService::new(job_api, move |r: tonic::Request<()>| {
        client_tokens.check(&r, auth::Role::Client).map(|_| r)
    });
    let rollout_api = RolloutServiceServer::new(hub::RolloutApi { hub })
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let rollout_api = tonic::service::interceptor::InterceptedService::new(rollout_api, move |r: tonic::Request<()>| {
        tokens.check(&r, auth::Role::Worker).map(|_| r)
    });
    tonic::transport::Server::builder()
        .add_service(job_api)
        .add_service(rollout_api)
        .serve_with_incoming_shutdown(tokio_stream::wrappers::TcpListenerStream::new(listener), shutdown)
        .await?;
    Ok(())
}
