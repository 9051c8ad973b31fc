//! The embedded mode: a learner server and rollout workers inside this
//! process, talking gRPC over a loopback port: the same code path as the
//! distributed mode, not a second implementation.

use std::path::PathBuf;

#[cfg(feature = "embedded")]
use tokio_util::sync::CancellationToken;

/// The error of a command this build cannot run: it was built without the
/// `embedded` feature, which brings libtorch (and the embedded server).
#[cfg(not(feature = "embedded"))]
pub(crate) fn without_libtorch(what: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "this irl was built without libtorch (cargo feature `embedded`), and {what} needs it: use the irl of `cargo build --release` (default features)"
    )
}

/// Stands in for the embedded server in a build without it: starting one
/// says why it cannot.
#[cfg(not(feature = "embedded"))]
pub(crate) struct Embedded {
    pub(crate) url: String,
}

#[cfg(not(feature = "embedded"))]
impl Embedded {
    pub(crate) async fn start(_data_dir: PathBuf, _workers: usize, _slots: usize, _resume: bool) -> anyhow::Result<Self> {
        Err(without_libtorch("an embedded server (irl run, irl study without --server)"))
    }

    pub(crate) async fn stop(self) {}
}

#[cfg(feature = "embedded")]
pub(crate) struct Embedded {
    pub url: String,
    shutdown: CancellationToken,
    server: tokio::task::JoinHandle<anyhow::Result<()>>,
    workers: Vec<tokio::task::JoinHandle<anyhow::Result<()>>>,
}

#[cfg(feature = "embedded")]
impl Embedded {
    /// A server on `data_dir` with `workers` workers of `slots` slots; with
    /// `resume` it resumes the jobs an earlier run left unfinished (else it
    /// marks them failed, saying so).
    pub(crate) async fn start(data_dir: PathBuf, workers: usize, slots: usize, resume: bool) -> anyhow::Result<Self> {
        // Training and the policy copies share this process and its cores;
        // one intra-op thread each avoids OpenMP threads spinning against
        // one another (see irl-server --torch-threads).
        tch::set_num_threads(1);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let url = format!("http://{}", listener.local_addr()?);
        let shutdown = CancellationToken::new();
        let options = irl_server::ServerOptions { resume_jobs: resume, ..Default::default() };
        let server = tokio::spawn(irl_server::serve_with_options(listener, data_dir, options, shutdown.clone().cancelled_owned()));
        let workers = (0..workers)
            .map(|i| {
                let config = irl_worker::WorkerConfig {
                    server: url.clone(),
                    slots,
                    name: format!("embedded-{i}"),
                    token: None,
                    tls: Default::default(),
                };
                tokio::spawn(irl_worker::run(config, shutdown.clone()))
            })
            .collect();
        Ok(Self { url, shutdown, server, workers })
    }

    pub(crate) async fn stop(self) {
        self.shutdown.cancel();
        for w in self.workers {
            let _ = w.await;
        }
        let _ = self.server.await;
    }
}
