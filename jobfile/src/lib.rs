//! irl-jobfile: the job file as a type. TOML in, a [`JobSpec`] out whose shape
//! says what the job is: a GAIL job holds GAIL's table and its policy
//! optimizer's, and nothing else. Every field is documented, unknown fields
//! are refused, every error names its field (`ppo.learning_rate`), and each
//! table checks its own fields ([`check`]); rules that span tables (the
//! optimizer's γ in AIRL's shaping, whole episodes for GCL's trajectory
//! weights) live with the job kind they belong to.
//!
//! No libtorch here: the client parses and checks job files with this crate
//! alone, and the server and workers share it.
//!
//! - [`tables`]: `[env]`, `[rollout]`, `[train]`, `[eval]`, `[policy]`, `[demos]`.
//! - [`algo`]: one table per algorithm and policy optimizer.
//! - [`policy`]: the jobs that learn a policy (RL, GAIL, AIRL, GCL, BC).
//! - [`file`]: reading and writing the TOML.
//! - [`client_tables`]: the tables only the CLI reads (`[expert]`, `[pilot]`).

#![warn(missing_docs)]

pub mod algo;
pub mod check;
pub mod client_tables;
mod file;
pub mod policy;
pub mod tables;
pub mod work;

use std::path::Path;

use irl_core::logs::LogSchema;
use serde::{Deserialize, Serialize};

pub use algo::{
    a2c::A2cConfig,
    airl::AirlConfig,
    bc::BcConfig,
    dac::DacConfig,
    dynamics::DynamicsConfig,
    gail::{GailConfig, GailReward},
    gcl::{CostLoss, GclConfig, ImportanceWeights},
    iq_learn::{IqLearnConfig, IqMode},
    maxent::MaxEntConfig,
    ppo::PpoConfig,
    reinforce::ReinforceConfig,
    reward::{AirlReward, RewardFrom, reward_arch},
    sac::{ActorEncoder, ReplayConfig, SacConfig},
    sqil::SqilConfig,
    trpo::TrpoConfig,
};
pub use irl_core::envs::Termination;
pub use policy::{Method, OffPolicy, OffPolicyReward, Online, Optimizer, OptimizerKind, PolicySpec, Reward};
pub use tables::{DemosConfig, EnvSpec, EvalConfig, LearnerConfig, PolicyConfig, RolloutConfig, TrainConfig};

/// An error in a job file, naming the field (`ppo.learning_rate`, `env.id`).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct SpecError {
    /// The field at fault, dotted from the top of the file
    /// (`ppo.learning_rate`, `env.id`); `(file)` when the text is not TOML at
    /// all.
    pub field: String,
    /// What is wrong with its value, often with what would be accepted.
    pub message: String,
}

impl SpecError {
    /// An error of `field` (dotted: `env.id`) saying `message`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self { field: field.into(), message: message.into() }
    }
}

/// The `algo` of a job file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlgoKind {
    /// Reinforcement learning on the environment's own reward (how experts
    /// are trained), with the job's policy optimizer.
    Rl,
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
    /// SQIL: SAC on the demonstrations rewarded 1 and its own steps 0
    /// (off-policy, actor tasks).
    Sqil,
    /// DAC: a discriminator trained off-policy with a gradient penalty,
    /// SAC on its reward (off-policy, actor tasks).
    Dac,
    /// IQ-Learn: a soft Q function whose implied reward explains the
    /// demonstrations, SAC's actor on it (off-policy; online with actor
    /// tasks, or offline on the demonstrations alone).
    IqLearn,
}

impl AlgoKind {
    /// Every algorithm, in the order a bad `algo` error lists them.
    pub const ALL: [AlgoKind; 10] =
        [Self::Rl, Self::Gail, Self::Airl, Self::Gcl, Self::Bc, Self::Maxent, Self::Dynamics, Self::Sqil, Self::Dac, Self::IqLearn];

    /// The `algo` value of a job file that names it (`iq_learn` for
    /// `IqLearn`), the same as its serde name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Rl => "rl",
            Self::Gail => "gail",
            Self::Airl => "airl",
            Self::Gcl => "gcl",
            Self::Bc => "bc",
            Self::Maxent => "maxent",
            Self::Dynamics => "dynamics",
            Self::Sqil => "sqil",
            Self::Dac => "dac",
            Self::IqLearn => "iq_learn",
        }
    }

    /// The algorithm whose [`name`](Self::name) is `name`; None for any other
    /// string.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.name() == name)
    }

    /// Whether the algorithm learns from demonstrations (`[demos]`).
    pub fn needs_demos(self) -> bool {
        matches!(self, Self::Gail | Self::Airl | Self::Gcl | Self::Bc | Self::Sqil | Self::Dac | Self::IqLearn)
    }
}

/// A job: its name and seed, and what it does.
#[derive(Clone, Debug, PartialEq)]
pub struct JobSpec {
    /// Shown in listings; defaults to "<algo>-<env>", the env id after
    /// its last `/` or `:` (without `.safetensors`), or for a dynamics job
    /// the log file's stem.
    pub name: String,
    /// Seeds everything: rollouts, minibatch order, network initialization.
    pub seed: u64,
    /// What the job does, holding exactly the tables its kind reads.
    pub kind: JobKind,
}

/// What a job does, with exactly the tables that kind of job reads.
#[derive(Clone, Debug, PartialEq)]
#[allow(clippy::large_enum_variant)] // one per job: boxing would only add noise
pub enum JobKind {
    /// Learns a policy by acting in an environment (RL, GAIL, AIRL, GCL, BC).
    Policy(PolicySpec),
    /// MaxEnt IRL on a tabular environment whose dynamics are known.
    Maxent(MaxentSpec),
    /// Fits a dynamics model on logged data.
    Dynamics(DynamicsSpec),
}

/// `algo = "maxent"`: `[env]` (GridWorld-v0) and `[maxent]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaxentSpec {
    /// `[env]`: the tabular environment whose dynamics are known; only
    /// GridWorld-v0 passes validation.
    pub env: EnvSpec,
    /// `[maxent]`: the solver's settings; every default when the table is
    /// absent.
    #[serde(default)]
    pub maxent: MaxEntConfig,
}

/// `algo = "dynamics"`: `[logs]` (read and checked by the client, uploaded
/// as episodes) and `[dynamics]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsSpec {
    /// `[logs]`: the log file and which of its columns are episode ids, states
    /// and actions.
    pub logs: LogSchema,
    /// `[dynamics]`: the ensemble and its training; every default when the
    /// table is absent.
    #[serde(default)]
    pub dynamics: DynamicsConfig,
}

impl JobSpec {
    /// Parses and validates a job file. Errors name the field.
    pub fn parse(text: &str) -> Result<Self, SpecError> {
        let mut spec = file::parse(text)?;
        if spec.name.is_empty() {
            spec.name = spec.default_name();
        }
        if let JobKind::Policy(policy) = &mut spec.kind {
            policy.resolve();
        }
        spec.validate()?;
        Ok(spec)
    }

    /// What looks wrong in the job though it runs, each naming its field
    /// (GAIL's reward sign against how the episodes end).
    pub fn warnings(&self) -> Vec<String> {
        self.policy().map(PolicySpec::warnings).unwrap_or_default()
    }

    /// The job file with every default filled in; parses back to `self`.
    pub fn to_toml(&self) -> String {
        file::to_toml(self)
    }

    /// The job's algorithm: the `algo` of its file.
    pub fn algo(&self) -> AlgoKind {
        match &self.kind {
            JobKind::Policy(p) => p.algo(),
            JobKind::Maxent(_) => AlgoKind::Maxent,
            JobKind::Dynamics(_) => AlgoKind::Dynamics,
        }
    }

    /// The policy job, if this is one.
    pub fn policy(&self) -> Option<&PolicySpec> {
        match &self.kind {
            JobKind::Policy(p) => Some(p),
            _ => None,
        }
    }

    /// The policy job, if this is one, to change in place (a study sets each
    /// trial's demo count and expert return on it).
    pub fn policy_mut(&mut self) -> Option<&mut PolicySpec> {
        match &mut self.kind {
            JobKind::Policy(p) => Some(p),
            _ => None,
        }
    }

    /// The environment the job acts in (none for a dynamics fit).
    pub fn env(&self) -> Option<&EnvSpec> {
        match &self.kind {
            JobKind::Policy(p) => Some(&p.env),
            JobKind::Maxent(m) => Some(&m.env),
            JobKind::Dynamics(_) => None,
        }
    }

    /// What listings show as the job's environment: its id, or for a
    /// dynamics fit `logs:<path>`.
    pub fn env_label(&self) -> String {
        match &self.kind {
            JobKind::Dynamics(d) => format!("logs:{}", d.logs.path),
            _ => self.env().map(|e| e.id.clone()).unwrap_or_default(),
        }
    }

    /// The demonstrations the job learns from, if any.
    pub fn demos(&self) -> Option<&DemosConfig> {
        self.policy().and_then(|p| p.demos.as_ref())
    }

    /// The logs a dynamics job fits.
    pub fn logs(&self) -> Option<&LogSchema> {
        match &self.kind {
            JobKind::Dynamics(d) => Some(&d.logs),
            _ => None,
        }
    }

    /// Iterations the job reports progress over (epochs for a dynamics fit).
    pub fn max_iterations(&self) -> u64 {
        match &self.kind {
            JobKind::Policy(p) => p.train().map(|t| t.max_iterations).unwrap_or(0),
            JobKind::Maxent(m) => m.maxent.iterations as u64,
            JobKind::Dynamics(d) => d.dynamics.epochs as u64,
        }
    }

    /// Training env steps the job may take at most.
    pub fn max_env_steps(&self) -> u64 {
        self.policy().and_then(PolicySpec::online).map(|o| o.train.max_env_steps).unwrap_or(0)
    }

    /// Checks every field and every rule between tables. A `learned:`
    /// environment can only be built with its model:
    /// [`PolicySpec::check_model`] does that once the model is at hand.
    pub fn validate(&self) -> Result<(), SpecError> {
        if let Some(c) = self.name.chars().find(|c| c.is_control()) {
            return Err(SpecError::new("name", format!("{:?} is a control character; names are shown in listings, one line each", c)));
        }
        if self.name.chars().count() > 200 {
            return Err(SpecError::new("name", format!("{} characters; at most 200", self.name.chars().count())));
        }
        match &self.kind {
            JobKind::Policy(p) => p.validate(),
            JobKind::Maxent(m) => {
                if m.env.id != "GridWorld-v0" {
                    return Err(SpecError::new("env.id", "maxent needs known tabular dynamics: use GridWorld-v0"));
                }
                m.env.make("env", None)?;
                m.maxent.validate()
            }
            JobKind::Dynamics(d) => {
                d.logs.validate().map_err(|e| match e {
                    irl_core::logs::LogError::Schema { field, message } => SpecError::new(format!("logs.{field}"), message),
                    other => SpecError::new("logs", other.to_string()),
                })?;
                d.dynamics.validate()
            }
        }
    }

    fn default_name(&self) -> String {
        let on = match &self.kind {
            JobKind::Dynamics(d) => Path::new(&d.logs.path).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
            _ => {
                let id = self.env().map(|e| e.id.as_str()).unwrap_or_default();
                id.rsplit(['/', ':']).next().unwrap_or_default().trim_end_matches(".safetensors").to_string()
            }
        };
        format!("{}-{on}", self.algo().name())
    }
}

#[cfg(test)]
mod tests;
