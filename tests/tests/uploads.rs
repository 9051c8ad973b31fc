//! What uploads cost the server (docs/DEMOS.md, "What demos cost in
//! memory"): an upload over the limit is refused from its declared size,
//! before it is sent; one under it is streamed to disk and parsed from
//! there, so that the server's peak RSS (VmHWM, which does not depend on
//! timing) rises by about the upload, not several times it; the console's
//! form streams likewise; and a job resumed after a restart finds its
//! demos in the store.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use irl_core::Segment;
use irl_core::demos::Demos;
use irl_core::space::Space;
use irl_tests::{GAIL_JOB, Server, TempDir, fails, free_port, ok, write};

const MB: u64 = 1 << 20;

/// A valid CartPole-v1 demo file of about `mb` MB (48 bytes a step, in
/// episodes of 500 steps).
fn demo_file(dir: &std::path::Path, mb: u64) -> std::path::PathBuf {
    let episodes = (mb * MB / 48 / 500) as usize;
    let episode = |e: usize| Segment {
        env_index: 0,
        observations: (0..2000).map(|i| ((i + e) % 97) as f32 * 1e-3).collect(),
        actions: (0..500).map(|i| (i % 2) as f32).collect(),
        log_probs: vec![0.0; 500],
        env_rewards: vec![1.0; 500],
        final_observation: vec![0.01; 4],
        terminated: false,
        truncated: true,
        starts_episode: true,
        episode_metrics: vec![],
    };
    let demos = Demos {
        env_id: "CartPole-v1".into(),
        observation_space: Space::uniform_box(4, -5.0, 5.0),
        action_space: Space::Discrete { n: 2 },
        episodes: (0..episodes).map(episode).collect(),
    };
    let path = dir.join(format!("demos-{mb}.safetensors"));
    demos.save(&path).unwrap();
    path
}

/// A GAIL job on `demos`.
fn gail_job(dir: &std::path::Path, demos: &std::path::Path) -> std::path::PathBuf {
    write(dir, "gail.toml", &GAIL_JOB.replace("DEMOS", demos.to_str().unwrap()))
}

/// The server's `field` of /proc/PID/status (VmRSS, VmHWM), MB.
fn memory(server: &Server, field: &str) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{}/status", server.proc.0.id())).unwrap();
    let line = status.lines().find(|l| l.starts_with(field)).unwrap_or_else(|| panic!("no {field} in {status}"));
    line.split_whitespace().nth(1).unwrap().parse::<u64>().unwrap() / 1024
}

/// The server's RSS once it has settled after starting (its runtime's
/// threads, libtorch loaded), MB.
fn idle(server: &Server) -> u64 {
    std::thread::sleep(Duration::from_secs(1));
    memory(server, "VmRSS")
}

#[test]
fn an_upload_over_the_limit_is_refused_naming_the_limit_before_it_is_read() {
    let tmp = TempDir::new("uploads-over");
    let server = Server::start_with(&tmp.path().join("data"), &["--max-upload-mb", "8"]);
    let before = idle(&server);
    // Refused from its size: what it holds does not matter.
    let demos = tmp.path().join("big.safetensors");
    std::fs::write(&demos, vec![0u8; 64 << 20]).unwrap();
    let started = Instant::now();
    let stderr = fails(server.irl(&["submit", gail_job(tmp.path(), &demos).to_str().unwrap()]), "an upload over the limit");
    assert!(stderr.contains("the upload (64.0 MB) is over this server's limit of 8.0 MB (irl-server --max-upload-mb)"), "{stderr}");
    assert!(started.elapsed() < Duration::from_secs(20), "refused after {:?}", started.elapsed());
    // Nothing of it was buffered (before: the whole message and a copy, +128 MB).
    let rise = memory(&server, "VmHWM").saturating_sub(before);
    assert!(rise < 16, "refusing a 64 MB upload raised the server's peak RSS by {rise} MB");
    assert_eq!(std::fs::read_dir(tmp.path().join("data/uploads")).unwrap().count(), 0, "the refused upload left a file");
}

#[test]
fn one_upload_raises_the_servers_peak_memory_by_about_its_size() {
    let tmp = TempDir::new("uploads-peak");
    let server = Server::start(&tmp.path().join("data"));
    let demos = demo_file(tmp.path(), 40);
    let before = idle(&server);
    let id = ok(server.irl(&["submit", gail_job(tmp.path(), &demos).to_str().unwrap()]), "submit").trim().to_string();
    // Running (no worker: it waits for rollouts), its expert tensors built.
    server.jobs_line_saying(&id, "running", Duration::from_secs(60));
    std::thread::sleep(Duration::from_secs(3));
    let (peak, kept) = (memory(&server, "VmHWM") - before, memory(&server, "VmRSS").saturating_sub(before));
    // docs/DEMOS.md: the file plus 30 to 35 MB at the peak (+70 MB
    // measured), about its size kept (+54), each with some 15 MB the job
    // needs anyway: the upload's own cost within its size plus 30 MB, as
    // the docs promise, with 10 MB of margin for the allocator (before:
    // +230 MB at the peak).
    assert!(peak < 40 + 30 + 15 + 10, "a 40 MB upload raised the server's peak RSS by {peak} MB");
    assert!(kept < 40 + 30, "a 40 MB upload's job keeps {kept} MB");
    // The job directory holds the upload itself (linked, not re-written).
    let copy = tmp.path().join("data/jobs").join(&id).join("demos.safetensors");
    assert_eq!(std::fs::metadata(copy).unwrap().len(), std::fs::metadata(&demos).unwrap().len());
}

/// A POST to the console of `body` with `content_type`; its status and body.
fn post(addr: &str, path: &str, content_type: &str, body: &[u8]) -> (u16, String) {
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    let head = format!(
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nx-irl-console: 1\r\ncontent-type: {content_type}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes()).unwrap();
    // A server that refuses early may close before the body is all sent.
    let _ = stream.write_all(body);
    let mut raw = Vec::new();
    let _ = stream.read_to_end(&mut raw);
    let text = String::from_utf8_lossy(&raw).to_string();
    let code = text.split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (code, text.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default())
}

#[test]
fn the_consoles_form_streams_its_demo_file_and_refuses_one_over_the_limit() {
    let tmp = TempDir::new("uploads-console");
    let addr = format!("127.0.0.1:{}", free_port());
    let server = Server::start_with(&tmp.path().join("data"), &["--http-listen", addr.as_str(), "--max-upload-mb", "4"]);
    irl_tests::wait_listening(&addr);
    let spec = GAIL_JOB.replace("path = \"DEMOS\"\n", "");
    let upload = |demos: &[u8]| {
        let body = [spec.as_bytes(), demos].concat();
        post(&addr, &format!("/api/jobs?spec_bytes={}", spec.len()), "application/octet-stream", &body)
    };
    let (code, body) = upload(&vec![0u8; 6 << 20]);
    assert_eq!(code, 413, "{body}");
    assert!(body.contains("the upload (6.0 MB) is over this server's limit of 4.0 MB (irl-server --max-upload-mb)"), "{body}");
    let demos = std::fs::read(demo_file(tmp.path(), 2)).unwrap();
    let (code, body) = upload(&demos);
    assert_eq!(code, 201, "{body}");
    let id = serde_json::from_str::<serde_json::Value>(&body).unwrap()["job_id"].as_str().unwrap().to_string();
    server.jobs_line_saying(&id, "running", Duration::from_secs(60));
    // A bad demo file is refused naming the field, as SubmitJob does.
    let (code, body) = upload(b"not a demo file");
    assert_eq!(code, 400, "{body}");
    assert!(body.contains("demos"), "{body}");
    // The JSON form (demos in base64) is still taken.
    use base64::Engine;
    let json = serde_json::json!({ "spec_toml": spec, "demos_base64": base64::engine::general_purpose::STANDARD.encode(&demos) });
    let (code, body) = post(&addr, "/api/jobs", "application/json", json.to_string().as_bytes());
    assert_eq!(code, 201, "{body}");
}

#[test]
fn a_job_resumed_after_a_restart_finds_its_demos_in_the_store() {
    let tmp = TempDir::new("uploads-resume");
    let data = tmp.path().join("data");
    let demos = demo_file(tmp.path(), 2);
    let mut server = Server::start(&data);
    let id = ok(server.irl(&["submit", gail_job(tmp.path(), &demos).to_str().unwrap()]), "submit").trim().to_string();
    server.jobs_line_saying(&id, "running", Duration::from_secs(60));
    // Killed (no shutdown): the store says the job runs; the next server resumes it.
    server.proc.0.kill().unwrap();
    server.proc.0.wait().unwrap();
    let server = Server::start(&data);
    let line = server.jobs_line_saying(&id, "running", Duration::from_secs(60));
    assert!(!line.contains("could not be resumed"), "{line}");
    let info = ok(server.irl(&["jobs", "--json"]), "jobs");
    assert!(!info.contains("could not be resumed"), "{info}");
}
