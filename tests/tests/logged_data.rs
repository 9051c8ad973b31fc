//! IRL from logged data through the command line: logs read in every format
//! (Parquet as pyarrow writes it), bad logs refused with file, row and
//! column before anything is submitted, and the two learning checks of the
//! workflow: GAIL on Pendulum-v1 through a model of 50 logged episodes, and
//! a GCL air-purifier controller learned in a model of today's controller's logs,
//! scored on the real environments.

use irl_tests::*;

const DYNAMICS_JOB: &str = r#"
algo = "dynamics"
seed = 1
[logs]
path = "LOGS"
states = ["voc", "fan"]
actions = ["cmd"]
timestamp = "t"
discrete_actions = 5
[dynamics]
ensemble = 2
hidden = [16]
epochs = 5
"#;

fn dynamics_job(dir: &std::path::Path, logs: &str) -> std::path::PathBuf {
    write(dir, "dynamics.toml", &DYNAMICS_JOB.replace("LOGS", logs))
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text.lines().find(|l| l.starts_with('{')).unwrap_or_else(|| panic!("no JSON line in {text}"))).unwrap()
}

fn python() -> String {
    let venv = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv-test/bin/python");
    std::env::var("IRL_TEST_PYTHON").unwrap_or_else(|_| venv.display().to_string())
}

#[test]
fn logs_written_by_pyarrow_are_read_and_bad_logs_are_named() {
    let tmp = TempDir::new("logs-formats");
    let dir = tmp.path();
    // Parquet as pandas/pyarrow write it: int64 ids, float64 and int64 cells.
    let script = r#"
import sys, pyarrow as pa, pyarrow.parquet as pq
rows = {"episode": [3, 3, 3, 9, 9], "t": [0.0, 30.0, 60.0, 0.0, 30.0], "voc": [100.0, 180.0, 150.0, 90.0, 95.0],
        "fan": [0, 1, 2, 0, 0], "cmd": [1, 2, 2, 0, 1], "note": ["a", "b", "c", "d", "e"]}
pq.write_table(pa.table(rows), sys.argv[1] + "/good.parquet")
rows["voc"][3] = float("nan")
pq.write_table(pa.table(rows), sys.argv[1] + "/nan.parquet")
"#;
    let py = write(dir, "write.py", script);
    ok(std::process::Command::new(python()).arg(&py).arg(dir).output().expect("run python"), "pyarrow writes the logs");
    let info = json(&ok(irl(&["logs", "info", dynamics_job(dir, "good.parquet").to_str().unwrap()]), "logs info"));
    assert_eq!(info["episodes"], 2, "{info}");
    assert_eq!(info["transitions"], 3, "{info}");
    assert_eq!(info["state_ranges"]["voc"], serde_json::json!([90.0, 180.0]), "{info}");

    // Each bad log is refused by `irl run` before a job exists, naming the
    // file, the row and the column; the message, not a panic.
    let csv = "episode,t,voc,fan,cmd\n1,0,100,0,1\n1,30,120,1,2\n1,60,90,2,2\n2,0,50,0,0\n2,30,55,0,0\n";
    let cases: Vec<(&str, String, &str)> = vec![
        ("nan.parquet", String::new(), "row 4, column 'voc'"),
        ("missing.csv", csv.replace("voc,", "vox,"), "missing columns: voc"),
        ("text.csv", csv.replace("1,30,120", "1,30,high"), "row 2, column 'voc': 'high' is not a number"),
        ("nan.csv", csv.replace("1,30,120", "1,30,nan"), "row 2, column 'voc'"),
        ("short.csv", csv.replace("2,30,55,0,0\n", ""), "row 4, column 'episode': episode '2' has one row"),
        ("level.csv", csv.replace("1,30,120,1,2", "1,30,120,1,9"), "row 2, column 'cmd': 9 is not a level"),
        (
            "width.jsonl",
            "{\"episode\":1,\"t\":0,\"voc\":100,\"fan\":0,\"cmd\":1}\n{\"episode\":1,\"t\":30,\"voc\":120,\"fan\":1,\"cmd\":[1,2]}\n"
                .into(),
            "row 2, column 'cmd': 2 numbers where row 1 has 1 (mismatched dimension)",
        ),
    ];
    for (name, text, expected) in cases {
        if !text.is_empty() {
            write(dir, name, &text);
        }
        let job = dynamics_job(dir, name);
        let out = dir.join(format!("out-{name}"));
        let stderr = fails(irl(&["run", job.to_str().unwrap(), "--out", out.to_str().unwrap()]), name);
        assert!(
            stderr.contains(&dir.join(name).display().to_string()) && stderr.contains(expected),
            "{name}: expected '{expected}' in:\n{stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(!out.join("summary.json").exists());
    }
}

/// `irl eval`'s mean true return over 200 episodes (seeds 1000-1199).
fn true_return(env: &str, controller: &str) -> f64 {
    let report = json(&ok(irl(&["eval", "--env", env, "--controller", controller, "--episodes", "200", "--seed", "1000"]), "eval"));
    report["mean_return"].as_f64().unwrap()
}

fn path(p: &std::path::Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn gail_through_a_model_of_50_logged_pendulum_episodes_reaches_80_percent() {
    let tmp = TempDir::new("pendulum-from-logs");
    let dir = tmp.path();
    let expert = r#"
algo = "rl"
seed = 1
[env]
id = "Pendulum-v1"
[train]
max_iterations = 200
stop_at_return = -200
[eval]
every = 5
[ppo]
learning_rate = 0.001
gamma = 0.9
gae_lambda = 0.95
minibatch_size = 256
"#;
    ok(irl(&["run", path(&write(dir, "expert.toml", expert)), "--out", path(&dir.join("expert"))]), "expert");
    let policy = dir.join("expert/policy.safetensors");
    let logs = dir.join("logs.parquet");
    ok(
        irl(&[
            "logs",
            "record",
            "--env",
            "Pendulum-v1",
            "--controller",
            path(&policy),
            "--epsilon",
            "0.3",
            "--episodes",
            "50",
            "--seed",
            "0",
            "--out",
            path(&logs),
        ]),
        "logs",
    );
    let demos = dir.join("demos.safetensors");
    ok(
        irl(&[
            "demos",
            "record",
            "--policy",
            path(&policy),
            "--env",
            "Pendulum-v1",
            "--episodes",
            "25",
            "--seed",
            "5000",
            "--deterministic",
            "--out",
            path(&demos),
        ]),
        "demos",
    );

    let dynamics = format!(
        r#"
algo = "dynamics"
seed = 1
[logs]
path = "{}"
states = ["cos_theta", "sin_theta", "theta_dot"]
actions = ["torque"]
timestamp = "time_s"
[dynamics]
epochs = 600
patience = 30
"#,
        logs.display()
    );
    ok(irl(&["run", path(&write(dir, "dynamics.toml", &dynamics)), "--out", path(&dir.join("dynamics"))]), "dynamics");
    let fit: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("dynamics/summary.json")).unwrap()).unwrap();
    eprintln!("pendulum dynamics: {fit}");
    assert!(fit["one_step_rmse"]["theta_dot"].as_f64().unwrap() < 0.02, "{fit}");
    assert!(fit["rollout_rmse"]["theta_dot"].as_f64().unwrap() < fit["rollout_rmse_persistence"]["theta_dot"].as_f64().unwrap(), "{fit}");
    let figure = dir.join("dynamics.png");
    ok(irl(&["plot", "dynamics", path(&dir.join("dynamics")), "--out", path(&figure)]), "plot dynamics");
    assert!(std::fs::read(&figure).unwrap().starts_with(b"\x89PNG"));

    let gail = format!(
        r#"
algo = "gail"
seed = 1
[env]
id = "learned:{}"
[eval.env]
id = "Pendulum-v1"
[demos]
path = "{}"
[rollout]
num_envs = 8
steps_per_env = 256
envs_per_task = 4
[train]
max_iterations = 150
[eval]
episodes = 10
every = 10
final_episodes = 20
[ppo]
learning_rate = 0.001
anneal_learning_rate = true
gamma = 0.9
gae_lambda = 0.95
minibatch_size = 256
"#,
        dir.join("dynamics/dynamics.safetensors").display(),
        demos.display()
    );
    ok(irl(&["run", path(&write(dir, "gail.toml", &gail)), "--out", path(&dir.join("gail"))]), "gail in the learned model");
    let random = true_return("Pendulum-v1", "random");
    let expert = true_return("Pendulum-v1", path(&policy));
    let learned = true_return("Pendulum-v1", path(&dir.join("gail/policy.safetensors")));
    let normalized = (learned - random) / (expert - random);
    eprintln!("pendulum through the model: GAIL {learned:.1}, expert {expert:.1}, random {random:.1} -> normalized {normalized:.3}");
    assert!(normalized >= 0.8, "normalized {normalized:.3}");
}

#[test]
fn controllers_learned_from_air_purifier_logs_beat_todays_controller() {
    let tmp = TempDir::new("air-purifier-from-logs");
    let dir = tmp.path();
    let logs = dir.join("logs.parquet");
    ok(
        irl(&["logs", "record", "--env", "air-purifier", "--controller", "rule", "--episodes", "500", "--seed", "0", "--out", path(&logs)]),
        "logs",
    );
    let dynamics = format!(
        r#"
algo = "dynamics"
seed = 1
[logs]
path = "{}"
states = ["voc_ppb", "fan_speed", "minutes"]
actions = ["fan_command"]
timestamp = "time_s"
discrete_actions = 5
[dynamics]
history = 2
"#,
        logs.display()
    );
    ok(irl(&["run", path(&write(dir, "dynamics.toml", &dynamics)), "--out", path(&dir.join("dynamics"))]), "dynamics");

    // The expert of examples/ppo-air-purifier.toml, shorter, and its demos.
    let expert = std::fs::read_to_string(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/ppo-air-purifier.toml"))
        .unwrap()
        .replace("max_iterations = 800", "max_iterations = 300");
    ok(irl(&["run", path(&write(dir, "expert.toml", &expert)), "--out", path(&dir.join("expert"))]), "expert");
    let policy = dir.join("expert/policy.safetensors");
    let demos = dir.join("demos.safetensors");
    ok(
        irl(&[
            "demos",
            "record",
            "--policy",
            path(&policy),
            "--env",
            "air-purifier",
            "--episodes",
            "50",
            "--seed",
            "12345",
            "--deterministic",
            "--out",
            path(&demos),
        ]),
        "demos",
    );

    // GCL, the steadier of the two in the learned environment (over three
    // seeds GCL 1.019-1.032 of the expert, GAIL 0.968-1.049: docs/RESULTS.md).
    let gcl = format!(
        r#"
algo = "gcl"
seed = 1
[env]
id = "learned:{}"
residual_noise = true
[eval.env]
id = "air-purifier"
[demos]
path = "{}"
[rollout]
num_envs = 16
steps_per_env = 80
envs_per_task = 8
[train]
max_iterations = 300
[eval]
every = 0
[policy]
normalize_observations = true
[ppo]
minibatch_size = 256
[gcl]
loss = "discriminator"
updates_per_iteration = 16
learning_rate = 0.001
entropy_weight = 0.1
"#,
        dir.join("dynamics/dynamics.safetensors").display(),
        demos.display()
    );
    ok(irl(&["run", path(&write(dir, "gcl.toml", &gcl)), "--out", path(&dir.join("gcl"))]), "gcl in the learned model");
    let rule = true_return("air-purifier", "rule");
    let random = true_return("air-purifier", "random");
    let expert = true_return("air-purifier", path(&policy));
    let learned = true_return("air-purifier", path(&dir.join("gcl/policy.safetensors")));
    let normalized = (learned - random) / (expert - random);
    eprintln!(
        "air-purifier from logs: GCL {learned:.3}, rule {rule:.3}, expert {expert:.3}, random {random:.3} -> normalized {normalized:.3}"
    );
    assert!(learned > rule, "GCL {learned:.3} does not beat today's controller {rule:.3}");
    assert!(normalized >= 0.9, "normalized {normalized:.3}");
}
