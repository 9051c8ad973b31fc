//! `irl env trace` and `irl env bench`: environments without the service.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, anyhow, bail};
use irl_core::Space;
use irl_core::packing::{Codec, ObsLayout};
use irl_core::rollout::{ActionSource, RandomPolicy};
use serde_json::{Map, Value, json};

/// One action from the trace file, checked against the action space.
fn parse_action(value: &Value, space: &Space, index: usize) -> anyhow::Result<Vec<f32>> {
    let numbers: Vec<f64> = match (space, value) {
        (Space::Discrete { .. }, Value::Number(n)) => vec![n.as_f64().unwrap_or(f64::NAN)],
        (Space::Box { .. } | Space::Dict { .. }, Value::Array(items)) => {
            items.iter().map(|v| v.as_f64().ok_or_else(|| anyhow!("actions[{index}]: {v} is not a number"))).collect::<Result<_, _>>()?
        }
        (Space::Discrete { n }, other) => bail!("actions[{index}]: {other} is not an integer action of Discrete({n})"),
        (space, other) => bail!("actions[{index}]: {other} is not an array of {} numbers", space.flat_dim()),
    };
    let action: Vec<f32> = numbers.into_iter().map(|x| x as f32).collect();
    space.check_action(&action).map_err(|e| anyhow!("actions[{index}]: {e}"))?;
    Ok(action)
}

pub(crate) fn trace(env_id: &str, options: &Map<String, Value>, seed: u64, actions: &Path, steps: Option<usize>) -> anyhow::Result<()> {
    let mut env = make_env(env_id, options)?;
    let text = std::fs::read_to_string(actions).with_context(|| format!("--actions: cannot read {}", actions.display()))?;
    let list: Vec<Value> = serde_json::from_str(&text).map_err(|e| anyhow!("--actions {}: not a JSON array: {e}", actions.display()))?;
    let space = env.action_space().clone();
    let parsed = list.iter().enumerate().map(|(i, v)| parse_action(v, &space, i)).collect::<anyhow::Result<Vec<_>>>()?;
    let mut obs = vec![0f32; env.observation_space().flat_dim()];
    env.reset(Some(seed), &mut obs);
    println!("{}", json!({ "obs": obs }));
    for action in parsed.iter().take(steps.unwrap_or(usize::MAX)) {
        let out = env.step(action, &mut obs)?;
        println!("{}", json!({ "obs": obs, "reward": out.reward, "terminated": out.terminated, "truncated": out.truncated }));
        if out.done() {
            break;
        }
    }
    Ok(())
}

/// Builds an environment by id; `learned:<path>` reads the model file.
pub(crate) fn make_env(env_id: &str, options: &Map<String, Value>) -> anyhow::Result<Box<dyn irl_core::env::Env>> {
    let model = match env_id.strip_prefix(irl_core::envs::learned::PREFIX) {
        Some(path) => {
            Some(std::sync::Arc::new(irl_core::dynamics::DynamicsModel::load(path.as_ref()).map_err(|e| anyhow!("--env {env_id}: {e}"))?))
        }
        None => None,
    };
    Ok(irl_core::envs::make_with_model(env_id, options, model.as_ref())?)
}

pub(crate) fn bench(env_id: &str, options: &Map<String, Value>, steps: u64, threads: usize) -> anyhow::Result<()> {
    if threads == 0 {
        bail!("--threads: must be at least 1");
    }
    let observed = make_env(env_id, options)?.observation_space().describe();
    let started = Instant::now();
    let handles: Vec<_> = (0..threads)
        .map(|t| {
            let env_id = env_id.to_string();
            let options = options.clone();
            std::thread::spawn(move || -> anyhow::Result<u64> {
                let mut env = make_env(&env_id, &options)?;
                let space = env.action_space().clone();
                let mut policy = RandomPolicy::new(space.clone(), t as u64);
                let mut obs = vec![0f32; env.observation_space().flat_dim()];
                let mut action = vec![0f32; space.flat_dim()];
                let mut log_prob = [0f32];
                env.reset(Some(t as u64), &mut obs);
                for _ in 0..steps {
                    policy.act(&obs, 1, &mut action, &mut log_prob);
                    if env.step(&action, &mut obs)?.done() {
                        env.reset(None, &mut obs);
                    }
                }
                Ok(steps)
            })
        })
        .collect();
    let mut total = 0;
    for h in handles {
        total += h.join().map_err(|_| anyhow!("a bench thread panicked"))??;
    }
    let seconds = started.elapsed().as_secs_f64();
    let wire = wire_bytes(env_id, options)?;
    println!(
        "{}",
        json!({ "env": env_id, "observation": observed, "threads": threads, "steps": total, "seconds": seconds, "steps_per_second": total as f64 / seconds, "wire": wire })
    );
    Ok(())
}

/// Steps in the segment [`wire_bytes`] measures: rollout.steps_per_env's default.
const WIRE_SEGMENT_STEPS: usize = 256;

/// What a step's observation takes on the wire, from one 256-step segment
/// of random actions: as f32s, packed (frames a byte a pixel), and packed
/// then zstd-compressed as workers send frames, with the compressor's speed
/// on this core.
fn wire_bytes(env_id: &str, options: &Map<String, Value>) -> anyhow::Result<Value> {
    let mut env = make_env(env_id, options)?;
    let space = env.action_space().clone();
    let mut policy = RandomPolicy::new(space.clone(), 0);
    let dim = env.observation_space().flat_dim();
    let mut observations = vec![0f32; dim * WIRE_SEGMENT_STEPS];
    let mut action = vec![0f32; space.flat_dim()];
    env.reset(Some(0), &mut observations[..dim]);
    for t in 1..WIRE_SEGMENT_STEPS {
        let (done, next) = observations.split_at_mut(t * dim);
        policy.act(&done[(t - 1) * dim..], 1, &mut action, &mut [0f32]);
        if env.step(&action, &mut next[..dim])?.done() {
            env.reset(None, &mut next[..dim]);
        }
    }
    let layout = ObsLayout::of(env.observation_space());
    let mut packed = Vec::new();
    layout.encode_into(&observations, &mut packed);
    let started = Instant::now();
    let (mut rounds, mut compressed) = (0u32, 0);
    while rounds == 0 || started.elapsed().as_secs_f64() < 0.5 {
        compressed = Codec::Zstd.compress(packed.clone()).len();
        rounds += 1;
    }
    let per_step = |bytes: usize| bytes as f64 / WIRE_SEGMENT_STEPS as f64;
    Ok(json!({
        "float_bytes_per_step": 4 * dim,
        "packed_bytes_per_step": layout.bytes_per_observation(),
        "zstd_bytes_per_step": per_step(compressed),
        "zstd_steps_per_second": (rounds as usize * WIRE_SEGMENT_STEPS) as f64 / started.elapsed().as_secs_f64(),
    }))
}

/// One episode of a hand-written controller: its return, how the last step
/// ended, and the environment's episode metrics.
struct Flight {
    total: f64,
    last: irl_core::env::StepOutcome,
    metrics: Vec<(&'static str, f64)>,
}

/// Runs `episodes` episodes reset with seeds seed, seed+1, ..., to their end
/// or time limit; `act(obs, action, first)` picks each action, `first` on an
/// episode's first step. Returns the flights and the steps taken.
fn fly(
    env: &mut dyn irl_core::env::Env,
    episodes: usize,
    seed: u64,
    mut act: impl FnMut(&[f32], &mut [f32], bool),
) -> anyhow::Result<(Vec<Flight>, u64)> {
    let mut obs = vec![0f32; env.observation_space().flat_dim()];
    let mut action = vec![0f32; env.action_space().flat_dim()];
    let (mut flights, mut steps) = (Vec::with_capacity(episodes), 0u64);
    for episode in 0..episodes {
        env.reset(Some(seed + episode as u64), &mut obs);
        let (mut total, mut first) = (0.0, true);
        loop {
            act(&obs, &mut action, std::mem::take(&mut first));
            let out = env.step(&action, &mut obs)?;
            total += out.reward;
            steps += 1;
            if out.done() {
                flights.push(Flight { total, last: out, metrics: env.episode_metrics() });
                break;
            }
        }
    }
    Ok((flights, steps))
}

/// A hand-written controller over `episodes` seeded episodes (seed, seed+1,
/// ...): gymnasium's heuristic lander for LunarLander-v3, today's rule-based
/// controller for air-purifier.
pub(crate) fn heuristic(env_id: &str, options: &Map<String, Value>, episodes: usize, seed: u64, per_episode: bool) -> anyhow::Result<()> {
    let purifier = env_id == irl_core::envs::air_purifier::ID;
    if !purifier && !env_id.starts_with("LunarLander") {
        bail!(
            "--env {env_id}: hand-written controllers exist for LunarLander-v3 (gymnasium's heuristic) and air-purifier (today's rule controller)"
        );
    }
    if episodes == 0 {
        bail!("--episodes: must be at least 1");
    }
    let mut env = irl_core::envs::make(env_id, options)?;
    let continuous = !env.action_space().is_discrete();
    let started = Instant::now();
    let (flights, steps) = if purifier {
        let mut controller = irl_core::envs::air_purifier::RuleController::default();
        fly(env.as_mut(), episodes, seed, |obs, action, first| {
            if first {
                controller.reset();
            }
            action[0] = controller.act(obs) as f32;
        })?
    } else {
        fly(env.as_mut(), episodes, seed, |obs, action, _| irl_core::envs::lunar_lander::heuristic(obs, continuous, action))?
    };
    let returns: Vec<f64> = flights.iter().map(|f| f.total).collect();
    let (mean, std) = irl_core::stats::mean_std(&returns);
    let mut report = if purifier {
        let means = irl_core::trajectory::mean_metrics(flights.iter().map(|f| f.metrics.as_slice()));
        json!({
            "env": env_id, "continuous": continuous, "episodes": episodes, "seed": seed,
            "mean_return": mean, "std_return": std, "episode_metrics": means,
        })
    } else {
        let n = returns.len() as f64;
        let solved = returns.iter().filter(|&&r| r >= 200.0).count();
        // The lander came to rest (gymnasium's +100), not crashed or timed out.
        let landed = flights.iter().filter(|f| f.last.terminated && f.last.reward == 100.0).count();
        json!({
            "env": env_id, "continuous": continuous, "episodes": episodes, "seed": seed,
            "mean_return": mean, "std_return": std,
            "min_return": returns.iter().cloned().fold(f64::INFINITY, f64::min),
            "max_return": returns.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
            "solved_fraction": solved as f64 / n, "landed_fraction": landed as f64 / n,
            "steps": steps, "seconds": started.elapsed().as_secs_f64(),
        })
    };
    if per_episode {
        report["returns"] = json!(returns);
    }
    println!("{report}");
    Ok(())
}
