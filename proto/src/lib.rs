//! The wire contract between the `irl` client, the learner server and the
//! rollout workers. Generated from `proto/irl/v1/irl.proto` at build time; this crate
//! deliberately knows nothing about tensors, environments or how
//! processes connect (that is irl-plumbing).

#![warn(missing_docs)]

/// The `irl.v1` package, as tonic generates it (its messages are
/// documented in the .proto file; rustdoc shows those comments).
#[allow(clippy::all, clippy::too_many_lines, missing_docs, unreachable_pub)]
pub mod v1 {
    tonic::include_proto!("irl.v1");
}

pub use v1::*;

/// Largest gRPC message either end accepts. tonic's default is 4 MiB, too
/// small for policy weights of wider networks or long trajectories; both the
/// server and its clients raise it to this value.
pub const MAX_MESSAGE_BYTES: usize = 256 * 1024 * 1024;

/// The size in MB of `msg` if it is too large for one gRPC message (more
/// than [`MAX_MESSAGE_BYTES`]): what the server checks of the weights it
/// sends, and a worker of the trajectories it sends, before sending them.
pub fn oversized_mb(msg: &impl prost::Message) -> Option<usize> {
    let bytes = msg.encoded_len();
    (bytes > MAX_MESSAGE_BYTES).then_some(bytes >> 20)
}
