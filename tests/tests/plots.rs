//! `irl plot` on every kind of job directory: a policy job's curves, an
//! unfinished job's, a dynamics job's loss per epoch, and for what a
//! directory cannot show (a reward it never learned, curves MaxEnt has
//! not), a message naming the directory, what it holds and what to run.

use std::path::Path;

use irl_tests::*;

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn assert_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(bytes.starts_with(b"\x89PNG") && bytes.len() > 5_000, "{}: not a drawn PNG", path.display());
}

#[test]
fn a_policy_job_plots_its_curves_finished_or_not_and_names_what_it_lacks() {
    let tmp = TempDir::new("plots-policy");
    let dir = tmp.path();
    let out = dir.join("out");
    ok(irl(&["run", path(&write(dir, "job.toml", TINY_JOB)), "--out", path(&out)]), "tiny job");
    ok(irl(&["plot", "curves", path(&out), "--out", path(&dir.join("curves.png"))]), "plot curves");
    assert_png(&dir.join("curves.png"));

    // An RL job trains on the environment's reward: the message says so and what plots it.
    let err = fails(irl(&["plot", "reward", path(&out), "--x", "s0", "--y", "s1", "--out", path(&dir.join("r.png"))]), "plot reward");
    assert!(err.contains(path(&out)) && err.contains("learns no reward") && err.contains("irl plot curves"), "{err}");

    let err = fails(irl(&["plot", "dynamics", path(&out), "--out", path(&dir.join("d.png"))]), "plot dynamics of a policy job");
    assert!(err.contains(path(&out)) && err.contains("not a dynamics job") && err.contains("irl plot curves"), "{err}");

    // A cancelled job leaves no summary.json; its curves are still drawn.
    std::fs::remove_file(out.join("summary.json")).unwrap();
    ok(irl(&["plot", "curves", path(&out), "--out", path(&dir.join("unfinished.png"))]), "plot unfinished curves");
    assert_png(&dir.join("unfinished.png"));
}

#[test]
fn a_dynamics_job_plots_its_loss_per_epoch_and_says_it_has_no_reward() {
    let tmp = TempDir::new("plots-dynamics");
    let dir = tmp.path();
    let logs = dir.join("logs.parquet");
    let record = ["logs", "record", "--env", "Pendulum-v1", "--controller", "random", "--episodes", "4", "--seed", "0"];
    ok(irl(&[&record[..], &["--out", path(&logs)]].concat()), "record logs");
    let job = format!(
        "algo = \"dynamics\"\nseed = 1\n[logs]\npath = \"{}\"\nstates = [\"cos_theta\", \"sin_theta\", \"theta_dot\"]\n\
         actions = [\"torque\"]\ntimestamp = \"time_s\"\n[dynamics]\nensemble = 2\nhidden = [16]\nepochs = 4\n",
        logs.display()
    );
    let out = dir.join("out");
    ok(irl(&["run", path(&write(dir, "dynamics.toml", &job)), "--out", path(&out)]), "dynamics job");
    ok(irl(&["plot", "curves", path(&out), "--out", path(&dir.join("loss.png"))]), "plot curves of a dynamics job");
    assert_png(&dir.join("loss.png"));

    let err = fails(irl(&["plot", "reward", path(&out), "--out", path(&dir.join("r.png"))]), "plot reward of a dynamics job");
    assert!(err.contains(path(&out)) && err.contains("dynamics job") && err.contains("metrics.csv"), "{err}");
    assert!(err.contains("irl plot curves") && err.contains("irl plot dynamics"), "{err}");
}

#[test]
fn a_maxent_job_plots_its_reward_and_says_it_has_no_curves() {
    let tmp = TempDir::new("plots-maxent");
    let dir = tmp.path();
    let out = dir.join("out");
    let job = "algo = \"maxent\"\nseed = 0\n[env]\nid = \"GridWorld-v0\"\nsize = 5\n";
    ok(irl(&["run", path(&write(dir, "maxent.toml", job)), "--out", path(&out)]), "maxent job");
    ok(irl(&["plot", "reward", path(&out), "--out", path(&dir.join("grid.png"))]), "plot maxent reward");
    assert_png(&dir.join("grid.png"));

    let err = fails(irl(&["plot", "curves", path(&out), "--out", path(&dir.join("c.png"))]), "plot curves of a maxent job");
    assert!(err.contains(path(&out)) && err.contains("MaxEnt") && err.contains("reward.json"), "{err}");
    assert!(err.contains(&format!("irl plot reward {}", out.display())), "{err}");
}
