//! `irl demos ...`: demonstration files: recorded with a trained policy
//! (in this process) or the scripted pilot, flown by hand, imported from
//! CSV, Minari or imitation (datasets.rs), exported to those, summarized and
//! scored with a learned reward.

use std::path::Path;

use crate::cli::{DemosCommand, ImportFormat, parse_options};
use crate::{csv_import, datasets, teleop};

use anyhow::{Context, anyhow, bail};
use irl_core::arch::PolicyArch;
use irl_core::demos::Demos;
use irl_core::rollout::{self, ActionSource, Budget};
use irl_core::safetensors_io::TensorFile;
use serde_json::{Map, Value};

pub(crate) fn command(command: DemosCommand) -> anyhow::Result<()> {
    match command {
        DemosCommand::Record { policy, env, options, episodes, min_return, seed, deterministic, out } => {
            let options = parse_options(&options)?;
            let opts = RecordOptions { env_id: &env, env_options: &options, episodes, min_return, seed, deterministic };
            let (demos, attempts) = record(&policy, &opts)?;
            demos.save(&out)?;
            let (kept, mean) = (demos.episodes.len(), demos.mean_return());
            println!("recorded {kept} episodes ({attempts} attempts), mean return {mean:.2}, to {}", out.display());
            Ok(())
        }
        DemosCommand::Score { file, reward, out } => score(&file, &reward, out.as_deref()),
        DemosCommand::Info { file } => info(&file),
        DemosCommand::Show { file, episode, frames, out } => {
            let demos = Demos::load(&file)?;
            irl_plot::frames::frames_strip(&demos, episode, frames, &out).map_err(|e| anyhow!("{}: {e}", file.display()))?;
            println!("{frames} frames of episode {episode} to {}", out.display());
            Ok(())
        }
        DemosCommand::Teleop { env, options, episodes, seed, out } => {
            only_uav_landing(&env, "teleop flies")?;
            let kept = teleop::teleop(&parse_options(&options)?, episodes, seed, &out)?;
            if kept == 0 {
                println!("no episode completed; nothing saved");
            } else {
                println!("kept {kept} completed episodes in {}", out.display());
            }
            Ok(())
        }
        DemosCommand::Import { format, source, csv, env, out, python } => {
            let source = csv.or(source).expect("clap requires SOURCE or --csv");
            if format != ImportFormat::Csv {
                let env = env.as_deref();
                return datasets::import(&datasets::ImportRequest { format, source: &source, env, out: &out, python: &python });
            }
            only_uav_landing(env.as_deref().unwrap_or(irl_core::envs::uav_landing::ID), "CSV import reads logs of")?;
            let demos = csv_import::read_uav_log(&source)?;
            demos.save(&out)?;
            let (episodes, steps) = (demos.episodes.len(), demos.num_steps());
            println!("imported {episodes} episodes ({steps} steps) from {} to {}", source.display(), out.display());
            Ok(())
        }
        DemosCommand::Export { file, to, dataset_id, root, data_format, out, python } => datasets::export(&datasets::ExportRequest {
            file: &file,
            to,
            dataset_id: dataset_id.as_deref(),
            root: root.as_deref(),
            data_format,
            out: out.as_deref(),
            python: &python,
        }),
        DemosCommand::Pilot { env, options, episodes, seed, out } => pilot(&env, &options, episodes, seed, &out),
    }
}

fn only_uav_landing(env: &str, what: &str) -> anyhow::Result<()> {
    if env != irl_core::envs::uav_landing::ID {
        bail!("--env {env}: {what} {}", irl_core::envs::uav_landing::ID);
    }
    Ok(())
}

/// `irl demos info`.
fn info(file: &Path) -> anyhow::Result<()> {
    let demos = Demos::load(file)?;
    let returns = demos.returns();
    println!("env: {}", demos.env_id);
    println!("observation space: {}, action space: {}", demos.observation_space.describe(), demos.action_space.describe());
    println!("episodes: {}, steps: {}", demos.episodes.len(), demos.num_steps());
    let min = returns.iter().cloned().fold(f64::INFINITY, f64::min);
    let max = returns.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    println!("return: mean {:.2}, min {:.2}, max {:.2}", demos.mean_return(), min, max);
    for (name, mean) in irl_core::trajectory::mean_episode_metrics(&demos.episodes) {
        println!("{name}: mean {mean:.4}");
    }
    Ok(())
}

/// `irl demos pilot`: the scripted pilot's landings, saved.
fn pilot(env: &str, options: &[String], episodes: usize, seed: u64, out: &Path) -> anyhow::Result<()> {
    let mut options = parse_options(options)?;
    options.entry("clock_speed").or_insert(0.0.into());
    let demos = fly_scripted_pilot(env, &options, episodes, seed)?;
    demos.save(out)?;
    let metrics = irl_core::trajectory::mean_episode_metrics(&demos.episodes);
    println!(
        "flew {} episodes: success rate {:.3}, mean touchdown error {:.3} m, mean return {:.2}; saved to {}",
        demos.episodes.len(),
        metrics.get("success").copied().unwrap_or(f64::NAN),
        metrics.get("touchdown_error").copied().unwrap_or(f64::NAN),
        demos.mean_return(),
        out.display()
    );
    Ok(())
}

/// `irl demos score`: the learned reward of each demonstrated step.
fn score(file: &Path, reward: &Path, out: Option<&Path>) -> anyhow::Result<()> {
    let demos = Demos::load(file)?;
    let weights = std::fs::read(reward).with_context(|| format!("cannot read {}", reward.display()))?;
    let (obs, actions): (Vec<f32>, Vec<f32>) = (
        demos.episodes.iter().flat_map(|e| e.observations.iter().copied()).collect(),
        demos.episodes.iter().flat_map(|e| e.actions.iter().copied()).collect(),
    );
    let learned = irl_plot::learned_reward(&weights, &obs, &actions, demos.obs_dim()).map_err(|e| anyhow!("{}: {e}", reward.display()))?;
    let mut csv = csv::Writer::from_writer(Vec::new());
    csv.write_record(["episode", "step", "learned_reward", "env_reward"])?;
    let mut row = 0;
    for (e, episode) in demos.episodes.iter().enumerate() {
        for (t, env_reward) in episode.env_rewards.iter().enumerate() {
            csv.write_record([e.to_string(), t.to_string(), format!("{:e}", learned[row]), env_reward.to_string()])?;
            row += 1;
        }
    }
    let text = csv.into_inner().map_err(|e| anyhow!("{e}"))?;
    match out {
        Some(path) => irl_core::write_atomically(path, &text).with_context(|| format!("cannot write {}", path.display())),
        // A reader that stops early (`| head`) is not an error.
        None => match std::io::Write::write_all(&mut std::io::stdout(), &text) {
            Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
            _ => Ok(()),
        },
    }
}

/// A trained policy that acts: sampling seeded by `configure`, or its most
/// likely action.
pub(crate) trait Actor: ActionSource {
    fn configure(&mut self, seed: u64, deterministic: bool);
}

#[cfg(feature = "embedded")]
impl Actor for irl_core::nets::TorchPolicy {
    fn configure(&mut self, seed: u64, deterministic: bool) {
        irl_core::nets::TorchPolicy::configure(self, seed, deterministic)
    }
}

/// Loads a `policy.safetensors` written by a job (its architecture is in the
/// file's metadata).
pub(crate) fn load_policy(path: &Path) -> anyhow::Result<(PolicyArch, Box<dyn Actor>)> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read policy {}", path.display()))?;
    let file = TensorFile::parse(&bytes).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let arch: PolicyArch = serde_json::from_str(file.metadata("arch").map_err(|e| anyhow!("{}: {e}", path.display()))?)
        .map_err(|e| anyhow!("{}: metadata 'arch': {e}", path.display()))?;
    Ok((arch.clone(), torch_policy(&arch, &bytes).map_err(|e| anyhow!("{}: {e}", path.display()))?))
}

#[cfg(feature = "embedded")]
fn torch_policy(arch: &PolicyArch, bytes: &[u8]) -> anyhow::Result<Box<dyn Actor>> {
    Ok(Box::new(irl_core::nets::TorchPolicy::from_weights(arch, bytes, tch::Device::Cpu)?))
}

#[cfg(not(feature = "embedded"))]
fn torch_policy(_arch: &PolicyArch, _bytes: &[u8]) -> anyhow::Result<Box<dyn Actor>> {
    Err(crate::embedded::without_libtorch("running a policy"))
}

pub(crate) struct RecordOptions<'a> {
    pub env_id: &'a str,
    pub env_options: &'a Map<String, Value>,
    pub episodes: usize,
    pub min_return: Option<f64>,
    pub seed: u64,
    pub deterministic: bool,
}

/// `episodes` uav-landing episodes flown by the scripted pilot, with a
/// progress bar (at clock speed 1 they take real time).
pub(crate) fn fly_scripted_pilot(env_id: &str, env_options: &Map<String, Value>, episodes: usize, seed: u64) -> anyhow::Result<Demos> {
    use irl_core::envs::{uav_landing, uav_pilot};
    if env_id != uav_landing::ID {
        bail!("--env {env_id}: the scripted pilot flies {}", uav_landing::ID);
    }
    if episodes == 0 {
        bail!("--episodes: must be at least 1");
    }
    let mut env = irl_core::envs::make(env_id, env_options)?;
    // With a camera, the pilot flies a twin without one, on the true state.
    let mut twin = match env_options.get("camera") {
        Some(camera) if camera != &Value::Bool(false) => {
            let mut state_options = env_options.clone();
            state_options.remove("camera");
            Some(irl_core::envs::make(env_id, &state_options)?)
        }
        _ => None,
    };
    let mut pilot = uav_pilot::ScriptedPilot::new(uav_pilot::PilotParams::default(), seed);
    let bar = indicatif::ProgressBar::new(episodes as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} episodes, {elapsed} (eta {eta})").expect("valid template"),
    );
    let mut flown = Vec::with_capacity(episodes);
    for k in 0..episodes {
        let episode_seed = seed.wrapping_add(k as u64);
        flown.push(match twin.as_mut() {
            Some(state) => uav_pilot::fly_camera_episode(state.as_mut(), env.as_mut(), &mut pilot, episode_seed)?,
            None => uav_pilot::fly_episode(env.as_mut(), &mut pilot, episode_seed)?,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(Demos {
        env_id: env_id.into(),
        observation_space: env.observation_space().clone(),
        action_space: env.action_space().clone(),
        episodes: flown,
    })
}

/// Records `episodes` whole episodes, dropping those under `min_return`.
/// Gives up after ten times as many attempts.
pub(crate) fn record(policy_path: &Path, opts: &RecordOptions) -> anyhow::Result<(Demos, usize)> {
    let (arch, mut policy) = load_policy(policy_path)?;
    let probe = irl_core::envs::make(opts.env_id, opts.env_options)?;
    arch.check_fits(probe.observation_space(), probe.action_space())
        .map_err(|e| anyhow!("policy {} does not fit {} (check --option): {e}", policy_path.display(), opts.env_id))?;
    let mut demos = Demos {
        env_id: opts.env_id.to_string(),
        observation_space: probe.observation_space().clone(),
        action_space: probe.action_space().clone(),
        episodes: Vec::new(),
    };
    let batch = opts.episodes.clamp(1, 16);
    let mut envs: Vec<_> = (0..batch).map(|_| irl_core::envs::make(opts.env_id, opts.env_options)).collect::<Result<_, _>>()?;
    let mut attempts = 0usize;
    let mut round = 0u64;
    while demos.episodes.len() < opts.episodes {
        if attempts >= 10 * opts.episodes {
            bail!(
                "only {} of {} episodes reached the minimum return {} after {attempts} attempts",
                demos.episodes.len(),
                opts.episodes,
                opts.min_return.unwrap_or(f64::NEG_INFINITY)
            );
        }
        let seed = opts.seed.wrapping_add(round * batch as u64);
        policy.configure(seed, opts.deterministic);
        let mut fresh = Vec::new();
        rollout::run(&mut envs, seed, Budget::EpisodesPerEnv(1), policy.as_mut(), &mut |s| fresh.push(s))?;
        fresh.sort_by_key(|s| s.env_index);
        for episode in fresh {
            attempts += 1;
            let good = opts.min_return.is_none_or(|m| episode.env_return() >= m);
            if good && demos.episodes.len() < opts.episodes {
                demos.episodes.push(episode);
            }
        }
        round += 1;
    }
    Ok((demos, attempts))
}
