//! Recording demonstrations with a trained policy, in this process.

use std::path::Path;

use anyhow::{Context, anyhow, bail};
use irl_core::arch::PolicyArch;
use irl_core::demos::Demos;
use irl_core::rollout::{self, ActionSource, Budget};
use irl_core::safetensors_io::TensorFile;
use serde_json::{Map, Value};

/// A trained policy that acts: sampling seeded by `configure`, or its most
/// likely action.
pub trait Actor: ActionSource {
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
pub fn load_policy(path: &Path) -> anyhow::Result<(PolicyArch, Box<dyn Actor>)> {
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
    Err(crate::without_libtorch("running a policy"))
}

pub struct RecordOptions<'a> {
    pub env_id: &'a str,
    pub env_options: &'a Map<String, Value>,
    pub episodes: usize,
    pub min_return: Option<f64>,
    pub seed: u64,
    pub deterministic: bool,
}

/// `episodes` uav-landing episodes flown by the scripted pilot, with a
/// progress bar (at clock speed 1 they take real time).
pub fn fly_scripted_pilot(env_id: &str, env_options: &Map<String, Value>, episodes: usize, seed: u64) -> anyhow::Result<Demos> {
    use irl_core::envs::{uav_landing, uav_pilot};
    if env_id != uav_landing::ID {
        bail!("--env {env_id}: the scripted pilot flies {}", uav_landing::ID);
    }
    if episodes == 0 {
        bail!("--episodes: must be at least 1");
    }
    let mut env = irl_core::envs::make(env_id, env_options)?;
    let mut pilot = uav_pilot::ScriptedPilot::new(uav_pilot::PilotParams::default(), seed);
    let bar = indicatif::ProgressBar::new(episodes as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} episodes, {elapsed} (eta {eta})").expect("valid template"),
    );
    let mut flown = Vec::with_capacity(episodes);
    for k in 0..episodes {
        flown.push(uav_pilot::fly_episode(env.as_mut(), &mut pilot, seed.wrapping_add(k as u64))?);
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
pub fn record(policy_path: &Path, opts: &RecordOptions) -> anyhow::Result<(Demos, usize)> {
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
