//! Who may talk to a server: tokens by role on every call, and no
//! listening beyond loopback without them.

use std::process::Command;
use std::time::{Duration, Instant};

use irl_tests::*;

const CLIENT: &str = "client-token-0123456789abcdef";
const WORKER: &str = "worker-token-0123456789abcdef";

const TINY_JOB: &str = r#"
algo = "ppo"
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
    for (token, expected) in [(None, "missing token"), (Some("not-the-token-at-all"), "invalid client token"), (Some(WORKER), "worker token")] {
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
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("must differ"), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn limits_are_refused_naming_the_limit_and_health_is_served() {
    let tmp = TempDir::new("limits");
    let server = Server::start_with(&tmp.path().join("data"), &["--max-jobs", "1", "--max-job-env-steps", "2000000", "--max-upload-mb", "1"]);
    let health = ok(irl(&["health", "--server", &server.url]), "health");
    assert_eq!(health.trim(), "SERVING");

    let over_steps = write(tmp.path(), "steps.toml", &TINY_JOB.replace("max_iterations = 2", "max_iterations = 2\nmax_env_steps = 3000000"));
    let stderr = fails(irl(&["submit", over_steps.to_str().unwrap(), "--server", &server.url]), "env steps over the limit");
    assert!(stderr.contains("train.max_env_steps") && stderr.contains("--max-job-env-steps"), "{stderr}");

    // A demo file over the upload limit (2 MB of episodes; the limit is 1 MB).
    let big = write(tmp.path(), "big.toml", &format!("{}\n[demos]\npath = \"big.safetensors\"\n", TINY_JOB.replace("algo = \"ppo\"", "algo = \"bc\"")));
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
    for bytes in [b"GET / HTTP/1.1\r\n\r\n\x00\xff garbage".to_vec(), [b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n".to_vec(), vec![0xAB; 4096]].concat()] {
        let mut socket = std::net::TcpStream::connect(addr).unwrap();
        let _ = socket.write_all(&bytes);
        std::thread::sleep(Duration::from_millis(200));
    }
    assert_eq!(ok(irl(&["health", "--server", &server.url]), "health after garbage").trim(), "SERVING");

    // A 2 MB upload against a 1 MB message limit: refused with the limit named.
    let job = write(tmp.path(), "big.toml", &format!("{}\n[demos]\npath = \"big.safetensors\"\n", TINY_JOB.replace("algo = \"ppo\"", "algo = \"bc\"")));
    std::fs::write(tmp.path().join("big.safetensors"), vec![0u8; 2 << 20]).unwrap();
    let stderr = fails(irl(&["submit", job.to_str().unwrap(), "--server", &server.url]), "oversized message");
    assert!(stderr.contains("too large") && stderr.contains("--max-message-mb"), "{stderr}");
    assert_eq!(ok(irl(&["health", "--server", &server.url]), "health after the big message").trim(), "SERVING");
}
