//! Workers come and go: killed mid-job (kill -9) or frozen (SIGSTOP, so
//! only the heartbeat notices), their in-flight tasks go to the others, the
//! job reaches the same threshold as an undisturbed run, and no trajectory
//! is counted twice.

use std::process::Command;
use std::time::{Duration, Instant};

use irl_tests::*;

/// Submits EXPERT_JOB (PPO on CartPole to 500), in tasks of one
/// environment (eight per iteration, so that kills land mid-task), and
/// returns its id.
fn submit(server: &Server, dir: &std::path::Path) -> String {
    let job = write(dir, "job.toml", &EXPERT_JOB.replace("envs_per_task = 4", "envs_per_task = 1"));
    ok(server.irl(&["submit", job.to_str().unwrap()]), "submit").trim().to_string()
}

fn state_of(server: &Server, id: &str) -> String {
    let jobs = ok(server.irl(&["jobs"]), "jobs");
    jobs.lines().find(|l| l.starts_with(id)).and_then(|l| l.split_whitespace().nth(1)).unwrap_or("unknown").to_string()
}

fn summary_of(server: &Server, id: &str, dir: &std::path::Path) -> serde_json::Value {
    let out = dir.join("out");
    ok(server.irl(&["export", id, "--out", out.to_str().unwrap()]), "export");
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

/// The iterations the job has done, as `irl jobs --json` says.
fn iteration_of(server: &Server, id: &str) -> u64 {
    let listed: serde_json::Value = serde_json::from_str(&ok(server.irl(&["jobs", "--json"]), "jobs --json")).unwrap_or_default();
    listed.as_array().into_iter().flatten().find(|j| j["job_id"] == id).and_then(|j| j["iteration"].as_u64()).unwrap_or(0)
}

fn wait_until_done(server: &Server, id: &str, mut between: impl FnMut()) {
    let started = Instant::now();
    while !matches!(state_of(server, id).as_str(), "succeeded" | "failed" | "cancelled") {
        assert!(started.elapsed() < Duration::from_secs(600), "job {id} did not finish");
        between();
    }
}

fn assert_undamaged(summary: &serde_json::Value) {
    eprintln!("summary: {summary}");
    assert!(summary["final_return_mean"].as_f64().unwrap() >= 475.0, "{summary}");
    // Every iteration trained on exactly its 8 x 256 steps: a task's
    // answer must deliver all it asked for (the hub refuses less and more),
    // and a requeued task's earlier answer cannot mix in (a new task id).
    let iterations = summary["iterations"].as_u64().unwrap();
    assert_eq!(summary["env_steps"].as_u64().unwrap(), iterations * 8 * 256, "{summary}");
    assert!(summary["trajectories_accepted"].as_u64().unwrap() > 0);
}

#[test]
fn killing_a_worker_mid_job_again_and_again_loses_nothing() {
    let tmp = TempDir::new("kill-workers");
    let server = Server::start(&tmp.path().join("data"));
    // A worker that goes away holding tasks, for certain: it takes the
    // first ones and its connection drops, as a killed process's does.
    let mut first_victim = FakeWorker::connect(&server, 4);
    let id = submit(&server, tmp.path());
    first_victim.task(Duration::from_secs(30));
    drop(first_victim);
    let _steady = server.worker(1);
    // Then real workers killed again and again (SIGKILL), wherever they are:
    // one each time the job reaches a new iteration, however fast the job
    // runs (a kill every 0.9 s let a quick machine finish the job first).
    // The victim has more slots, so it holds most of the in-flight tasks
    // when a kill lands during rollouts.
    let mut victim = server.worker(4);
    let (mut kills, mut seen) = (0, 0);
    wait_until_done(&server, &id, || {
        std::thread::sleep(Duration::from_millis(20));
        let iteration = iteration_of(&server, &id);
        if iteration <= seen {
            return;
        }
        seen = iteration;
        let _ = victim.0.kill(); // SIGKILL
        let _ = victim.0.wait();
        kills += 1;
        victim = server.worker(4);
    });
    assert_eq!(state_of(&server, &id), "succeeded");
    let summary = summary_of(&server, &id, tmp.path());
    eprintln!("{kills} kills");
    // With the first victim, at least two workers went away mid-job (on
    // this 8-iteration job a kill per iteration lands 2-3 times: a killed
    // worker's successor takes a while to connect).
    assert!(kills >= 1, "the job ended before a worker was killed ({kills})");
    assert!(summary["tasks_reassigned"].as_u64().unwrap() >= 1, "no task was in flight on a killed worker: {summary}");
    assert_undamaged(&summary);
}

#[test]
fn a_frozen_worker_is_dropped_after_the_heartbeat_timeout() {
    let tmp = TempDir::new("frozen-worker");
    let server = Server::start_with(&tmp.path().join("data"), &["--heartbeat-seconds", "1"]);
    let _steady = server.worker(1);
    let frozen = server.worker(1);
    let id = submit(&server, tmp.path());
    std::thread::sleep(Duration::from_secs(2));
    let pid = frozen.0.id().to_string();
    assert!(Command::new("kill").args(["-STOP", &pid]).status().unwrap().success());
    wait_until_done(&server, &id, || std::thread::sleep(Duration::from_millis(300)));
    let _ = Command::new("kill").args(["-CONT", &pid]).status();
    assert_eq!(state_of(&server, &id), "succeeded");
    assert_undamaged(&summary_of(&server, &id, tmp.path()));
}

#[test]
fn sigterm_stops_the_server_with_workers_connected_and_the_workers_wait_for_the_next() {
    let tmp = TempDir::new("sigterm");
    let mut server = Server::start(&tmp.path().join("data"));
    let mut worker = server.worker(1);
    std::thread::sleep(Duration::from_millis(500));
    // The server ends the workers' sessions instead of waiting on them.
    terminate("irl-server", &mut server.proc.0);
    std::thread::sleep(Duration::from_secs(1));
    assert!(worker.0.try_wait().unwrap().is_none(), "the worker should keep reconnecting, not exit");
    terminate("irl-worker", &mut worker.0);
}
