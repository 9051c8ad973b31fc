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
                Some(t) => format!("Bearer {}", t.trim())
                    .parse()
                    .map(|v| Self(Some(v)))
                    .map_err(|_| "the token must be printable ASCII".to_string()),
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

/// TLS for the client and workers (rustls underneath): the CA that signed
/// the server's certificate, and for mutual TLS the worker's own
/// certificate and key, all PEM files.
pub mod tls {
    use std::path::{Path, PathBuf};
    use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};

    #[derive(Clone, Debug, Default)]
    pub struct ClientTls {
        /// The CA certificate the server's certificate must chain to.
        pub ca: Option<PathBuf>,
        /// This end's certificate and key (mutual TLS).
        pub cert: Option<PathBuf>,
        pub key: Option<PathBuf>,
    }

    fn read(path: &Path, flag: &str) -> Result<Vec<u8>, String> {
        std::fs::read(path).map_err(|e| format!("{flag} {}: {e}", path.display()))
    }

    impl ClientTls {
        /// An endpoint for `url`: `https://` needs `--tls-ca`; `http://` with
        /// TLS flags is refused rather than silently sent in the clear.
        pub fn endpoint(&self, url: &str) -> Result<Endpoint, String> {
            let endpoint = Endpoint::from_shared(url.to_string()).map_err(|e| format!("bad server URL '{url}': {e}"))?;
            let https = url.starts_with("https://");
            let configured = self.ca.is_some() || self.cert.is_some() || self.key.is_some();
            if !https {
                if configured {
                    return Err(format!("--tls-* flags given, but '{url}' is not an https:// URL"));
                }
                return Ok(endpoint);
            }
            let ca = self.ca.as_ref().ok_or_else(|| format!("'{url}' is https://: give the server's CA certificate with --tls-ca"))?;
            let mut config = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read(ca, "--tls-ca")?));
            match (&self.cert, &self.key) {
                (Some(cert), Some(key)) => config = config.identity(Identity::from_pem(read(cert, "--tls-cert")?, read(key, "--tls-key")?)),
                (None, None) => {}
                _ => return Err("--tls-cert and --tls-key go together".into()),
            }
            endpoint.tls_config(config).map_err(|e| format!("TLS: {e}"))
        }
    }
}

/// The Prometheus scrape endpoint of the server and the workers: `GET
/// /metrics` answers the text exposition `render` returns at that moment.
pub mod metrics_http {
    use std::sync::Arc;

    pub type Render = Arc<dyn Fn() -> String + Send + Sync>;

    /// Serves until the process exits (or the listener fails).
    pub async fn serve(listener: tokio::net::TcpListener, render: Render) -> std::io::Result<()> {
        let app = axum::Router::new().route(
            "/metrics",
            axum::routing::get(move || {
                let render = render.clone();
                async move { ([(axum::http::header::CONTENT_TYPE, "text/plain; version=0.0.4")], render()) }
            }),
        );
        axum::serve(listener, app).await
    }
}

/// Logging set-up shared by the binaries: human-readable text (colored only
/// on a terminal) or JSON lines, one object per event with its fields
/// (job_id, worker_id, ...) at the top level, for log collectors.
pub mod logging {
    use std::io::IsTerminal;

    #[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
    pub enum LogFormat {
        #[default]
        Text,
        Json,
    }

    /// Logs to stderr at `RUST_LOG`'s levels (default: `default_level`).
    pub fn init(format: LogFormat, default_level: &str) {
        let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| default_level.into());
        let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
        match format {
            LogFormat::Text => builder.with_ansi(std::io::stderr().is_terminal()).init(),
            LogFormat::Json => builder.json().flatten_event(true).with_current_span(true).with_span_list(false).init(),
        }
    }
}
