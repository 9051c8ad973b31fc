//! `irl reward score`: how far a learned reward (a job's reward.safetensors)
//! agrees with an environment's true reward, on the steps of a demo file:
//! the Pearson correlation with the rewards the file recorded, and the EPIC
//! distance to the environment's reward function (blind to shaping and
//! scale, as summary.json measures it for a job).

use std::path::Path;

use anyhow::{Context, anyhow, bail};
use irl_core::demos::Demos;
use irl_core::epic::Transitions;
use serde::Serialize;
use serde_json::{Map, Value};

use crate::cli::{RewardCommand, parse_options};

pub(crate) fn command(command: RewardCommand) -> anyhow::Result<()> {
    match command {
        RewardCommand::Score { reward, demos, env, options, gamma, seed } => {
            let options = parse_options(&options)?;
            let score = score(&reward, &demos, env.as_deref(), &options, (gamma, seed))?;
            println!("{}", serde_json::to_string_pretty(&score)?);
            Ok(())
        }
    }
}

/// What `irl reward score` prints, as JSON.
#[derive(Debug, Serialize)]
struct Score {
    /// The reward file's kind ("gail", "airl", "gcl", "iq_learn").
    kind: String,
    /// The demo file's steps the reward was scored on.
    steps: usize,
    /// Pearson correlation of the learned reward with the recorded one.
    pearson: Option<f64>,
    /// The environment whose reward function EPIC compares with.
    env: String,
    epic: Option<f64>,
    /// Why there is no EPIC distance, when there is none.
    #[serde(skip_serializing_if = "Option::is_none")]
    epic_not_measured: Option<String>,
    /// What ending an episode is worth under the reward, γ / (1 - γ) r(s_a),
    /// which it adds to a terminal step, where it learned an absorbing state
    /// (GCL's, AIRL's with `absorbing`); absent where an end is worth 0.
    #[serde(skip_serializing_if = "Option::is_none")]
    absorbing_value: Option<f64>,
    /// A DAC reward's: what one step in its absorbing state pays (each
    /// step after an episode's end, discounted by the training job's γ,
    /// which the file does not record). Beside the demos' steps it says
    /// whether ending an episode early pays.
    #[serde(skip_serializing_if = "Option::is_none")]
    absorbing_step_reward: Option<f64>,
}

/// The demo file's steps as transitions: (observations, actions, next
/// observations, dones, recorded rewards), flattened.
struct Steps {
    obs: Vec<f32>,
    actions: Vec<f32>,
    next_obs: Vec<f32>,
    dones: Vec<f32>,
    rewards: Vec<f32>,
}

fn steps_of(demos: &Demos) -> Steps {
    let obs_dim = demos.obs_dim();
    let mut s = Steps { obs: Vec::new(), actions: Vec::new(), next_obs: Vec::new(), dones: Vec::new(), rewards: Vec::new() };
    for episode in &demos.episodes {
        let len = episode.env_rewards.len();
        s.obs.extend_from_slice(&episode.observations);
        s.actions.extend_from_slice(&episode.actions);
        s.next_obs.extend_from_slice(&episode.observations[obs_dim.min(episode.observations.len())..]);
        s.next_obs.extend_from_slice(&episode.final_observation);
        s.dones.extend((0..len).map(|t| if t + 1 == len && episode.terminated { 1.0 } else { 0.0 }));
        s.rewards.extend_from_slice(&episode.env_rewards);
    }
    s
}

fn score(
    reward: &Path,
    demos_path: &Path,
    env: Option<&str>,
    options: &Map<String, Value>,
    (gamma, seed): (f64, u64),
) -> anyhow::Result<Score> {
    let bytes = std::fs::read(reward).with_context(|| format!("cannot read {}", reward.display()))?;
    let demos = Demos::load(demos_path).map_err(|e| anyhow!("{}: {e}", demos_path.display()))?;
    let learned = learned::Reward::read(&bytes).map_err(|e| anyhow!("{}: {e}", reward.display()))?;
    let (obs_dim, space) = (demos.obs_dim(), &demos.action_space);
    if learned.obs_dim != obs_dim {
        bail!(
            "{}: the reward takes {}-dim observations, {} holds {obs_dim}-dim ones",
            reward.display(),
            learned.obs_dim,
            demos_path.display()
        );
    }
    if &learned.action_space != space {
        bail!(
            "{}: the reward takes actions of {}, {} holds actions of {}",
            reward.display(),
            learned.action_space.describe(),
            demos_path.display(),
            space.describe()
        );
    }
    let steps = steps_of(&demos);
    let recorded: Vec<f64> = steps.rewards.iter().map(|r| *r as f64).collect();
    let values = learned.transition_rewards(&steps, obs_dim, space)?;
    let pearson = Some(irl_core::stats::pearson(&values, &recorded)).filter(|c| c.is_finite());
    let env_id = env.unwrap_or(&demos.env_id).to_string();
    let (epic, epic_not_measured) = match irl_core::envs::make(&env_id, options) {
        Err(e) => (None, Some(format!("{env_id} cannot be made here ({e}): an external simulator's reward is only known to its workers"))),
        Ok(truth) if truth.reward_function(&vec![0f32; obs_dim], &vec![0f32; space.flat_dim()]).is_none() => {
            (None, Some(format!("{env_id}'s reward is not a function of (state, action) alone")))
        }
        Ok(truth) => {
            let all = Transitions { obs: &steps.obs, actions: &steps.actions, next_obs: &steps.next_obs, dones: &steps.dones, obs_dim };
            let mut of_rows = |r: &irl_core::epic::Rows| learned.epic_rewards(r, obs_dim, space);
            let true_reward = |o: &[f32], a: &[f32]| truth.reward_function(o, a).unwrap_or(0.0);
            let distance = irl_core::epic::against_truth(&all, space, &mut of_rows, &true_reward, gamma, seed);
            (distance, distance.is_none().then(|| "one of the two rewards is constant on these steps".to_string()))
        }
    };
    let (absorbing_value, absorbing_step_reward) = (learned.absorbing_value(), learned.absorbing_step_reward());
    Ok(Score {
        kind: learned.kind,
        steps: steps.dones.len(),
        pearson,
        env: env_id,
        epic,
        epic_not_measured,
        absorbing_value,
        absorbing_step_reward,
    })
}

#[cfg(feature = "embedded")]
mod learned {
    use irl_core::Space;
    use irl_core::arch::RewardArch;
    use irl_core::nets::LearnedReward;
    use tch::{Device, Tensor};

    use super::Steps;

    /// A reward file read with libtorch.
    pub(super) struct Reward {
        pub(super) kind: String,
        pub(super) obs_dim: usize,
        pub(super) action_space: Space,
        net: LearnedReward,
    }

    impl Reward {
        pub(super) fn read(bytes: &[u8]) -> anyhow::Result<Self> {
            let (arch, net) = LearnedReward::from_bytes(bytes, Device::Cpu)?;
            let kind = match &arch {
                RewardArch::Gail { .. } => "gail",
                RewardArch::Airl { .. } => "airl",
                RewardArch::Gcl { .. } => "gcl",
                RewardArch::IqLearn { .. } => "iq_learn",
            };
            Ok(Self { kind: kind.into(), obs_dim: arch.obs_dim(), action_space: arch.action_space().clone(), net })
        }

        /// r(s, a, s') of every step, as the job's summary correlates it.
        pub(super) fn transition_rewards(&self, s: &Steps, obs_dim: usize, space: &Space) -> anyhow::Result<Vec<f64>> {
            let rows = |v: &[f32], width: usize| Tensor::from_slice(v).view([-1, width as i64]);
            let actions = rows(&s.actions, space.flat_dim());
            let r =
                self.net.transition_reward(&rows(&s.obs, obs_dim), &actions, &rows(&s.next_obs, obs_dim), &Tensor::from_slice(&s.dones));
            Ok(Vec::<f32>::try_from(r.contiguous().view([-1]))?.into_iter().map(f64::from).collect())
        }

        /// What a terminal step adds: the absorbing state's value, if any.
        pub(super) fn absorbing_value(&self) -> Option<f64> {
            self.net.absorbing_value(Device::Cpu).map(|v| v.double_value(&[0]))
        }

        /// A DAC reward's pay for one step in the absorbing state.
        pub(super) fn absorbing_step_reward(&self) -> Option<f64> {
            self.net.absorbing_step_reward(Device::Cpu).map(|v| v.double_value(&[0]))
        }

        /// The (s, a) reward EPIC compares, of rows.
        pub(super) fn epic_rewards(&self, r: &irl_core::epic::Rows, obs_dim: usize, space: &Space) -> Vec<f64> {
            let obs = Tensor::from_slice(&r.obs).view([-1, obs_dim as i64]);
            let actions = Tensor::from_slice(&r.actions).view([-1, space.flat_dim() as i64]);
            let values = self.net.epic_reward(&obs, &actions);
            Vec::<f32>::try_from(values.contiguous().view([-1])).map(|v| v.into_iter().map(f64::from).collect()).unwrap_or_default()
        }
    }
}

#[cfg(not(feature = "embedded"))]
mod learned {
    use irl_core::Space;

    use super::Steps;

    /// Without libtorch a reward file cannot be run: reading one says so.
    pub(super) struct Reward {
        pub(super) kind: String,
        pub(super) obs_dim: usize,
        pub(super) action_space: Space,
    }

    impl Reward {
        pub(super) fn read(_bytes: &[u8]) -> anyhow::Result<Self> {
            Err(crate::embedded::without_libtorch("scoring a learned reward"))
        }

        pub(super) fn transition_rewards(&self, _s: &Steps, _obs_dim: usize, _space: &Space) -> anyhow::Result<Vec<f64>> {
            Err(crate::embedded::without_libtorch("scoring a learned reward"))
        }

        pub(super) fn epic_rewards(&self, _r: &irl_core::epic::Rows, _obs_dim: usize, _space: &Space) -> Vec<f64> {
            Vec::new()
        }

        pub(super) fn absorbing_value(&self) -> Option<f64> {
            None
        }

        pub(super) fn absorbing_step_reward(&self) -> Option<f64> {
            None
        }
    }
}
