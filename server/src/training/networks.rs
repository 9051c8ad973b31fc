//! A policy job's policy and value networks, and the published copies of
//! the policy that workers act with.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use irl_core::Space;
use irl_core::nets::{self, EncoderArch, PolicyArch, PolicyNet, ValueNet};
use irl_core::seed::SeedStream;
use irl_jobfile::PolicyConfig;
use irl_proto::v1 as pb;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use tch::{Device, nn};

use super::TrainError;
use crate::checkpoint::State;

pub(crate) struct Networks {
    pub(crate) arch: PolicyArch,
    pub(crate) policy_vs: nn::VarStore,
    pub(crate) policy: PolicyNet,
    pub(crate) value_vs: nn::VarStore,
    pub(crate) value: ValueNet,
    /// The version last published (increasing across restarts, so no worker
    /// mistakes new weights for ones it holds).
    pub(crate) version: u64,
    /// The weights of `version`, while the policy has not changed since.
    published: Option<Arc<pb::PolicyWeights>>,
}

impl Networks {
    /// Fresh networks, initialized from the job's own streams.
    /// `squashed`: a SAC actor, whose Gaussian (for boxes) has a
    /// state-dependent std and is squashed into the bounds.
    pub(crate) fn new(
        config: &PolicyConfig,
        (obs_dim, encoder): (usize, Option<&EncoderArch>),
        action_space: &Space,
        seed: u64,
        (device, squashed): (Device, bool),
    ) -> Self {
        let squashed = squashed && !action_space.is_discrete();
        let arch = PolicyArch {
            obs_dim,
            action_space: action_space.clone(),
            hidden: config.hidden.clone(),
            activation: config.activation,
            state_dependent_std: squashed,
            init_log_std: 0.0,
            normalize_observations: config.normalize_observations,
            squash: squashed,
            encoder: encoder.cloned(),
        };
        let policy_vs = nn::VarStore::new(device);
        let policy = PolicyNet::new(&policy_vs.root(), &arch, &mut Pcg64::seed_from_u64(SeedStream::PolicyInit.of(seed)));
        let value_vs = nn::VarStore::new(device);
        let mut value_init = Pcg64::seed_from_u64(SeedStream::ValueInit.of(seed));
        let value = ValueNet::new(
            &value_vs.root(),
            (obs_dim, encoder),
            &config.value_hidden,
            config.activation,
            config.normalize_observations,
            &mut value_init,
        );
        Self { arch, policy_vs, policy, value_vs, value, version: 0, published: None }
    }

    /// The current policy's weights, as a new version if the policy changed
    /// since they were last published.
    pub(crate) fn publish(&mut self, job_id: &str) -> Result<Arc<pb::PolicyWeights>, TrainError> {
        if let Some(weights) = &self.published {
            return Ok(weights.clone());
        }
        self.version += 1;
        let weights = Arc::new(pb::PolicyWeights {
            job_id: job_id.to_string(),
            version: self.version,
            arch_json: serde_json::to_string(&self.arch).expect("arch serializes"),
            safetensors: self.policy_bytes()?.into(),
        });
        self.published = Some(weights.clone());
        Ok(weights)
    }

    /// The policy changed: the next tasks get a new version.
    pub(crate) fn changed(&mut self) {
        self.published = None;
    }

    /// The policy's weights, as policy.safetensors holds them (no metadata).
    pub(crate) fn policy_bytes(&self) -> Result<Vec<u8>, TrainError> {
        Ok(nets::save_vars(&self.policy_vs, HashMap::new()).map_err(crate::algo::AlgoError::from)?)
    }

    /// Replaces the policy's weights (the kept best policy).
    pub(crate) fn load_policy(&mut self, bytes: &[u8]) -> Result<(), TrainError> {
        nets::load_vars(&mut self.policy_vs, bytes).map_err(crate::algo::AlgoError::from)?;
        self.changed();
        Ok(())
    }

    pub(crate) fn save_state(&self, state: &mut State) {
        state.put_vars("policy.", &self.policy_vs);
        state.put_vars("value.", &self.value_vs);
    }

    pub(crate) fn load_state(&mut self, state: &State) -> Result<(), TrainError> {
        state.load_vars("policy.", &self.policy_vs)?;
        state.load_vars("value.", &self.value_vs)?;
        self.changed();
        Ok(())
    }

    /// policy.safetensors (the architecture and environment in its metadata)
    /// and value.safetensors, in `dir`.
    pub(crate) fn write_artifacts(&self, dir: &Path, env_id: &str) -> Result<(), TrainError> {
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), "irl-policy/1".to_string());
        meta.insert("arch".to_string(), serde_json::to_string(&self.arch).expect("arch serializes"));
        meta.insert("env_id".to_string(), env_id.to_string());
        for (name, vs, meta) in [("policy.safetensors", &self.policy_vs, meta), ("value.safetensors", &self.value_vs, HashMap::new())] {
            let bytes = nets::save_vars(vs, meta).map_err(crate::algo::AlgoError::from)?;
            super::write_file(dir, name, &bytes)?;
        }
        Ok(())
    }
}
