//! Ctrl-C during `irl run`: the job is checkpointed, what it has is left in
//! --out, and `irl run --resume` continues it from there to the end.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

use irl_tests::*;

/// `irl run JOB --out OUT --json`, sent SIGINT (Ctrl-C) once its progress
/// lines on stdout reach `iteration`.
fn interrupted_after(job: &Path, out: &Path, iteration: u64) -> Proc {
    let mut run = Proc(
        Command::new(bin("irl"))
            .args(["run", job.to_str().unwrap(), "--out", out.to_str().unwrap(), "--json"])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let stdout = run.0.stdout.take().unwrap();
    for line in BufReader::new(stdout).lines() {
        let progress: serde_json::Value = serde_json::from_str(&line.unwrap()).expect("stdout holds JSON lines only");
        if progress["iteration"].as_u64().unwrap_or(0) >= iteration {
            break;
        }
    }
    assert!(Command::new("kill").args(["-INT", &run.0.id().to_string()]).status().unwrap().success());
    run
}

#[test]
fn ctrl_c_checkpoints_and_leaves_the_policy_and_resume_finishes_the_job() {
    let tmp = TempDir::new("interrupt");
    let out = tmp.path().join("out");
    let text = EXPERT_JOB.replace("max_iterations = 150", "max_iterations = 12").replace("stop_at_return = 500", "stop_at_return = 100000")
        + "[eval]\nepisodes = 4\nfinal_episodes = 4\nrandom_episodes = 4\n";
    let job = write(tmp.path(), "job.toml", &text);
    let mut run = interrupted_after(&job, &out, 3);
    let status = run.0.wait().unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(run.0.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert_eq!(status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("checkpointing") && stderr.contains("--resume"), "{stderr}");
    for file in ["policy.safetensors", "metrics.csv", "spec.toml"] {
        assert!(out.join(file).is_file(), "{file} not left in --out:\n{stderr}");
    }
    let interrupted_rows = std::fs::read_to_string(out.join("metrics.csv")).unwrap().lines().count() - 1;
    assert!(interrupted_rows >= 3, "{interrupted_rows} rows");

    let resumed = ok(irl(&["run", job.to_str().unwrap(), "--out", out.to_str().unwrap(), "--resume", "--json"]), "--resume");
    let summary: serde_json::Value = serde_json::from_str(resumed.lines().last().unwrap()).unwrap();
    let summary = &summary["summary"];
    assert_eq!(summary["iterations"], 12, "{summary}");
    let from = summary["resumed_from_iterations"][0].as_u64().expect("resumed from a checkpoint");
    assert!(from >= 3, "resumed from iteration {from}: {summary}");
    let rows: Vec<u64> = std::fs::read_to_string(out.join("metrics.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(rows, (1..=12).collect::<Vec<_>>(), "each iteration once");
}

/// An off-policy job's actors wait for the learner's weights between
/// stretches: Ctrl-C used to leave them waiting, the stream to the embedded
/// server open, and `irl run` hanging after its checkpoint for ever.
#[test]
fn ctrl_c_stops_an_off_policy_run_too() {
    let tmp = TempDir::new("interrupt-sac");
    let out = tmp.path().join("out");
    let text = r#"
algo = "rl"
optimizer = "sac"
seed = 1
[env]
id = "Pendulum-v1"
[rollout]
num_envs = 1
envs_per_task = 1
steps_per_env = 50
[train]
max_iterations = 1000
[eval]
episodes = 2
every = 0
final_episodes = 2
random_episodes = 2
[policy]
hidden = [32, 32]
[sac]
learning_starts = 100
critic_hidden = [32, 32]
batch_size = 32
"#;
    let job = write(tmp.path(), "sac.toml", text);
    let mut run = interrupted_after(&job, &out, 5);
    // The checkpoint takes well under a second; a minute is for a busy machine.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    let status = loop {
        if let Some(status) = run.0.try_wait().unwrap() {
            break status;
        }
        assert!(std::time::Instant::now() < deadline, "irl run still running 60 s after Ctrl-C");
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(run.0.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert_eq!(status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("--resume") && out.join("policy.safetensors").is_file(), "{stderr}");
}
