//! `irl env trace` prints gymnasium-style JSON lines; bad actions are refused
//! with their index named, never a panic.

use irl_tests::*;

#[test]
fn trace_prints_reset_then_steps_and_stops_at_episode_end() {
    let tmp = TempDir::new("trace");
    // Always pushing right topples CartPole within a few dozen steps.
    let actions = write(tmp.path(), "actions.json", &format!("[{}]", vec!["1"; 200].join(",")));
    let out = ok(irl(&["env", "trace", "--env", "CartPole-v1", "--seed", "3", "--actions", actions.to_str().unwrap()]), "trace");
    let lines: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines[0].as_object().unwrap().len(), 1, "first line is the reset observation only");
    assert_eq!(lines[0]["obs"].as_array().unwrap().len(), 4);
    let last = lines.last().unwrap();
    assert_eq!(last["terminated"], true);
    assert!(lines.len() > 5 && lines.len() < 200, "{} lines", lines.len());
    assert!(lines[1..lines.len() - 1].iter().all(|l| l["terminated"] == false && l["reward"] == 1.0));

    let limited = ok(
        irl(&["env", "trace", "--env", "CartPole-v1", "--seed", "3", "--actions", actions.to_str().unwrap(), "--steps", "2"]),
        "trace --steps",
    );
    assert_eq!(limited.lines().count(), 3);

    let torques = write(tmp.path(), "torques.json", "[[0.5], [3.0]]");
    let pendulum = ok(
        irl(&["env", "trace", "--env", "Pendulum-v1", "--option", "g=9.81", "--seed", "1", "--actions", torques.to_str().unwrap()]),
        "pendulum",
    );
    assert_eq!(pendulum.lines().count(), 3);
}

#[test]
fn bad_actions_and_options_are_named() {
    let tmp = TempDir::new("trace-bad");
    let cases = [
        ("CartPole-v1", "[0, 2]", "actions[1]"),
        ("CartPole-v1", "[[0.5]]", "actions[0]"),
        ("Pendulum-v1", "[[0.1], [0.1, 0.2]]", "actions[1]"),
        ("Pendulum-v1", "not json", "JSON array"),
    ];
    for (env, text, needle) in cases {
        let actions = write(tmp.path(), "a.json", text);
        let stderr = fails(irl(&["env", "trace", "--env", env, "--actions", actions.to_str().unwrap()]), text);
        assert!(stderr.contains(needle) && !stderr.contains("panicked"), "{text}: {stderr}");
    }
    let actions = write(tmp.path(), "a.json", "[0]");
    let stderr = fails(
        irl(&["env", "trace", "--env", "CartPole-v1", "--option", "gravity=1", "--actions", actions.to_str().unwrap()]),
        "bad option",
    );
    assert!(stderr.contains("gravity") && stderr.contains("sutton_barto_reward"), "{stderr}");
    let stderr = fails(irl(&["env", "trace", "--env", "LunarLander-v9", "--actions", actions.to_str().unwrap()]), "unknown env");
    assert!(stderr.contains("CartPole-v1") && stderr.contains("LunarLander-v3"), "{stderr}");
    // gymnasium's range for the lander's gravity is (-12, 0).
    let stderr = fails(
        irl(&["env", "trace", "--env", "LunarLander-v3", "--option", "gravity=-15", "--actions", actions.to_str().unwrap()]),
        "gravity",
    );
    assert!(stderr.contains("gravity") && stderr.contains("-12"), "{stderr}");
    let stderr = fails(
        irl(&["env", "trace", "--env", "LunarLander-v3", "--option", "gravity=1", "--actions", actions.to_str().unwrap()]),
        "gravity",
    );
    assert!(stderr.contains("gravity"), "{stderr}");
    let cases = [("[4]", "actions[0]"), ("[[1.0, 0.0]]", "actions[0]")];
    for (text, needle) in cases {
        let actions = write(tmp.path(), "a.json", text);
        let stderr = fails(irl(&["env", "trace", "--env", "LunarLander-v3", "--actions", actions.to_str().unwrap()]), text);
        assert!(stderr.contains(needle) && !stderr.contains("panicked"), "{text}: {stderr}");
    }
    let nan = write(tmp.path(), "a.json", "[[0.0, 0.0], [1e999, 0.0]]");
    let stderr =
        fails(irl(&["env", "trace", "--env", "LunarLander-v3", "--option", "continuous=true", "--actions", nan.to_str().unwrap()]), "inf");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn heuristic_lander_lands_and_reports_mean_and_std() {
    let out = ok(irl(&["env", "heuristic", "--continuous", "--episodes", "20", "--seed", "0", "--per-episode"]), "heuristic");
    let report: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(report["episodes"], 20);
    assert_eq!(report["returns"].as_array().unwrap().len(), 20);
    // gymnasium's controller solves the continuous lander ~99.8% of the time
    // (bench/lander_heuristic.py: 282.8 +- 25.0 over 1000 seeds).
    let mean = report["mean_return"].as_f64().unwrap();
    assert!(mean > 250.0 && report["solved_fraction"].as_f64().unwrap() >= 0.9, "{report}");
    let stderr = fails(irl(&["env", "heuristic", "--env", "CartPole-v1"]), "heuristic on CartPole");
    assert!(stderr.contains("LunarLander"), "{stderr}");
}

#[test]
fn list_shows_every_environment_with_its_time_limit() {
    let out = ok(irl(&["env", "list"]), "env list");
    for (id, limit) in [("CartPole-v1", "500"), ("Pendulum-v1", "200"), ("LunarLander-v3", "1000")] {
        let line = out.lines().find(|l| l.starts_with(id)).unwrap_or_else(|| panic!("{id} missing: {out}"));
        assert!(line.contains(limit), "{line}");
    }
    assert!(out.contains("enable_wind"), "{out}");
}

#[test]
fn workers_roll_out_the_continuous_lander() {
    // Two embedded workers step LunarLander-v3 (continuous, with wind) for one
    // PPO iteration and the evaluations: the Box2D environment runs behind
    // the same gRPC path as every other.
    let tmp = TempDir::new("lander-run");
    let job = write(
        tmp.path(),
        "job.toml",
        r#"
algo = "rl"
seed = 3
[env]
id = "LunarLander-v3"
continuous = true
enable_wind = true
[rollout]
num_envs = 4
steps_per_env = 64
envs_per_task = 2
[train]
max_iterations = 1
[eval]
episodes = 2
final_episodes = 2
random_episodes = 4
"#,
    );
    let out_dir = tmp.path().join("out");
    ok(irl(&["run", job.to_str().unwrap(), "--out", out_dir.to_str().unwrap()]), "irl run lander");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out_dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["env_steps"], 256);
    // Random landers crash: returns far below zero, and finite.
    let random = summary["random_return"].as_f64().unwrap();
    assert!(random < -50.0 && random > -2000.0, "{summary}");
    assert!(summary["final_return_mean"].as_f64().unwrap().is_finite());

    // Recording with that continuous policy: the env's options are given
    // with --option; on the discrete lander the mismatch is an error, not a panic.
    let policy = out_dir.join("policy.safetensors");
    let demos = tmp.path().join("demos.safetensors");
    let record = |extra: &[&str]| {
        let mut args = vec![
            "demos",
            "record",
            "--policy",
            policy.to_str().unwrap(),
            "--env",
            "LunarLander-v3",
            "--episodes",
            "1",
            "--out",
            demos.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        irl(&args)
    };
    let stderr = fails(record(&[]), "continuous policy on the discrete lander");
    assert!(stderr.contains("Box(2)") && stderr.contains("Discrete(4)") && !stderr.contains("panicked"), "{stderr}");
    ok(record(&["--option", "continuous=true", "--option", "enable_wind=true"]), "record on the continuous lander");
    assert!(demos.exists());
}

/// The binaries run from a shell with a clean environment (no
/// LD_LIBRARY_PATH, nothing sourced): libtorch is found through their
/// RUNPATH, and scripts/install.sh puts them on PATH.
#[test]
fn the_binaries_run_from_a_clean_shell_and_install_puts_them_on_path() {
    let tmp = TempDir::new("install");
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let install = std::process::Command::new("bash")
        .arg(root.join("scripts/install.sh"))
        .args(["--no-build", "--prefix"])
        .arg(tmp.path())
        .env_clear()
        .env("HOME", tmp.path())
        .env("PATH", "/usr/bin:/bin")
        .output()
        .unwrap();
    let said = ok(install, "install.sh");
    assert!(said.contains("not on your PATH yet"), "{said}");
    for bin in ["irl", "irl-server", "irl-worker"] {
        let path = tmp.path().join("bin").join(bin);
        let out = std::process::Command::new(&path).arg("--version").env_clear().output().unwrap();
        let version = ok(out, bin);
        assert_eq!(version.trim(), format!("{bin} {}", env!("CARGO_PKG_VERSION")), "{bin} --version");
    }
}
