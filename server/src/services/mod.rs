//! The server's faces that read the job manager and the hub together: the
//! gRPC JobService ([`job_api`]) and the Prometheus page ([`prometheus`]).
//! The top layer of the server with the console and the pilot
//! (`tests/layering.rs`).

pub(crate) mod job_api;
pub(crate) mod prometheus;

pub(crate) use job_api::JobApi;
