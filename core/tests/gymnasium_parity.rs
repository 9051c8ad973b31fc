//! Replays traces recorded from gymnasium 1.4.0 (tests/fixtures/
//! record_gymnasium.py) through the native environments: same seed, same
//! actions, the same observations, rewards and flags on every step.
#![allow(clippy::unwrap_used)] // a test: a panic is its failure

use std::path::Path;

use serde_json::Value;

/// Observation tolerances: CartPole and Pendulum must match to 1e-5,
/// LunarLander to 1e-4 (the bar for a Box2D environment). Rewards get the same
/// bar except LunarLander's, which are 100 × distances between observations
/// (its shaping), so an observation within 1e-4 moves the reward by up to 1e-2.
fn tolerances(env_id: &str) -> (f64, f64) {
    if env_id.starts_with("LunarLander") { (1e-4, 1e-2) } else { (1e-5, 1e-5) }
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

/// Checks one observation; returns its largest deviation.
fn close(got: &[f32], want: &[f64], tolerance: f64, what: &str) -> Result<f64, String> {
    let mut worst = 0f64;
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        worst = worst.max((*g as f64 - w).abs());
        if (*g as f64 - w).abs() > tolerance {
            return Err(format!("{what}: obs[{i}] = {g}, gymnasium {w}"));
        }
    }
    Ok(worst)
}

/// Replays one trace: the number of steps and the largest observation
/// deviation on any of them; on a mismatch, how many steps matched before it.
fn replay(trace: &Value) -> Result<(usize, f64), (usize, String)> {
    let id = trace["env_id"].as_str().unwrap();
    let (tol, reward_tol) = tolerances(id);
    let options = trace["options"].as_object().unwrap().clone();
    let mut env = irl_core::envs::make(id, &options).map_err(|e| (0, e.to_string()))?;
    let mut obs = vec![0f32; env.observation_space().flat_dim()];
    env.reset(Some(trace["seed"].as_u64().unwrap()), &mut obs);
    let mut worst = close(&obs, &numbers(&trace["reset_obs"]), tol, "reset").map_err(|e| (0, e))?;
    let steps = trace["steps"].as_array().unwrap();
    for (t, (action, step)) in trace["actions"].as_array().unwrap().iter().zip(steps).enumerate() {
        let action: Vec<f32> = match action {
            Value::Array(_) => numbers(action).into_iter().map(|a| a as f32).collect(),
            n => vec![n.as_f64().unwrap() as f32],
        };
        let out = env.step(&action, &mut obs).map_err(|e| (t, format!("step {t}: {e}")))?;
        worst = worst.max(close(&obs, &numbers(&step["obs"]), tol, &format!("step {t}")).map_err(|e| (t, e))?);
        let reward = step["reward"].as_f64().unwrap();
        if (out.reward - reward).abs() > reward_tol {
            return Err((t, format!("step {t}: reward {} vs gymnasium {reward}", out.reward)));
        }
        if out.terminated != step["terminated"].as_bool().unwrap() || out.truncated != step["truncated"].as_bool().unwrap() {
            return Err((t, format!("step {t}: flags ({}, {}) vs gymnasium {step}", out.terminated, out.truncated)));
        }
    }
    Ok((steps.len(), worst))
}

fn check_all(prefix: &str) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/gymnasium");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with(prefix))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no {prefix} fixtures in {}", dir.display());
    let mut failures = vec![];
    for file in &files {
        let trace: Value = serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
        match replay(&trace) {
            Ok((n, worst)) => {
                eprintln!("{}: {n} steps match, largest deviation {worst:.1e}", file.file_name().unwrap().to_string_lossy())
            }
            Err((matched, e)) => failures.push(format!("{}: {matched} steps matched, then {e}", file.display())),
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn cartpole_matches_gymnasium_on_whole_episodes() {
    check_all("CartPole-v1");
}

#[test]
fn pendulum_matches_gymnasium_on_whole_episodes() {
    check_all("Pendulum-v1");
}

#[test]
fn lunar_lander_matches_gymnasium_on_whole_episodes() {
    check_all("LunarLander-v3");
}
