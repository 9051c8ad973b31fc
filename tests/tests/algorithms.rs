//! Seeded learning tests of the algorithm suite through the real path
//! (`irl run`: embedded server and workers over loopback gRPC). Each asserts
//! a measured outcome: the true return over 20 episodes on unseen seeds.

use irl_tests::*;

fn summary_of(job_toml: &str, tag: &str) -> serde_json::Value {
    run_job(job_toml, tag).1
}

/// Runs a job with `irl run`; returns its directory (artifacts in `out/`) and summary.
fn run_job(job_toml: &str, tag: &str) -> (TempDir, serde_json::Value) {
    let tmp = TempDir::new(tag);
    let job = write(tmp.path(), "job.toml", job_toml);
    let out = tmp.path().join("out");
    ok(irl(&["run", job.to_str().unwrap(), "--out", out.to_str().unwrap()]), tag);
    let summary = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    (tmp, summary)
}

/// A PNG of at least `min_bytes`, as a person would open it.
fn assert_png(path: &std::path::Path, min_bytes: usize) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.len() >= min_bytes, "{}: {} bytes", path.display(), bytes.len());
}

#[test]
fn every_policy_optimizer_solves_cartpole() {
    for (optimizer, seed) in [("trpo", 1), ("a2c", 1), ("reinforce", 1)] {
        let job = format!(
            r#"
algo = "rl"
optimizer = "{optimizer}"
seed = {seed}
[env]
id = "CartPole-v1"
[rollout]
num_envs = 8
steps_per_env = 256
envs_per_task = 4
[train]
max_iterations = 150
stop_at_return = 500
"#
        );
        let summary = summary_of(&job, optimizer);
        let final_return = summary["final_return_mean"].as_f64().unwrap();
        eprintln!("{optimizer}: final return {final_return} after {} env steps", summary["env_steps"]);
        // 95% of CartPole's maximum of 500.
        assert!(final_return >= 475.0, "{optimizer}: {summary}");
    }
}

/// An imitation job on CartPole-v1 from 10 demonstrations, which `irl run`
/// makes first with the `[expert]` table (a PPO expert, episodes >= 475).
/// BC takes no rollouts, so its job has no [train] or [ppo] table.
fn imitation_job(algo: &str, seed: u64, demos: &std::path::Path) -> String {
    let training = if algo == "bc" {
        ""
    } else {
        "[train]\nmax_iterations = 150\nstop_at_normalized_return = 0.99\n[ppo]\nlearning_rate = 0.001\nminibatch_size = 256\n"
    };
    format!(
        r#"
algo = "{algo}"
seed = {seed}
[env]
id = "CartPole-v1"
[demos]
path = "{demos}"
[rollout]
num_envs = 8
steps_per_env = 256
envs_per_task = 4
{training}[expert]
episodes = 10
min_return = 475
[expert.train]
max_iterations = 150
stop_at_return = 500
[expert.ppo]
learning_rate = 0.001
minibatch_size = 256
"#,
        demos = demos.display()
    )
}

#[test]
fn bc_airl_and_gcl_imitate_cartpole_to_90_percent() {
    let tmp = TempDir::new("imitation");
    let demos = tmp.path().join("demos.safetensors");
    for (algo, seed) in [("bc", 1), ("airl", 1), ("gcl", 1)] {
        let summary = summary_of(&imitation_job(algo, seed, &demos), algo);
        let normalized = summary["final_normalized_return"].as_f64().unwrap();
        eprintln!("{algo}: normalized {normalized} (return {}) after {} env steps", summary["final_return_mean"], summary["env_steps"]);
        assert!(normalized >= 0.9, "{algo}: {summary}");
        if algo == "bc" {
            assert_eq!(summary["env_steps"], 0, "cloning alone takes no training rollouts");
        }
    }
}

#[test]
fn maxent_irl_recovers_the_gridworld_reward() {
    for seed in 0..3 {
        let job = format!("algo = \"maxent\"\nseed = {seed}\n[env]\nid = \"GridWorld-v0\"\nsize = 5\nslip = 0.1\n");
        let (tmp, summary) = run_job(&job, "maxent");
        let correlation = summary["learned_reward_correlation"].as_f64().unwrap();
        if seed == 0 {
            // The recovered reward drawn on its grid beside the true one.
            let png = tmp.path().join("grid.png");
            ok(irl(&["plot", "reward", tmp.path().join("out").to_str().unwrap(), "--out", png.to_str().unwrap()]), "plot maxent reward");
            assert_png(&png, 5_000);
        }
        let normalized = summary["final_normalized_return"].as_f64().unwrap();
        eprintln!("maxent seed {seed}: correlation {correlation}, normalized return {normalized}");
        assert!(correlation >= 0.95, "seed {seed}: {summary}");
        assert!(normalized >= 0.9, "seed {seed}: {summary}");
    }
}

#[test]
fn gail_imitates_pendulum_to_90_percent() {
    // Continuous actions: a Gaussian policy, PPO with γ = 0.9 as the usual
    // Pendulum settings; the expert (PPO, stopped at -200) records 10 demos.
    let tmp = TempDir::new("gail-pendulum");
    let demos = tmp.path().join("demos.safetensors");
    let job = format!(
        r#"
algo = "gail"
seed = 1
[env]
id = "Pendulum-v1"
[demos]
path = "{demos}"
[rollout]
num_envs = 8
steps_per_env = 256
envs_per_task = 4
[train]
max_iterations = 250
stop_at_normalized_return = 0.95
# Adversarial training swings: the policy of the best 50-episode evaluation
# is kept, and scored on 20 unseen episodes. (Without selection the seed-1
# run ended at 0.56 after touching 0.9: any change to the arithmetic, such
# as our own Adam, moves where a seeded GAIL run ends. With 20-episode
# evaluations the selection was optimistic by about their standard error,
# 0.03 normalized: seeds 1-6 ended at 0.78-0.98, two under 0.9; with 50,
# seeds 1-3 at 0.93-0.94.)
keep_best = true
[eval]
episodes = 50
[ppo]
learning_rate = 0.001
gamma = 0.9
gae_lambda = 0.95
minibatch_size = 256
[gail]
learning_rate = 0.0003
[expert]
episodes = 10
min_return = -250
[expert.train]
max_iterations = 200
stop_at_return = -200
[expert.ppo]
learning_rate = 0.001
gamma = 0.9
gae_lambda = 0.95
minibatch_size = 256
"#,
        demos = demos.display()
    );
    let (tmp, summary) = run_job(&job, "gail-pendulum");
    let normalized = summary["final_normalized_return"].as_f64().unwrap();
    // The figures people look at: learning curves, and the learned reward
    // over θ and θ̇ (torque 0) beside the true one.
    let out = tmp.path().join("out");
    let curves = tmp.path().join("curves.png");
    ok(irl(&["plot", "curves", out.to_str().unwrap(), "--out", curves.to_str().unwrap()]), "plot curves");
    assert_png(&curves, 10_000);
    let reward = tmp.path().join("reward.png");
    ok(
        irl(&["plot", "reward", out.to_str().unwrap(), "--x", "theta", "--y", "s2", "--fix", "a0=0", "--out", reward.to_str().unwrap()]),
        "plot reward",
    );
    assert_png(&reward, 10_000);
    let stderr = fails(irl(&["plot", "reward", out.to_str().unwrap(), "--x", "s7", "--y", "s2"]), "bad dim");
    assert!(stderr.contains("--x s7") && !stderr.contains("panicked"), "{stderr}");
    eprintln!(
        "gail pendulum: normalized {normalized} (return {}) after {} env steps; reward correlation {}",
        summary["final_return_mean"], summary["env_steps"], summary["learned_reward_correlation"]
    );
    assert!(normalized >= 0.9, "{summary}");
}

#[test]
fn study_runs_the_demonstrations_grid_and_draws_it() {
    let tmp = TempDir::new("study");
    let demos = tmp.path().join("demos.safetensors");
    let job = write(tmp.path(), "job.toml", &imitation_job("gail", 1, &demos));
    let out = tmp.path().join("study");
    // Behavioural cloning keeps the grid cheap: no training rollouts.
    let stdout = ok(
        irl(&["study", job.to_str().unwrap(), "--algo", "bc", "--demos", "1,5", "--seeds", "2", "--out", out.to_str().unwrap()]),
        "irl study",
    );
    assert!(stdout.contains("| 1 |") && stdout.contains("| 5 |"), "{stdout}");
    let csv = std::fs::read_to_string(out.join("study.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 4, "{csv}");
    // Five clean CartPole demos are enough for cloning to match the expert.
    for line in csv.lines().skip(1).filter(|l| l.starts_with("5,")) {
        let normalized: f64 = line.split(',').nth(2).unwrap().parse().unwrap();
        assert!(normalized >= 0.9, "{line}");
    }
    assert_png(&out.join("study.png"), 5_000);
    let stderr = fails(irl(&["study", job.to_str().unwrap(), "--demos", "1,500", "--out", out.to_str().unwrap()]), "too many demos");
    assert!(stderr.contains("500") && stderr.contains("10 episodes"), "{stderr}");
}

#[test]
fn diverging_training_fails_naming_the_loss() {
    // A learning rate of 1e20 blows the policy up within an iteration or two:
    // the job must fail and say which loss diverged, not train a NaN policy.
    let job = r#"
algo = "rl"
seed = 1
[env]
id = "CartPole-v1"
[train]
max_iterations = 20
[ppo]
learning_rate = 1e20
"#;
    let tmp = TempDir::new("diverge");
    let file = write(tmp.path(), "job.toml", job);
    let stderr = fails(irl(&["run", file.to_str().unwrap(), "--out", tmp.path().join("out").to_str().unwrap()]), "diverging job");
    assert!(stderr.contains("diverged") && stderr.contains("loss"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn keep_best_ends_with_the_best_evaluated_policy() {
    // A short PPO run on CartPole whose evaluations rise and fall. With
    // keep_best the job must end on the iteration of its highest evaluation,
    // and (training being deterministic under a seed) its final evaluation
    // must equal that of the same job stopped at that iteration.
    let job = |iterations: u64, keep_best: bool| {
        format!(
            r#"
algo = "rl"
seed = 3
[env]
id = "CartPole-v1"
[rollout]
num_envs = 4
steps_per_env = 128
envs_per_task = 2
[train]
max_iterations = {iterations}
keep_best = {keep_best}
[eval]
episodes = 10
"#
        )
    };
    let (tmp, summary) = run_job(&job(12, true), "keep-best");
    let metrics = std::fs::read_to_string(tmp.path().join("out").join("metrics.csv")).unwrap();
    let mut lines = metrics.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "eval_return_mean").unwrap();
    let evals: Vec<f64> = lines.map(|l| l.split(',').nth(col).unwrap().parse().unwrap()).collect();
    let best_iteration = 1 + evals.iter().enumerate().fold(0, |best, (i, v)| if *v > evals[best] { i } else { best }) as u64;
    eprintln!(
        "keep_best: evaluations {evals:?}; kept iteration {}, final {}",
        summary["kept_best_iteration"], summary["final_return_mean"]
    );
    assert_eq!(summary["kept_best_iteration"].as_u64(), Some(best_iteration), "{summary}");
    assert_ne!(best_iteration, evals.len() as u64, "the test needs a run whose last evaluation is not its best: {evals:?}");
    let stopped_there = summary_of(&job(best_iteration, false), "keep-best-reference");
    assert_eq!(summary["final_return_mean"], stopped_there["final_return_mean"], "kept {summary}\nreference {stopped_there}");
}
