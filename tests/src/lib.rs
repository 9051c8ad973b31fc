//! Helpers for the integration tests in tests/tests/: start the real
//! binaries (built beside the test executable) on ephemeral loopback ports,
//! and kill them when the test ends.

pub mod webdriver;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// A binary of the workspace, from the same target directory as this test.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target/<profile>/<name>
    let dir = exe.parent().and_then(Path::parent).expect("target/<profile>");
    let path = dir.join(name);
    assert!(path.exists(), "{} not built: run `cargo build --release --bins` first (scripts/test.sh does)", path.display());
    path
}

/// A fresh directory under the system temp dir, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(label: &str) -> Self {
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
        let dir = std::env::temp_dir().join(format!("irl-test-{label}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A child process killed on drop.
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub struct Server {
    pub url: String,
    pub proc: Proc,
}

impl Server {
    /// Starts `irl-server` on 127.0.0.1:0 and waits for its address.
    pub fn start(data_dir: &Path) -> Self {
        Self::start_with(data_dir, &[])
    }

    /// [`Server::start`] with more command-line arguments.
    pub fn start_with(data_dir: &Path, args: &[&str]) -> Self {
        Self::start_at(data_dir, "127.0.0.1:0", args, None)
    }

    /// Starts `irl-server` listening on `addr`; with `log`, its log (at info
    /// level) is appended to that file.
    pub fn start_at(data_dir: &Path, addr: &str, args: &[&str], log: Option<&Path>) -> Self {
        Self::launch(Command::new(bin("irl-server")), data_dir, addr, args, log)
    }

    /// [`Server::start_with`] under a wrapper command (`prlimit --nofile=256`,
    /// say), which is given irl-server's path and arguments.
    pub fn start_under(wrapper: &[&str], data_dir: &Path, args: &[&str]) -> Self {
        let mut command = Command::new(wrapper[0]);
        command.args(&wrapper[1..]).arg(bin("irl-server"));
        Self::launch(command, data_dir, "127.0.0.1:0", args, None)
    }

    fn launch(mut command: Command, data_dir: &Path, addr: &str, args: &[&str], log: Option<&Path>) -> Self {
        let stderr = match log {
            Some(path) => Stdio::from(std::fs::OpenOptions::new().create(true).append(true).open(path).expect("open the server log")),
            None => Stdio::inherit(),
        };
        let mut child = command
            .args(["--listen", addr, "--print-address", "--data-dir"])
            .arg(data_dir)
            .args(args)
            .env("RUST_LOG", if log.is_some() { "info" } else { "warn" })
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("start irl-server");
        let stdout = child.stdout.take().unwrap();
        let mut line = String::new();
        BufReader::new(stdout).read_line(&mut line).expect("read server address");
        let addr = line.trim().strip_prefix("listening on ").unwrap_or_else(|| panic!("unexpected server output: {line:?}"));
        Self { url: format!("http://{addr}"), proc: Proc(child) }
    }

    pub fn worker(&self, slots: u32) -> Proc {
        self.worker_with(slots, &[])
    }

    /// [`Server::worker`] with more command-line arguments.
    pub fn worker_with(&self, slots: u32, args: &[&str]) -> Proc {
        let child = Command::new(bin("irl-worker"))
            .args(["--server", &self.url, "--slots", &slots.to_string()])
            .args(args)
            .env("RUST_LOG", "warn")
            .spawn()
            .expect("start irl-worker");
        Proc(child)
    }

    /// Submits the job file `text` (written as `dir/name.toml`), waits for
    /// its end and exports it into `dir/name` (with `export_args`, e.g.
    /// `--onnx`): its id and that folder.
    pub fn run_job(&self, dir: &Path, name: &str, text: &str, export_args: &[&str]) -> (String, PathBuf) {
        let file = write(dir, &format!("{name}.toml"), text);
        let id = ok(self.irl(&["submit", file.to_str().unwrap()]), "submit").trim().to_string();
        ok(self.irl(&["watch", &id]), "watch");
        let out = dir.join(name);
        ok(self.irl(&[&["export", id.as_str(), "--out", out.to_str().unwrap()][..], export_args].concat()), "export");
        (id, out)
    }

    /// Runs the `irl` CLI against this server.
    pub fn irl(&self, args: &[&str]) -> Output {
        let mut all: Vec<&str> = args.to_vec();
        all.extend(["--server", &self.url]);
        irl(&all)
    }

    /// Job `id`'s row of `irl jobs` once it says `says` (polled every
    /// 200 ms); fails after `within`.
    pub fn jobs_line_saying(&self, id: &str, says: &str, within: Duration) -> String {
        let started = Instant::now();
        loop {
            let jobs = ok(self.irl(&["jobs"]), "jobs");
            let line = jobs.lines().find(|l| l.starts_with(id)).unwrap_or_default().to_string();
            if line.contains(says) {
                return line;
            }
            assert!(started.elapsed() < within, "job {id} never said \"{says}\": {line}");
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

/// Waits (up to 20 s) until something listens on `addr` (a port a server
/// binds after it has printed its address, such as the console's).
pub fn wait_listening(addr: &str) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(addr).is_err() {
        assert!(Instant::now() < deadline, "nothing listened on {addr} within 20 s");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Sends SIGTERM and waits (at most 20 s) for a clean exit.
pub fn terminate(name: &str, child: &mut Child) {
    assert!(Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap().success());
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        assert!(started.elapsed() < Duration::from_secs(20), "{name} did not exit on SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{name} exited with {status}");
}

/// A loopback port free at the moment (for a server that must come back on
/// the same address).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Runs the `irl` CLI and returns its output.
pub fn irl(args: &[&str]) -> Output {
    Command::new(bin("irl")).args(args).env("RUST_LOG", "warn").output().expect("run irl")
}

/// stdout of a successful command, or a panic that shows its stderr.
pub fn ok(output: Output, what: &str) -> String {
    assert!(
        output.status.success(),
        "{what} failed ({}):\nstdout: {}\nstderr: {}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8(output.stdout).unwrap()
}

/// stderr of a command that must fail.
pub fn fails(output: Output, what: &str) -> String {
    assert!(!output.status.success(), "{what} should have failed, but printed: {}", String::from_utf8_lossy(&output.stdout));
    String::from_utf8(output.stderr).unwrap()
}

pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

pub const WAIT: Duration = Duration::from_secs(120);

/// A PPO job on CartPole-v1 that takes a second: two iterations of 128 steps.
pub const TINY_JOB: &str = r#"
algo = "rl"
seed = 1
[env]
id = "CartPole-v1"
[rollout]
num_envs = 4
steps_per_env = 64
envs_per_task = 2
[train]
max_iterations = 2
[eval]
episodes = 2
final_episodes = 2
random_episodes = 2
"#;

/// A seeded PPO expert job on CartPole-v1, stopped at return 500.
pub const EXPERT_JOB: &str = r#"
name = "expert"
algo = "rl"
seed = 11
[env]
id = "CartPole-v1"
[rollout]
num_envs = 8
steps_per_env = 256
envs_per_task = 4
[train]
max_iterations = 150
stop_at_return = 500
[ppo]
learning_rate = 0.001
minibatch_size = 256
"#;

/// The GAIL job of the end-to-end test; DEMOS is replaced by the demo path.
pub const GAIL_JOB: &str = r#"
name = "gail"
algo = "gail"
seed = 5
[env]
id = "CartPole-v1"
[demos]
path = "DEMOS"
[rollout]
num_envs = 8
steps_per_env = 256
envs_per_task = 4
[train]
max_iterations = 150
# Train past the 95% that is asserted, so the check on unseen seeds has margin.
stop_at_normalized_return = 0.99
[ppo]
learning_rate = 0.001
minibatch_size = 256
[gail]
learning_rate = 0.0003
updates_per_iteration = 4
batch_size = 256
"#;

/// Trains an expert through `server` and records `episodes` demos with
/// return >= 475 into `dir/demos.safetensors`.
pub fn make_demos(server: &Server, dir: &Path, episodes: usize) -> PathBuf {
    let job = write(dir, "expert.toml", EXPERT_JOB);
    let id = ok(server.irl(&["submit", job.to_str().unwrap()]), "submit expert").trim().to_string();
    ok(server.irl(&["watch", &id, "--json"]), "watch expert");
    let expert_dir = dir.join("expert");
    ok(server.irl(&["export", &id, "--out", expert_dir.to_str().unwrap()]), "export expert");
    let demos = dir.join("demos.safetensors");
    let policy = expert_dir.join("policy.safetensors");
    ok(
        irl(&[
            "demos",
            "record",
            "--policy",
            policy.to_str().unwrap(),
            "--env",
            "CartPole-v1",
            "--episodes",
            &episodes.to_string(),
            "--min-return",
            "475",
            "--seed",
            "100",
            "--out",
            demos.to_str().unwrap(),
        ]),
        "record demos",
    );
    demos
}

pub fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

/// A worker played by the test, on the real protocol: it says hello and
/// then does only what the test tells it, to play the workers an operator
/// fears (silent, lying, failing).
pub struct FakeWorker {
    rt: tokio::runtime::Runtime,
    out: tokio::sync::mpsc::Sender<irl_proto::v1::WorkerMessage>,
    inbound: tonic::Streaming<irl_proto::v1::ServerMessage>,
}

/// What the server sent a [`FakeWorker`], weights and models left out.
#[derive(Debug)]
pub enum ToWorker {
    Task(irl_proto::v1::RolloutTask),
    Cancel(u64),
    /// The server ended the session, with this status (`None`: cleanly).
    Ended(Option<tonic::Status>),
}

impl FakeWorker {
    pub fn connect(server: &Server, slots: u32) -> Self {
        Self::serving(server, slots, &["CartPole-v1"])
    }

    /// A fake worker that says it serves `env_ids`.
    pub fn serving(server: &Server, slots: u32, env_ids: &[&str]) -> Self {
        use irl_proto::v1 as pb;
        let rt = tokio::runtime::Runtime::new().unwrap();
        let (out, rx) = tokio::sync::mpsc::channel::<pb::WorkerMessage>(64);
        let env_ids = env_ids.iter().map(|id| id.to_string()).collect();
        let hello = pb::WorkerHello { name: "fake".into(), slots, env_ids, version: "test".into(), envs: vec![], compressions: vec![] };
        let url = server.url.clone();
        let inbound = rt.block_on(async {
            let mut client = pb::rollout_service_client::RolloutServiceClient::connect(url)
                .await
                .unwrap()
                .max_decoding_message_size(irl_proto::MAX_MESSAGE_BYTES);
            out.send(pb::WorkerMessage { msg: Some(pb::worker_message::Msg::Hello(hello)) }).await.unwrap();
            client.session(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner()
        });
        Self { rt, out, inbound }
    }

    /// The next task, cancel or end of session within `within`; `None` if
    /// nothing came.
    pub fn next(&mut self, within: Duration) -> Option<ToWorker> {
        use irl_proto::v1::server_message::Msg;
        let deadline = Instant::now() + within;
        self.rt.block_on(async {
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                let Ok(msg) = tokio::time::timeout(left, self.inbound.message()).await else { return None };
                return Some(match msg {
                    Ok(Some(m)) => match m.msg {
                        Some(Msg::Task(task)) => ToWorker::Task(task),
                        Some(Msg::Cancel(c)) => ToWorker::Cancel(c.task_id),
                        _ => continue,
                    },
                    Ok(None) => ToWorker::Ended(None),
                    Err(status) => ToWorker::Ended(Some(status)),
                });
            }
        })
    }

    /// The next task within `within`, panicking on anything else.
    pub fn task(&mut self, within: Duration) -> irl_proto::v1::RolloutTask {
        match self.next(within) {
            Some(ToWorker::Task(task)) => task,
            other => panic!("expected a task within {within:?}, got {other:?}"),
        }
    }

    pub fn send(&self, msg: irl_proto::v1::worker_message::Msg) {
        let out = self.out.clone();
        self.rt.block_on(async move { out.send(irl_proto::v1::WorkerMessage { msg: Some(msg) }).await.unwrap() });
    }
}

/// The test venv's Python, with the irl package installed by
/// scripts/setup.sh (IRL_TEST_PYTHON overrides it).
pub fn python() -> String {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv-test/bin/python");
    std::env::var("IRL_TEST_PYTHON").unwrap_or_else(|_| venv.display().to_string())
}

/// A script of tests/python/.
pub fn python_script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python").join(name)
}

impl Server {
    /// `python -m irl.worker` serving `envs` (gymnasium ids, or
    /// ID=module:function) with `slots` slots.
    pub fn python_worker(&self, slots: u32, envs: &[&str]) -> Proc {
        self.python_worker_with(slots, envs, &[])
    }

    /// [`Server::python_worker`] with more command-line arguments.
    pub fn python_worker_with(&self, slots: u32, envs: &[&str], args: &[&str]) -> Proc {
        let mut command = Command::new(python());
        command.args(["-m", "irl.worker", "--server", &self.url, "--slots", &slots.to_string(), "--log-level", "warning"]);
        command.args(args);
        for env in envs {
            command.args(["--env", env]);
        }
        Proc(command.spawn().expect("start the Python worker"))
    }
}

/// GET http://addr/metrics, body only (None while nothing listens).
pub fn scrape(addr: &str) -> Option<String> {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(addr).ok()?;
    stream.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(stream, "GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").ok()?;
    let mut response = String::new();
    stream.read_to_string(&mut response).ok()?;
    assert!(response.starts_with("HTTP/1.1 200"), "{response}");
    Some(response.split_once("\r\n\r\n")?.1.to_string())
}

/// The value of an unlabelled sample (or one with exactly these labels).
pub fn sample(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name).and_then(|rest| rest.strip_prefix(' ')).and_then(|v| v.trim().parse().ok()))
        .unwrap_or_else(|| panic!("no sample {name} in:\n{text}"))
}

/// A CA and PEM files for a server (SAN 127.0.0.1) and a worker it signed,
/// plus a worker certificate from another CA.
pub struct Pki {
    pub ca: std::path::PathBuf,
    pub server_cert: std::path::PathBuf,
    pub server_key: std::path::PathBuf,
    pub worker_cert: std::path::PathBuf,
    pub worker_key: std::path::PathBuf,
    pub rogue_cert: std::path::PathBuf,
    pub rogue_key: std::path::PathBuf,
}

pub fn make_pki(dir: &std::path::Path) -> Pki {
    use rcgen::{BasicConstraints, CertificateParams, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair};
    let authority = |name: &str| {
        let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.distinguished_name.push(rcgen::DnType::CommonName, name);
        let key = KeyPair::generate().unwrap();
        let cert = params.self_signed(&key).unwrap();
        (cert, Issuer::new(params, key))
    };
    let leaf = |names: Vec<String>, usage: ExtendedKeyUsagePurpose, issuer: &Issuer<'_, KeyPair>| {
        let mut params = CertificateParams::new(names).unwrap();
        params.extended_key_usages = vec![usage];
        let key = KeyPair::generate().unwrap();
        (params.signed_by(&key, issuer).unwrap().pem(), key.serialize_pem())
    };
    let (ca_cert, ca) = authority("irl test CA");
    let (rogue_ca_cert, rogue_ca) = authority("someone else's CA");
    let _ = rogue_ca_cert;
    let (server_pem, server_key) = leaf(vec!["127.0.0.1".into(), "localhost".into()], ExtendedKeyUsagePurpose::ServerAuth, &ca);
    let (worker_pem, worker_key) = leaf(vec!["worker-1".into()], ExtendedKeyUsagePurpose::ClientAuth, &ca);
    let (rogue_pem, rogue_key) = leaf(vec!["worker-x".into()], ExtendedKeyUsagePurpose::ClientAuth, &rogue_ca);
    Pki {
        ca: write(dir, "ca.pem", &ca_cert.pem()),
        server_cert: write(dir, "server.pem", &server_pem),
        server_key: write(dir, "server.key", &server_key),
        worker_cert: write(dir, "worker.pem", &worker_pem),
        worker_key: write(dir, "worker.key", &worker_key),
        rogue_cert: write(dir, "rogue.pem", &rogue_pem),
        rogue_key: write(dir, "rogue.key", &rogue_key),
    }
}

/// Waits (up to 60 s) until the server whose metrics are at `metrics`
/// counts `n` connected workers.
pub fn wait_for_workers(metrics: &str, n: usize) {
    let started = Instant::now();
    while scrape(metrics).is_none_or(|text| sample(&text, "irl_workers_connected") < n as f64) {
        assert!(started.elapsed() < Duration::from_secs(60), "{n} workers did not connect within 60 s");
        std::thread::sleep(Duration::from_millis(50));
    }
}
