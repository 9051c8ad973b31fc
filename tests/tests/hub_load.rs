//! The scale test's load generator (`irl-load`, bench/load.py) against a
//! real server: its fake workers connect, a PPO job runs to its end on
//! them, and the server's counters agree with what they sent. The figures
//! themselves are measured by bench/load.py, not here.

use std::process::Command;

use irl_tests::*;

const JOB: &str = r#"
name = "load"
algo = "rl"
seed = 1
[env]
id = "CartPole-v1"
[rollout]
num_envs = 64
envs_per_task = 1
steps_per_env = 4
[train]
max_iterations = 30
[ppo]
epochs = 1
minibatch_size = 256
[eval]
every = 1000
episodes = 4
final_episodes = 4
random_episodes = 4
"#;

fn load(server: &str, args: &[&str]) -> std::process::Output {
    Command::new(bin("irl-load")).args(["--server", server]).args(args).output().expect("run irl-load")
}

#[test]
fn fifty_fake_workers_run_a_job_to_its_end_and_the_server_counts_what_they_sent() {
    let tmp = TempDir::new("hub-load");
    let metrics = format!("127.0.0.1:{}", free_port());
    let server = Server::start_with(&tmp.path().join("data"), &["--metrics-listen", &metrics]);
    let job = write(tmp.path(), "job.toml", JOB);
    let id = ok(server.irl(&["submit", job.to_str().unwrap()]), "submit").trim().to_string();

    let generator = Command::new(bin("irl-load"))
        .args(["--server", &server.url, "--workers", "50", "--slots", "2", "--seconds", "20", "--ramp-seconds", "1"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("start irl-load");
    server.jobs_line_saying(&id, "succeeded", std::time::Duration::from_secs(20));
    let output = generator.wait_with_output().expect("irl-load ends");
    let report: serde_json::Value = serde_json::from_slice(ok(output, "irl-load").as_bytes()).expect("one JSON line");
    assert_eq!(report["connected"], 50, "{report}");
    assert_eq!(report["errors"], 0, "{report}");
    let tasks = report["tasks"].as_u64().unwrap();
    // 30 iterations of 64 tasks, and the evaluations' tasks.
    assert!(tasks >= 30 * 64, "{report}");
    let text = scrape(&metrics).unwrap();
    assert_eq!(sample(&text, "irl_tasks_done_total"), tasks as f64, "the server counts every TaskDone sent");
    assert_eq!(sample(&text, "irl_trajectories_total"), report["trajectories"].as_u64().unwrap() as f64);
    assert!(sample(&text, "irl_task_queue_wait_seconds_count") >= tasks as f64);
    assert!(sample(&text, "irl_weights_sent_bytes_total") > 0.0);
    assert_eq!(sample(&text, "irl_workers_connected"), 0.0, "the fake workers left when they were done");
}

#[test]
fn the_load_generator_is_bounded_and_loopback_only() {
    let refused = |args: &[&str], says: &str| {
        let output = load(args[0], &args[1..]);
        let err = fails(output, "irl-load");
        assert!(err.contains(says), "{args:?}: {err}");
    };
    refused(&["http://10.1.2.3:50051"], "loopback servers only");
    refused(&["http://127.0.0.1:1", "--workers", "2001"], "--workers: must be in 1..=2000");
    refused(&["http://127.0.0.1:1", "--slots", "0"], "--slots");
    refused(&["http://127.0.0.1:1", "--seconds", "3601"], "--seconds");
}
