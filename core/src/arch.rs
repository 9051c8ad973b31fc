//! What a network is, without the network: activations and the policy's
//! architecture, as job files name them and as policy weights carry them to
//! workers. No libtorch here (the networks are in `crate::nets`, behind
//! the `torch` feature).

use serde::{Deserialize, Serialize};

use crate::space::Space;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    Tanh,
    Relu,
}

/// Everything needed to build a policy network; travels to workers as JSON
/// beside the weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyArch {
    pub obs_dim: usize,
    pub action_space: Space,
    pub hidden: Vec<usize>,
    pub activation: Activation,
    /// Gaussian policies only: the log-std is a head of the network (true)
    /// or one learned vector shared by all states (false).
    #[serde(default)]
    pub state_dependent_std: bool,
    /// Gaussian policies only: initial log standard deviation.
    #[serde(default)]
    pub init_log_std: f64,
    /// Inputs pass through running mean/variance statistics (stored with the
    /// weights, so workers normalize as the learner does), for observations
    /// far from unit scale (air-purifier's VOC in ppb).
    #[serde(default)]
    pub normalize_observations: bool,
    /// Box actions only: the Gaussian's draw u is squashed into the
    /// action bounds, a = center + half_range * tanh(u) (SAC's policy, whose
    /// entropy bonus would otherwise widen an unbounded Gaussian for ever);
    /// the deterministic action is the squashed mean. Written only when set,
    /// so the arch of an unsquashed policy reads as before.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub squash: bool,
}

/// A policy that cannot act in an environment: what differs.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("the policy takes {policy}-dim observations, the environment gives {env}")]
    Observations { policy: usize, env: usize },
    #[error("the policy acts in {policy}, the environment in {env}")]
    Actions { policy: String, env: String },
}

impl PolicyArch {
    /// Whether this policy can act in an environment with these spaces: the
    /// same observation size, and the same kind and size of action.
    pub fn check_fits(&self, observation_space: &Space, action_space: &Space) -> Result<(), FitError> {
        if self.obs_dim != observation_space.flat_dim() {
            return Err(FitError::Observations { policy: self.obs_dim, env: observation_space.flat_dim() });
        }
        let same_kind = self.action_space.is_discrete() == action_space.is_discrete();
        if !same_kind || self.action_space.encoded_dim() != action_space.encoded_dim() {
            return Err(FitError::Actions { policy: self.action_space.describe(), env: action_space.describe() });
        }
        Ok(())
    }
}

/// Which function of GAIL's discriminator D(s, a) the policy maximizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GailReward {
    /// -log(1 - D(s, a)) = softplus(logit): always positive, for tasks where
    /// surviving longer is better (CartPole).
    NegLogOneMinusD,
    /// log D(s, a) = -softplus(-logit): always negative, for tasks that end
    /// on success (landing), where a positive per-step reward teaches hovering.
    LogD,
    /// log D - log(1 - D) = the logit: either sign, so neither surviving
    /// nor ending pays by itself (AIRL's form, and DAC's reward).
    Logit,
}

/// Everything needed to build a learned reward's networks and compute the
/// reward from them; reward.safetensors carries it as its "arch" metadata
/// (JSON), so the file says how to read it. Inputs are always the raw
/// observation (normalized inside by the stored running statistics) and
/// the action (one-hot for discrete spaces).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RewardArch {
    /// GAIL's discriminator: logit = net([norm(s), a]) (DAC's:
    /// net([norm(s), a, 0]), the last input the absorbing-state flag); the
    /// reward is `reward` of the logit.
    Gail {
        obs_dim: usize,
        action_space: Space,
        hidden: Vec<usize>,
        activation: Activation,
        reward: GailReward,
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        absorbing_flag: bool,
    },
    /// AIRL: the reward g(norm(s)) or g([norm(s), a]), and the potential
    /// h(norm(s)) that absorbed the shaping (not part of the reward).
    Airl {
        obs_dim: usize,
        action_space: Space,
        state_only: bool,
        reward_hidden: Vec<usize>,
        potential_hidden: Vec<usize>,
        activation: Activation,
    },
    /// GCL: the cost c([norm(s), a, 0]) (the last input is the absorbing-
    /// state flag); the reward is -c.
    Gcl { obs_dim: usize, action_space: Space, hidden: Vec<usize>, activation: Activation },
    /// IQ-Learn: twin soft critics Q1, Q2 (ReLU, on the raw observation)
    /// and the policy π; the reward of a transition is
    /// r(s, a, s') = min Q(s, a) - γ V(s') with
    /// V(s) = E_π[min Q(s, a) - α log π(a|s)] ([`crate::nets::IqNets`]).
    IqLearn { obs_dim: usize, action_space: Space, critic_hidden: Vec<usize>, policy: PolicyArch, gamma: f64, temperature: f64 },
}

impl RewardArch {
    pub fn obs_dim(&self) -> usize {
        match self {
            Self::Gail { obs_dim, .. } | Self::Airl { obs_dim, .. } | Self::Gcl { obs_dim, .. } | Self::IqLearn { obs_dim, .. } => *obs_dim,
        }
    }

    pub fn action_space(&self) -> &Space {
        match self {
            Self::Gail { action_space, .. }
            | Self::Airl { action_space, .. }
            | Self::Gcl { action_space, .. }
            | Self::IqLearn { action_space, .. } => action_space,
        }
    }
}
