//! The wire contract between the `irl` client, the learner server and the
//! rollout workers. Generated from `proto/irl/v1/irl.proto` at build time; this crate
//! deliberately knows nothing about tensors, environments or how
//! processes connect (that is irl-plumbing).

#[allow(clippy::all)]
pub mod v1 {
    tonic::include_proto!("irl.v1");
}

pub use v1::*;

/// Largest gRPC message either end accepts. tonic's default is 4 MiB, too
/// small for policy weights of wider networks or long trajectories; both the
/// server and its clients raise it to this value.
pub const MAX_MESSAGE_BYTES: usize = 256 * 1024 * 1024;
