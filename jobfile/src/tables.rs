//! The tables every policy-learning job shares: `[env]`, `[rollout]`,
//! `[train]`, `[eval]`, `[policy]` and `[demos]`.

use std::sync::Arc;

use irl_core::arch::{Activation, CnnArch, EncoderArch};
use irl_core::dynamics::DynamicsModel;
use irl_core::envs::Termination;
use irl_core::envs::external::{Declaration, ExternalEnv};
use irl_core::{Env, Space};
use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// `[env]`: a registered id and its keyword options, e.g.
/// `id = "CartPole-v1"` and `max_episode_steps = 200`; or
/// `id = "learned:<path>"`, an environment stepped by the dynamics model a
/// dynamics job exported (the path relative to the job file; the client
/// uploads the model with the job); or `id = "external:NAME"`, a simulator
/// the server does not have, stepped by workers that serve NAME, with its
/// spaces and time limit declared here (the other keys are the keyword
/// options its workers make it with).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Which environment: a registered id (`CartPole-v1`), `learned:<path>`
    /// or `external:NAME`; required (a policy job without one is refused).
    pub id: String,
    /// External environments: the observation space, e.g.
    /// `{ type = "box", low = [-inf, -inf], high = [inf, inf] }`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observation_space: Option<Space>,
    /// External environments: the action space, `{ type = "discrete", n = 2 }`
    /// or a box.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_space: Option<Space>,
    /// External environments on a real-time clock: seconds one step takes
    /// (task deadlines allow for it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step_seconds: Option<f64>,
    /// External environments: the per-episode measurements their workers
    /// report (metrics.csv's eval_<name> columns, summary.json).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub episode_metrics: Vec<String>,
    /// External environments: how their episodes end before the time limit,
    /// `"success"`, `"failure"`, `"either"` or `"never"` (unsaid: not
    /// known). GAIL's default reward follows it (a built-in environment's
    /// is its own: [`EnvSpec::termination`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub termination: Option<Termination>,
    /// Every other key of the table: the environment's keyword options
    /// (`max_episode_steps = 200`). A built-in environment refuses an option it
    /// does not know, naming it; an external one requires `max_episode_steps`,
    /// and its workers make it with the rest.
    #[serde(flatten)]
    pub options: serde_json::Map<String, serde_json::Value>,
}

/// Numbers an element of a declared space may hold: 2^16, room for a 96x96x3
/// CarRacing frame (27,648) or an 84x84x4 stack (28,224), not for an
/// uncompressed 256x256x3 one. (The networks' widths are capped apart.)
pub const MAX_DECLARED_DIM: usize = 1 << 16;
const MAX_EPISODE_METRICS: usize = 32;

impl EnvSpec {
    /// Whether the id is `learned:<path>`: an environment that can only be
    /// built with the model uploaded with the job.
    pub fn is_learned(&self) -> bool {
        self.id.starts_with(irl_core::envs::learned::PREFIX)
    }

    /// The model file a `learned:<path>` id names.
    pub fn model_path(&self) -> Option<&str> {
        self.id.strip_prefix(irl_core::envs::learned::PREFIX)
    }

    /// NAME of an `external:NAME` id.
    pub fn external_name(&self) -> Option<&str> {
        self.id.strip_prefix(irl_core::envs::external::PREFIX)
    }

    /// The id workers serve this environment under: the id itself, prefix
    /// and all. An `external:NAME` is served only by workers that say
    /// `external:NAME` (the Python worker, for its simulators), a built-in
    /// id only by workers of the built-in environments: the two namespaces
    /// never meet (docs/PROTOCOL.md).
    pub fn served_id(&self) -> &str {
        &self.id
    }

    /// Builds the environment; errors name `<table>.<option>` or `<table>.id`.
    pub fn make(&self, table: &str, model: Option<&Arc<DynamicsModel>>) -> Result<Box<dyn Env>, SpecError> {
        if let Some(name) = self.external_name() {
            return Ok(Box::new(ExternalEnv::new(self.declaration(table, name)?)));
        }
        let declared = [
            ("observation_space", self.observation_space.is_some()),
            ("action_space", self.action_space.is_some()),
            ("step_seconds", self.step_seconds.is_some()),
            ("episode_metrics", !self.episode_metrics.is_empty()),
            ("termination", self.termination.is_some()),
        ];
        if let Some((key, _)) = declared.iter().find(|(_, set)| *set) {
            return Err(SpecError::new(
                format!("{table}.{key}"),
                format!("only external environments (id = \"external:NAME\") are declared; {} has its own", self.id),
            ));
        }
        irl_core::envs::make_with_model(&self.id, &self.options, model).map_err(|e| match e {
            irl_core::EnvError::BadOption { option, message, .. } => SpecError::new(format!("{table}.{option}"), message),
            other => SpecError::new(format!("{table}.id"), other.to_string()),
        })
    }

    /// What an `external:NAME` table declares, checked.
    fn declaration(&self, table: &str, name: &str) -> Result<Declaration, SpecError> {
        irl_core::envs::external::check_name(name).map_err(|e| SpecError::new(format!("{table}.id"), e.to_string()))?;
        let space = |key: &str, space: &Option<Space>, example: &str| -> Result<Space, SpecError> {
            let field = format!("{table}.{key}");
            let space = space.clone().ok_or_else(|| {
                SpecError::new(&field, format!("missing: an external environment declares its spaces ({key} = {example})"))
            })?;
            let checked = match key {
                "action_space" => space.validate_action(MAX_DECLARED_DIM),
                _ => space.validate(MAX_DECLARED_DIM),
            };
            checked.map_err(|e| SpecError::new(&field, e.to_string()))?;
            Ok(space)
        };
        let observation_space = space("observation_space", &self.observation_space, "{ type = \"box\", low = [...], high = [...] }")?;
        if observation_space.is_discrete() {
            return Err(SpecError::new(
                format!("{table}.observation_space"),
                "observations are boxes of numbers: declare a Discrete observation as a one-hot box",
            ));
        }
        let action_space = space("action_space", &self.action_space, "{ type = \"discrete\", n = 2 }")?;
        let max_episode_steps = match self.options.get("max_episode_steps") {
            Some(v) => v.as_u64().filter(|n| (1..=u32::MAX as u64).contains(n)).ok_or_else(|| {
                SpecError::new(format!("{table}.max_episode_steps"), format!("must be a whole number of steps, at least 1, got {v}"))
            })? as u32,
            None => {
                return Err(SpecError::new(
                    format!("{table}.max_episode_steps"),
                    "missing: an external environment declares the time limit its workers apply",
                ));
            }
        };
        if let Some(s) = self.step_seconds.filter(|s| !(s.is_finite() && *s > 0.0 && *s <= 3600.0)) {
            return Err(SpecError::new(format!("{table}.step_seconds"), format!("must be in (0, 3600], got {s}")));
        }
        self.check_metric_names(table)?;
        Ok(Declaration { name: name.to_string(), observation_space, action_space, max_episode_steps, step_seconds: self.step_seconds })
    }

    fn check_metric_names(&self, table: &str) -> Result<(), SpecError> {
        let field = format!("{table}.episode_metrics");
        if self.episode_metrics.len() > MAX_EPISODE_METRICS {
            return Err(SpecError::new(field, format!("at most {MAX_EPISODE_METRICS} names, got {}", self.episode_metrics.len())));
        }
        for name in &self.episode_metrics {
            let fine = !name.is_empty() && name.len() <= 64 && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
            if !fine {
                return Err(SpecError::new(field, format!("'{name}': names are 1-64 letters, digits and underscores")));
            }
        }
        Ok(())
    }

    /// How this environment's episodes end before the time limit: declared
    /// for an external one, the environment's own for a built-in, None when
    /// nobody said (an external one without `termination`, a learned one).
    pub fn termination(&self) -> Option<Termination> {
        match self.external_name() {
            Some(_) => self.termination,
            None => irl_core::envs::termination_of(&self.id),
        }
    }

    /// The per-episode metric names of this environment: declared for an
    /// external one, the environment's own otherwise.
    pub fn metric_names(&self, env: &dyn Env) -> Vec<String> {
        if self.external_name().is_some() {
            return self.episode_metrics.clone();
        }
        env.episode_metrics().into_iter().map(|(name, _)| name.to_string()).collect()
    }
}

/// `[rollout]`: how each iteration's experience is gathered.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RolloutConfig {
    /// Environments stepped per iteration (over all workers).
    pub num_envs: u32,
    /// Steps each environment takes per iteration.
    pub steps_per_env: u32,
    /// Environments per rollout task: the unit of work handed to one worker
    /// slot. Tasks are fixed by the job, not by the workers present, so a
    /// seeded job gives the same result with one worker or ten.
    pub envs_per_task: u32,
    /// Whole episodes each environment runs per iteration, instead of
    /// `steps_per_env` steps (GCL's trajectory-level weights need them).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub episodes_per_env: Option<u32>,
    /// Seconds a worker may hold one task beyond the wall time a real-time
    /// environment needs for it (twice that is allowed): past it the task
    /// is taken back and run elsewhere, and after three misses the job
    /// fails. Only a worker that hangs or is far too slow meets it.
    pub task_timeout_seconds: f64,
    /// Worker affinity for on-policy jobs: each iteration's task j goes
    /// back to the worker that ran task j before, which continues the same
    /// environments where they were (episodes are cut by `steps_per_env`,
    /// not restarted), so states late in long episodes are trained on too.
    /// An episode is cut short only when its worker is lost (or busy for
    /// longer than a moment). Off-policy actors always continue.
    pub continue_episodes: bool,
}

impl Default for RolloutConfig {
    fn default() -> Self {
        Self {
            num_envs: 8,
            steps_per_env: 256,
            envs_per_task: 4,
            episodes_per_env: None,
            task_timeout_seconds: 120.0,
            continue_episodes: false,
        }
    }
}

/// A week: longer than any task should take, short enough to be a number.
const MAX_TASK_TIMEOUT_SECONDS: f64 = 7.0 * 24.0 * 3600.0;

/// Steps one iteration may gather: what one update can hold.
pub const MAX_STEPS_PER_ITERATION: u64 = 10_000_000;

impl RolloutConfig {
    /// Checks the ranges: `num_envs` from 1 to 4096, `envs_per_task` at least
    /// 1 and a divisor of `num_envs`, `steps_per_env` from 1 to 1,000,000,
    /// `episodes_per_env` from 1 to 10,000 if set (and then no
    /// `continue_episodes`), `task_timeout_seconds` in (0, a week], and at most
    /// [`MAX_STEPS_PER_ITERATION`] steps per iteration. The error names the
    /// field (`rollout.envs_per_task`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("rollout");
        t.at_least_one(&[
            ("num_envs", self.num_envs as u64),
            ("steps_per_env", self.steps_per_env as u64),
            ("envs_per_task", self.envs_per_task as u64),
            ("episodes_per_env", self.episodes_per_env.unwrap_or(1) as u64),
        ])?;
        t.at_most(&[
            ("num_envs", self.num_envs as u64, 4096),
            ("steps_per_env", self.steps_per_env as u64, 1_000_000),
            ("episodes_per_env", self.episodes_per_env.unwrap_or(1) as u64, 10_000),
        ])?;
        t.positive(&[("task_timeout_seconds", self.task_timeout_seconds)])?;
        if self.task_timeout_seconds > MAX_TASK_TIMEOUT_SECONDS {
            return Err(
                t.error("task_timeout_seconds", format!("at most {MAX_TASK_TIMEOUT_SECONDS} (a week), got {}", self.task_timeout_seconds))
            );
        }
        if !self.num_envs.is_multiple_of(self.envs_per_task) {
            return Err(t.error("envs_per_task", format!("must divide rollout.num_envs ({})", self.num_envs)));
        }
        if self.continue_episodes && self.episodes_per_env.is_some() {
            return Err(t.error("continue_episodes", "whole episodes (episodes_per_env) have nothing to continue: remove one of them"));
        }
        let per_iteration = self.num_envs as u64 * self.steps_per_env as u64;
        if per_iteration > MAX_STEPS_PER_ITERATION {
            return Err(t.error(
                "steps_per_env",
                format!(
                    "num_envs x steps_per_env = {per_iteration} steps per iteration; at most {MAX_STEPS_PER_ITERATION} fit in one update"
                ),
            ));
        }
        Ok(())
    }

    /// Rollout tasks per iteration.
    pub fn tasks_per_iteration(&self) -> u32 {
        self.num_envs / self.envs_per_task
    }
}

/// `[train]`: when to stop, and how often to checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Iterations at most (default 200, at least 1): the job stops at this or
    /// at `max_env_steps`, whichever it reaches first.
    pub max_iterations: u64,
    /// Training env steps (evaluation excluded).
    pub max_env_steps: u64,
    /// Stop once an evaluation reaches this normalized return (none: run
    /// to the limits above).
    pub stop_at_normalized_return: Option<f64>,
    /// Stop once an evaluation's mean true return reaches this (for RL jobs
    /// such as expert training, which have no expert to normalize by).
    pub stop_at_return: Option<f64>,
    /// End with the policy of the best evaluation rather than the last one
    /// (model selection on the evaluation seeds, as Stable-Baselines3's
    /// EvalCallback keeps a best model); the final evaluation stays on
    /// seeds no evaluation has seen. Adversarial training swings
    /// (docs/RESULTS.md, "Defaults and why").
    pub keep_best: bool,
    /// Write a checkpoint (networks, optimizer moments, normalizers,
    /// generators, counters) every this many iterations, and when the
    /// server shuts down; a restarted server resumes from the newest. 0: only
    /// on shutdown.
    pub checkpoint_every: u64,
    /// Checkpoint files kept (the newest ones): a corrupt newest one falls
    /// back to the one before.
    pub checkpoints_kept: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            max_env_steps: 1_000_000,
            stop_at_normalized_return: None,
            stop_at_return: None,
            keep_best: false,
            checkpoint_every: 10,
            checkpoints_kept: 3,
        }
    }
}

impl TrainConfig {
    /// Checks that `max_iterations` is at least 1, `checkpoints_kept` from 1 to
    /// 1,000, and the return targets finite if set. The error names the field
    /// (`train.checkpoints_kept`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("train");
        t.at_least_one(&[("max_iterations", self.max_iterations)])?;
        if self.checkpoints_kept == 0 {
            return Err(t.error("checkpoints_kept", "must be at least 1 (the checkpoint a restarted server resumes from)"));
        }
        t.at_most(&[("checkpoints_kept", self.checkpoints_kept as u64, 1_000)])?;
        t.finite(&[("stop_at_normalized_return", self.stop_at_normalized_return), ("stop_at_return", self.stop_at_return)])
    }
}

/// `[eval]`: how the policy is scored on the true reward.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Episodes per evaluation during training.
    pub episodes: u32,
    /// Evaluate every this many iterations (0: only at the end).
    pub every: u64,
    /// Episodes of the final evaluation, on seeds never used before.
    pub final_episodes: u32,
    /// Act by the most likely action (true) or by sampling.
    pub deterministic: bool,
    /// Episodes of the uniformly random policy that set the 0 of the
    /// normalized return.
    pub random_episodes: u32,
    /// The expert's return, the 1 of the normalized return. Defaults to the
    /// mean return of the demonstrations; required for RL jobs that should
    /// report a normalized return.
    pub expert_return: Option<f64>,
    /// Evaluate in this environment instead of the training one: the true
    /// system a learned environment stands in for, where one exists to test
    /// against (`[eval.env] id = "air-purifier"`). Its reward is the true
    /// return; with `train.keep_best` it would also select on it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub env: Option<EnvSpec>,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self { episodes: 20, every: 1, final_episodes: 20, deterministic: true, random_episodes: 100, expert_return: None, env: None }
    }
}

impl EvalConfig {
    /// Checks `episodes` and `final_episodes` from 1 to 100,000,
    /// `random_episodes` at most 100,000, `expert_return` finite if set, and
    /// that `[eval.env]` is not a `learned:` environment. Whether `[eval.env]`
    /// can be built and fits the training environment is
    /// [`PolicySpec::validate`](crate::PolicySpec::validate)'s to check.
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("eval");
        t.at_least_one(&[("episodes", self.episodes as u64), ("final_episodes", self.final_episodes as u64)])?;
        t.at_most(&[
            ("episodes", self.episodes as u64, 100_000),
            ("final_episodes", self.final_episodes as u64, 100_000),
            ("random_episodes", self.random_episodes as u64, 100_000),
        ])?;
        t.finite(&[("expert_return", self.expert_return)])?;
        if self.env.as_ref().is_some_and(EnvSpec::is_learned) {
            return Err(t.error("env.id", "evaluate on a real environment, not a learned one"));
        }
        Ok(())
    }
}

/// `[learner]`: where the server trains this job's networks.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnerConfig {
    /// `"auto"` (the first CUDA device the server's libtorch sees, else the
    /// CPU), `"cpu"`, `"cuda"` or `"cuda:N"`. Unsaid: the server's
    /// `--device` (auto unless told). A job that asks for a device the
    /// server does not have is refused when it is submitted. Workers act on
    /// the CPU whatever this says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<irl_core::device::DeviceChoice>,
}

/// `[policy]`: the policy and value networks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// Hidden-layer widths of the policy network, SAC's actor included (default
    /// [64, 64]; empty: a linear policy).
    pub hidden: Vec<usize>,
    /// Activation of the hidden layers of both the policy and the value network
    /// (default tanh).
    pub activation: Activation,
    /// Hidden-layer widths of the value network V(s), the baseline or critic of
    /// the on-policy optimizers (default [64, 64]; SAC's critics are
    /// `sac.critic_hidden`).
    pub value_hidden: Vec<usize>,
    /// Running mean/variance normalization of the policy's and value
    /// network's inputs (as SB3's VecNormalize does for observations; with
    /// camera frames, of the vector part only: frames are scaled to [0, 1]).
    pub normalize_observations: bool,
    /// The convolutional encoder every network reads camera frames with
    /// (policy, value, SAC's critics, the discriminators): `"small"` (the
    /// default, for 64x64), `"nature"` (DQN's, for 84x84), or
    /// `{ layers = [{ channels = 16, kernel = 4, stride = 2 }, ...], features = 128 }`.
    /// Ignored for vector observations.
    #[serde(skip_serializing_if = "Encoder::is_default")]
    pub encoder: Encoder,
    /// DrQ's random shift (Kostrikov et al. 2020) of camera frames in
    /// off-policy updates and discriminator steps: each frame padded by this
    /// many pixels and cropped back at a random offset (default 4; 0 turns
    /// it off). Acting, evaluation and rewards see frames as they are.
    #[serde(skip_serializing_if = "is_default_shift")]
    pub random_shift: usize,
}

/// `[policy] random_shift`'s default, DrQ's: 4 pixels.
const DEFAULT_RANDOM_SHIFT: usize = 4;
/// Most pixels `[policy] random_shift` may be.
const MAX_RANDOM_SHIFT: usize = 32;

fn is_default_shift(pad: &usize) -> bool {
    *pad == DEFAULT_RANDOM_SHIFT
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            hidden: vec![64, 64],
            activation: Activation::Tanh,
            value_hidden: vec![64, 64],
            normalize_observations: false,
            encoder: Encoder::default(),
            random_shift: DEFAULT_RANDOM_SHIFT,
        }
    }
}

/// `[policy] encoder`: a named convolutional encoder or one spelled out.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Encoder {
    /// `"small"` or `"nature"` ([`CnnArch::small`], [`CnnArch::nature`]).
    Named(NamedEncoder),
    /// Layers and features of one's own.
    Custom(CnnArch),
}

/// The encoders `[policy] encoder` names.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NamedEncoder {
    /// [`CnnArch::small`].
    #[default]
    Small,
    /// [`CnnArch::nature`].
    Nature,
}

impl Default for Encoder {
    fn default() -> Self {
        Encoder::Named(NamedEncoder::Small)
    }
}

/// Bounds on a spelled-out encoder's layers, so that no job file can make
/// the learner build an absurd network.
const MAX_KERNEL: usize = 16;
const MAX_STRIDE: usize = 8;
const MAX_CHANNELS: usize = 256;

impl Encoder {
    fn is_default(&self) -> bool {
        *self == Encoder::default()
    }

    /// The convolutions it stands for.
    pub fn cnn(&self) -> CnnArch {
        match self {
            Encoder::Named(NamedEncoder::Small) => CnnArch::small(),
            Encoder::Named(NamedEncoder::Nature) => CnnArch::nature(),
            Encoder::Custom(cnn) => cnn.clone(),
        }
    }

    /// Checks a spelled-out encoder: 1 to [`crate::check::MAX_LAYERS`]
    /// layers, each of 1 to 256 channels, a kernel of 1 to 16 and a stride
    /// of 1 to 8 pixels; 1 to [`crate::check::MAX_LAYER_WIDTH`] features.
    /// The error names the field (`policy.encoder.layers[1].kernel`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let Encoder::Custom(cnn) = self else { return Ok(()) };
        let field = |name: &str| format!("policy.encoder.{name}");
        if cnn.layers.is_empty() || cnn.layers.len() > crate::check::MAX_LAYERS {
            return Err(SpecError::new(field("layers"), format!("{} layers; from 1 to {}", cnn.layers.len(), crate::check::MAX_LAYERS)));
        }
        for (i, layer) in cnn.layers.iter().enumerate() {
            for (name, value, max) in
                [("channels", layer.channels, MAX_CHANNELS), ("kernel", layer.kernel, MAX_KERNEL), ("stride", layer.stride, MAX_STRIDE)]
            {
                if !(1..=max).contains(&value) {
                    return Err(SpecError::new(field(&format!("layers[{i}].{name}")), format!("{value}; from 1 to {max}")));
                }
            }
        }
        if !(1..=crate::check::MAX_LAYER_WIDTH).contains(&cnn.features) {
            let max = crate::check::MAX_LAYER_WIDTH;
            return Err(SpecError::new(field("features"), format!("{}; from 1 to {max}", cnn.features)));
        }
        Ok(())
    }

    /// The encoder of `observation_space`'s frames (None for vector
    /// observations), or why it cannot read them, naming `policy.encoder`.
    pub fn for_space(&self, observation_space: &Space) -> Result<Option<EncoderArch>, SpecError> {
        EncoderArch::for_space(observation_space, &self.cnn()).map_err(|e| {
            let hint = "a smaller one can be spelled out: encoder = { layers = [{ channels = 8, kernel = 3, stride = 1 }], features = 64 }";
            SpecError::new("policy.encoder", format!("{e}; {hint}"))
        })
    }
}

impl PolicyConfig {
    /// Checks both width lists: each layer from 1 to
    /// [`MAX_LAYER_WIDTH`](crate::check::MAX_LAYER_WIDTH) units, at most
    /// [`MAX_LAYERS`](crate::check::MAX_LAYERS) layers. The error names the
    /// list (`policy.hidden`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("policy");
        t.widths(&[("hidden", &self.hidden), ("value_hidden", &self.value_hidden)])?;
        t.at_most(&[("random_shift", self.random_shift as u64, MAX_RANDOM_SHIFT as u64)])?;
        self.encoder.validate()
    }
}

/// `[demos]`: the demonstrations, uploaded with the job: the CLI reads
/// them from `path`; a client that uploads the bytes itself (the Python
/// client's `demos=`) needs no path.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemosConfig {
    /// Path of a demo file (docs/DEMOS.md), relative to the job file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
    /// Use only the first this many episodes (all if absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<usize>,
}

impl DemosConfig {
    /// Checks that `episodes`, if given, is at least 1 (whether the file holds
    /// that many is checked once it is read, by
    /// [`crate::PolicySpec::check_demos`]).
    pub fn validate(&self) -> Result<(), SpecError> {
        if self.episodes == Some(0) {
            return Err(SpecError::new("demos.episodes", "must be at least 1"));
        }
        Ok(())
    }
}
