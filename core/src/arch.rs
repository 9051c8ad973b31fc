//! What a network is, without the network: activations and the policy's
//! architecture, as job files name them and as policy weights carry them to
//! workers. No libtorch here (the networks are in `crate::nets`, behind
//! the `torch` feature).

use serde::{Deserialize, Serialize};

use crate::space::Space;

/// The nonlinearity after each hidden layer of a network (never after its
/// output layer), policies', rewards' and dynamics models' alike; job files
/// and JSON name it `"tanh"` or `"relu"`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// tanh(x), in (-1, 1).
    Tanh,
    /// max(0, x).
    Relu,
}

/// Everything needed to build a policy network; travels to workers as JSON
/// beside the weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyArch {
    /// Width of the flat observation (the observation space's `flat_dim`):
    /// the network's input.
    pub obs_dim: usize,
    /// The space the policy acts in: a categorical distribution over the
    /// `n` actions of a `Discrete` space, a Gaussian per dimension of a `Box`.
    pub action_space: Space,
    /// Widths of the hidden layers, input side first; empty for a linear
    /// policy.
    pub hidden: Vec<usize>,
    /// The nonlinearity after each hidden layer.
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
    /// Observations with camera frames: how the network splits and encodes
    /// them. Absent (and not written) for vector observations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoder: Option<EncoderArch>,
}

/// A policy that cannot act in an environment: what differs.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FitError {
    /// The observations differ in width.
    #[error("the policy takes {policy}-dim observations, the environment gives {env}")]
    Observations {
        /// The policy's `obs_dim`.
        policy: usize,
        /// The `flat_dim` of the environment's observation space.
        env: usize,
    },
    /// The action spaces differ in kind (discrete or box) or in encoded
    /// width; box bounds are not compared.
    #[error("the policy acts in {policy}, the environment in {env}")]
    Actions {
        /// The policy's action space, as [`Space::describe`] writes it
        /// (`Discrete(2)`, `Box(4)`).
        policy: String,
        /// The environment's action space, in the same form.
        env: String,
    },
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
        /// Width of the flat observation (the observation space's `flat_dim`).
        obs_dim: usize,
        /// The action space (a discrete action enters the network one-hot).
        action_space: Space,
        /// Widths of the discriminator's hidden layers, input side first.
        hidden: Vec<usize>,
        /// The nonlinearity after each hidden layer.
        activation: Activation,
        /// Which function of D(s, a) the reward is.
        reward: GailReward,
        /// DAC's discriminator: the network has the absorbing-state flag as
        /// a last input. False when absent, and written only when true.
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        absorbing_flag: bool,
        /// Observations with camera frames: how the discriminator encodes
        /// them (the policy's encoder, with weights of its own). Absent
        /// for vector observations.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        encoder: Option<EncoderArch>,
    },
    /// AIRL: the reward g(norm(s)) or g([norm(s), a]), and the potential
    /// h(norm(s)) that absorbed the shaping (not part of the reward).
    Airl {
        /// Width of the flat observation (the observation space's `flat_dim`).
        obs_dim: usize,
        /// The action space (a discrete action enters g one-hot).
        action_space: Space,
        /// The reward is g(norm(s)) (true) or g([norm(s), a]) (false).
        state_only: bool,
        /// Widths of g's hidden layers, input side first.
        reward_hidden: Vec<usize>,
        /// Widths of h's hidden layers, input side first.
        potential_hidden: Vec<usize>,
        /// The nonlinearity after each hidden layer of g and of h.
        activation: Activation,
        /// Trained with an absorbing state (`[airl] absorbing`): g has the
        /// absorbing-state flag as a last input, and a terminal step's
        /// reward adds g(s_a)'s value of staying there, γ / (1 - γ) g(s_a),
        /// with this γ. Absent (and not written) otherwise.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        absorbing_gamma: Option<f64>,
    },
    /// GCL: the cost c([norm(s), a, 0]) (the last input is the absorbing-
    /// state flag); the reward is -c.
    Gcl {
        /// Width of the flat observation (the observation space's `flat_dim`).
        obs_dim: usize,
        /// The action space (a discrete action enters c one-hot).
        action_space: Space,
        /// Widths of c's hidden layers, input side first.
        hidden: Vec<usize>,
        /// The nonlinearity after each hidden layer.
        activation: Activation,
        /// `[gcl] gamma`: a terminal step's reward adds -γ / (1 - γ) c_abs,
        /// the cost of staying in the absorbing state, as GCL's own policy
        /// was rewarded. Absent in files written before it was recorded:
        /// their reward is -c alone.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        absorbing_gamma: Option<f64>,
    },
    /// IQ-Learn: twin soft critics Q1, Q2 (ReLU, on the raw observation)
    /// and the policy π; the reward of a transition is
    /// r(s, a, s') = min Q(s, a) - γ V(s') with
    /// V(s) = E_π[min Q(s, a) - α log π(a|s)] ([`crate::nets::IqNets`]).
    IqLearn {
        /// Width of the flat observation (the observation space's `flat_dim`).
        obs_dim: usize,
        /// The action space: each critic takes a box action as an input, and
        /// has one output per action of a discrete space.
        action_space: Space,
        /// Widths of each critic's hidden layers, input side first (ReLU).
        critic_hidden: Vec<usize>,
        /// The policy π whose soft value V the reward subtracts.
        policy: PolicyArch,
        /// The discount γ of V(s') in the reward.
        gamma: f64,
        /// The entropy temperature α in V, as SAC had it when the reward was
        /// exported.
        temperature: f64,
    },
}

impl RewardArch {
    /// Width of the flat observation the reward's networks take, whatever
    /// the kind.
    pub fn obs_dim(&self) -> usize {
        match self {
            Self::Gail { obs_dim, .. } | Self::Airl { obs_dim, .. } | Self::Gcl { obs_dim, .. } | Self::IqLearn { obs_dim, .. } => *obs_dim,
        }
    }

    /// The action space the reward's networks take, whatever the kind.
    pub fn action_space(&self) -> &Space {
        match self {
            Self::Gail { action_space, .. }
            | Self::Airl { action_space, .. }
            | Self::Gcl { action_space, .. }
            | Self::IqLearn { action_space, .. } => action_space,
        }
    }
}

/// One convolution of a [`CnnArch`]: `channels` filters of `kernel` x
/// `kernel` pixels moved `stride` pixels at a time (no padding), then ReLU.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConvLayer {
    /// Output channels.
    pub channels: usize,
    /// Side of the square kernel, in pixels.
    pub kernel: usize,
    /// Step between kernel positions, in pixels.
    pub stride: usize,
}

/// The convolutional encoder that reads a camera frame: its convolutions,
/// then one linear layer to `features` units (ReLU), which the network's
/// MLP takes beside the observation's vector part. Pixels are scaled to
/// [0, 1] (by the space's bounds) before the first convolution, so frames
/// stay bytes everywhere else.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CnnArch {
    /// The convolutions, input side first.
    pub layers: Vec<ConvLayer>,
    /// Width of the encoder's output.
    pub features: usize,
}

impl CnnArch {
    /// `"small"`, the default, sized for 64x64 frames on a CPU: 16, 32
    /// and 32 channels of kernels 4, 4 and 3, each of stride 2 (64 px: 31,
    /// 14, then 6 px), then 128 features.
    pub fn small() -> Self {
        let layer = |channels, kernel| ConvLayer { channels, kernel, stride: 2 };
        Self { layers: vec![layer(16, 4), layer(32, 4), layer(32, 3)], features: 128 }
    }

    /// `"nature"`: the DQN paper's encoder (Mnih et al. 2015, SB3's
    /// NatureCNN) for 84x84 frames: 32, 64 and 64 channels of kernels 8, 4
    /// and 3 and strides 4, 2 and 1 (84 px: 20, 9, then 7 px), then 512
    /// features.
    pub fn nature() -> Self {
        let layer = |channels, kernel, stride| ConvLayer { channels, kernel, stride };
        Self { layers: vec![layer(32, 8, 4), layer(64, 4, 2), layer(64, 3, 1)], features: 512 }
    }

    /// The output's height and width for a `height` x `width` frame, or
    /// what is wrong: a layer whose kernel no longer fits, or a zero size.
    pub fn output_size(&self, height: usize, width: usize) -> Result<(usize, usize), String> {
        if self.layers.is_empty() || self.features == 0 {
            return Err("needs at least one layer and one feature".into());
        }
        let (mut h, mut w) = (height, width);
        for (i, layer) in self.layers.iter().enumerate() {
            if layer.channels == 0 || layer.kernel == 0 || layer.stride == 0 {
                return Err(format!("layer {i}: channels, kernel and stride must each be at least 1"));
            }
            if layer.kernel > h || layer.kernel > w {
                return Err(format!("layer {i}: its {k}x{k} kernel does not fit the {h}x{w} input it gets", k = layer.kernel));
            }
            (h, w) = ((h - layer.kernel) / layer.stride + 1, (w - layer.kernel) / layer.stride + 1);
        }
        Ok((h, w))
    }
}

/// How a network reads observations that hold camera frames: the
/// observation space, whose parts locate each frame in the flat
/// observation, and the encoder each frame goes through. Networks of
/// vector observations have none.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EncoderArch {
    /// The observation space: its image parts ([`Space::frame_shape`]) go
    /// through the encoder, the rest (and any input beyond its flat width,
    /// such as DAC's absorbing flag) is the vector part.
    pub observation_space: Space,
    /// The convolutional encoder, one per image part.
    pub cnn: CnnArch,
}

impl EncoderArch {
    /// The encoder for `observation_space` if it holds images (None for a
    /// vector space), or why `cnn` cannot read its frames.
    pub fn for_space(observation_space: &Space, cnn: &CnnArch) -> Result<Option<Self>, String> {
        let mut any = false;
        for (key, part) in observation_space.parts() {
            if let Some((h, w, _)) = part.frame_shape() {
                let named = if key.is_empty() { String::new() } else { format!(" '{key}'") };
                cnn.output_size(h, w).map_err(|e| format!("the frame{named} is {h}x{w}: {e}"))?;
                any = true;
            }
        }
        Ok(any.then(|| Self { observation_space: observation_space.clone(), cnn: cnn.clone() }))
    }

    /// The frames' parts: each one's height, width and channels.
    fn frames(&self) -> impl Iterator<Item = (usize, usize, usize)> + '_ {
        self.observation_space.parts().into_iter().filter_map(|(_, part)| part.frame_shape())
    }

    /// Width of what the network's MLP takes from an `input_dim`-wide
    /// input: each frame's features, then every other column.
    pub fn width(&self, input_dim: usize) -> usize {
        let frame_columns: usize = self.frames().map(|(h, w, c)| h * w * c).sum();
        self.frames().count() * self.cnn.features + input_dim.saturating_sub(frame_columns)
    }

    /// Weights and biases of the encoders of every frame (0 for a size
    /// [`Self::for_space`] would refuse).
    pub fn parameters(&self) -> u64 {
        let mut total = 0u64;
        for (h, w, c) in self.frames() {
            let Ok((out_h, out_w)) = self.cnn.output_size(h, w) else { return 0 };
            let mut channels = c as u64;
            for layer in &self.cnn.layers {
                let (out, k) = (layer.channels as u64, layer.kernel as u64);
                total = total.saturating_add(out.saturating_mul(channels * k * k + 1));
                channels = out;
            }
            let flat = channels.saturating_mul((out_h * out_w) as u64);
            total = total.saturating_add(flat.saturating_mul(self.cnn.features as u64) + self.cnn.features as u64);
        }
        total
    }
}
