//! Ctrl-C during `irl run`: the job is checkpointed, what it has is left in
//! --out, and `irl run --resume` continues it from there to the end.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

use irl_tests::*;

#[test]
fn ctrl_c_checkpoints_and_leaves_the_policy_and_resume_finishes_the_job() {
    let tmp = TempDir::new("interrupt");
    let out = tmp.path().join("out");
    let text = EXPERT_JOB.replace("max_iterations = 150", "max_iterations = 12").replace("stop_at_return = 500", "stop_at_return = 100000")
        + "[eval]\nepisodes = 4\nfinal_episodes = 4\nrandom_episodes = 4\n";
    let job = write(tmp.path(), "job.toml", &text);
    let mut run = Proc(
        Command::new(bin("irl"))
            .args(["run", job.to_str().unwrap(), "--out", out.to_str().unwrap(), "--json"])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // Progress lines on stdout: interrupt after the third iteration.
    let stdout = run.0.stdout.take().unwrap();
    for line in BufReader::new(stdout).lines() {
        let progress: serde_json::Value = serde_json::from_str(&line.unwrap()).expect("stdout holds JSON lines only");
        if progress["iteration"].as_u64().unwrap_or(0) >= 3 {
            break;
        }
    }
    assert!(Command::new("kill").args(["-INT", &run.0.id().to_string()]).status().unwrap().success());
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
