//! `irl-server`: the learner process.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use tracing::{info, warn};

/// The irl learner server: owns the networks and the jobs; rollout workers
/// (irl-worker) connect to it, the irl CLI submits and watches jobs.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// Address to listen on. Loopback by default; any other address needs
    /// the two tokens below.
    #[arg(long, default_value = "127.0.0.1:50051", value_parser = socket_address)]
    listen: SocketAddr,
    /// A file holding the token clients (irl) must present (at least 16
    /// characters; a Kubernetes Secret mounted as a file, say).
    #[arg(long, env = "IRL_CLIENT_TOKEN_FILE")]
    client_token_file: Option<PathBuf>,
    /// A file holding the token workers must present; it must differ from
    /// the client token, and cannot submit or read jobs.
    #[arg(long, env = "IRL_WORKER_TOKEN_FILE")]
    worker_token_file: Option<PathBuf>,
    /// Where job specs, demonstrations, metrics and artifacts are written.
    #[arg(long, default_value = "irl-data")]
    data_dir: PathBuf,
    /// Print the bound address on stdout as `listening on ADDR` (useful with
    /// port 0, which picks a free port).
    #[arg(long)]
    print_address: bool,
    /// Largest upload (demo file or logs, plus a model) one job may carry, MB.
    #[arg(long, default_value_t = 128)]
    max_upload_mb: usize,
    /// Jobs queued or running at once; more are refused until one ends.
    #[arg(long, default_value_t = 16)]
    max_jobs: usize,
    /// Largest `train.max_env_steps` a job may ask for.
    #[arg(long, default_value_t = 1_000_000_000)]
    max_job_env_steps: u64,
    /// Stop (fail) a job that has trained this many seconds (default: no limit).
    #[arg(long)]
    max_job_seconds: Option<u64>,
    /// Largest gRPC message the server accepts, MB (a client's are bounded
    /// by --max-upload-mb plus 1 MB besides: uploads stream in chunks).
    #[arg(long, default_value_t = (irl_proto::MAX_MESSAGE_BYTES >> 20) as u64)]
    max_message_mb: u64,
    /// Seconds between heartbeats (HTTP/2 pings) to each worker; a worker
    /// silent for twice this is dropped and its tasks reassigned.
    #[arg(long, default_value_t = 10)]
    heartbeat_seconds: u64,
    /// Connections open at once (clients, workers, probes); further ones
    /// wait to be accepted. Lowered to leave 128 of the process's
    /// file-descriptor limit (ulimit -n) for its own files.
    #[arg(long, default_value_t = 4096)]
    max_connections: usize,
    /// TLS: the server's certificate chain (PEM). With --tls-key, the server
    /// speaks only TLS (clients and workers use https:// URLs and --tls-ca).
    #[arg(long, env = "IRL_TLS_CERT", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// The private key (PEM) of --tls-cert.
    #[arg(long, env = "IRL_TLS_KEY", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Mutual TLS for workers: a CA certificate (PEM); workers must present
    /// a certificate it signed (irl-worker --tls-cert/--tls-key).
    #[arg(long, env = "IRL_TLS_CLIENT_CA", requires = "tls_cert")]
    tls_client_ca: Option<PathBuf>,
    /// Serve Prometheus metrics at http://ADDR/metrics (jobs by state,
    /// workers and slots, trajectories and env steps, update times, queue
    /// depths, checkpoint age).
    #[arg(long, env = "IRL_METRICS_LISTEN", value_parser = socket_address)]
    metrics_listen: Option<SocketAddr>,
    /// Serve the web console at http://ADDR/ (https:// with --tls-cert):
    /// jobs, curves, reward maps, artifacts, cancel, submit, workers. A
    /// non-loopback address needs the tokens; the console then asks for
    /// the client token.
    #[arg(long, env = "IRL_HTTP_LISTEN", value_parser = socket_address)]
    http_listen: Option<SocketAddr>,
    /// Log lines as text or as JSON objects (one per line, fields such as
    /// job_id and worker_id at the top level).
    #[arg(long, value_enum, default_value = "text", env = "IRL_LOG_FORMAT")]
    log_format: irl_plumbing::logging::LogFormat,
    /// libtorch intra-op threads for training. The networks are small and
    /// workers usually share the machine: more threads mostly spin.
    #[arg(long, default_value_t = 1)]
    torch_threads: i32,
    /// Where jobs train their networks unless their `[learner] device`
    /// says: auto (the first CUDA device libtorch sees, else the CPU), cpu,
    /// cuda or cuda:N. Checked at start: asking for a GPU this machine does
    /// not have (or libtorch's CUDA libraries, see IRL_CUDA=1 in
    /// scripts/setup.sh) is an error. Workers act on the CPU.
    #[arg(long, default_value = "auto", env = "IRL_DEVICE")]
    device: irl_core::device::DeviceChoice,
    /// Print the device --device resolves to on this machine (`cpu`,
    /// `cuda:0`) and exit: 0 if it is there, 1 saying why not.
    #[arg(long)]
    print_device: bool,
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
    let device = || args.device.resolve().map_err(|e| anyhow::anyhow!("--device {}: {e}", args.device));
    if args.print_device {
        println!("{}", irl_core::device::device_name(device()?));
        return Ok(());
    }
    irl_plumbing::logging::init(args.log_format, "info");
    if args.torch_threads < 1 {
        anyhow::bail!("--torch-threads: must be at least 1");
    }
    tch::set_num_threads(args.torch_threads);
    // Every flag is checked, every file read, the device found and the data
    // directory found free before the port is taken (and `listening` printed).
    let options = options(&args)?;
    let device = device()?;
    drop(irl_plumbing::lock::DirLock::acquire(&args.data_dir, "irl-server").map_err(|e| anyhow::anyhow!("--data-dir: {e}"))?);
    let listener = tokio::net::TcpListener::bind(args.listen).await.with_context(|| format!("cannot listen on {}", args.listen))?;
    let addr = listener.local_addr()?;
    info!(%addr, data_dir = %args.data_dir.display(), "irl-server listening");
    if args.print_address {
        println!("listening on {addr}");
    }
    log_device(args.device, device);
    // Ctrl-C or SIGTERM (what `docker stop` and Kubernetes send): stop
    // accepting calls, report NotServing, and exit cleanly.
    let mut terminate = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).context("cannot watch SIGTERM")?;
    let shutdown = async move {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = terminate.recv() => {}
        }
        info!("shutting down");
    };
    irl_server::serve_with_options(listener, args.data_dir, options, shutdown).await
}

/// Where jobs train by default, and, when `auto` fell back to the CPU for
/// want of libtorch's CUDA library, why it did not load.
fn log_device(asked: irl_core::device::DeviceChoice, device: tch::Device) {
    let name = irl_core::device::device_name(device);
    let fell_back = asked == irl_core::device::DeviceChoice::Auto && device == tch::Device::Cpu;
    match fell_back.then(irl_core::device::cuda_devices).and_then(Result::err) {
        Some(why) => info!(device = %name, no_cuda = %why, "jobs without [learner] device train here"),
        None => info!(device = %name, "jobs without [learner] device train here"),
    }
}

/// Why a --listen address is not one.
#[derive(Debug, thiserror::Error)]
enum AddressError {
    #[error("'{0}' is not an address: give an IP address and port such as 127.0.0.1:50051")]
    Syntax(String),
    #[error("'{0}': the host name resolves to no address: give an IP address and port such as 127.0.0.1:50051")]
    Unresolved(String),
}

/// A socket address, or a host name and port (`localhost:50051`) resolved
/// to its first address.
fn socket_address(text: &str) -> Result<SocketAddr, AddressError> {
    if let Ok(addr) = text.parse() {
        return Ok(addr);
    }
    if text.rsplit_once(':').is_none_or(|(host, port)| host.is_empty() || port.parse::<u16>().is_err()) {
        return Err(AddressError::Syntax(text.to_string()));
    }
    let mut addrs = std::net::ToSocketAddrs::to_socket_addrs(text).map_err(|_| AddressError::Unresolved(text.to_string()))?;
    addrs.next().ok_or_else(|| AddressError::Unresolved(text.to_string()))
}

/// The server's options from its flags, each checked, naming the flag.
fn options(args: &Args) -> anyhow::Result<irl_server::ServerOptions> {
    let tokens = tokens(args)?;
    if args.max_jobs == 0 || args.max_upload_mb == 0 || args.max_connections == 0 {
        anyhow::bail!("--max-jobs, --max-upload-mb and --max-connections: must be at least 1");
    }
    let limits = irl_server::Limits {
        max_upload_bytes: args.max_upload_mb << 20,
        max_jobs: args.max_jobs,
        max_job_env_steps: args.max_job_env_steps,
        max_job_wall: args.max_job_seconds.map(std::time::Duration::from_secs),
        max_message_bytes: (args.max_message_mb << 20) as usize,
        max_connections: args.max_connections,
    };
    if args.heartbeat_seconds == 0 {
        anyhow::bail!("--heartbeat-seconds: must be at least 1");
    }
    if args.max_message_mb == 0 || args.max_message_mb > (irl_proto::MAX_MESSAGE_BYTES >> 20) as u64 {
        anyhow::bail!("--max-message-mb: from 1 to {}", irl_proto::MAX_MESSAGE_BYTES >> 20);
    }
    let tls = tls(args)?;
    if !args.listen.ip().is_loopback() && tls.is_none() {
        warn!(listen = %args.listen, "listening off loopback without TLS: tokens and trajectories cross the network in the clear (give --tls-cert and --tls-key)");
    }
    Ok(irl_server::ServerOptions {
        tokens,
        limits,
        heartbeat: Some(std::time::Duration::from_secs(args.heartbeat_seconds)),
        max_message_bytes: Some((args.max_message_mb as usize) << 20),
        tls,
        resume_jobs: true,
        metrics_listen: args.metrics_listen,
        http_listen: args.http_listen,
        device: args.device,
    })
}

/// The two tokens, from their files; a non-loopback address needs them.
fn tokens(args: &Args) -> anyhow::Result<irl_server::Tokens> {
    let read = |path: &Option<PathBuf>, flag: &str| -> anyhow::Result<Option<String>> {
        let Some(path) = path else { return Ok(None) };
        let token = std::fs::read_to_string(path).with_context(|| format!("{flag}: cannot read {}", path.display()))?;
        Ok(Some(token.trim().to_string()))
    };
    let tokens = irl_server::Tokens {
        client: read(&args.client_token_file, "--client-token-file")?,
        worker: read(&args.worker_token_file, "--worker-token-file")?,
    };
    tokens.validate().map_err(|e| anyhow::anyhow!("--client-token-file / --worker-token-file: {e}"))?;
    if !args.listen.ip().is_loopback() && !tokens.enabled() {
        anyhow::bail!(
            "--listen {}: not a loopback address, and no tokens are set: anyone who can reach it could submit jobs. Give --client-token-file and --worker-token-file (or listen on 127.0.0.1)",
            args.listen
        );
    }
    if let Some(addr) = args.http_listen.filter(|a| !a.ip().is_loopback() && !tokens.enabled()) {
        anyhow::bail!(
            "--http-listen {addr}: not a loopback address, and no tokens are set: anyone who can reach it could submit and cancel jobs. Give --client-token-file and --worker-token-file (or serve the console on 127.0.0.1)"
        );
    }
    Ok(tokens)
}

/// The TLS material of --tls-cert, --tls-key and --tls-client-ca.
fn tls(args: &Args) -> anyhow::Result<Option<irl_server::ServerTls>> {
    let pem = |path: &PathBuf, flag: &str| std::fs::read(path).with_context(|| format!("{flag}: cannot read {}", path.display()));
    let (Some(cert), Some(key)) = (&args.tls_cert, &args.tls_key) else { return Ok(None) };
    Ok(Some(irl_server::ServerTls {
        cert: pem(cert, "--tls-cert")?,
        key: pem(key, "--tls-key")?,
        worker_ca: args.tls_client_ca.as_ref().map(|ca| pem(ca, "--tls-client-ca")).transpose()?,
    }))
}
