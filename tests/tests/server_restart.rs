//! The learner dies and comes back: killed (kill -9) mid-job, or stopped
//! (SIGTERM), a server restarted on the same data directory resumes the job
//! from its newest readable checkpoint, the workers reconnect by themselves,
//! and finished jobs stay listed with their artifacts.

use std::time::{Duration, Instant};

use irl_proto::v1 as pb;
use irl_tests::*;

/// EXPERT_JOB (PPO on CartPole to 500) with a checkpoint every `every` iterations.
fn submit(server: &Server, dir: &std::path::Path, every: u64) -> String {
    let text = EXPERT_JOB.replace("[train]\n", &format!("[train]\ncheckpoint_every = {every}\ncheckpoints_kept = 3\n"));
    let job = write(dir, "job.toml", &text);
    ok(server.irl(&["submit", job.to_str().unwrap()]), "submit").trim().to_string()
}

/// The job's info from the server, or None while it cannot be reached.
fn info(server: &Server, id: &str) -> Option<pb::JobInfo> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let mut client = pb::job_service_client::JobServiceClient::connect(server.url.clone()).await.ok()?;
        client.get_job(pb::GetJobRequest { job_id: id.to_string() }).await.ok().map(|r| r.into_inner())
    })
}

fn iteration(info: &pb::JobInfo) -> u64 {
    info.progress.as_ref().map(|p| p.iteration).unwrap_or(0)
}

/// Polls until the job has trained at least `n` iterations; returns the count seen.
fn wait_for_iteration(server: &Server, id: &str, n: u64) -> u64 {
    let started = Instant::now();
    loop {
        if let Some(i) = info(server, id) {
            assert!(
                i.state == pb::JobState::Running as i32 || i.state == pb::JobState::Queued as i32,
                "job ended before iteration {n}: {i:?}"
            );
            if iteration(&i) >= n {
                return iteration(&i);
            }
        }
        assert!(started.elapsed() < Duration::from_secs(300), "job {id} never reached iteration {n}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn wait_until_final(server: &Server, id: &str) -> pb::JobInfo {
    let started = Instant::now();
    loop {
        if let Some(i) = info(server, id)
            && [pb::JobState::Succeeded, pb::JobState::Failed, pb::JobState::Cancelled].iter().any(|s| *s as i32 == i.state)
        {
            return i;
        }
        assert!(started.elapsed() < Duration::from_secs(600), "job {id} did not finish");
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn summary_of(server: &Server, id: &str, out: &std::path::Path) -> serde_json::Value {
    ok(server.irl(&["export", id, "--out", out.to_str().unwrap()]), "export");
    read_json(&out.join("summary.json"))
}

fn checkpoint_iterations(data: &std::path::Path, id: &str) -> Vec<u64> {
    let mut found: Vec<u64> = std::fs::read_dir(data.join("jobs").join(id).join("checkpoints"))
        .map(|d| d.flatten().filter_map(|e| e.file_name().to_str()?.strip_prefix("iter-")?.strip_suffix(".ckpt")?.parse().ok()).collect())
        .unwrap_or_default();
    found.sort_unstable();
    found
}

fn kill9(server: &mut Server) {
    let _ = server.proc.0.kill();
    let _ = server.proc.0.wait();
}

#[test]
fn a_server_killed_mid_job_resumes_it_from_its_checkpoint_and_the_workers_come_back() {
    let tmp = TempDir::new("server-kill9");
    let data = tmp.path().join("data");
    let log = tmp.path().join("server.log");
    let addr = format!("127.0.0.1:{}", free_port());
    let mut server = Server::start_at(&data, &addr, &[], Some(&log));
    let mut workers = [server.worker(1), server.worker(1)];
    let id = submit(&server, tmp.path(), 2);
    let seen = wait_for_iteration(&server, &id, 5);
    kill9(&mut server);
    let checkpoints = checkpoint_iterations(&data, &id);
    let newest = *checkpoints.last().expect("a checkpoint was written before the kill");
    eprintln!("killed at iteration >= {seen}; checkpoints {checkpoints:?}");
    assert!(newest + 2 >= seen, "the newest checkpoint ({newest}) is more than one interval behind iteration {seen}");

    // Same address and data directory; the same two workers, not restarted.
    let server = Server::start_at(&data, &addr, &[], Some(&log));
    let ended = wait_until_final(&server, &id);
    assert_eq!(ended.state, pb::JobState::Succeeded as i32, "{ended:?}");
    for w in &mut workers {
        assert!(w.0.try_wait().unwrap().is_none(), "a worker exited instead of reconnecting");
    }
    let summary = summary_of(&server, &id, &tmp.path().join("out"));
    eprintln!("summary: {summary}");
    assert_eq!(summary["resumed_from_iterations"], serde_json::json!([newest]), "{summary}");
    assert!(summary["final_return_mean"].as_f64().unwrap() >= 475.0, "{summary}");
    assert_eq!(summary["env_steps"].as_u64().unwrap(), summary["iterations"].as_u64().unwrap() * 8 * 256, "{summary}");
    // metrics.csv has each iteration once: rows after the checkpoint were
    // cut when the job resumed, then trained again.
    let metrics = std::fs::read_to_string(tmp.path().join("out").join("metrics.csv")).unwrap();
    let rows: Vec<u64> = metrics.lines().skip(1).map(|l| l.split(',').next().unwrap().parse().unwrap()).collect();
    assert_eq!(rows, (1..=summary["iterations"].as_u64().unwrap()).collect::<Vec<_>>(), "{metrics}");
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.contains("resumed from checkpoint"), "{text}");

    // Finished jobs outlive the next restart too, artifacts and all.
    let mut server = server;
    kill9(&mut server);
    let server = Server::start_at(&data, &addr, &[], Some(&log));
    let listed = ok(server.irl(&["jobs"]), "jobs");
    assert!(listed.lines().any(|l| l.starts_with(&id) && l.contains("succeeded")), "{listed}");
    let again = summary_of(&server, &id, &tmp.path().join("out2"));
    assert_eq!(again, summary);
}

#[test]
fn sigterm_checkpoints_and_a_corrupt_newest_checkpoint_falls_back_to_the_previous() {
    let tmp = TempDir::new("server-corrupt");
    let data = tmp.path().join("data");
    let log = tmp.path().join("server.log");
    let addr = format!("127.0.0.1:{}", free_port());
    let mut server = Server::start_at(&data, &addr, &[], Some(&log));
    let _worker = server.worker(2);
    // Periodic checkpoints far apart: the ones there are come from SIGTERM.
    let id = submit(&server, tmp.path(), 1000);
    let seen = wait_for_iteration(&server, &id, 3);
    terminate("irl-server", &mut server.proc.0);
    let after_first = checkpoint_iterations(&data, &id);
    assert_eq!(after_first.len(), 1, "{after_first:?}");
    assert!(after_first[0] >= seen - 1, "SIGTERM's checkpoint ({after_first:?}) is behind iteration {seen}");

    // Resume, stop again after two more iterations: two checkpoints.
    let mut server = Server::start_at(&data, &addr, &[], Some(&log));
    wait_for_iteration(&server, &id, after_first[0] + 2);
    terminate("irl-server", &mut server.proc.0);
    let both = checkpoint_iterations(&data, &id);
    assert_eq!(both.len(), 2, "{both:?}");

    // Flip bytes in the middle of the newest.
    let newest = data.join("jobs").join(&id).join("checkpoints").join(format!("iter-{:06}.ckpt", both[1]));
    let mut bytes = std::fs::read(&newest).unwrap();
    let middle = bytes.len() / 2;
    for b in &mut bytes[middle..middle + 16] {
        *b ^= 0xA5;
    }
    std::fs::write(&newest, bytes).unwrap();

    let server = Server::start_at(&data, &addr, &[], Some(&log));
    let ended = wait_until_final(&server, &id);
    assert_eq!(ended.state, pb::JobState::Succeeded as i32, "{ended:?}");
    let text = std::fs::read_to_string(&log).unwrap();
    let warning =
        text.lines().find(|l| l.contains("falling back to the previous one")).unwrap_or_else(|| panic!("no fallback warning in:\n{text}"));
    assert!(warning.contains(&format!("iter-{:06}.ckpt", both[1])) && warning.contains("CRC-32"), "{warning}");
    let summary = summary_of(&server, &id, &tmp.path().join("out"));
    // The second resume was from the checkpoint the corrupt one replaced.
    assert_eq!(summary["resumed_from_iterations"], serde_json::json!([both[0]]), "{summary}");
    assert!(summary["final_return_mean"].as_f64().unwrap() >= 475.0, "{summary}");
}

#[test]
fn sigterm_with_a_watch_connected_exits_promptly_and_the_watch_follows_the_restart() {
    let tmp = TempDir::new("server-watch");
    let data = tmp.path().join("data");
    let addr = format!("127.0.0.1:{}", free_port());
    let mut server = Server::start_at(&data, &addr, &[], None);
    let _worker = server.worker(2);
    let id = submit(&server, tmp.path(), 1000);
    let mut watcher = Proc(
        std::process::Command::new(bin("irl"))
            .args(["watch", &id, "--server", &server.url])
            .env("RUST_LOG", "warn")
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // Its lines, as they come: the server must not stop before the watch
    // has reached it (a cold start of `irl` on a fresh clone has taken
    // longer than two iterations), or the watch rightly reports a server
    // it never reached as an error instead of following a restart.
    let stderr_lines = std::io::BufReader::new(watcher.0.stderr.take().unwrap());
    let (line_tx, lines) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        let mut all = String::new();
        for line in std::io::BufRead::lines(stderr_lines).map_while(Result::ok) {
            let _ = line_tx.send(());
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    lines.recv_timeout(Duration::from_secs(60)).expect("irl watch printed nothing within 60 s");
    wait_for_iteration(&server, &id, 2);
    // The watch stream must not hold the shutdown open.
    let stopping = Instant::now();
    terminate("irl-server", &mut server.proc.0);
    let stopped = stopping.elapsed();
    assert!(stopped < Duration::from_secs(10), "the server took {stopped:?} to stop with a watch connected");
    assert!(watcher.0.try_wait().unwrap().is_none(), "irl watch gave up when the server went away");

    // The next server resumes the job; the same watch follows it to its end.
    let server = Server::start_at(&data, &addr, &[], None);
    let ended = wait_until_final(&server, &id);
    assert_eq!(ended.state, pb::JobState::Succeeded as i32, "{ended:?}");
    let started = Instant::now();
    let status = loop {
        if let Some(status) = watcher.0.try_wait().unwrap() {
            break status;
        }
        assert!(started.elapsed() < Duration::from_secs(30), "irl watch did not end with the job");
        std::thread::sleep(Duration::from_millis(100));
    };
    let stderr = reader.join().unwrap();
    assert!(status.success(), "irl watch: {status}\n{stderr}");
    assert!(stderr.contains("reconnecting") && stderr.contains("reconnected"), "{stderr}");
    assert!(stderr.contains(&format!("{id} succeeded")), "a final line says how it ended:\n{stderr}");
    assert!(!stderr.contains("h2 protocol error"), "{stderr}");
}

#[test]
fn a_second_server_on_a_data_directory_or_run_on_an_output_is_refused_naming_the_holder() {
    let tmp = TempDir::new("locks");
    let data = tmp.path().join("data");
    let first = Server::start(&data);
    let second = std::process::Command::new(bin("irl-server"))
        .args(["--listen", "127.0.0.1:0", "--data-dir"])
        .arg(&data)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success(), "a second server started on the same data directory");
    assert!(stderr.contains(&format!("pid {}", first.proc.0.id())) && stderr.contains("irl-server"), "{stderr}");

    // Two `irl run`s on one output directory.
    let out = tmp.path().join("out");
    let job = write(tmp.path(), "job.toml", &EXPERT_JOB.replace("stop_at_return = 500", "stop_at_return = 100000"));
    let running = Proc(
        std::process::Command::new(bin("irl"))
            .args(["run", job.to_str().unwrap(), "--out", out.to_str().unwrap(), "--json"])
            .env("RUST_LOG", "warn")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    let started = Instant::now();
    while !out.join(".irl.lock").exists() {
        assert!(started.elapsed() < Duration::from_secs(30), "the first run never locked its output");
        std::thread::sleep(Duration::from_millis(50));
    }
    let stderr = fails(irl(&["run", job.to_str().unwrap(), "--out", out.to_str().unwrap()]), "a second run on the same --out");
    assert!(stderr.contains("--out") && stderr.contains(&format!("pid {}", running.0.id())), "{stderr}");
    // An output that is a file is named as one.
    let file = write(tmp.path(), "a-file", "x");
    let stderr = fails(irl(&["run", job.to_str().unwrap(), "--out", file.to_str().unwrap()]), "--out a file");
    assert!(stderr.contains("is not a directory") && !stderr.contains("cannot reach"), "{stderr}");
}

#[test]
fn a_cancel_is_recorded_at_once_so_a_crash_right_after_it_does_not_resume_the_job() {
    let tmp = TempDir::new("durable-cancel");
    let data = tmp.path().join("data");
    let mut server = Server::start(&data);
    // A worker that takes the task and never answers holds the job in its
    // first rollout; its policy (4096x2048, 8M parameters) makes the
    // cancelled job's own record come long after the cancel is answered.
    let _silent = FakeWorker::connect(&server, 1);
    let big = TINY_JOB.replace("[train]", "[policy]\nhidden = [4096, 2048]\n[train]");
    let id = ok(server.irl(&["submit", write(tmp.path(), "job.toml", &big).to_str().unwrap()]), "submit").trim().to_string();
    wait_for_iteration(&server, &id, 0);
    std::thread::sleep(Duration::from_millis(500));
    ok(server.irl(&["cancel", &id]), "cancel");
    kill9(&mut server);

    let restarted = Server::start(&data);
    let after = info(&restarted, &id).expect("the job is listed after the restart");
    assert_eq!(after.state, pb::JobState::Cancelled as i32, "{after:?}");
}

#[test]
fn concurrent_submits_never_pass_the_job_limit() {
    let tmp = TempDir::new("max-jobs");
    let server = Server::start_with(&tmp.path().join("data"), &["--max-jobs", "3"]);
    let job = write(tmp.path(), "job.toml", TINY_JOB);
    let submits: Vec<_> = (0..30)
        .map(|_| {
            let (url, job) = (server.url.clone(), job.clone());
            std::thread::spawn(move || irl(&["submit", job.to_str().unwrap(), "--server", &url]))
        })
        .collect();
    let outputs: Vec<_> = submits.into_iter().map(|t| t.join().unwrap()).collect();
    let taken = outputs.iter().filter(|o| o.status.success()).count();
    assert_eq!(taken, 3, "30 concurrent submits to a server of --max-jobs 3 took {taken}");
    let refused = outputs.iter().find(|o| !o.status.success()).map(|o| String::from_utf8_lossy(&o.stderr).to_string()).unwrap();
    assert!(refused.contains("--max-jobs"), "{refused}");
    let jobs = ok(server.irl(&["jobs"]), "jobs");
    assert_eq!(jobs.lines().filter(|l| l.starts_with("job-")).count(), 3, "{jobs}");
}
