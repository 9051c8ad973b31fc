//! The wire contract between the `irl` client, the learner server and the
//! rollout workers. Generated from `proto/irl.proto` at build time; this crate
//! deliberately knows nothing about tensors or environments.

#[allow(clippy::all)]
pub mod v1 {
    tonic::include_proto!("irl.v1");
}

pub use v1::*;

/// Largest gRPC message either end accepts. tonic's default is 4 MiB, too
/// small for policy weights of wider networks or long trajectories; both the
/// server and its clients raise it to this value.
pub const MAX_MESSAGE_BYTES: usize = 256 * 1024 * 1024;

/// Bearer tokens on the wire: `authorization: Bearer <token>` on every call.
pub mod auth {
    use tonic::metadata::{Ascii, MetadataValue};
    use tonic::{Request, Status};

    /// Adds the token to every request of a client or worker (none: nothing
    /// is added, for servers without auth).
    #[derive(Clone, Debug, Default)]
    pub struct BearerToken(Option<MetadataValue<Ascii>>);

    impl BearerToken {
        pub fn new(token: Option<&str>) -> Result<Self, String> {
            match token {
                None => Ok(Self(None)),
                Some(t) => format!("Bearer {}", t.trim()).parse().map(|v| Self(Some(v))).map_err(|_| "the token must be printable ASCII".to_string()),
            }
        }
    }

    impl tonic::service::Interceptor for BearerToken {
        fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
            if let Some(value) = &self.0 {
                request.metadata_mut().insert("authorization", value.clone());
            }
            Ok(request)
        }
    }

    /// The token a request carries, if any.
    pub fn token_of<T>(request: &Request<T>) -> Option<&str> {
        request.metadata().get("authorization")?.to_str().ok()?.strip_prefix("Bearer ")
    }
}
