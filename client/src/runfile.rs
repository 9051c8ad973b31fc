//! The file `irl run` and `irl submit` take: a job file (see
//! irl_jobfile::JobSpec), optionally with an `[expert]` table that tells
//! the client how to make the demonstrations when the demo file does not
//! exist yet: train a PPO expert on the true reward, then record episodes.
//! Or, for uav-landing, a `[pilot]` table: fly the scripted pilot. Neither
//! table ever reaches the server.

use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow, bail};
use irl_jobfile::{EnvSpec, JobKind, JobSpec, Method, Online, Optimizer, PolicySpec, PpoConfig, Reward, RolloutConfig, TrainConfig};
use serde::{Deserialize, Serialize};

/// `[expert]`: how to make demonstrations when `demos.path` is missing.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct ExpertConfig {
    /// Episodes to record.
    pub episodes: usize,
    /// Recorded episodes below this true return are dropped (and more are
    /// recorded in their place).
    #[serde(default)]
    pub min_return: Option<f64>,
    /// Record by sampling from the expert (false) or by its most likely action.
    #[serde(default)]
    pub deterministic: bool,
    /// PPO settings of the expert's training job.
    #[serde(default)]
    pub ppo: PpoConfig,
    #[serde(default)]
    pub train: TrainConfig,
    #[serde(default)]
    pub rollout: RolloutConfig,
}

/// `[pilot]`: make uav-landing demonstrations with the scripted pilot.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PilotConfig {
    pub episodes: usize,
    /// Episode k is seeded with seed + k.
    #[serde(default)]
    pub seed: u64,
}

pub(crate) struct RunFile {
    /// The job spec exactly as the server will see it.
    pub spec_toml: String,
    pub spec: JobSpec,
    pub expert: Option<ExpertConfig>,
    pub pilot: Option<PilotConfig>,
    /// `demos.path`, resolved against the job file's directory.
    pub demos_path: Option<PathBuf>,
    /// `logs.path` (dynamics jobs), resolved likewise.
    pub logs_path: Option<PathBuf>,
    /// The model file of a `learned:<path>` environment, resolved likewise.
    pub model_path: Option<PathBuf>,
    /// `[reward] path` (an `rl` job's reward file), resolved likewise.
    pub reward_path: Option<PathBuf>,
}

/// What `irl submit` uploads with a job file; each empty for none.
#[derive(Clone, Debug, Default)]
pub(crate) struct JobUploads {
    pub demos: Vec<u8>,
    pub env_model: Vec<u8>,
    pub reward: Vec<u8>,
}

impl JobUploads {
    /// The uploads in the order UploadJob sends them.
    pub(crate) fn parts(&self) -> [&[u8]; 3] {
        [&self.demos, &self.env_model, &self.reward]
    }
}

impl RunFile {
    /// Reads a job file; `seed` overrides its `seed` field.
    pub(crate) fn load(path: &Path, seed: Option<u64>) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| anyhow!("{}: {}", path.display(), e.to_string().trim()))?;
        let expert = match table.remove("expert") {
            None => None,
            Some(value) => {
                let cfg: ExpertConfig = serde_path_to_error_free(value).map_err(|e| anyhow!("{}: expert.{e}", path.display()))?;
                Some(cfg)
            }
        };
        let pilot = match table.remove("pilot") {
            None => None,
            Some(value) => Some(serde_path_to_error_free::<PilotConfig>(value).map_err(|e| anyhow!("{}: pilot.{e}", path.display()))?),
        };
        if let Some(seed) = seed {
            let seed = i64::try_from(seed).map_err(|_| anyhow!("--seed: at most {}", i64::MAX))?;
            table.insert("seed".into(), toml::Value::Integer(seed));
        }
        let spec_toml = toml::to_string(&table).expect("a parsed table serializes");
        let spec = JobSpec::parse(&spec_toml).map_err(|e| anyhow!("{}: {e}", path.display()))?;
        // irl check, submit and run all read the file here.
        for warning in spec.warnings() {
            eprintln!("warning: {}: {warning}", path.display());
        }
        let base = path.parent().unwrap_or(Path::new("."));
        let demos_path = match spec.demos() {
            Some(d) => Some(base.join(d.path.as_deref().ok_or_else(|| {
                anyhow!("{}: demos.path: missing: irl uploads the demonstrations from this file (relative to the job file)", path.display())
            })?)),
            None => None,
        };
        let logs_path = spec.logs().map(|l| base.join(&l.path));
        let model_path = spec.env().and_then(EnvSpec::model_path).map(|p| base.join(p));
        let reward_path = spec.policy().and_then(|p| p.transferred_reward()).and_then(|r| r.path.as_ref()).map(|p| base.join(p));
        Ok(Self { spec_toml, spec, expert, pilot, demos_path, logs_path, model_path, reward_path })
    }

    /// What `irl submit` uploads with the job: the demo file (for a dynamics
    /// job, the logs read by the schema, every cell checked), the model of a
    /// learned environment and the reward file of `[reward] path`.
    pub(crate) fn uploads(&self) -> anyhow::Result<JobUploads> {
        let demos = match (&self.logs_path, &self.demos_path) {
            (Some(path), _) => {
                let schema = self.spec.logs().expect("logs_path implies [logs]");
                let logs = schema.read(path)?;
                logs.to_demos().to_bytes()?
            }
            (None, Some(path)) => std::fs::read(path).with_context(|| format!("demos.path: cannot read {}", path.display()))?,
            (None, None) => Vec::new(),
        };
        let model = match &self.model_path {
            Some(path) => std::fs::read(path)
                .with_context(|| format!("env.id: cannot read the model {} (a dynamics job's dynamics.safetensors)", path.display()))?,
            None => Vec::new(),
        };
        let reward = match &self.reward_path {
            Some(path) => std::fs::read(path).with_context(|| {
                format!("reward.path: cannot read {} (a reward.safetensors, from irl export of a job that learned one)", path.display())
            })?,
            None => Vec::new(),
        };
        Ok(JobUploads { demos, env_model: model, reward })
    }

    /// The learned environment's model, parsed.
    pub(crate) fn load_model(&self) -> anyhow::Result<Option<std::sync::Arc<irl_core::dynamics::DynamicsModel>>> {
        let Some(path) = &self.model_path else { return Ok(None) };
        let model = irl_core::dynamics::DynamicsModel::load(path).map_err(|e| anyhow!("env.id: {e}"))?;
        Ok(Some(std::sync::Arc::new(model)))
    }

    /// The policy job this file describes, for the commands that need one.
    pub(crate) fn policy(&self) -> anyhow::Result<&PolicySpec> {
        self.spec.policy().ok_or_else(|| anyhow!("a {} job learns no policy", self.spec.algo().name()))
    }

    /// The environment demonstrations are made in: the training one, or for
    /// a learned environment the real one it stands in for (`[eval.env]`).
    pub(crate) fn demo_env(&self) -> anyhow::Result<&EnvSpec> {
        let policy = self.policy()?;
        match (&policy.eval.env, policy.env.is_learned()) {
            (_, false) => Ok(&policy.env),
            (Some(real), true) => Ok(real),
            (None, true) => {
                bail!("[expert] and [pilot] make demonstrations in a real environment: give a learned environment's job an [eval.env]")
            }
        }
    }

    /// The RL job (PPO on the true reward) that trains the expert for `[expert]`.
    pub(crate) fn expert_spec(&self) -> Option<JobSpec> {
        let cfg = self.expert.as_ref()?;
        let policy = self.policy().ok()?;
        let env = self.demo_env().ok()?.clone();
        let online = Online { train: cfg.train.clone(), optimizer: Optimizer::Ppo(cfg.ppo.clone()), reward: Reward::Env, warm_start: None };
        let mut eval = policy.eval.clone();
        eval.env = None;
        let expert = PolicySpec {
            env,
            rollout: cfg.rollout.clone(),
            eval,
            policy: policy.policy.clone(),
            learner: policy.learner.clone(),
            demos: None,
            method: Method::Online(online),
        };
        Some(JobSpec { name: format!("expert-{}", expert.env.id), seed: self.spec.seed, kind: JobKind::Policy(expert) })
    }
}

/// A table of the job file that does not read: the field inside it (None:
/// the table itself) and what is wrong.
#[derive(Debug, thiserror::Error)]
#[error("{}{message}", .field.as_deref().map(|f| format!("{f}: ")).unwrap_or_default())]
pub(crate) struct TableError {
    pub field: Option<String>,
    pub message: String,
}

/// Deserializes a TOML value, naming the field path of the first error.
fn serde_path_to_error_free<T: serde::de::DeserializeOwned>(value: toml::Value) -> Result<T, TableError> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        // The message alone: its own "in `key`" trailer would repeat the field.
        let message = e.into_inner().message().trim().to_string();
        TableError { field: (path != ".").then_some(path), message }
    })
}
