//! Imitation where episodes end only on success (issue 27, Python user's
//! defect 4): on tests/python/success_envs.py's Corridor, served by the
//! Python worker (8 cells, the goal at the end; -1 a step, the expert's
//! 10 demos -5 to -7, a policy that never gets there -50), SQIL with its
//! absorbing state and GAIL with `log D` reach the goal on every unseen
//! episode, while SQIL with the terminal cut and GAIL with `-log(1 - D)`,
//! both paid for every step on the demos' states and nothing for the
//! goal, learn to keep away from it (docs/ALGORITHMS.md). Each job takes
//! 5-10 s here. The report's task, gymnasium's Acrobot-v1, is measured in
//! bench/sqil_acrobot.py: its 20,000 env steps take 30 s, and how the
//! asynchronous learner's timing falls moves its result too much for a
//! test (-74 to -250 for one seed, -500 before).

use std::path::Path;
use std::process::Command;

use irl_tests::*;

/// The corridor as the job sees it; it ends only at the goal.
const CORRIDOR: &str = r#"[env]
id = "external:Corridor-v0"
max_episode_steps = 50
observation_space = { type = "box", low = [0], high = [1] }
action_space = { type = "discrete", n = 2 }
termination = "success"
[demos]
path = "DEMOS"
[eval]
episodes = 10
every = 5
final_episodes = 20
"#;

/// SQIL for 3,000 env steps. Before the absorbing state (and with
/// `absorbing = false`) seeds 1-3 scored the expert's -5.7 to -6.1 at 550
/// env steps, then -50 at every evaluation from 1,000-1,050 on; with it
/// they end at -6.0, -6.05 and -5.8.
const SQIL: &str = r#"algo = "sqil"
seed = 1
[rollout]
num_envs = 1
envs_per_task = 1
steps_per_env = 50
[train]
max_iterations = 60
[policy]
hidden = [64, 64]
activation = "relu"
[sac]
learning_starts = 300
critic_hidden = [64, 64]
batch_size = 128
learning_rate = 0.001
"#;

/// GAIL with PPO for 15,360 env steps: `log D` (the default where episodes
/// end only on success) reaches -5.8 by 2,560 and ends at -6.0;
/// `-log(1 - D)` scores -50 at every evaluation.
const GAIL: &str = r#"algo = "gail"
seed = 1
[rollout]
num_envs = 4
envs_per_task = 4
steps_per_env = 128
[train]
max_iterations = 30
[ppo]
learning_rate = 0.001
epochs = 10
minibatch_size = 128
[gail]
learning_rate = 0.0003
updates_per_iteration = 4
batch_size = 128
"#;

/// Trains `job` and exports it to `dir/name`: its summary.json.
fn train(server: &Server, dir: &Path, name: &str, job: String) -> serde_json::Value {
    let path = write(dir, &format!("{name}.toml"), &job);
    let id = ok(server.irl(&["submit", path.to_str().unwrap()]), "submit").trim().to_string();
    ok(server.irl(&["watch", &id, "--json"]), "watch");
    let out = dir.join(name);
    ok(server.irl(&["export", &id, "--out", out.to_str().unwrap()]), "export");
    let summary = read_json(&out.join("summary.json"));
    eprintln!("{name}: {summary}");
    summary
}

#[test]
fn sqil_with_its_absorbing_state_and_gail_with_log_d_reach_the_goal_where_episodes_end_only_on_it() {
    let tmp = TempDir::new("ends-on-success");
    let demos = tmp.path().join("corridor-demos.safetensors");
    let script = python_script("success_envs.py");
    let made = Command::new(python()).arg(&script).args(["corridor-demos", demos.to_str().unwrap(), "10"]).output().unwrap();
    eprintln!("{}", ok(made, "corridor demos"));
    let server = Server::start(&tmp.path().join("data"));
    let _worker = Proc(
        Command::new(python())
            .args(["-m", "irl.worker", "--server", &server.url, "--slots", "2", "--log-level", "warning"])
            .args(["--env", "Corridor-v0=success_envs:Corridor"])
            .env("PYTHONPATH", python_script(""))
            .spawn()
            .expect("start the Python worker"),
    );
    let corridor = CORRIDOR.replace("DEMOS", demos.to_str().unwrap());
    // `extra` goes on the algorithm's last table ([gail]), or opens one.
    let job = |algo: &str, extra: &str| format!("{algo}{extra}{corridor}");
    let final_return = |s: &serde_json::Value| s["final_return_mean"].as_f64().unwrap();
    // One episode of 20 that misses the goal costs (50 - 6) / 20 = 2.2.
    let reached = |s: &serde_json::Value| final_return(s) >= -7.5 && s["final_episode_metrics"]["success"] == 1.0;

    let sqil = train(&server, tmp.path(), "sqil", job(SQIL, ""));
    assert!(reached(&sqil), "SQIL with its absorbing state (the default here): {sqil}");
    let cut = train(&server, tmp.path(), "sqil-cut", job(SQIL, "[sqil]\nabsorbing = false\n"));
    assert!(final_return(&cut) <= -40.0, "SQIL with the terminal cut kept away from the goal before: {cut}");

    let gail = train(&server, tmp.path(), "gail", job(GAIL, ""));
    assert!(reached(&gail), "GAIL with log D (the default here): {gail}");
    let bonus = train(&server, tmp.path(), "gail-bonus", job(GAIL, "reward = \"neg_log_one_minus_d\"\n"));
    assert!(final_return(&bonus) <= -40.0, "GAIL with -log(1 - D) keeps away from the goal: {bonus}");
}
