//! Who may talk to a server: tokens by role on every call, and no
//! listening beyond loopback without them.

use std::process::Command;
use std::time::{Duration, Instant};

use irl_tests::*;

const CLIENT: &str = "client-token-0123456789abcdef";
const WORKER: &str = "worker-token-0123456789abcdef";

#[test]
fn tokens_are_checked_by_role_on_every_call() {
    let tmp = TempDir::new("tokens");
    let client_file = write(tmp.path(), "client.token", &format!("{CLIENT}\n"));
    let worker_file = write(tmp.path(), "worker.token", WORKER);
    let server = Server::start_with(
        &tmp.path().join("data"),
        &["--client-token-file", client_file.to_str().unwrap(), "--worker-token-file", worker_file.to_str().unwrap()],
    );
    let jobs = |token: Option<&str>| {
        let mut args = vec!["jobs", "--server", &server.url];
        if let Some(t) = token {
            args.extend(["--token", t]);
        }
        irl(&args)
    };
    for (token, expected) in
        [(None, "missing token"), (Some("not-the-token-at-all"), "invalid client token"), (Some(WORKER), "worker token")]
    {
        let stderr = fails(jobs(token), &format!("jobs with {token:?}"));
        assert!(stderr.contains(expected), "{token:?}: expected '{expected}' in {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    ok(jobs(Some(CLIENT)), "jobs with the client token");

    // A worker with the client token is refused and exits at once, saying why.
    let started = Instant::now();
    let out = Command::new(bin("irl-worker"))
        .args(["--server", &server.url, "--slots", "1", "--token-file", client_file.to_str().unwrap()])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(!out.status.success() && started.elapsed() < Duration::from_secs(20));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("client token"), "{stderr}");

    // With the right tokens a job runs end to end.
    let _worker = server.worker_with(1, &["--token-file", worker_file.to_str().unwrap()]);
    let job = write(tmp.path(), "job.toml", TINY_JOB);
    let id = ok(irl(&["submit", job.to_str().unwrap(), "--server", &server.url, "--token", CLIENT]), "submit").trim().to_string();
    let watched = ok(irl(&["watch", &id, "--server", &server.url, "--token", CLIENT, "--json"]), "watch");
    assert!(watched.lines().last().unwrap_or_default().contains("succeeded"), "{watched}");
}

#[test]
fn the_server_listens_beyond_loopback_only_with_tokens() {
    let tmp = TempDir::new("listen");
    let out = Command::new(bin("irl-server")).args(["--listen", "0.0.0.0:0", "--data-dir"]).arg(tmp.path()).output().unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--listen 0.0.0.0:0") && stderr.contains("--client-token-file"), "{stderr}");
    // Tokens that are equal, or only one of the two, are refused too.
    let same = write(tmp.path(), "same.token", CLIENT);
    let out = Command::new(bin("irl-server"))
        .args(["--listen", "127.0.0.1:0", "--data-dir"])
        .arg(tmp.path())
        .args(["--client-token-file", same.to_str().unwrap(), "--worker-token-file", same.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        !out.status.success() && String::from_utf8_lossy(&out.stderr).contains("must differ"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn limits_are_refused_naming_the_limit_and_health_is_served() {
    let tmp = TempDir::new("limits");
    let server =
        Server::start_with(&tmp.path().join("data"), &["--max-jobs", "1", "--max-job-env-steps", "2000000", "--max-upload-mb", "1"]);
    let health = ok(irl(&["health", "--server", &server.url]), "health");
    assert_eq!(health.trim(), "SERVING");

    let over_steps =
        write(tmp.path(), "steps.toml", &TINY_JOB.replace("max_iterations = 2", "max_iterations = 2\nmax_env_steps = 3000000"));
    let stderr = fails(irl(&["submit", over_steps.to_str().unwrap(), "--server", &server.url]), "env steps over the limit");
    assert!(stderr.contains("train.max_env_steps") && stderr.contains("--max-job-env-steps"), "{stderr}");

    // A demo file over the upload limit (2 MB of episodes; the limit is 1 MB).
    let big = write(
        tmp.path(),
        "big.toml",
        &format!("{}\n[demos]\npath = \"big.safetensors\"\n", TINY_JOB.replace("algo = \"rl\"", "algo = \"gail\"")),
    );
    std::fs::write(tmp.path().join("big.safetensors"), vec![0u8; 2 << 20]).unwrap();
    let stderr = fails(irl(&["submit", big.to_str().unwrap(), "--server", &server.url]), "upload over the limit");
    assert!(stderr.contains("--max-upload-mb"), "{stderr}");

    // With one job queued (no worker runs it), a second is refused.
    let job = write(tmp.path(), "job.toml", TINY_JOB);
    ok(irl(&["submit", job.to_str().unwrap(), "--server", &server.url]), "first job");
    let stderr = fails(irl(&["submit", job.to_str().unwrap(), "--server", &server.url]), "second job");
    assert!(stderr.contains("--max-jobs"), "{stderr}");
}

#[test]
fn garbage_and_oversized_messages_are_refused_and_the_server_serves_on() {
    use std::io::Write;
    let tmp = TempDir::new("garbage");
    let server = Server::start_with(&tmp.path().join("data"), &["--max-message-mb", "1"]);
    let addr = server.url.strip_prefix("http://").unwrap();
    // Not HTTP/2 at all, then a valid preface followed by noise.
    for bytes in
        [b"GET / HTTP/1.1\r\n\r\n\x00\xff garbage".to_vec(), [b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n".to_vec(), vec![0xAB; 4096]].concat()]
    {
        let mut socket = std::net::TcpStream::connect(addr).unwrap();
        let _ = socket.write_all(&bytes);
        std::thread::sleep(Duration::from_millis(200));
    }
    assert_eq!(ok(irl(&["health", "--server", &server.url]), "health after garbage").trim(), "SERVING");

    // A 2 MB upload against a 1 MB message limit: irl submit streams it
    // (UploadJob, in chunks under any message limit), so it is refused only
    // for what it is, not a demo file.
    let job = write(
        tmp.path(),
        "big.toml",
        &format!("{}\n[demos]\npath = \"big.safetensors\"\n", TINY_JOB.replace("algo = \"rl\"", "algo = \"gail\"")),
    );
    std::fs::write(tmp.path().join("big.safetensors"), vec![0u8; 2 << 20]).unwrap();
    let stderr = fails(irl(&["submit", job.to_str().unwrap(), "--server", &server.url]), "a streamed upload of garbage");
    assert!(stderr.contains("demos: not a safetensors file"), "{stderr}");
    // An old client's unary SubmitJob of it is one 2 MB message: refused
    // with the limit named.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let status = rt.block_on(async {
        let mut client = irl_proto::v1::job_service_client::JobServiceClient::connect(server.url.clone()).await.unwrap();
        let request =
            irl_proto::v1::SubmitJobRequest { spec_toml: TINY_JOB.into(), demos: vec![0u8; 2 << 20], env_model: vec![], reward: vec![] };
        client.submit_job(request).await.unwrap_err()
    });
    assert!(status.message().contains("too large"), "{status:?}");
    assert_eq!(ok(irl(&["health", "--server", &server.url]), "health after the big message").trim(), "SERVING");

    // CartPole episodes of up to 100000 steps, 32 bytes each: 3 MB
    // trajectory messages, which its workers could not send to this server.
    let long =
        write(tmp.path(), "long.toml", &TINY_JOB.replace("id = \"CartPole-v1\"", "id = \"CartPole-v1\"\nmax_episode_steps = 100000"));
    let stderr = fails(irl(&["submit", long.to_str().unwrap(), "--server", &server.url]), "episodes over the message limit");
    assert!(stderr.contains("env.max_episode_steps") && stderr.contains("--max-message-mb"), "{stderr}");
}

#[test]
fn tls_with_mutual_tls_for_workers() {
    let tmp = TempDir::new("tls");
    let pki = make_pki(tmp.path());
    let p = |path: &std::path::PathBuf| path.to_str().unwrap().to_string();
    let server = Server::start_with(
        &tmp.path().join("data"),
        &["--tls-cert", &p(&pki.server_cert), "--tls-key", &p(&pki.server_key), "--tls-client-ca", &p(&pki.ca)],
    );
    let url = server.url.replace("http://", "https://");

    // Plaintext to a TLS server, and https without the CA, fail saying why.
    let plain = fails(irl(&["jobs", "--server", &server.url]), "plaintext to a TLS server");
    assert!(plain.contains("cannot reach") || plain.contains("https://"), "{plain}");
    let no_ca = fails(irl(&["jobs", "--server", &url]), "https without --tls-ca");
    assert!(no_ca.contains("--tls-ca"), "{no_ca}");

    // A worker without a certificate is told mutual TLS is required, and exits.
    let mut bare = Command::new(bin("irl-worker"))
        .args(["--server", &url, "--slots", "1", "--tls-ca", &p(&pki.ca)])
        .env("RUST_LOG", "warn")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let started = Instant::now();
    while bare.try_wait().unwrap().is_none() {
        assert!(started.elapsed() < Duration::from_secs(20), "a worker without a certificate kept running");
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = bare.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("mutual TLS") && stderr.contains("--tls-cert"), "{stderr}");

    // A certificate from another CA fails the handshake.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let rogue =
        irl_plumbing::tls::ClientTls { ca: Some(pki.ca.clone()), cert: Some(pki.rogue_cert.clone()), key: Some(pki.rogue_key.clone()) };
    let refused = rt.block_on(async {
        let channel = rogue.endpoint(&url).unwrap().connect().await?;
        let mut client = irl_proto::v1::rollout_service_client::RolloutServiceClient::new(channel);
        let (_tx, rx) = tokio::sync::mpsc::channel::<irl_proto::v1::WorkerMessage>(1);
        client.session(tokio_stream::wrappers::ReceiverStream::new(rx)).await.map(|_| ()).map_err(anyhow::Error::from)
    });
    assert!(refused.is_err(), "a worker certificate from another CA was accepted");

    // The real worker and a client trusting the CA run a job end to end.
    let _worker = Proc(
        Command::new(bin("irl-worker"))
            .args([
                "--server",
                &url,
                "--slots",
                "2",
                "--tls-ca",
                &p(&pki.ca),
                "--tls-cert",
                &p(&pki.worker_cert),
                "--tls-key",
                &p(&pki.worker_key),
            ])
            .env("RUST_LOG", "warn")
            .spawn()
            .unwrap(),
    );
    let job = write(tmp.path(), "job.toml", TINY_JOB);
    let id = ok(irl(&["submit", job.to_str().unwrap(), "--server", &url, "--tls-ca", &p(&pki.ca)]), "submit over TLS").trim().to_string();
    ok(irl(&["watch", &id, "--json", "--server", &url, "--tls-ca", &p(&pki.ca)]), "watch over TLS");
    let jobs = ok(irl(&["jobs", "--server", &url, "--tls-ca", &p(&pki.ca)]), "jobs over TLS");
    assert!(jobs.lines().any(|l| l.starts_with(&id) && l.contains("succeeded")), "{jobs}");
}

/// CPU seconds (user + system) a process has used, from /proc.
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let fields: Vec<&str> = stat.rsplit_once(')').unwrap().1.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of stat, 12 and 13 after the name.
    let ticks: f64 = fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap();
    ticks / 100.0
}

#[test]
fn idle_sockets_past_the_descriptor_limit_neither_stop_nor_spin_the_server() {
    let tmp = TempDir::new("idle-sockets");
    // 256 descriptors: the server keeps 128 for itself and serves 128 connections.
    let mut server = Server::start_under(&["prlimit", "--nofile=256:256"], &tmp.path().join("data"), &[]);
    let pid = server.proc.0.id();
    let addr = server.url.strip_prefix("http://").unwrap().to_string();
    let idle: Vec<_> = (0..370).map(|_| std::net::TcpStream::connect(&addr).unwrap()).collect();
    let (started, cpu_before) = (Instant::now(), cpu_seconds(pid));

    // Idle connections are closed at their first-bytes deadline (10 s), so
    // those waiting behind them are reached, and the probe behind all.
    loop {
        let health = irl(&["health", "--server", &server.url]);
        if health.status.success() {
            break;
        }
        assert!(server.proc.0.try_wait().unwrap().is_none(), "the server exited under 370 idle sockets");
        assert!(started.elapsed() < Duration::from_secs(60), "health did not come back within 60 s");
    }
    let (took, cpu) = (started.elapsed().as_secs_f64(), cpu_seconds(pid) - cpu_before);
    eprintln!("health served after {took:.1} s of 370 idle sockets; the server used {cpu:.2} CPU seconds meanwhile");
    assert!(cpu < 0.25 * took, "the server used {cpu:.1} CPU seconds in {took:.1} s of idle sockets");
    drop(idle);
    assert_eq!(ok(irl(&["health", "--server", &server.url]), "health").trim(), "SERVING");
    assert!(server.proc.0.try_wait().unwrap().is_none());
}
