//! irl-plumbing: what the binaries share about being processes on a
//! network, apart from the contract itself (irl-proto): bearer tokens on
//! every call, TLS for clients and workers, the Prometheus scrape endpoint,
//! and logging set-up.

#![warn(missing_docs)]

/// Bearer tokens on the wire: `authorization: Bearer <token>` on every call.
pub mod auth {
    use tonic::metadata::{Ascii, MetadataValue};
    use tonic::{Request, Status};

    /// Adds the token to every request of a client or worker (none: nothing
    /// is added, for servers without auth).
    #[derive(Clone, Debug, Default)]
    pub struct BearerToken(Option<MetadataValue<Ascii>>);

    impl BearerToken {
        /// The interceptor for `token`, trimmed of surrounding whitespace (a
        /// token file's newline), or one that adds nothing for `None`. A token
        /// `check_token` refuses once trimmed (empty, spaces inside, not
        /// printable ASCII) is a `TokenError`.
        pub fn new(token: Option<&str>) -> Result<Self, TokenError> {
            match token {
                None => Ok(Self(None)),
                Some(t) => {
                    check_token(t.trim())?;
                    format!("Bearer {}", t.trim()).parse().map(|v| Self(Some(v))).map_err(|_| TokenError)
                }
            }
        }
    }

    /// A token that cannot travel in an HTTP/2 header.
    #[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
    #[error("the token must be printable ASCII without spaces (characters '!' to '~')")]
    pub struct TokenError;

    /// Whether `token` can be sent as `authorization: Bearer <token>` and
    /// compared byte for byte: printable ASCII, no spaces or control
    /// characters (a server must refuse at start a token no client could
    /// ever present).
    pub fn check_token(token: &str) -> Result<(), TokenError> {
        match !token.is_empty() && token.bytes().all(|b| b.is_ascii_graphic()) {
            true => Ok(()),
            false => Err(TokenError),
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

/// The innermost cause of an error ("Connection refused (os error 111)"):
/// the one that says what is wrong, where a transport error's outer layers
/// only say "transport error" and "tcp connect error".
pub fn root_cause(e: &(dyn std::error::Error + 'static)) -> String {
    let mut cause = e;
    while let Some(source) = cause.source() {
        cause = source;
    }
    cause.to_string()
}

/// An error and its causes in one line, each said once: a cause whose text
/// is already there (io errors and tonic's transport errors repeat their
/// sources in their own text) is left out. What the binaries print on exit.
pub fn error_text(e: &(dyn std::error::Error + 'static)) -> String {
    let mut text = String::new();
    let mut cause = Some(e);
    while let Some(error) = cause {
        cause = error.source();
        let said = error.to_string();
        if said.is_empty() || text.contains(&said) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&said);
    }
    text
}

/// TLS for the client and workers (rustls underneath): the CA that signed
/// the server's certificate, and for mutual TLS the worker's own
/// certificate and key, all PEM files.
pub mod tls {
    use std::path::{Path, PathBuf};
    use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};

    /// Where the TLS files of a client or worker are (`--tls-ca`, `--tls-cert`,
    /// `--tls-key`); all unset (the default) allows only `http://` servers.
    #[derive(Clone, Debug, Default)]
    pub struct ClientTls {
        /// The CA certificate the server's certificate must chain to.
        pub ca: Option<PathBuf>,
        /// This end's certificate and key (mutual TLS).
        pub cert: Option<PathBuf>,
        /// The private key of `cert`: given with it, or not at all.
        pub key: Option<PathBuf>,
    }

    /// A server address as people write it: `host:port` means
    /// `http://host:port` (TLS needs `https://` spelled out).
    pub fn with_scheme(url: &str) -> String {
        if url.contains("://") { url.to_string() } else { format!("http://{url}") }
    }

    /// Why no endpoint could be made for a server URL.
    #[derive(Debug, thiserror::Error)]
    pub enum TlsError {
        /// The URL, once given a scheme, is not a URI tonic accepts.
        #[error("bad server URL '{url}': {source}")]
        BadUrl {
            /// The URL with its scheme (`http://` added when it had none).
            url: String,
            /// Why tonic refused it.
            source: tonic::transport::Error,
        },
        /// The TLS flags do not fit the URL (flags for an `http://` URL,
        /// `https://` without `--tls-ca`, `--tls-cert` without `--tls-key` or
        /// the reverse); the text says which.
        #[error("{0}")]
        Flags(String),
        /// A PEM file named by a flag could not be read.
        #[error("{flag} {}: {source}", path.display())]
        Read {
            /// The flag that named the file: `--tls-ca`, `--tls-cert` or
            /// `--tls-key`.
            flag: &'static str,
            /// The file, as given.
            path: PathBuf,
            /// Why it could not be read.
            source: std::io::Error,
        },
        /// tonic could not make a TLS configuration of the files read (they
        /// hold no valid PEM certificate or key, say).
        #[error("TLS: {0}")]
        Config(tonic::transport::Error),
    }

    fn read(path: &Path, flag: &'static str) -> Result<Vec<u8>, TlsError> {
        std::fs::read(path).map_err(|source| TlsError::Read { flag, path: path.to_path_buf(), source })
    }

    impl ClientTls {
        /// An endpoint for `url`: `https://` needs `--tls-ca`; `http://` with
        /// TLS flags is refused rather than silently sent in the clear.
        pub fn endpoint(&self, url: &str) -> Result<Endpoint, TlsError> {
            let url = &with_scheme(url);
            let endpoint = Endpoint::from_shared(url.to_string()).map_err(|source| TlsError::BadUrl { url: url.to_string(), source })?;
            let https = url.starts_with("https://");
            let configured = self.ca.is_some() || self.cert.is_some() || self.key.is_some();
            if !https {
                if configured {
                    return Err(TlsError::Flags(format!("--tls-* flags given, but '{url}' is not an https:// URL")));
                }
                return Ok(endpoint);
            }
            let ca = self
                .ca
                .as_ref()
                .ok_or_else(|| TlsError::Flags(format!("'{url}' is https://: give the server's CA certificate with --tls-ca")))?;
            let mut config = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read(ca, "--tls-ca")?));
            match (&self.cert, &self.key) {
                (Some(cert), Some(key)) => config = config.identity(Identity::from_pem(read(cert, "--tls-cert")?, read(key, "--tls-key")?)),
                (None, None) => {}
                _ => return Err(TlsError::Flags("--tls-cert and --tls-key go together".into())),
            }
            endpoint.tls_config(config).map_err(TlsError::Config)
        }
    }
}

/// The Prometheus scrape endpoint of the server and the workers: `GET
/// /metrics` answers the text exposition `render` returns at that moment.
pub mod metrics_http {
    use std::sync::Arc;

    /// What `serve` answers a scrape with: called on every `GET /metrics`, it
    /// returns the Prometheus text exposition of that moment.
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

    /// How the binaries write their log lines (their `--log-format`).
    #[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
    pub enum LogFormat {
        /// Human-readable lines, colored only when stderr is a terminal.
        #[default]
        Text,
        /// One JSON object a line per event, its fields at the top level, with
        /// the current span.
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

/// An exclusive lock on a directory (a server's data directory, an `irl
/// run`'s output), held for the life of the process: a second process that
/// would write the same files is refused, naming the holder's pid.
pub mod lock {
    use std::io::{Read, Seek, Write};
    use std::path::{Path, PathBuf};

    /// The held lock; dropping it (or exiting) releases it.
    #[derive(Debug)]
    pub struct DirLock {
        _file: std::fs::File,
        /// The lock file, `dir/.irl.lock`.
        pub path: PathBuf,
    }

    /// Why a directory could not be locked.
    #[derive(Debug, thiserror::Error)]
    pub enum LockError {
        /// Another process holds the lock; its pid and name are read from the
        /// lock file (`unknown` for what it does not say).
        #[error("{} is in use by another process (pid {pid}, {holder}); stop it, or use another directory", dir.display())]
        Held {
            /// The directory asked for.
            dir: PathBuf,
            /// The holder's process id.
            pid: String,
            /// What the holder is, as it said when locking (`irl-server`,
            /// `irl run`).
            holder: String,
        },
        /// The directory or its lock file could not be created, opened, locked
        /// or written.
        #[error("cannot lock {}: {source}", path.display())]
        Io {
            /// The lock file, `dir/.irl.lock` (also when it is the directory
            /// that could not be created).
            path: PathBuf,
            /// What the operating system said.
            source: std::io::Error,
        },
    }

    impl DirLock {
        /// Locks `dir` (created if missing) for `holder` ("irl-server",
        /// "irl run"), through the file `dir/.irl.lock`, which then says who
        /// holds it.
        pub fn acquire(dir: &Path, holder: &str) -> Result<Self, LockError> {
            let path = dir.join(".irl.lock");
            let io = |source| LockError::Io { path: path.clone(), source };
            std::fs::create_dir_all(dir).map_err(io)?;
            let mut file = std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(io)?;
            match file.try_lock() {
                Ok(()) => {}
                Err(std::fs::TryLockError::WouldBlock) => {
                    let mut said = String::new();
                    let _ = file.read_to_string(&mut said);
                    let mut lines = said.lines();
                    let pid = lines.next().unwrap_or("unknown").to_string();
                    let holder = lines.next().unwrap_or("unknown").to_string();
                    return Err(LockError::Held { dir: dir.to_path_buf(), pid, holder });
                }
                Err(std::fs::TryLockError::Error(e)) => return Err(io(e)),
            }
            file.set_len(0).map_err(io)?;
            file.rewind().map_err(io)?;
            writeln!(file, "{}\n{holder}", std::process::id()).map_err(io)?;
            Ok(Self { _file: file, path })
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn a_second_holder_is_refused_naming_the_first_and_a_released_lock_is_taken() {
            let dir = std::env::temp_dir().join(format!("irl-lock-test-{}", std::process::id()));
            let first = DirLock::acquire(&dir, "irl-server").unwrap();
            let e = DirLock::acquire(&dir, "irl run").unwrap_err().to_string();
            assert!(e.contains(&format!("pid {}", std::process::id())) && e.contains("irl-server"), "{e}");
            drop(first);
            DirLock::acquire(&dir, "irl run").unwrap();
            std::fs::remove_dir_all(&dir).unwrap();
        }
    }
}
