//! The job file: what to learn, from what, and how. TOML, every field
//! documented, unknown fields refused, every error naming its field.

use serde::{Deserialize, Serialize};

use crate::algo::a2c::A2cConfig;
use crate::algo::airl::AirlConfig;
use crate::algo::bc::BcConfig;
use crate::algo::gail::GailConfig;
use crate::algo::gcl::{GclConfig, ImportanceWeights};
use crate::algo::maxent::MaxEntConfig;
use crate::algo::ppo::PpoConfig;
use crate::algo::reinforce::ReinforceConfig;
use crate::algo::trpo::TrpoConfig;
use crate::algo::OptimizerKind;
use irl_core::demos::Demos;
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
}

/// `[env]`: a registered id and its keyword options, e.g.
/// `id = "CartPole-v1"` and `max_episode_steps = 200`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    pub id: String,
    #[serde(flatten)]
    pub options: serde_json::Map<String, serde_json::Value>,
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
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self { max_iterations: 200, max_env_steps: 1_000_000, stop_at_normalized_return: None, stop_at_return: None, keep_best: false }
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
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self { episodes: 20, every: 1, final_episodes: 20, deterministic: true, random_episodes: 100, expert_return: None }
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
            spec.name = format!("{}-{}", spec.algo.name(), spec.env.id);
        }
        spec.validate()?;
        Ok(spec)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("job specs serialize")
    }

    pub fn validate(&self) -> Result<(), SpecError> {
        let env = irl_core::envs::make(&self.env.id, &self.env.options).map_err(|e| match e {
            irl_core::EnvError::BadOption { option, message, .. } => SpecError::new(format!("env.{option}"), message),
            other => SpecError::new("env.id", other.to_string()),
        })?;
        drop(env);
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
        if self.train.max_iterations == 0 {
            return Err(SpecError::new("train.max_iterations", "must be at least 1"));
        }
        for (field, value) in [("stop_at_normalized_return", self.train.stop_at_normalized_return), ("stop_at_return", self.train.stop_at_return)] {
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
            return Err(SpecError::new("demos", format!("algorithm '{}' learns from demonstrations: add a [demos] table with a path", self.algo.name())));
        }
        Ok(())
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

    /// Checks that demonstrations fit this job's environment.
    pub fn check_demos(&self, demos: &Demos) -> Result<(), SpecError> {
        let env = irl_core::envs::make(&self.env.id, &self.env.options).map_err(|e| SpecError::new("env.id", e.to_string()))?;
        let obs_dim = env.observation_space().flat_dim();
        if demos.obs_dim() != obs_dim {
            return Err(SpecError::new(
                "demos",
                format!("observation size {} does not match {}'s {}", demos.obs_dim(), self.env.id, obs_dim),
            ));
        }
        if demos.action_space.encoded_dim() != env.action_space().encoded_dim() || demos.action_space.is_discrete() != env.action_space().is_discrete() {
            return Err(SpecError::new(
                "demos",
                format!("action space {} does not match {}'s {}", demos.action_space.describe(), self.env.id, env.action_space().describe()),
            ));
        }
        Ok(())
    }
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
        let no_demos = GOOD.replace("algo = \"gail\"", "algo = \"ppo\"").replace("[demos]\npath = \"demos.safetensors\"", "[bc]\nwarm_start = true");
        assert_eq!(err(&no_demos).field, "bc.warm_start");
        assert_eq!(err(&GOOD.replace("algo = \"gail\"", "algo = \"airl\"").replace("[demos]\npath = \"demos.safetensors\"", "")).field, "demos");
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
}
