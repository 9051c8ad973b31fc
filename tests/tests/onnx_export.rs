//! `irl export --onnx`: a trained policy as policy.onnx, run by onnxruntime
//! (tests/python/onnx_check.py) on the observations of episodes irl itself
//! recorded with that policy, deterministic: the graph's action equals the
//! action irl took, and its distribution irl's numpy runtime's, to 1e-5,
//! for a Discrete policy, a Box policy with one log-std vector and input
//! normalization, and SAC's squashed policy with a log-std head; and
//! reward.onnx (tests/python/onnx_reward_check.py) gives `irl demos
//! score`'s reward to 1e-5 for every kind of learned reward.

use std::process::Command;

use irl_tests::*;

/// PPO on Pendulum with normalized observations: a Box policy, unsquashed.
const PPO_PENDULUM: &str = r#"
algo = "rl"
seed = 2
[env]
id = "Pendulum-v1"
[rollout]
num_envs = 2
steps_per_env = 100
envs_per_task = 1
[train]
max_iterations = 2
[eval]
episodes = 1
final_episodes = 1
random_episodes = 1
[policy]
normalize_observations = true
"#;

/// SAC on Pendulum: the squashed Gaussian with a state-dependent log-std.
const SAC_PENDULUM: &str = r#"
algo = "rl"
optimizer = "sac"
seed = 3
[env]
id = "Pendulum-v1"
[rollout]
num_envs = 1
envs_per_task = 1
steps_per_env = 50
[train]
max_iterations = 6
[eval]
episodes = 1
final_episodes = 1
random_episodes = 1
[sac]
learning_starts = 100
batch_size = 32
"#;

#[test]
fn an_exported_onnx_policy_acts_as_irl_does() {
    let tmp = TempDir::new("onnx");
    let server = Server::start(&tmp.path().join("data"));
    let _worker = server.worker(2);
    for (name, job, env) in [
        ("cartpole", TINY_JOB, "CartPole-v1"),
        ("ppo-pendulum", PPO_PENDULUM, "Pendulum-v1"),
        ("sac-pendulum", SAC_PENDULUM, "Pendulum-v1"),
    ] {
        let (_, out) = server.run_job(tmp.path(), name, job, &["--onnx"]);
        let (policy, demos) = (out.join("policy.safetensors"), tmp.path().join(format!("{name}-demos.safetensors")));
        record(&policy, env, &demos, &["--episodes", "2", "--deterministic"]);
        let report = python_report("onnx_check.py", [out.join("policy.onnx"), policy, demos]);
        eprintln!("{name}: {report}");
        assert!(report["rows"].as_u64().unwrap() >= 2, "{name}: {report}");
        if env == "CartPole-v1" {
            assert_eq!(report["outputs"], serde_json::json!(["action", "log_probs"]), "{name}: {report}");
            assert_eq!(report["action_mismatches"], 0, "{name}: {report}");
            assert_eq!(report["action_dtype"], "int64", "{name}: {report}");
            assert!(report["log_probs_error"].as_f64().unwrap() < 1e-5, "{name}: {report}");
        } else {
            assert_eq!(report["outputs"], serde_json::json!(["action", "log_std", "mean"]), "{name}: {report}");
            for key in ["action_error", "mean_error", "log_std_error"] {
                assert!(report[key].as_f64().unwrap() < 1e-5, "{name}: {key}: {report}");
            }
        }
    }
}

/// A short job of `algo` on `env` learning from `demos`: long enough to
/// write its reward, not to learn it (the graph is checked, not the reward).
fn reward_job(algo: &str, env: &str, demos: &std::path::Path, table: &str) -> String {
    let rollout = if matches!(algo, "dac" | "iq_learn") {
        "[rollout]\nnum_envs = 1\nenvs_per_task = 1\nsteps_per_env = 50\n[train]\nmax_iterations = 4\n[sac]\nlearning_starts = 100\nbatch_size = 32\n"
    } else {
        "[rollout]\nnum_envs = 2\nenvs_per_task = 1\nsteps_per_env = 64\n[train]\nmax_iterations = 1\n"
    };
    format!(
        "algo = \"{algo}\"\nseed = 4\n[env]\nid = \"{env}\"\n[demos]\npath = \"{}\"\n{rollout}[eval]\nepisodes = 1\nfinal_episodes = 1\nrandom_episodes = 1\n{table}",
        demos.display()
    )
}

/// Demos of a briefly trained policy of `job` on `env`.
fn demos_of(server: &Server, dir: &std::path::Path, job: &str, env: &str) -> std::path::PathBuf {
    let (_, out) = server.run_job(dir, &format!("{env}-policy"), job, &[]);
    let demos = dir.join(format!("{env}-demos.safetensors"));
    record(&out.join("policy.safetensors"), env, &demos, &["--episodes", "3", "--seed", "9"]);
    demos
}

/// `irl demos record` of `policy` on `env` into `out`, with `extra` flags.
fn record(policy: &std::path::Path, env: &str, out: &std::path::Path, extra: &[&str]) {
    let args = ["demos", "record", "--policy", policy.to_str().unwrap(), "--env", env, "--out", out.to_str().unwrap()];
    ok(irl(&[&args[..], extra].concat()), "demos record");
}

/// What a tests/python check script printed, as JSON.
fn python_report(script: &str, args: [std::path::PathBuf; 3]) -> serde_json::Value {
    let check = Command::new(python()).arg(python_script(script)).args(args).output().expect("run the check script");
    serde_json::from_str(&ok(check, script)).unwrap()
}

#[test]
fn every_learned_reward_as_onnx_gives_irls_reward() {
    let tmp = TempDir::new("onnx-reward");
    let server = Server::start(&tmp.path().join("data"));
    let _worker = server.worker(2);
    let cartpole = demos_of(&server, tmp.path(), TINY_JOB, "CartPole-v1");
    let pendulum = demos_of(&server, tmp.path(), PPO_PENDULUM, "Pendulum-v1");
    let cases = [
        ("gail", "CartPole-v1", ""),
        ("gail", "CartPole-v1", "[gail]\nreward = \"log_d\"\n"),
        ("gail", "Pendulum-v1", "[gail]\nreward = \"logit\"\n"),
        ("airl", "CartPole-v1", "[airl]\nstate_only = false\n"),
        ("airl", "Pendulum-v1", "[airl]\nstate_only = true\n"),
        ("airl", "CartPole-v1", "[airl]\nabsorbing = true\n"),
        ("gcl", "Pendulum-v1", ""),
        ("gcl", "CartPole-v1", ""),
        ("dac", "CartPole-v1", ""),
        ("iq_learn", "CartPole-v1", ""),
    ];
    for (k, (algo, env, table)) in cases.into_iter().enumerate() {
        let demos = if env == "CartPole-v1" { &cartpole } else { &pendulum };
        let name = format!("{algo} {env} {}", table.replace('\n', " "));
        let (_, out) = server.run_job(tmp.path(), &format!("reward-{k}"), &reward_job(algo, env, demos, table), &["--onnx"]);
        let scores = tmp.path().join(format!("scores-{k}.csv"));
        let reward = out.join("reward.safetensors");
        let args = ["demos", "score", demos.to_str().unwrap(), "--reward", reward.to_str().unwrap(), "--out", scores.to_str().unwrap()];
        ok(irl(&args), "demos score");
        let report = python_report("onnx_reward_check.py", [out.join("reward.onnx"), demos.clone(), scores]);
        eprintln!("{name}: {report}");
        assert!(report["error"].as_f64().unwrap() < 1e-5, "{name}: {report}");
        // Not a constant: the graph's inputs reach the reward.
        assert!(report["spread"].as_f64().unwrap() > 1e-4, "{name}: {report}");
        check_reward_score(&name, &reward, demos, &scores_of(&tmp.path().join(format!("scores-{k}.csv"))), algo == "iq_learn");
    }
    // Ten jobs came and went, DAC's and IQ-Learn's with actors the hub
    // took back as each ended: the worker answered each Cancel at once and
    // was never disconnected for it (it was, before the hub recorded a task
    // as taken back ahead of telling the worker).
    let workers: serde_json::Value = serde_json::from_str(&ok(server.irl(&["workers", "--json"]), "workers")).unwrap();
    assert_eq!(workers[0]["worker_id"], "w1", "the worker reconnected: {workers}");
    // A reward of another env's spaces is refused, naming both.
    let cartpole_reward = tmp.path().join("reward-0").join("reward.safetensors");
    let refused =
        fails(irl(&["reward", "score", cartpole_reward.to_str().unwrap(), "--demos", pendulum.to_str().unwrap()]), "reward score");
    assert!(refused.contains("takes 4-dim observations") && refused.contains("3-dim"), "{refused}");
}

/// (learned, recorded) reward of every step of `irl demos score`'s CSV.
fn scores_of(csv: &std::path::Path) -> Vec<(f64, f64)> {
    let text = std::fs::read_to_string(csv).unwrap();
    text.lines().skip(1).map(|l| l.split(',').collect::<Vec<_>>()).map(|f| (f[2].parse().unwrap(), f[3].parse().unwrap())).collect()
}

/// `irl reward score` on the demos: its Pearson correlation is the one of
/// `irl demos score`'s columns (IQ-Learn's, which scores r(s, a, s') there
/// with s' = s, only in range), and its EPIC a distance in [0, 1].
fn check_reward_score(name: &str, reward: &std::path::Path, demos: &std::path::Path, scores: &[(f64, f64)], iq_learn: bool) {
    let out = ok(irl(&["reward", "score", reward.to_str().unwrap(), "--demos", demos.to_str().unwrap()]), "reward score");
    let score: serde_json::Value = serde_json::from_str(&out).unwrap();
    eprintln!("{name}: reward score {score}");
    assert_eq!(score["steps"].as_u64().unwrap() as usize, scores.len(), "{name}: {score}");
    let (learned, recorded): (Vec<f64>, Vec<f64>) = scores.iter().copied().unzip();
    if recorded.iter().all(|r| *r == recorded[0]) {
        // CartPole pays a constant: no correlation (its EPIC sees the ends).
        assert!(score["pearson"].is_null(), "{name}: {score}");
        assert!(score["epic"].as_f64().is_some_and(|e| (0.0..=1.0).contains(&e)), "{name}: {score}");
        return;
    }
    let pearson = score["pearson"].as_f64().unwrap();
    let expected = irl_core::stats::pearson(&learned, &recorded);
    assert!((-1.0..=1.0).contains(&pearson), "{name}: {score}");
    if !iq_learn {
        assert!((pearson - expected).abs() < 1e-4, "{name}: pearson {pearson}, from demos score's columns {expected}");
    }
    let epic = score["epic"].as_f64().unwrap_or_else(|| panic!("{name}: no EPIC on Pendulum: {score}"));
    assert!((0.0..=1.0).contains(&epic), "{name}: {score}");
}
