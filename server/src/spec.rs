//! The job file: what to learn, from what, and how. TOML, every field
//! documented, unknown fields refused, every error naming its field.

use std::path::Path;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::algo::OptimizerKind;
use crate::algo::a2c::A2cConfig;
use crate::algo::airl::AirlConfig;
use crate::algo::bc::BcConfig;
use crate::algo::dynamics::DynamicsConfig;
use crate::algo::gail::GailConfig;
use crate::algo::gcl::{GclConfig, ImportanceWeights};
use crate::algo::maxent::MaxEntConfig;
use crate::algo::ppo::PpoConfig;
use crate::algo::reinforce::ReinforceConfig;
use crate::algo::trpo::TrpoConfig;
use irl_core::Env;
use irl_core::demos::Demos;
use irl_core::dynamics::DynamicsModel;
use irl_core::logs::LogSchema;
use irl_core::nets::Activation;

/// An error in a job file, naming the field (`ppo.learning_rate`, `env.id`).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct SpecError {
    pub field: String,
    pub message: String,
}

impl SpecError {
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self { field: field.into(), message: message.into() }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlgoKind {
    /// Plain RL on the environment's reward (the expert trainer).
    Ppo,
    /// GAIL: a discriminator's reward for the policy optimizer.
    Gail,
    /// AIRL: a shaped discriminator whose g(s) is the recovered reward.
    Airl,
    /// Guided cost learning: a cost by importance-sampled max-likelihood.
    Gcl,
    /// Behavioural cloning alone: no rollouts but the evaluations.
    Bc,
    /// MaxEnt IRL with known dynamics (GridWorld-v0), on the server alone.
    Maxent,
    /// A dynamics ensemble fitted on logged data (`[logs]`), on the server
    /// alone: the model `learned:<model>` environments step.
    Dynamics,
}

impl AlgoKind {
    pub fn name(self) -> &'static str {
        match self {
            AlgoKind::Ppo => "ppo",
            AlgoKind::Gail => "gail",
            AlgoKind::Airl => "airl",
            AlgoKind::Gcl => "gcl",
            AlgoKind::Bc => "bc",
            AlgoKind::Maxent => "maxent",
            AlgoKind::Dynamics => "dynamics",
        }
    }

    pub fn needs_demos(self) -> bool {
        matches!(self, AlgoKind::Gail | AlgoKind::Airl | AlgoKind::Gcl | AlgoKind::Bc)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobSpec {
    /// Shown in listings; defaults to "<algo>-<env id>".
    #[serde(default)]
    pub name: String,
    pub algo: AlgoKind,
    /// Seeds everything: rollouts, minibatch order, network initialization.
    #[serde(default)]
    pub seed: u64,
    /// Every job but dynamics fitting acts in an environment.
    #[serde(default, skip_serializing_if = "EnvSpec::is_unset")]
    pub env: EnvSpec,
    #[serde(default)]
    pub rollout: RolloutConfig,
    #[serde(default)]
    pub train: TrainConfig,
    #[serde(default)]
    pub eval: EvalConfig,
    #[serde(default)]
    pub policy: PolicyConfig,
    /// The RL step: "ppo" (default), "trpo", "a2c" or "reinforce"; each reads
    /// its own table of hyperparameters.
    #[serde(default)]
    pub optimizer: OptimizerKind,
    #[serde(default)]
    pub ppo: PpoConfig,
    #[serde(default)]
    pub trpo: TrpoConfig,
    #[serde(default)]
    pub a2c: A2cConfig,
    #[serde(default)]
    pub reinforce: ReinforceConfig,
    #[serde(default)]
    pub gail: GailConfig,
    #[serde(default)]
    pub airl: AirlConfig,
    #[serde(default)]
    pub gcl: GclConfig,
    #[serde(default)]
    pub maxent: MaxEntConfig,
    #[serde(default)]
    pub bc: BcConfig,
    /// Where the demonstrations come from (algorithms that learn from them).
    #[serde(default)]
    pub demos: Option<DemosConfig>,
    /// The logged data a dynamics job fits (read by the client, uploaded
    /// as episodes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub logs: Option<LogSchema>,
    #[serde(default)]
    pub dynamics: DynamicsConfig,
}

/// `[env]`: a registered id and its keyword options, e.g.
/// `id = "CartPole-v1"` and `max_episode_steps = 200`; or
/// `id = "learned:<path>"`, an environment stepped by the dynamics model a
/// dynamics job exported (the path relative to the job file; the client
/// uploads the model with the job).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    pub id: String,
    #[serde(flatten)]
    pub options: serde_json::Map<String, serde_json::Value>,
}

impl EnvSpec {
    fn is_unset(&self) -> bool {
        self.id.is_empty() && self.options.is_empty()
    }

    pub fn is_learned(&self) -> bool {
        self.id.starts_with(irl_core::envs::learned::PREFIX)
    }

    /// The model file a `learned:<path>` id names.
    pub fn model_path(&self) -> Option<&str> {
        self.id.strip_prefix(irl_core::envs::learned::PREFIX)
    }

    /// Builds the environment; errors name `<table>.<option>` or `<table>.id`.
    pub fn make(&self, table: &str, model: Option<&Arc<DynamicsModel>>) -> Result<Box<dyn Env>, SpecError> {
        irl_core::envs::make_with_model(&self.id, &self.options, model).map_err(|e| match e {
            irl_core::EnvError::BadOption { option, message, .. } => SpecError::new(format!("{table}.{option}"), message),
            other => SpecError::new(format!("{table}.id"), other.to_string()),
        })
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
}

impl Default for RolloutConfig {
    fn default() -> Self {
        Self { num_envs: 8, steps_per_env: 256, envs_per_task: 4, episodes_per_env: None }
    }
}

/// `[train]`: when to stop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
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
    /// seeds no evaluation has seen. Adversarial training swings: on
    /// Pendulum AIRL touched 90% on its evaluations in 8 of 12 jobs and
    /// ended there in 2.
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

/// `[policy]`: the policy and value networks.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    pub hidden: Vec<usize>,
    pub activation: Activation,
    pub value_hidden: Vec<usize>,
    /// Running mean/variance normalization of the policy's and value
    /// network's inputs (as SB3's VecNormalize does for observations).
    pub normalize_observations: bool,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self { hidden: vec![64, 64], activation: Activation::Tanh, value_hidden: vec![64, 64], normalize_observations: false }
    }
}

/// `[demos]`: the demonstration file, read by the client and uploaded with
/// the job.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemosConfig {
    /// Path of a demo file (docs/DEMOS.md), relative to the job file.
    pub path: String,
    /// Use only the first this many episodes (all if absent).
    #[serde(default)]
    pub episodes: Option<usize>,
}

impl JobSpec {
    /// Parses and validates a job file. Errors name the field.
    pub fn parse(text: &str) -> Result<Self, SpecError> {
        let deserializer = toml::Deserializer::parse(text).map_err(|e| SpecError::new("(file)", e.to_string().trim().to_string()))?;
        let mut spec: JobSpec = serde_path_to_error::deserialize(deserializer).map_err(|e| {
            let path = e.path().to_string();
            let field = if path == "." { "(file)".to_string() } else { path };
            SpecError::new(field, e.into_inner().message().trim().to_string())
        })?;
        if spec.name.is_empty() {
            let on = match &spec.logs {
                Some(logs) if spec.algo == AlgoKind::Dynamics => {
                    Path::new(&logs.path).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
                }
                _ => spec.env.id.rsplit(['/', ':']).next().unwrap_or_default().trim_end_matches(".safetensors").to_string(),
            };
            spec.name = format!("{}-{on}", spec.algo.name());
        }
        spec.validate()?;
        Ok(spec)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("job specs serialize")
    }

    /// Checks every field. A `learned:` environment can only be built with
    /// its model: `check_model` does that once the model is at hand.
    pub fn validate(&self) -> Result<(), SpecError> {
        if self.algo == AlgoKind::Dynamics {
            return self.validate_dynamics();
        }
        if self.env.id.is_empty() {
            return Err(SpecError::new(
                "env.id",
                "missing: every job but a dynamics fit acts in an environment ([env] id = \"CartPole-v1\")",
            ));
        }
        if self.logs.is_some() {
            return Err(SpecError::new("logs", format!("only dynamics jobs read logs; '{}' learns from [demos]", self.algo.name())));
        }
        let train_env = if self.env.is_learned() { None } else { Some(self.env.make("env", None)?) };
        if let Some(eval_env) = &self.eval.env {
            if eval_env.is_learned() {
                return Err(SpecError::new("eval.env.id", "evaluate on a real environment, not a learned one"));
            }
            let eval = eval_env.make("eval.env", None)?;
            if let Some(train) = &train_env {
                check_fits(train.as_ref(), eval.as_ref(), "eval.env")?;
            }
        }
        let r = &self.rollout;
        for (field, v) in [("num_envs", r.num_envs), ("steps_per_env", r.steps_per_env), ("envs_per_task", r.envs_per_task)] {
            if v == 0 {
                return Err(SpecError::new(format!("rollout.{field}"), "must be at least 1"));
            }
        }
        if r.episodes_per_env == Some(0) {
            return Err(SpecError::new("rollout.episodes_per_env", "must be at least 1"));
        }
        if r.num_envs % r.envs_per_task != 0 {
            return Err(SpecError::new("rollout.envs_per_task", format!("must divide rollout.num_envs ({})", r.num_envs)));
        }
        self.check_sizes()?;
        if self.train.max_iterations == 0 {
            return Err(SpecError::new("train.max_iterations", "must be at least 1"));
        }
        if self.train.checkpoints_kept == 0 {
            return Err(SpecError::new("train.checkpoints_kept", "must be at least 1 (the checkpoint a restarted server resumes from)"));
        }
        for (field, value) in
            [("stop_at_normalized_return", self.train.stop_at_normalized_return), ("stop_at_return", self.train.stop_at_return)]
        {
            if let Some(t) = value {
                if !t.is_finite() {
                    return Err(SpecError::new(format!("train.{field}"), format!("must be a finite number, got {t}")));
                }
            }
        }
        if self.eval.episodes == 0 || self.eval.final_episodes == 0 {
            return Err(SpecError::new("eval.episodes", "evaluations need at least 1 episode"));
        }
        if let Some(e) = self.eval.expert_return {
            if !e.is_finite() {
                return Err(SpecError::new("eval.expert_return", format!("must be a finite number, got {e}")));
            }
        }
        if self.policy.hidden.iter().chain(&self.policy.value_hidden).any(|h| *h == 0) {
            return Err(SpecError::new("policy.hidden", "layer widths must be at least 1"));
        }
        self.ppo.validate().map_err(|(f, m)| SpecError::new(f, m))?;
        self.trpo.validate().map_err(|(f, m)| SpecError::new(f, m))?;
        self.a2c.validate().map_err(|(f, m)| SpecError::new(f, m))?;
        self.reinforce.validate().map_err(|(f, m)| SpecError::new(f, m))?;
        self.gail.validate().map_err(|(f, m)| SpecError::new(f, m))?;
        self.airl.validate().map_err(|(f, m)| SpecError::new(f, m))?;
        self.gcl.validate().map_err(|(f, m)| SpecError::new(f, m))?;
        self.maxent.validate().map_err(|(f, m)| SpecError::new(f, m))?;
        if self.algo == AlgoKind::Maxent && self.env.id != "GridWorld-v0" {
            return Err(SpecError::new("env.id", "maxent needs known tabular dynamics: use GridWorld-v0"));
        }
        if self.algo == AlgoKind::Gcl && self.gcl.importance == ImportanceWeights::Trajectory && self.rollout.episodes_per_env.is_none() {
            return Err(SpecError::new("gcl.importance", "trajectory weights need whole episodes: set rollout.episodes_per_env"));
        }
        self.bc.validate().map_err(|(f, m)| SpecError::new(f, m))?;
        if self.bc.warm_start && self.demos.is_none() {
            return Err(SpecError::new("bc.warm_start", "cloning needs demonstrations: add a [demos] table with a path"));
        }
        if self.algo.needs_demos() && self.demos.is_none() {
            return Err(SpecError::new(
                "demos",
                format!("algorithm '{}' learns from demonstrations: add a [demos] table with a path", self.algo.name()),
            ));
        }
        Ok(())
    }

    /// Sizes that would exhaust the server's memory rather than train (a
    /// 10^8-wide layer, 10^9 evaluation episodes) are refused up front.
    fn check_sizes(&self) -> Result<(), SpecError> {
        let r = &self.rollout;
        let caps: [(&str, u64, u64); 14] = [
            ("rollout.num_envs", r.num_envs as u64, 4096),
            ("rollout.steps_per_env", r.steps_per_env as u64, 1_000_000),
            ("rollout.episodes_per_env", r.episodes_per_env.unwrap_or(1) as u64, 10_000),
            ("eval.episodes", self.eval.episodes as u64, 100_000),
            ("eval.final_episodes", self.eval.final_episodes as u64, 100_000),
            ("eval.random_episodes", self.eval.random_episodes as u64, 100_000),
            ("ppo.minibatch_size", self.ppo.minibatch_size as u64, 1_000_000),
            ("ppo.epochs", self.ppo.epochs as u64, 10_000),
            ("gail.batch_size", self.gail.batch_size as u64, 1_000_000),
            ("airl.batch_size", self.airl.batch_size as u64, 1_000_000),
            ("gcl.batch_size", self.gcl.batch_size as u64, 1_000_000),
            ("bc.minibatch_size", self.bc.minibatch_size as u64, 1_000_000),
            ("trpo.value_minibatch_size", self.trpo.value_minibatch_size as u64, 1_000_000),
            ("reinforce.value_minibatch_size", self.reinforce.value_minibatch_size as u64, 1_000_000),
        ];
        for (field, value, max) in caps {
            if value > max {
                return Err(SpecError::new(field, format!("{value} is beyond what one server can hold; at most {max}")));
            }
        }
        let per_iteration = r.num_envs as u64 * r.steps_per_env as u64;
        if per_iteration > 10_000_000 {
            return Err(SpecError::new(
                "rollout.steps_per_env",
                format!("num_envs x steps_per_env = {per_iteration} steps per iteration; at most 10,000,000 fit in one update"),
            ));
        }
        check_widths(&[
            ("policy.hidden", &self.policy.hidden),
            ("policy.value_hidden", &self.policy.value_hidden),
            ("gail.hidden", &self.gail.hidden),
            ("airl.reward_hidden", &self.airl.reward_hidden),
            ("airl.potential_hidden", &self.airl.potential_hidden),
            ("gcl.hidden", &self.gcl.hidden),
        ])
    }

    fn validate_dynamics(&self) -> Result<(), SpecError> {
        check_widths(&[("dynamics.hidden", &self.dynamics.hidden)])?;
        if self.dynamics.ensemble > 64 {
            return Err(SpecError::new("dynamics.ensemble", format!("{} members; at most 64", self.dynamics.ensemble)));
        }
        if !self.env.is_unset() {
            return Err(SpecError::new("env", "a dynamics job fits logs, not an environment: remove [env]"));
        }
        let logs = self
            .logs
            .as_ref()
            .ok_or_else(|| SpecError::new("logs", "a dynamics job needs a [logs] table: path, states, actions (docs/LOGS.md)"))?;
        logs.validate().map_err(|e| match e {
            irl_core::logs::LogError::Schema { field, message } => SpecError::new(format!("logs.{field}"), message),
            other => SpecError::new("logs", other.to_string()),
        })?;
        if self.demos.is_some() {
            return Err(SpecError::new("demos", "a dynamics job fits [logs]; demonstrations go to the IRL job that uses the model"));
        }
        self.dynamics.validate().map_err(|(f, m)| SpecError::new(f, m))
    }

    /// Builds the training environment with the uploaded model (for
    /// `learned:` ids), checking it against the evaluation environment.
    pub fn check_model(&self, model: Option<&Arc<DynamicsModel>>) -> Result<Box<dyn Env>, SpecError> {
        if self.env.is_learned() && model.is_none() {
            return Err(SpecError::new("env.id", format!("'{}': the model file was not uploaded with the job", self.env.id)));
        }
        let env = self.env.make("env", model)?;
        if let Some(eval_env) = &self.eval.env {
            check_fits(env.as_ref(), eval_env.make("eval.env", None)?.as_ref(), "eval.env")?;
        }
        Ok(env)
    }

    /// γ of the job's policy optimizer.
    pub fn discount(&self) -> f64 {
        match self.optimizer {
            OptimizerKind::Ppo => self.ppo.gamma,
            OptimizerKind::Trpo => self.trpo.gamma,
            OptimizerKind::A2c => self.a2c.gamma,
            OptimizerKind::Reinforce => self.reinforce.gamma,
        }
    }

    /// Checks that demonstrations fit this job's environment (as
    /// [`JobSpec::check_model`] built it).
    pub fn check_demos(&self, demos: &Demos, env: &dyn Env) -> Result<(), SpecError> {
        let obs_dim = env.observation_space().flat_dim();
        if demos.obs_dim() != obs_dim {
            return Err(SpecError::new(
                "demos",
                format!("observation size {} does not match {}'s {}", demos.obs_dim(), self.env.id, obs_dim),
            ));
        }
        if demos.action_space.encoded_dim() != env.action_space().encoded_dim()
            || demos.action_space.is_discrete() != env.action_space().is_discrete()
        {
            return Err(SpecError::new(
                "demos",
                format!(
                    "action space {} does not match {}'s {}",
                    demos.action_space.describe(),
                    self.env.id,
                    env.action_space().describe()
                ),
            ));
        }
        Ok(())
    }
}

/// The policy trained in `train` must act in `eval`: the same observation
/// size and the same kind and size of action.
fn check_fits(train: &dyn Env, eval: &dyn Env, table: &str) -> Result<(), SpecError> {
    let (a, b) = (train.observation_space(), eval.observation_space());
    if a.flat_dim() != b.flat_dim() {
        return Err(SpecError::new(
            table,
            format!("observes {} numbers where the training environment observes {}", b.flat_dim(), a.flat_dim()),
        ));
    }
    let (a, b) = (train.action_space(), eval.action_space());
    if a.is_discrete() != b.is_discrete() || a.encoded_dim() != b.encoded_dim() {
        return Err(SpecError::new(table, format!("acts in {} where the training environment acts in {}", b.describe(), a.describe())));
    }
    Ok(())
}

/// Network layer lists: at most 16 layers of at most 4096 units.
fn check_widths(lists: &[(&str, &Vec<usize>)]) -> Result<(), SpecError> {
    for (field, widths) in lists {
        if widths.len() > 16 {
            return Err(SpecError::new(*field, format!("{} layers; at most 16", widths.len())));
        }
        if let Some(w) = widths.iter().find(|w| **w > 4096) {
            return Err(SpecError::new(*field, format!("a layer of {w} units; at most 4096")));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
algo = "gail"
seed = 3
[env]
id = "CartPole-v1"
[ppo]
learning_rate = 0.001
[demos]
path = "demos.safetensors"
"#;

    #[test]
    fn parses_a_good_file_with_defaults() {
        let spec = JobSpec::parse(GOOD).unwrap();
        assert_eq!(spec.name, "gail-CartPole-v1");
        assert_eq!(spec.ppo.learning_rate, 0.001);
        assert_eq!(spec.ppo.epochs, PpoConfig::default().epochs);
        let again = JobSpec::parse(&spec.to_toml()).unwrap();
        assert_eq!(again, spec);
    }

    #[test]
    fn errors_name_the_field() {
        let err = |text: &str| JobSpec::parse(text).unwrap_err();
        assert_eq!(err(&GOOD.replace("CartPole-v1", "CartPole-v7")).field, "env.id");
        assert_eq!(err(&GOOD.replace("learning_rate = 0.001", "learning_rate = -0.001")).field, "ppo.learning_rate");
        // The algorithm suite's own tables, and the optimizer choice.
        assert_eq!(err(&GOOD.replace("seed = 3", "seed = 3\noptimizer = \"sgd\"")).field, "optimizer");
        assert_eq!(err(&format!("{GOOD}[trpo]\nmax_kl = -0.01\n")).field, "trpo.max_kl");
        assert_eq!(err(&format!("{GOOD}[airl]\ngamma = 1.5\n")).field, "airl.gamma");
        assert_eq!(err(&format!("{GOOD}[reinforce]\nvalue_minibatch_size = 0\n")).field, "reinforce.value_minibatch_size");
        let no_demos =
            GOOD.replace("algo = \"gail\"", "algo = \"ppo\"").replace("[demos]\npath = \"demos.safetensors\"", "[bc]\nwarm_start = true");
        assert_eq!(err(&no_demos).field, "bc.warm_start");
        assert_eq!(
            err(&GOOD.replace("algo = \"gail\"", "algo = \"airl\"").replace("[demos]\npath = \"demos.safetensors\"", "")).field,
            "demos"
        );
        let e = err(&GOOD.replace("learning_rate = 0.001", "learnin_rate = 0.001"));
        assert_eq!(e.field, "ppo.learnin_rate");
        assert!(e.message.contains("learnin_rate"), "{e}");
        let e = err(&GOOD.replace("algo = \"gail\"", ""));
        assert!(e.message.contains("algo"), "{e}");
        let e = err(&GOOD.replace("seed = 3", "seed = \"x\""));
        assert_eq!(e.field, "seed");
        let e = err(&GOOD.replace("[demos]\npath = \"demos.safetensors\"", ""));
        assert_eq!(e.field, "demos");
        let e = err(&GOOD.replace("[env]\nid = \"CartPole-v1\"", "[env]\nid = \"CartPole-v1\"\ngravity = 1.0"));
        assert_eq!(e.field, "env.gravity");
    }

    const DYNAMICS: &str = r#"
algo = "dynamics"
[logs]
path = "logs.parquet"
states = ["voc", "fan"]
actions = ["cmd"]
discrete_actions = 5
"#;

    #[test]
    fn dynamics_jobs_fit_logs_and_learned_envs_evaluate_on_real_ones() {
        let spec = JobSpec::parse(DYNAMICS).unwrap();
        assert_eq!(spec.name, "dynamics-logs");
        assert!(spec.env.is_unset());
        assert_eq!(JobSpec::parse(&spec.to_toml()).unwrap(), spec);
        let err = |text: &str| JobSpec::parse(text).unwrap_err();
        assert_eq!(err(&DYNAMICS.replace("discrete_actions = 5", "discrete_actions = 1")).field, "logs.discrete_actions");
        assert_eq!(err(&DYNAMICS.replace("logs.parquet", "logs.xlsx")).field, "logs.path");
        assert_eq!(err(&format!("{DYNAMICS}[dynamics]\nensemble = 0\n")).field, "dynamics.ensemble");
        assert_eq!(err(&format!("{DYNAMICS}[env]\nid = \"CartPole-v1\"\n")).field, "env");
        assert_eq!(err(&DYNAMICS.replace("[logs]", "[logz]")).field, "logz");
        assert_eq!(err(&format!("{GOOD}[logs]\npath = \"a.csv\"\nstates = [\"s\"]\nactions = [\"a\"]\n")).field, "logs");

        // A learned environment parses without its model; building it needs one.
        let learned = GOOD.replace("id = \"CartPole-v1\"", "id = \"learned:runs/d/dynamics.safetensors\"");
        let spec = JobSpec::parse(&learned).unwrap();
        assert_eq!(spec.name, "gail-dynamics");
        assert_eq!(spec.env.model_path(), Some("runs/d/dynamics.safetensors"));
        assert_eq!(spec.check_model(None).err().map(|e| e.field).as_deref(), Some("env.id"));
        // The evaluation environment must be real and fit the training one.
        assert_eq!(err(&format!("{GOOD}[eval.env]\nid = \"learned:x\"\n")).field, "eval.env.id");
        assert_eq!(err(&format!("{GOOD}[eval.env]\nid = \"Pendulum-v1\"\n")).field, "eval.env");
        assert_eq!(err(&format!("{GOOD}[eval.env]\nid = \"CartPole-v1\"\nwind = 1\n")).field, "eval.env.wind");
        JobSpec::parse(&format!("{GOOD}[eval.env]\nid = \"CartPole-v1\"\nmax_episode_steps = 100\n")).unwrap();
    }
}
