//! `irl logs record`: logs of the kind a product fleet writes, made from an
//! environment and a controller (today's rule controller, a trained policy,
//! or random actions, optionally with a fraction of random actions mixed
//! in), in CSV, JSON Lines or Parquet; `irl logs info`; and `irl eval`,
//! the same episodes scored without a log.

use std::path::Path;

use anyhow::{anyhow, bail};
use irl_core::Segment;
use irl_core::env::Env;
use irl_core::logs::LogSchema;
use irl_core::rollout::{ActionSource, RandomPolicy};
use serde_json::{Map, Value, json};

use crate::cli::{LogsCommand, parse_options};
use crate::runfile::RunFile;

/// `irl logs record` and `irl logs info`.
pub(crate) fn command(command: LogsCommand) -> anyhow::Result<()> {
    match command {
        LogsCommand::Record { env, options, controller, deterministic, epsilon, episodes, seed, out } => {
            let options = parse_options(&options)?;
            let policy_path = std::path::PathBuf::from(&controller);
            let controller = Controller::parse(&controller, &policy_path, deterministic)?;
            let opts = RecordLogs { env_id: &env, env_options: &options, controller, epsilon, episodes, seed };
            let (report, schema) = record(&opts, &out)?;
            println!("{report}");
            let table = toml::to_string(&schema).map_err(|e| anyhow!("the [logs] table: {e}"))?;
            eprintln!("a job reads it with:\n[logs]\n{table}");
            Ok(())
        }
        LogsCommand::Info { job } => {
            let run_file = RunFile::load(&job, None)?;
            let (Some(schema), Some(path)) = (run_file.spec.logs(), &run_file.logs_path) else {
                bail!("{}: no [logs] table", job.display());
            };
            println!("{}", info(schema, path)?);
            Ok(())
        }
    }
}

/// Who acts in the logged episodes.
pub(crate) enum Controller<'a> {
    /// air-purifier's RuleController, today's "auto sense".
    Rule,
    Random,
    /// A policy.safetensors exported from a job, sampling (or its most
    /// likely action).
    Policy {
        path: &'a Path,
        deterministic: bool,
    },
}

impl<'a> Controller<'a> {
    /// `rule`, `random`, or the path of a policy file.
    pub(crate) fn parse(text: &str, path: &'a Path, deterministic: bool) -> anyhow::Result<Self> {
        match text {
            "rule" => Ok(Controller::Rule),
            "random" => Ok(Controller::Random),
            _ if path.is_file() => Ok(Controller::Policy { path, deterministic }),
            other if path.exists() => bail!("--controller: {other} is not a file (rule, random, or a policy file)"),
            other => bail!("--controller: no such file: {other} (rule, random, or a policy file)"),
        }
    }
}

pub(crate) struct RecordLogs<'a> {
    pub env_id: &'a str,
    pub env_options: &'a Map<String, Value>,
    pub controller: Controller<'a>,
    /// Each step, act uniformly at random with this probability instead.
    pub epsilon: f64,
    pub episodes: usize,
    pub seed: u64,
}

/// Runs the episodes (episode k reset with seed + k) and writes the log;
/// returns its summary as JSON, and the `[logs]` table that reads it.
pub(crate) fn record(opts: &RecordLogs, out: &Path) -> anyhow::Result<(Value, LogSchema)> {
    irl_core::logs::LogFormat::of(&out.display().to_string()).map_err(|e| anyhow!("--out: {e}"))?;
    let (episodes, env) = run_episodes(opts)?;
    let state_names = irl_core::envs::observation_names(env.as_ref());
    let action_names = irl_core::envs::action_names(env.as_ref());
    irl_core::logs::write(out, &state_names, &action_names, irl_core::envs::step_seconds(opts.env_id), &episodes)?;
    let mut report = evaluation(opts, &episodes);
    report["out"] = json!(out.display().to_string());
    report["rows"] = json!(episodes.iter().map(|e| e.len() + 1).sum::<usize>());
    report["states"] = json!(state_names);
    report["actions"] = json!(action_names);
    Ok((report, schema_for(env.as_ref(), &out.display().to_string())))
}

/// The mean and spread of the episodes' true returns and metrics.
pub(crate) fn evaluation(opts: &RecordLogs, episodes: &[Segment]) -> Value {
    let returns: Vec<f64> = episodes.iter().map(Segment::env_return).collect();
    let (mean, std) = irl_core::stats::mean_std(&returns);
    json!({
        "env": opts.env_id, "episodes": episodes.len(), "seed": opts.seed, "epsilon": opts.epsilon,
        "mean_return": mean, "std_return": std,
        "episode_metrics": irl_core::trajectory::mean_episode_metrics(episodes),
    })
}

/// The controller's episodes, episode k reset with seed + k, and the
/// environment they ran in.
pub(crate) fn run_episodes(opts: &RecordLogs) -> anyhow::Result<(Vec<Segment>, Box<dyn Env>)> {
    if opts.episodes == 0 {
        bail!("--episodes: must be at least 1");
    }
    if !(0.0..=1.0).contains(&opts.epsilon) {
        bail!("--epsilon: must be in [0, 1], got {}", opts.epsilon);
    }
    let mut env = irl_core::envs::make(opts.env_id, opts.env_options)?;
    let action_space = env.action_space().clone();
    let act_dim = action_space.flat_dim();
    let mut rule = irl_core::envs::air_purifier::RuleController::default();
    let mut policy = match &opts.controller {
        Controller::Rule if opts.env_id != irl_core::envs::air_purifier::ID => {
            bail!("--controller rule: the rule controller runs {}", irl_core::envs::air_purifier::ID)
        }
        Controller::Policy { path, deterministic } => {
            let (arch, mut policy) = crate::demos::load_policy(path)?;
            arch.check_fits(env.observation_space(), &action_space).map_err(|e| anyhow!("{}: {e}", path.display()))?;
            policy.configure(opts.seed, *deterministic);
            Some(policy)
        }
        _ => None,
    };
    let mut random = RandomPolicy::new(action_space.clone(), opts.seed ^ 0x5eed);
    let mut coin = irl_core::np_random::NpRandom::new(opts.seed);
    let bar = indicatif::ProgressBar::new(opts.episodes as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} episodes, {elapsed} (eta {eta})").expect("valid template"),
    );
    let mut episodes = Vec::with_capacity(opts.episodes);
    let mut obs = vec![0f32; env.observation_space().flat_dim()];
    let mut action = vec![0f32; act_dim];
    let mut log_prob = [0f32];
    for k in 0..opts.episodes {
        env.reset(Some(opts.seed.wrapping_add(k as u64)), &mut obs);
        rule.reset();
        let mut episode = Segment { starts_episode: true, ..Default::default() };
        loop {
            match (&opts.controller, policy.as_mut()) {
                (Controller::Rule, _) => action[0] = rule.act(&obs) as f32,
                (_, Some(p)) => p.act(&obs, 1, &mut action, &mut log_prob),
                _ => random.act(&obs, 1, &mut action, &mut log_prob),
            }
            if opts.epsilon > 0.0 && coin.random() < opts.epsilon {
                random.act(&obs, 1, &mut action, &mut log_prob);
            }
            let before = obs.clone();
            let out = env.step(&action, &mut obs)?;
            episode.push_step(&before, &action, 0.0, out.reward);
            if out.done() {
                episode.end_episode(&obs, &out, env.as_ref());
                break;
            }
        }
        episodes.push(episode);
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok((episodes, env))
}

/// Reads a log by a schema and summarizes it (or names its first bad cell).
pub(crate) fn info(schema: &LogSchema, path: &Path) -> anyhow::Result<Value> {
    let logs = schema.read(path)?;
    let demos = logs.to_demos();
    let lengths: Vec<usize> = logs.episodes.iter().map(Segment::len).collect();
    let (irl_core::Space::Box { low, high, .. }, names) = (&demos.observation_space, &schema.states) else {
        unreachable!("logged states are a box")
    };
    let ranges: Map<String, Value> = if names.len() == low.len() {
        names.iter().enumerate().map(|(k, n)| (n.clone(), json!([low[k], high[k]]))).collect()
    } else {
        (0..low.len()).map(|k| (format!("s{k}"), json!([low[k], high[k]]))).collect()
    };
    Ok(json!({
        "file": path.display().to_string(), "episodes": logs.episodes.len(), "transitions": logs.num_transitions(),
        "shortest_episode": lengths.iter().min(), "longest_episode": lengths.iter().max(),
        "state_dim": logs.state_dim, "action_space": demos.action_space.describe(), "state_ranges": ranges,
    }))
}

/// The schema `irl logs record` writes for an environment: what a `[logs]`
/// table for its output says.
fn schema_for(env: &dyn Env, path: &str) -> LogSchema {
    LogSchema {
        path: path.into(),
        episode: "episode".into(),
        states: irl_core::envs::observation_names(env),
        actions: irl_core::envs::action_names(env),
        timestamp: Some("time_s".into()),
        discrete_actions: match env.action_space() {
            irl_core::Space::Discrete { n } => Some(*n),
            _ => None,
        },
    }
}
