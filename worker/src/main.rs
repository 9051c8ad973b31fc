//! `irl-worker`: a rollout worker process.

use clap::Parser;
use tokio_util::sync::CancellationToken;

/// An irl rollout worker: connects to an irl-server, runs rollout tasks with
/// local copies of the policy, and streams trajectories back. Reconnects
/// with backoff whenever the server goes away.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// The learner's URL.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    server: String,
    /// Tasks run in parallel (one OS thread each). Default: the CPU count.
    #[arg(long)]
    slots: Option<usize>,
    /// Name shown in the server's logs. Default: <host name>-<pid> (in a
    /// container, where every worker is pid 1, the host name tells them apart).
    #[arg(long)]
    name: Option<String>,
    /// A file holding the server's worker token (servers off loopback
    /// check one).
    #[arg(long, env = "IRL_WORKER_TOKEN_FILE")]
    token_file: Option<std::path::PathBuf>,
    /// The CA certificate (PEM) of an https:// server.
    #[arg(long, env = "IRL_TLS_CA")]
    tls_ca: Option<std::path::PathBuf>,
    /// This worker's certificate (PEM), for a server that requires mutual TLS
    /// of workers (irl-server --tls-client-ca).
    #[arg(long, env = "IRL_TLS_CERT", requires = "tls_key")]
    tls_cert: Option<std::path::PathBuf>,
    /// The private key (PEM) of --tls-cert.
    #[arg(long, env = "IRL_TLS_KEY", requires = "tls_cert")]
    tls_key: Option<std::path::PathBuf>,
    /// Serve Prometheus metrics at http://ADDR/metrics (tasks, env steps,
    /// task latency, whether connected).
    #[arg(long, env = "IRL_METRICS_LISTEN")]
    metrics_listen: Option<std::net::SocketAddr>,
    /// Log lines as text or as JSON objects (one per line).
    #[arg(long, value_enum, default_value = "text", env = "IRL_LOG_FORMAT")]
    log_format: irl_plumbing::logging::LogFormat,
}

/// An ordinary start-up error (a bad flag, a port in use) is one line on
/// stderr and exit status 1, not a backtrace.
#[tokio::main]
async fn main() {
    if let Err(e) = run(Args::parse()).await {
        eprintln!("error: {}", irl_plumbing::error_text(&*e));
        std::process::exit(1);
    }
}

async fn run(args: Args) -> anyhow::Result<()> {
    irl_plumbing::logging::init(args.log_format, "info");
    let slots = args.slots.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    if slots == 0 {
        anyhow::bail!("--slots: must be at least 1");
    }
    // Policy copies run small batches: one intra-op thread per slot is
    // fastest and keeps slots from fighting over cores.
    tch::set_num_threads(1);
    let token = match &args.token_file {
        Some(path) => {
            let token = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("--token-file {}: {e}", path.display()))?;
            irl_plumbing::auth::check_token(token.trim()).map_err(|e| anyhow::anyhow!("--token-file {}: {e}", path.display()))?;
            Some(token.trim().to_string())
        }
        None => None,
    };
    let config = irl_worker::WorkerConfig {
        server: args.server,
        slots,
        name: args.name.unwrap_or_else(default_name),
        token,
        tls: irl_plumbing::tls::ClientTls { ca: args.tls_ca, cert: args.tls_cert, key: args.tls_key },
    };
    if let Some(addr) = args.metrics_listen {
        let listener = tokio::net::TcpListener::bind(addr).await.map_err(|e| anyhow::anyhow!("--metrics-listen {addr}: {e}"))?;
        tokio::spawn(irl_plumbing::metrics_http::serve(listener, std::sync::Arc::new(irl_worker::metrics::render)));
    }
    let shutdown = CancellationToken::new();
    let signal = shutdown.clone();
    let mut terminate = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    tokio::spawn(async move {
        // Ctrl-C or SIGTERM: stop; the server requeues whatever was in flight.
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = terminate.recv() => {}
        }
        signal.cancel();
    });
    irl_worker::run(config, shutdown).await
}

fn default_name() -> String {
    format!("{}-{}", irl_core::host_name().unwrap_or_else(|| "worker".into()), std::process::id())
}
