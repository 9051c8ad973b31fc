//! Network definitions shared by the learner (which trains them) and the
//! workers (which run policy copies): policy, value and discriminator MLPs,
//! a running input normalizer, and weight transfer as safetensors bytes.
//!
//! Devices: everything is built on the `Device` of the `VarStore` it lives in;
//! nothing here assumes CPU.

use std::collections::HashMap;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use tch::{Device, Kind, Tensor, nn, nn::Module};

use crate::rollout::ActionSource;
use crate::safetensors_io::{self, Array, TensorFile, TensorFileError};
use crate::space::Space;

pub use crate::arch::{Activation, CnnArch, EncoderArch, GailReward, PolicyArch, RewardArch};
pub use encoder::ObsEncoder;

mod encoder;

/// A multilayer perceptron: hidden layers with `activation`, linear output.
/// Orthogonal initialization (gain sqrt 2 in hidden layers, `output_gain` on
/// the last) as in the PPO implementation studies: a small policy output gain
/// starts the policy near uniform. The initial weights are drawn from `rng`,
/// the job's own generator, never from torch's process-wide one: a job's
/// networks then depend on its seed alone, whatever else the process runs.
pub fn mlp(
    path: &nn::Path,
    input: usize,
    hidden: &[usize],
    output: usize,
    activation: Activation,
    output_gain: f64,
    rng: &mut Pcg64,
) -> nn::Sequential {
    let mut seq = nn::seq();
    let mut width = input;
    for (i, h) in hidden.iter().enumerate() {
        seq = seq.add(orthogonal_linear(&(path / format!("layer{i}")), width, *h, 2f64.sqrt(), rng));
        seq = match activation {
            Activation::Tanh => seq.add_fn(|x| x.tanh()),
            Activation::Relu => seq.add_fn(|x| x.relu()),
        };
        width = *h;
    }
    seq.add(orthogonal_linear(&(path / "out"), width, output, output_gain, rng))
}

/// A linear layer with zero bias and an orthogonal weight matrix times `gain`.
fn orthogonal_linear(path: &nn::Path, input: usize, output: usize, gain: f64, rng: &mut Pcg64) -> nn::Linear {
    let config = nn::LinearConfig { ws_init: nn::Init::Const(0.0), bs_init: Some(nn::Init::Const(0.0)), bias: true };
    let layer = nn::linear(path, input as i64, output as i64, config);
    let weights = orthogonal(output, input, gain, rng).to_device(layer.ws.device());
    tch::no_grad(|| layer.ws.shallow_clone().copy_(&weights));
    layer
}

/// A `rows x cols` matrix with orthonormal rows or columns, times `gain`,
/// as torch.nn.init.orthogonal_ makes it (QR of a standard normal matrix,
/// signs fixed by R's diagonal), from `rng`.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut Pcg64) -> Tensor {
    let normal: Vec<f32> = (0..rows * cols).map(|_| rng.sample(StandardNormal) as f32).collect();
    let mut m = Tensor::from_slice(&normal).view([rows as i64, cols as i64]);
    if rows < cols {
        m = m.t_copy();
    }
    let (q, r) = Tensor::linalg_qr(&m, "reduced");
    let q = q * r.diagonal(0, 0, 1).sign().unsqueeze(0);
    let q = if rows < cols { q.t_copy() } else { q };
    q * gain
}

/// Observations as a float tensor of shape `[n, obs_dim]` on `device`.
pub fn obs_tensor(observations: &[f32], obs_dim: usize, device: Device) -> Tensor {
    Tensor::from_slice(observations).view([-1, obs_dim as i64]).to_device(device)
}

/// Encodes flat actions (`[n, flat_dim]` float) for networks: one-hot for
/// discrete spaces (feeding the index as a number is a classic bug), as is
/// for boxes.
pub fn encode_actions(actions: &Tensor, space: &Space) -> Tensor {
    match space {
        Space::Discrete { n } => actions.view([-1]).to_kind(Kind::Int64).one_hot(*n as i64).to_kind(Kind::Float),
        other => actions.view([-1, other.flat_dim() as i64]),
    }
}

/// The policy π(a|s): an MLP from the observation (through running
/// statistics when the arch normalizes) to the action distribution's
/// parameters. Its variables are `net.*`, `log_std` (a state-independent
/// log-std) and `obs_norm.*` under the path it was built on.
pub struct PolicyNet {
    /// The architecture it was built from; workers rebuild the same network
    /// from it.
    pub arch: PolicyArch,
    net: nn::Sequential,
    log_std: Option<Tensor>,
    input: ObsEncoder,
    /// Squashed policies: the bounds' centre and half range, `[d]`.
    squash: Option<(Tensor, Tensor)>,
}

/// The action distribution of a batch of states.
pub enum Dist {
    /// Discrete actions: one categorical distribution per state.
    Categorical {
        /// Log-probabilities of every action, `[n, k]` (a log-softmax).
        log_probs: Tensor,
    },
    /// Box actions of an unsquashed policy: independent Gaussians per
    /// dimension, unbounded (environments clip actions to their bounds).
    Gaussian {
        /// Means, `[n, d]`.
        mean: Tensor,
        /// Log standard deviations, `[n, d]`.
        log_std: Tensor,
    },
    /// A Gaussian over u squashed into the bounds: a = center + half tanh(u).
    Squashed {
        /// Means of u, `[n, d]`.
        mean: Tensor,
        /// Log standard deviations of u, `[n, d]`.
        log_std: Tensor,
        /// The bounds' centre, (low + high) / 2, `[d]`.
        center: Tensor,
        /// The bounds' half range, (high - low) / 2, `[d]`.
        half: Tensor,
    },
}

/// Keeps log(half (1 - tanh²)) finite where tanh saturates.
const SQUASH_EPS: f64 = 1e-6;

impl PolicyNet {
    /// Builds the network `arch` describes under `path`, its initial weights
    /// drawn from `rng`: output gain 0.01, so the policy starts near uniform
    /// (near-zero means); a state-independent log-std starts at
    /// `arch.init_log_std`.
    pub fn new(path: &nn::Path, arch: &PolicyArch, rng: &mut Pcg64) -> Self {
        let (out, log_std) = match &arch.action_space {
            Space::Discrete { n } => (*n, None),
            other if arch.state_dependent_std => (2 * other.flat_dim(), None),
            other => {
                let d = other.flat_dim() as i64;
                (other.flat_dim(), Some(path.var("log_std", &[d], nn::Init::Const(arch.init_log_std))))
            }
        };
        let input = ObsEncoder::new(path, arch.obs_dim, arch.encoder.as_ref(), arch.normalize_observations, rng);
        let net = mlp(&(path / "net"), input.width(), &arch.hidden, out, arch.activation, 0.01, rng);
        let squash = match &arch.action_space {
            Space::Box { low, high, .. } if arch.squash => {
                let center: Vec<f32> = low.iter().zip(high).map(|(l, h)| (l + h) / 2.0).collect();
                let half: Vec<f32> = low.iter().zip(high).map(|(l, h)| (h - l) / 2.0).collect();
                Some((Tensor::from_slice(&center).to_device(path.device()), Tensor::from_slice(&half).to_device(path.device())))
            }
            _ => None,
        };
        Self { arch: arch.clone(), net, log_std, input, squash }
    }

    /// Folds observations into the input statistics (no-op without them).
    /// The trainer calls it after an update, so that an update and the
    /// rollouts it learns from see the same normalization.
    pub fn update_normalizer(&mut self, obs: &Tensor) {
        self.input.update(obs);
    }

    /// The action distribution of each of the observations `[n, obs_dim]`.
    /// A state-dependent log-std is its head's output plus `init_log_std`,
    /// clamped to [-20, 2]; a state-independent one is not clamped.
    pub fn dist(&self, obs: &Tensor) -> Dist {
        let out = self.net.forward(&self.input.forward(obs));
        match &self.arch.action_space {
            Space::Discrete { .. } => Dist::Categorical { log_probs: out.log_softmax(-1, Kind::Float) },
            other => {
                let d = other.flat_dim() as i64;
                let (mean, log_std) = match &self.log_std {
                    Some(log_std) => (out.shallow_clone(), log_std.expand_as(&out)),
                    None => (out.narrow(-1, 0, d), (out.narrow(-1, d, d) + self.arch.init_log_std).clamp(-20.0, 2.0)),
                };
                match &self.squash {
                    Some((center, half)) => Dist::Squashed { mean, log_std, center: center.shallow_clone(), half: half.shallow_clone() },
                    None => Dist::Gaussian { mean, log_std },
                }
            }
        }
    }
}

/// log N(u; mean, std) summed over the last dimension, from z = (u - mean) / std.
fn gaussian_log_prob(z: &Tensor, log_std: &Tensor) -> Tensor {
    (z.square() * -0.5 - log_std - LOG_SQRT_2PI).sum_dim_intlist(-1, false, Kind::Float)
}

/// log |da/du| of a = center + half tanh(u), summed, from y = tanh(u).
fn squash_log_det(y: &Tensor, half: &Tensor) -> Tensor {
    ((-y.square() + 1.0) * half + SQUASH_EPS).log().sum_dim_intlist(-1, false, Kind::Float)
}

const LOG_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

impl Dist {
    /// log pi(a|s) for flat actions `[n, flat_dim]`; returns `[n]`.
    pub fn log_prob(&self, actions: &Tensor) -> Tensor {
        match self {
            Dist::Categorical { log_probs } => log_probs.gather(-1, &actions.view([-1, 1]).to_kind(Kind::Int64), false).squeeze_dim(-1),
            Dist::Gaussian { mean, log_std } => gaussian_log_prob(&((actions - mean) / log_std.exp()), log_std),
            Dist::Squashed { mean, log_std, center, half } => {
                let y = ((actions - center) / half).clamp(-1.0 + SQUASH_EPS, 1.0 - SQUASH_EPS);
                gaussian_log_prob(&((y.atanh() - mean) / log_std.exp()), log_std) - squash_log_det(&y, half)
            }
        }
    }

    /// A reparameterized draw (differentiable in the distribution's
    /// parameters) from standard-normal `noise` of the actions' shape, and
    /// its log-probability. Continuous distributions only: a categorical
    /// one has no reparameterization (discrete SAC takes expectations).
    pub fn rsample(&self, noise: &Tensor) -> (Tensor, Tensor) {
        match self {
            Dist::Gaussian { mean, log_std } => (mean + log_std.exp() * noise, gaussian_log_prob(noise, log_std)),
            Dist::Squashed { mean, log_std, center, half } => {
                let y = (mean + log_std.exp() * noise).tanh();
                (center + half * &y, gaussian_log_prob(noise, log_std) - squash_log_det(&y, half))
            }
            Dist::Categorical { .. } => panic!("rsample of a categorical distribution"),
        }
    }

    /// The most likely action (squashed policies: the squashed mean).
    pub fn mode(&self) -> Tensor {
        match self {
            Dist::Categorical { log_probs } => log_probs.argmax(-1, false).to_kind(Kind::Float),
            Dist::Gaussian { mean, .. } => mean.shallow_clone(),
            Dist::Squashed { mean, center, half, .. } => center + half * mean.tanh(),
        }
    }

    /// The same distribution cut from the autograd graph (a fixed "old"
    /// policy for KL terms).
    pub fn detach(&self) -> Dist {
        match self {
            Dist::Categorical { log_probs } => Dist::Categorical { log_probs: log_probs.detach() },
            Dist::Gaussian { mean, log_std } => Dist::Gaussian { mean: mean.detach(), log_std: log_std.detach() },
            Dist::Squashed { mean, log_std, center, half } => Dist::Squashed {
                mean: mean.detach(),
                log_std: log_std.detach(),
                center: center.shallow_clone(),
                half: half.shallow_clone(),
            },
        }
    }

    /// The Gaussian before squashing (itself if it is not squashed), for
    /// the closed forms of KL and entropy.
    fn unsquashed(&self) -> Dist {
        match self {
            Dist::Squashed { mean, log_std, .. } => Dist::Gaussian { mean: mean.shallow_clone(), log_std: log_std.shallow_clone() },
            Dist::Categorical { log_probs } => Dist::Categorical { log_probs: log_probs.shallow_clone() },
            Dist::Gaussian { mean, log_std } => Dist::Gaussian { mean: mean.shallow_clone(), log_std: log_std.shallow_clone() },
        }
    }

    /// KL(self || other) per state, `[n]`; both must be of the same kind
    /// (squashed ones: of their Gaussians, the same KL, squashing being
    /// one-to-one).
    pub fn kl(&self, other: &Dist) -> Tensor {
        match (&self.unsquashed(), &other.unsquashed()) {
            (Dist::Categorical { log_probs: p }, Dist::Categorical { log_probs: q }) => {
                (p.exp() * (p - q)).sum_dim_intlist(-1, false, Kind::Float)
            }
            (Dist::Gaussian { mean: m1, log_std: s1 }, Dist::Gaussian { mean: m2, log_std: s2 }) => {
                // log(σ2/σ1) + (σ1² + (μ1-μ2)²) / (2σ2²) - 1/2, per dimension.
                let var1 = (s1 * 2.0).exp();
                let var2 = (s2 * 2.0).exp();
                ((s2 - s1) + (var1 + (m1 - m2).square()) / (var2 * 2.0) - 0.5).sum_dim_intlist(-1, false, Kind::Float)
            }
            _ => panic!("KL between a categorical and a Gaussian distribution"),
        }
    }

    /// Entropy per state, `[n]` (squashed: of the Gaussian before the
    /// squash, which has no closed form after it; SAC estimates it from
    /// samples instead).
    pub fn entropy(&self) -> Tensor {
        match self {
            Dist::Categorical { log_probs } => -(log_probs.exp() * log_probs).sum_dim_intlist(-1, false, Kind::Float),
            Dist::Gaussian { log_std, .. } | Dist::Squashed { log_std, .. } => {
                (log_std + 0.5 + LOG_SQRT_2PI).sum_dim_intlist(-1, false, Kind::Float)
            }
        }
    }
}

/// A state-value network V(s).
pub struct ValueNet {
    net: nn::Sequential,
    input: ObsEncoder,
}

impl ValueNet {
    /// An MLP V(s) under `path` (linear output, gain 1) on the observation
    /// as `encoder` reads it ([`ObsEncoder::new`]), with running
    /// observation statistics (`obs_norm.*`) when `normalize_observations`;
    /// initial weights drawn from `rng`.
    pub fn new(
        path: &nn::Path,
        (obs_dim, encoder): (usize, Option<&EncoderArch>),
        hidden: &[usize],
        activation: Activation,
        normalize_observations: bool,
        rng: &mut Pcg64,
    ) -> Self {
        let input = ObsEncoder::new(path, obs_dim, encoder, normalize_observations, rng);
        Self { net: mlp(path, input.width(), hidden, 1, activation, 1.0, rng), input }
    }

    /// As `PolicyNet::update_normalizer`.
    pub fn update_normalizer(&mut self, obs: &Tensor) {
        self.input.update(obs);
    }

    /// `[n]` values of `[n, obs_dim]` observations.
    pub fn forward(&self, obs: &Tensor) -> Tensor {
        self.net.forward(&self.input.forward(obs)).squeeze_dim(-1)
    }
}

/// SAC's twin soft Q-functions Q1 and Q2: Q(s, a) with the action as an
/// input for boxes; Q(s, ·), one output per action, for discrete spaces.
/// Both read the observation through one encoder (camera frames are
/// encoded once for the two, as SB3's twin critics share their features
/// extractor): under their path, the heads are `q1.*` and `q2.*`, the
/// encoder `encoder.*` (with frames only).
pub struct TwinQ {
    input: ObsEncoder,
    q1: nn::Sequential,
    q2: nn::Sequential,
    action_space: Space,
}

impl TwinQ {
    /// Builds both under `path`, initial weights drawn from `rng` (the
    /// encoder's, then Q1's, then Q2's): the input is the raw observation as
    /// `encoder` reads it (frames through their convolutions, no running
    /// statistics), and the action, for a box space.
    pub fn new(
        path: &nn::Path,
        (obs_dim, encoder): (usize, Option<&EncoderArch>),
        action_space: &Space,
        hidden: &[usize],
        activation: Activation,
        rng: &mut Pcg64,
    ) -> Self {
        let input = ObsEncoder::new(path, obs_dim, encoder, false, rng);
        let (width, output) = match action_space {
            Space::Discrete { n } => (input.width(), *n),
            other => (input.width() + other.flat_dim(), 1),
        };
        let q1 = mlp(&(path / "q1"), width, hidden, output, activation, 1.0, rng);
        let q2 = mlp(&(path / "q2"), width, hidden, output, activation, 1.0, rng);
        Self { input, q1, q2, action_space: action_space.clone() }
    }

    /// Each critic's `[n]` values of the flat `actions` in `obs`.
    pub fn q(&self, obs: &Tensor, actions: &Tensor) -> (Tensor, Tensor) {
        let features = self.input.forward(obs);
        match &self.action_space {
            Space::Discrete { .. } => {
                let index = actions.view([-1, 1]).to_kind(Kind::Int64);
                let pick = |net: &nn::Sequential| net.forward(&features).gather(-1, &index, false).squeeze_dim(-1);
                (pick(&self.q1), pick(&self.q2))
            }
            _ => {
                let input = Tensor::cat(&[features, encode_actions(actions, &self.action_space)], 1);
                (self.q1.forward(&input).squeeze_dim(-1), self.q2.forward(&input).squeeze_dim(-1))
            }
        }
    }

    /// min(Q1, Q2) of the flat `actions` in `obs`, `[n]`.
    pub fn min_q(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        let (q1, q2) = self.q(obs, actions);
        q1.minimum(&q2)
    }

    /// min(Q1, Q2) of every action, `[n, k]` (discrete spaces only).
    pub fn min_all(&self, obs: &Tensor) -> Tensor {
        let features = self.input.forward(obs);
        self.q1.forward(&features).minimum(&self.q2.forward(&features))
    }

    /// [`ObsEncoder::random_shift`] of observations as these critics read them.
    pub fn random_shift(&self, obs: &Tensor, pad: usize, rng: &mut Pcg64) -> Tensor {
        self.input.random_shift(obs, pad, rng)
    }
}

/// `[rows, cols]` standard-normal draws from `rng` (not torch's global
/// generator, so a job's updates depend on its seed alone).
pub fn standard_normal(rng: &mut Pcg64, rows: usize, cols: usize, device: Device) -> Tensor {
    let draws: Vec<f32> = (0..rows * cols).map(|_| rng.sample(StandardNormal) as f32).collect();
    Tensor::from_slice(&draws).view([rows as i64, cols as i64]).to_device(device)
}

/// Running mean and variance of inputs (Chan et al.'s parallel update),
/// stored as non-trainable variables so they travel with the weights.
pub struct RunningNorm {
    mean: Tensor,
    var: Tensor,
    count: Tensor,
}

impl RunningNorm {
    /// Statistics of `dim`-wide inputs, as the non-trainable variables
    /// `mean`, `var` and `count` under `path`: mean 0, variance 1 and count
    /// 0 until the first update, so that normalizing only clips until then.
    pub fn new(path: &nn::Path, dim: usize) -> Self {
        let d = dim as i64;
        Self { mean: path.zeros_no_train("mean", &[d]), var: path.ones_no_train("var", &[d]), count: path.zeros_no_train("count", &[1]) }
    }

    /// Folds a batch `[n, dim]` into the statistics.
    pub fn update(&mut self, batch: &Tensor) {
        tch::no_grad(|| {
            let n = batch.size()[0] as f64;
            if n == 0.0 {
                return;
            }
            let batch_mean = batch.mean_dim(0, false, Kind::Float);
            let batch_var = batch.var_dim(0, false, false);
            let count = self.count.double_value(&[0]);
            let total = count + n;
            let delta = &batch_mean - &self.mean;
            let new_mean = &self.mean + &delta * (n / total);
            let m2 = &self.var * count + batch_var * n + delta.square() * (count * n / total);
            self.mean.copy_(&new_mean);
            self.var.copy_(&(m2 / total));
            let _ = self.count.fill_(total);
        })
    }

    /// The width of the inputs it normalizes.
    pub fn dim(&self) -> usize {
        self.mean.size()[0] as usize
    }

    /// `(x - mean) / sqrt(var + 1e-8)`, clipped to [-10, 10].
    pub fn normalize(&self, x: &Tensor) -> Tensor {
        ((x - &self.mean) / (&self.var + 1e-8).sqrt()).clamp(-10.0, 10.0)
    }
}

/// The GAIL discriminator D(s, a) = sigmoid(logit): inputs normalized with
/// running statistics, discrete actions one-hot encoded. Expert pairs are
/// labelled 1.
pub struct Discriminator {
    action_space: Space,
    input: ObsEncoder,
    net: nn::Sequential,
    /// DAC's: a last input, 1 in the absorbing state (0 for real states).
    absorbing_flag: bool,
    obs_dim: usize,
}

impl Discriminator {
    /// One without the absorbing-state flag (GAIL's), under `path`
    /// (`obs_norm.*`, `net.*`, and `encoder.*` for frames), initial weights
    /// drawn from `rng`.
    pub fn new(
        path: &nn::Path,
        observations: (usize, Option<&EncoderArch>),
        action_space: &Space,
        hidden: &[usize],
        activation: Activation,
        rng: &mut Pcg64,
    ) -> Self {
        Self::build(path, observations, action_space, (hidden, activation), false, rng)
    }

    /// One whose last input is the absorbing-state flag (DAC's).
    pub fn with_absorbing_flag(
        path: &nn::Path,
        observations: (usize, Option<&EncoderArch>),
        action_space: &Space,
        hidden: &[usize],
        activation: Activation,
        rng: &mut Pcg64,
    ) -> Self {
        Self::build(path, observations, action_space, (hidden, activation), true, rng)
    }

    fn build(
        path: &nn::Path,
        (obs_dim, encoder): (usize, Option<&EncoderArch>),
        action_space: &Space,
        (hidden, activation): (&[usize], Activation),
        absorbing_flag: bool,
        rng: &mut Pcg64,
    ) -> Self {
        let input = ObsEncoder::new(path, obs_dim, encoder, true, rng);
        let width = input.width() + action_space.encoded_dim() + usize::from(absorbing_flag);
        Self {
            action_space: action_space.clone(),
            net: mlp(&(path / "net"), width, hidden, 1, activation, 1.0, rng),
            input,
            absorbing_flag,
            obs_dim,
        }
    }

    /// DAC's logit of one step in the absorbing state, `[1]`: the row its
    /// training scores there (a zero state, the zero action, the flag 1);
    /// None without the flag (GAIL's).
    pub fn absorbing_logit(&self, device: Device) -> Option<Tensor> {
        if !self.absorbing_flag {
            return None;
        }
        let zeros = |width: usize| Tensor::zeros([1, width as i64], (Kind::Float, device));
        let codes = encode_actions(&zeros(self.action_space.flat_dim()), &self.action_space);
        Some(self.logits_flagged(&zeros(self.obs_dim), &codes, &Tensor::ones([1], (Kind::Float, device))))
    }

    /// Folds observations `[n, obs_dim]` into the running statistics (the
    /// trainers pass expert and policy observations together).
    pub fn update_normalizer(&mut self, obs: &Tensor) {
        self.input.update(obs)
    }

    /// [`ObsEncoder::random_shift`] of observations as the discriminator reads them.
    pub fn random_shift(&self, obs: &Tensor, pad: usize, rng: &mut Pcg64) -> Tensor {
        self.input.random_shift(obs, pad, rng)
    }

    /// Logits `[n]` for observations `[n, obs_dim]` and flat actions (of
    /// real states).
    pub fn logits(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        self.logits_of_codes(obs, &encode_actions(actions, &self.action_space))
    }

    /// Logits for actions already encoded ([`encode_actions`]; a gradient
    /// penalty mixes one-hot codes), of real states.
    pub fn logits_of_codes(&self, obs: &Tensor, codes: &Tensor) -> Tensor {
        let flags = obs.zeros_like().narrow(1, 0, 1).squeeze_dim(1);
        self.logits_flagged(obs, codes, &flags)
    }

    /// Logits with the absorbing-state flag of each row `[n]` (ignored by
    /// a discriminator without that input). The absorbing state's
    /// normalized observation is zero: its raw zeros would normalize to
    /// -mean/std, huge in a dimension that barely varies.
    pub fn logits_flagged(&self, obs: &Tensor, codes: &Tensor, flags: &Tensor) -> Tensor {
        self.logits_of_normalized(&self.input.prepare(obs), codes, flags)
    }

    /// The observations as the network sees them (frames scaled to [0, 1],
    /// the rest through the running statistics; a gradient penalty is
    /// taken there).
    pub fn normalize(&self, obs: &Tensor) -> Tensor {
        self.input.prepare(obs)
    }

    /// [`Self::logits_flagged`] of observations already normalized.
    pub fn logits_of_normalized(&self, normalized_obs: &Tensor, codes: &Tensor, flags: &Tensor) -> Tensor {
        // (Not in place: a gradient penalty differentiates through the input.)
        let input = if self.absorbing_flag {
            let flags = flags.view([-1, 1]);
            let state = normalized_obs * (-&flags + 1.0);
            vec![self.input.features(&state), codes.shallow_clone(), flags]
        } else {
            vec![self.input.features(normalized_obs), codes.shallow_clone()]
        };
        self.net.forward(&Tensor::cat(&input, -1)).squeeze_dim(-1)
    }
}

/// The policy's reward for GAIL discriminator logits.
pub fn gail_reward(logits: &Tensor, kind: GailReward) -> Tensor {
    match kind {
        GailReward::NegLogOneMinusD => logits.softplus(),
        GailReward::LogD => -(-logits).softplus(),
        GailReward::Logit => logits.shallow_clone(),
    }
}

/// AIRL's two networks: the reward g (of the state, or of state and action)
/// and the potential h that absorbs the shaping, on normalized states.
/// With an absorbing state, g takes its flag as a last input (0 for real
/// states); h does not, as h(s_a) = 0: the terminal cut of the shaping.
pub struct AirlNets {
    action_space: Space,
    state_only: bool,
    absorbing_flag: bool,
    /// The running statistics g and h normalize states with; public so that
    /// the trainer can fold its batches into them.
    pub obs_norm: RunningNorm,
    g: nn::Sequential,
    h: nn::Sequential,
}

/// The widths of AIRL's two networks and their nonlinearity.
pub struct AirlWidths<'a> {
    /// g's hidden layers, input side first.
    pub reward_hidden: &'a [usize],
    /// h's hidden layers, input side first.
    pub potential_hidden: &'a [usize],
    /// The nonlinearity after each hidden layer of both.
    pub activation: Activation,
}

impl AirlNets {
    /// Builds g (`g.*`: input the normalized state, the encoded action
    /// unless `state_only`, and the absorbing flag if `absorbing_flag`),
    /// h (`h.*`: input the normalized state) and their statistics
    /// (`obs_norm.*`) under `path`, initial weights drawn from `rng`.
    pub fn new(
        path: &nn::Path,
        (obs_dim, action_space): (usize, &Space),
        (state_only, absorbing_flag): (bool, bool),
        widths: &AirlWidths,
        rng: &mut Pcg64,
    ) -> Self {
        let reward_input = obs_dim + if state_only { 0 } else { action_space.encoded_dim() } + usize::from(absorbing_flag);
        let obs_norm = RunningNorm::new(&(path / "obs_norm"), obs_dim);
        let g = mlp(&(path / "g"), reward_input, widths.reward_hidden, 1, widths.activation, 1.0, rng);
        let h = mlp(&(path / "h"), obs_dim, widths.potential_hidden, 1, widths.activation, 1.0, rng);
        Self { action_space: action_space.clone(), state_only, absorbing_flag, obs_norm, g, h }
    }

    /// The learned reward g(s) (or g(s, a)) of real states, `[n]`.
    pub fn reward(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        let mut input = vec![self.obs_norm.normalize(obs)];
        if !self.state_only {
            input.push(encode_actions(actions, &self.action_space));
        }
        if self.absorbing_flag {
            input.push(obs.zeros_like().narrow(1, 0, 1));
        }
        self.g.forward(&Tensor::cat(&input, 1)).squeeze_dim(-1)
    }

    /// g(s_a), the reward of one step in the absorbing state (its
    /// normalized state and action code zero, the flag 1), `[count]`
    /// copies; None without the flag.
    pub fn absorbing_reward(&self, count: i64, device: Device) -> Option<Tensor> {
        if !self.absorbing_flag {
            return None;
        }
        let width = self.obs_norm.dim() + if self.state_only { 0 } else { self.action_space.encoded_dim() };
        Some(on_absorbing_state(&self.g, width, count, device))
    }

    /// The potential h(s), `[n]`.
    pub fn potential(&self, obs: &Tensor) -> Tensor {
        self.h.forward(&self.obs_norm.normalize(obs)).squeeze_dim(-1)
    }
}

/// `net`'s output in the absorbing state, `[count]` copies: its input is
/// `width` zeros (the normalized state and action code) and the flag 1.
fn on_absorbing_state(net: &nn::Sequential, width: usize, count: i64, device: Device) -> Tensor {
    let mut input = vec![0f32; width + 1];
    input[width] = 1.0;
    let row = Tensor::from_slice(&input).to_device(device).view([1, -1]);
    net.forward(&row).view([1]).repeat([count])
}

/// GCL's cost c(s, a), on normalized states, one-hot actions and an
/// absorbing-state flag (0 for real states).
pub struct CostNet {
    action_space: Space,
    /// The running statistics c normalizes states with; public so that the
    /// trainer can fold its batches into them.
    pub obs_norm: RunningNorm,
    net: nn::Sequential,
}

impl CostNet {
    /// Builds c under `path` (`cost.*`: input the normalized state, the
    /// encoded action and the absorbing flag) with its statistics
    /// (`obs_norm.*`), initial weights drawn from `rng`.
    pub fn new(path: &nn::Path, obs_dim: usize, action_space: &Space, hidden: &[usize], activation: Activation, rng: &mut Pcg64) -> Self {
        let obs_norm = RunningNorm::new(&(path / "obs_norm"), obs_dim);
        let net = mlp(&(path / "cost"), obs_dim + action_space.encoded_dim() + 1, hidden, 1, activation, 1.0, rng);
        Self { action_space: action_space.clone(), obs_norm, net }
    }

    /// c(s, a) per row, `[n]`.
    pub fn cost(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        let flag = obs.zeros_like().narrow(1, 0, 1);
        let input = Tensor::cat(&[self.obs_norm.normalize(obs), encode_actions(actions, &self.action_space), flag], 1);
        self.net.forward(&input).squeeze_dim(-1)
    }

    /// c_abs, the cost of one step in the absorbing state, `[count]` copies.
    pub fn absorbing_cost(&self, count: i64, device: Device) -> Tensor {
        on_absorbing_state(&self.net, self.obs_norm.dim() + self.action_space.encoded_dim(), count, device)
    }
}

/// A learned reward read back from reward.safetensors: its networks, built
/// from the file's "arch" metadata.
pub struct LearnedReward {
    _vs: nn::VarStore,
    net: RewardNet,
}

enum RewardNet {
    Gail(Discriminator, GailReward),
    /// With γ of its absorbing state, if it has one.
    Airl(AirlNets, Option<f64>),
    /// With `[gcl] gamma`, if the file records it.
    Gcl(CostNet, Option<f64>),
    IqLearn(Box<IqNets>),
}

/// reward.safetensors' metadata: "format" and the [`RewardArch`] as "arch".
pub const REWARD_FORMAT: &str = "irl-reward/1";

impl LearnedReward {
    /// Builds the networks `arch` describes on `vs` (weights from `init`).
    fn build(vs: &nn::VarStore, arch: &RewardArch, init: &mut Pcg64) -> RewardNet {
        let root = vs.root();
        match arch {
            RewardArch::Gail { obs_dim, action_space, hidden, activation, reward, absorbing_flag, encoder } => {
                let build = if *absorbing_flag { Discriminator::with_absorbing_flag } else { Discriminator::new };
                RewardNet::Gail(build(&root, (*obs_dim, encoder.as_ref()), action_space, hidden, *activation, init), *reward)
            }
            RewardArch::Airl { obs_dim, action_space, state_only, reward_hidden, potential_hidden, activation, absorbing_gamma } => {
                let widths = AirlWidths { reward_hidden, potential_hidden, activation: *activation };
                let nets = AirlNets::new(&root, (*obs_dim, action_space), (*state_only, absorbing_gamma.is_some()), &widths, init);
                RewardNet::Airl(nets, *absorbing_gamma)
            }
            RewardArch::Gcl { obs_dim, action_space, hidden, activation, absorbing_gamma } => {
                RewardNet::Gcl(CostNet::new(&root, *obs_dim, action_space, hidden, *activation, init), *absorbing_gamma)
            }
            RewardArch::IqLearn { obs_dim, action_space, critic_hidden, policy, gamma, temperature } => RewardNet::IqLearn(Box::new(
                IqNets::new(&root, *obs_dim, action_space, critic_hidden, policy, (*gamma, *temperature), init),
            )),
        }
    }

    /// Reads a reward.safetensors file.
    pub fn from_bytes(bytes: &[u8], device: Device) -> Result<(RewardArch, Self), WeightsError> {
        let file = TensorFile::parse(bytes)?;
        let format = file.metadata("format")?;
        if format != REWARD_FORMAT {
            return Err(WeightsError::Mismatch(format!("format '{format}', expected '{REWARD_FORMAT}'")));
        }
        let arch: RewardArch =
            serde_json::from_str(file.metadata("arch")?).map_err(|e| WeightsError::Mismatch(format!("its 'arch' metadata: {e}")))?;
        let mut vs = nn::VarStore::new(device);
        let net = Self::build(&vs, &arch, &mut Pcg64::seed_from_u64(0));
        load_vars(&mut vs, bytes)?;
        Ok((arch, Self { _vs: vs, net }))
    }

    /// The learned reward of each (observation, flat action) row, `[n]`:
    /// GAIL's function of D, AIRL's g, GCL's -c; IQ-Learn's with s' = s
    /// (min Q(s, a) - γ V(s)), for maps of states that have no next state.
    pub fn reward(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        tch::no_grad(|| match &self.net {
            RewardNet::Gail(d, kind) => gail_reward(&d.logits(obs, actions), *kind),
            RewardNet::Airl(nets, _) => nets.reward(obs, actions),
            RewardNet::Gcl(cost, _) => -cost.cost(obs, actions),
            RewardNet::IqLearn(iq) => iq.reward(obs, actions, obs, &obs.zeros_like().narrow(1, 0, 1).squeeze_dim(1)),
        })
    }

    /// The learned reward of each transition (s, a, s', done): IQ-Learn's
    /// min Q(s, a) - γ (1 - done) V(s'); the others' [`Self::reward`], plus
    /// on a terminal step the value of the absorbing state where the reward
    /// has one ([`Self::absorbing_value`]).
    pub fn transition_reward(&self, obs: &Tensor, actions: &Tensor, next_obs: &Tensor, dones: &Tensor) -> Tensor {
        match &self.net {
            RewardNet::IqLearn(iq) => tch::no_grad(|| iq.reward(obs, actions, next_obs, dones)),
            _ => match self.absorbing_value(obs.device()) {
                Some(value) => self.reward(obs, actions) + dones * value,
                None => self.reward(obs, actions),
            },
        }
    }

    /// What ending an episode is worth, where the reward learned it with an
    /// absorbing state s_a: the discounted reward of staying in s_a for
    /// ever, γ / (1 - γ) r(s_a) (AIRL's g(s_a); GCL's -c_abs), as the job
    /// that learned it rewarded its own terminal steps. Without it an end is
    /// worth 0, and a reward that is negative on the demos' own steps pays a
    /// fresh policy to end early (docs/RESULTS.md, "Reward transfer").
    pub fn absorbing_value(&self, device: Device) -> Option<Tensor> {
        // (DAC's file records no γ: [`Self::absorbing_step_reward`] is its.)
        let weight = |gamma: f64| gamma / (1.0 - gamma);
        tch::no_grad(|| match &self.net {
            RewardNet::Airl(nets, Some(gamma)) => nets.absorbing_reward(1, device).map(|g| g * weight(*gamma)),
            RewardNet::Gcl(cost, Some(gamma)) => Some(-cost.absorbing_cost(1, device) * weight(*gamma)),
            _ => None,
        })
    }

    /// What one step in the absorbing state pays, for a DAC reward (each
    /// step after an episode's end, discounted by the training job's γ):
    /// its function of D at [`Discriminator::absorbing_logit`]; None for
    /// the other kinds.
    pub fn absorbing_step_reward(&self, device: Device) -> Option<Tensor> {
        let RewardNet::Gail(discriminator, kind) = &self.net else { return None };
        tch::no_grad(|| discriminator.absorbing_logit(device).map(|logit| gail_reward(&logit, *kind)))
    }

    /// AIRL's shaped reward f = g + γ (1 - done) h(s') - h(s), what its
    /// discriminator scored (g alone is the reward it disentangled); None
    /// for the other kinds, which have no potential.
    pub fn airl_shaped_reward(&self, obs: &Tensor, actions: &Tensor, next_obs: &Tensor, dones: &Tensor, gamma: f64) -> Option<Tensor> {
        let RewardNet::Airl(nets, _) = &self.net else { return None };
        let g = self.transition_reward(obs, actions, next_obs, dones);
        Some(tch::no_grad(|| {
            let not_done = dones.ones_like() - dones;
            g + nets.potential(next_obs) * not_done * gamma - nets.potential(obs)
        }))
    }

    /// Makes a GAIL (or DAC) reward `kind` of D; false, and nothing
    /// changed, for the other kinds.
    pub fn set_gail_reward(&mut self, kind: GailReward) -> bool {
        match &mut self.net {
            RewardNet::Gail(_, current) => {
                *current = kind;
                true
            }
            _ => false,
        }
    }

    /// The (s, a) reward EPIC compares: IQ-Learn's r(s, a, s') is its soft
    /// advantage min Q(s, a) - V(s) plus the shaping γ Φ(s') - Φ(s) with
    /// Φ = -V, and EPIC does not see shaping; the others' [`Self::reward`].
    pub fn epic_reward(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        match &self.net {
            RewardNet::IqLearn(iq) => tch::no_grad(|| iq.advantage(obs, actions)),
            _ => self.reward(obs, actions),
        }
    }
}

/// IQ-Learn's networks, read back: the twin critics and the policy whose
/// soft value V(s) = E_π[min Q(s, a) - α log π(a|s)] the reward uses.
pub struct IqNets {
    critics: TwinQ,
    policy: PolicyNet,
    gamma: f64,
    temperature: f64,
}

/// Draws per state of a continuous policy's soft value (fixed, seeded, so
/// that the exported reward is a function).
const IQ_VALUE_DRAWS: usize = 16;

impl IqNets {
    /// Built as the server's SAC names them: `q1.*`, `q2.*` (and their
    /// `encoder.*`), `policy.*`.
    pub fn new(
        path: &nn::Path,
        obs_dim: usize,
        action_space: &Space,
        critic_hidden: &[usize],
        policy: &PolicyArch,
        (gamma, temperature): (f64, f64),
        rng: &mut Pcg64,
    ) -> Self {
        // The critics read frames as the policy does (SAC builds them so).
        let observations = (obs_dim, policy.encoder.as_ref());
        let critics = TwinQ::new(path, observations, action_space, critic_hidden, Activation::Relu, rng);
        let policy = PolicyNet::new(&(path / "policy"), policy, rng);
        Self { critics, policy, gamma, temperature }
    }

    fn min_q(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        self.critics.min_q(obs, actions)
    }

    /// V(s), `[n]`: exact for discrete actions, else the mean of
    /// [`IQ_VALUE_DRAWS`] draws from a generator seeded 0.
    pub fn soft_value(&self, obs: &Tensor) -> Tensor {
        let alpha = self.temperature;
        match self.policy.dist(obs) {
            Dist::Categorical { log_probs } => {
                let q = self.critics.min_all(obs);
                (log_probs.exp() * (q - &log_probs * alpha)).sum_dim_intlist(-1, false, Kind::Float)
            }
            dist => {
                let mut rng = Pcg64::seed_from_u64(0);
                let (n, d) = (obs.size()[0] as usize, self.policy.arch.action_space.flat_dim());
                let mut total = obs.zeros_like().narrow(1, 0, 1).squeeze_dim(1);
                for _ in 0..IQ_VALUE_DRAWS {
                    let (actions, log_prob) = dist.rsample(&standard_normal(&mut rng, n, d, obs.device()));
                    total += self.min_q(obs, &actions) - log_prob * alpha;
                }
                total / IQ_VALUE_DRAWS as f64
            }
        }
    }

    /// r(s, a, s') = min Q(s, a) - γ (1 - done) V(s'), `[n]`.
    pub fn reward(&self, obs: &Tensor, actions: &Tensor, next_obs: &Tensor, dones: &Tensor) -> Tensor {
        self.min_q(obs, actions) - (-dones + 1.0) * self.soft_value(next_obs) * self.gamma
    }

    /// min Q(s, a) - V(s), `[n]`.
    pub fn advantage(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        self.min_q(obs, actions) - self.soft_value(obs)
    }
}

/// The metadata of a reward.safetensors file for `arch`.
pub fn reward_metadata(arch: &RewardArch) -> HashMap<String, String> {
    let mut meta = HashMap::new();
    meta.insert("format".to_string(), REWARD_FORMAT.to_string());
    meta.insert("arch".to_string(), serde_json::to_string(arch).expect("archs serialize"));
    meta
}

// ------------------------------------------------------- weight transfer ----

/// Weights that cannot be written, read, or loaded into a network.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The safetensors layer failed: not a safetensors file, a metadata
    /// entry missing, or a tensor of another dtype than f32.
    #[error(transparent)]
    File(#[from] TensorFileError),
    /// A file that does not fit the network: another format or arch, other
    /// tensor names, count or shapes, or non-finite values.
    #[error("weights do not fit the network: {0}")]
    Mismatch(String),
    /// libtorch failed.
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
}

/// Every variable of `vs` (trainable or not) as safetensors bytes, names as
/// tch gives them (`net.layer0.weight`, ...), loadable by
/// `safetensors.torch.load_file`.
pub fn save_vars(vs: &nn::VarStore, metadata: HashMap<String, String>) -> Result<Vec<u8>, WeightsError> {
    save_tensors(&vs.variables(), metadata)
}

/// Named tensors as safetensors bytes, as [`save_vars`] writes them (to
/// join several stores' variables in one file under prefixes).
pub fn save_tensors(vars: &HashMap<String, Tensor>, metadata: HashMap<String, String>) -> Result<Vec<u8>, WeightsError> {
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    let mut data: Vec<(String, Vec<usize>, Vec<f32>)> = Vec::with_capacity(names.len());
    for name in names {
        let t = vars[name].to_device(Device::Cpu).to_kind(Kind::Float).contiguous();
        let shape = t.size().iter().map(|d| *d as usize).collect();
        let values = Vec::<f32>::try_from(t.view([-1]))?;
        data.push((name.clone(), shape, values));
    }
    let arrays: Vec<(&str, Vec<usize>, Array)> = data.iter().map(|(n, s, v)| (n.as_str(), s.clone(), Array::F32(v))).collect();
    Ok(safetensors_io::encode(&arrays, metadata)?)
}

/// Copies weights saved by [`save_vars`] into `vs`; every variable must be
/// present with the same shape, and nothing else may be.
pub fn load_vars(vs: &mut nn::VarStore, bytes: &[u8]) -> Result<(), WeightsError> {
    let file = TensorFile::parse(bytes)?;
    let mut vars = vs.variables();
    let names = file.names();
    if names.len() != vars.len() {
        return Err(WeightsError::Mismatch(format!("{} tensors in file, {} in network", names.len(), vars.len())));
    }
    tch::no_grad(|| {
        for name in names {
            let Some(var) = vars.get_mut(&name) else {
                return Err(WeightsError::Mismatch(format!("unexpected tensor '{name}'")));
            };
            let (shape, values) = file.f32(&name)?;
            let want: Vec<usize> = var.size().iter().map(|d| *d as usize).collect();
            if shape != want {
                return Err(WeightsError::Mismatch(format!("'{name}' has shape {shape:?}, network expects {want:?}")));
            }
            if values.iter().any(|v| !v.is_finite()) {
                return Err(WeightsError::Mismatch(format!("'{name}' holds non-finite values")));
            }
            let dims: Vec<i64> = want.iter().map(|d| *d as i64).collect();
            var.f_copy_(&Tensor::from_slice(&values).view(dims.as_slice()).to_device(var.device()))?;
        }
        Ok(())
    })
}

// ------------------------------------------------------- acting ----

/// A policy network that acts: the worker's local copy of the learner's
/// policy. Sampling happens here in Rust with a seeded generator (not torch's
/// global one), so a task's rollouts are reproducible whatever else runs in
/// the process.
pub struct TorchPolicy {
    _vs: nn::VarStore,
    net: PolicyNet,
    device: Device,
    rng: Pcg64,
    deterministic: bool,
}

impl TorchPolicy {
    /// The policy `arch` describes, on `device`, with the weights
    /// [`save_vars`] wrote (which must match as [`load_vars`] says). It
    /// samples, from a stream seeded 0, until [`TorchPolicy::configure`].
    pub fn from_weights(arch: &PolicyArch, weights: &[u8], device: Device) -> Result<Self, WeightsError> {
        let mut vs = nn::VarStore::new(device);
        // The initial weights are overwritten at once.
        let net = PolicyNet::new(&vs.root(), arch, &mut Pcg64::seed_from_u64(0));
        load_vars(&mut vs, weights)?;
        Ok(Self { _vs: vs, net, device, rng: Pcg64::seed_from_u64(0), deterministic: false })
    }

    /// The architecture the policy was built from.
    pub fn arch(&self) -> &PolicyArch {
        &self.net.arch
    }

    /// Re-seeds the sampling stream with `seed` and chooses, for the
    /// following `act` calls, sampling (false) or the distribution's mode
    /// (true); either way the log-probabilities are those of the actions
    /// taken.
    pub fn configure(&mut self, seed: u64, deterministic: bool) {
        self.rng = Pcg64::seed_from_u64(seed);
        self.deterministic = deterministic;
    }
}

/// Samples from (or takes the mode of) one batch of action distributions.
fn choose_actions(dist: &Dist, rng: &mut Pcg64, deterministic: bool, n: usize, actions: &mut [f32], log_probs: &mut [f32]) {
    match dist {
        Dist::Categorical { log_probs: lp } => {
            let k = lp.size()[1] as usize;
            let lp: Vec<f32> = Vec::try_from(lp.to_device(Device::Cpu).contiguous().view([-1])).expect("float log-probs");
            for i in 0..n {
                let row = &lp[i * k..(i + 1) * k];
                let choice = if deterministic {
                    (0..k).fold(0, |best, j| if row[j] > row[best] { j } else { best })
                } else {
                    let u: f32 = rng.random();
                    let mut acc = 0f32;
                    let mut pick = k - 1;
                    for (j, l) in row.iter().enumerate() {
                        acc += l.exp();
                        if u < acc {
                            pick = j;
                            break;
                        }
                    }
                    pick
                };
                actions[i] = choice as f32;
                log_probs[i] = row[choice];
            }
        }
        Dist::Gaussian { mean, log_std } => choose_gaussian(mean, log_std, None, rng, deterministic, n, actions, log_probs),
        Dist::Squashed { mean, log_std, center, half } => {
            let squash = (floats(center), floats(half));
            choose_gaussian(mean, log_std, Some(squash), rng, deterministic, n, actions, log_probs)
        }
    }
}

fn floats(t: &Tensor) -> Vec<f32> {
    Vec::try_from(t.to_device(Device::Cpu).contiguous().view([-1])).expect("float tensor")
}

/// Samples (or takes the mean of) a batch of Gaussians, squashed into
/// `center ± half` when given.
#[allow(clippy::too_many_arguments)]
fn choose_gaussian(
    mean: &Tensor,
    log_std: &Tensor,
    squash: Option<(Vec<f32>, Vec<f32>)>,
    rng: &mut Pcg64,
    deterministic: bool,
    n: usize,
    actions: &mut [f32],
    log_probs: &mut [f32],
) {
    let d = mean.size()[1] as usize;
    let (mean, log_std) = (floats(mean), floats(log_std));
    for (i, log_prob) in log_probs[..n].iter_mut().enumerate() {
        let mut lp = 0f64;
        for idx in i * d..(i + 1) * d {
            let z: f64 = if deterministic { 0.0 } else { rng.sample(StandardNormal) };
            let u = mean[idx] as f64 + z * (log_std[idx] as f64).exp();
            lp += -0.5 * z * z - log_std[idx] as f64 - LOG_SQRT_2PI;
            actions[idx] = match &squash {
                None => u as f32,
                Some((center, half)) => {
                    let (y, h) = (u.tanh(), half[idx % d] as f64);
                    lp -= (h * (1.0 - y * y) + SQUASH_EPS).ln();
                    (center[idx % d] as f64 + h * y) as f32
                }
            };
        }
        *log_prob = lp as f32;
    }
}

/// A standard normal sampler (Box-Muller), to avoid a dependency for one
/// distribution.
struct StandardNormal;

impl rand::distr::Distribution<f64> for StandardNormal {
    fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        let u1: f64 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

impl ActionSource for TorchPolicy {
    fn act(&mut self, observations: &[f32], n: usize, actions: &mut [f32], log_probs: &mut [f32]) {
        let dist = tch::no_grad(|| self.net.dist(&obs_tensor(observations, self.net.arch.obs_dim, self.device)));
        choose_actions(&dist, &mut self.rng, self.deterministic, n, actions, log_probs);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orthogonal_init_is_orthogonal_scaled_and_seeded() {
        for (rows, cols) in [(8, 3), (3, 8), (5, 5)] {
            let w = orthogonal(rows, cols, 2.0, &mut Pcg64::seed_from_u64(7));
            assert_eq!(w.size(), [rows as i64, cols as i64]);
            // W Wᵀ = 4 I for wide matrices, Wᵀ W = 4 I for tall ones.
            let gram = if rows < cols { w.matmul(&w.t_copy()) } else { w.t_copy().matmul(&w) };
            let n = rows.min(cols) as i64;
            let off = (gram - Tensor::eye(n, (Kind::Float, Device::Cpu)) * 4.0).abs().max().double_value(&[]);
            assert!(off < 1e-5, "{rows}x{cols}: {off}");
        }
        let a = orthogonal(4, 4, 1.0, &mut Pcg64::seed_from_u64(7));
        let b = orthogonal(4, 4, 1.0, &mut Pcg64::seed_from_u64(7));
        let c = orthogonal(4, 4, 1.0, &mut Pcg64::seed_from_u64(8));
        assert_eq!(a.abs_diff(&b), 0.0);
        assert!(a.abs_diff(&c) > 0.1);
    }

    trait AbsDiff {
        fn abs_diff(&self, other: &Tensor) -> f64;
    }

    impl AbsDiff for Tensor {
        fn abs_diff(&self, other: &Tensor) -> f64 {
            (self - other).abs().max().double_value(&[])
        }
    }

    #[test]
    fn one_hot_encoding_of_discrete_actions() {
        let a = Tensor::from_slice(&[2f32, 0.0, 1.0]).view([3, 1]);
        let enc = encode_actions(&a, &Space::Discrete { n: 3 });
        let v: Vec<f32> = Vec::try_from(enc.view([-1])).unwrap();
        assert_eq!(v, vec![0., 0., 1., 1., 0., 0., 0., 1., 0.]);
    }

    #[test]
    fn categorical_log_prob_and_entropy() {
        let logits = Tensor::from_slice(&[0f32, (3f32).ln()]).view([1, 2]);
        let dist = Dist::Categorical { log_probs: logits.log_softmax(-1, Kind::Float) };
        // probs (0.25, 0.75)
        let lp = dist.log_prob(&Tensor::from_slice(&[1f32]).view([1, 1])).double_value(&[0]);
        assert!((lp - 0.75f64.ln()).abs() < 1e-6);
        let h = dist.entropy().double_value(&[0]);
        assert!((h - -(0.25 * 0.25f64.ln() + 0.75 * 0.75f64.ln())).abs() < 1e-6);
    }

    #[test]
    fn gaussian_log_prob_matches_formula() {
        let dist = Dist::Gaussian {
            mean: Tensor::from_slice(&[1f32, 0.0]).view([1, 2]),
            log_std: Tensor::from_slice(&[0f32, (2f32).ln()]).view([1, 2]),
        };
        let lp = dist.log_prob(&Tensor::from_slice(&[2f32, 1.0]).view([1, 2])).double_value(&[0]);
        let want = (-0.5 - LOG_SQRT_2PI) + (-0.5 * 0.25 - 2f64.ln() - LOG_SQRT_2PI);
        assert!((lp - want).abs() < 1e-5, "{lp} vs {want}");
    }

    #[test]
    fn kl_divergences_match_hand_computation() {
        // KL((0.25, 0.75) || (0.5, 0.5)) = 0.25 ln 0.5 + 0.75 ln 1.5.
        let p = Dist::Categorical { log_probs: Tensor::from_slice(&[0.25f32, 0.75]).log().view([1, 2]) };
        let q = Dist::Categorical { log_probs: Tensor::from_slice(&[0.5f32, 0.5]).log().view([1, 2]) };
        let want = 0.25 * 0.5f64.ln() + 0.75 * 1.5f64.ln();
        assert!((p.kl(&q).double_value(&[0]) - want).abs() < 1e-6);
        assert!(p.kl(&p.detach()).double_value(&[0]).abs() < 1e-7);
        // N(0, 1) to N(1, 2²): ln 2 + (1 + 1) / 8 - 1/2.
        let a = Dist::Gaussian { mean: Tensor::from_slice(&[0f32]).view([1, 1]), log_std: Tensor::from_slice(&[0f32]).view([1, 1]) };
        let b = Dist::Gaussian { mean: Tensor::from_slice(&[1f32]).view([1, 1]), log_std: Tensor::from_slice(&[2f32.ln()]).view([1, 1]) };
        let want = 2f64.ln() + 2.0 / 8.0 - 0.5;
        assert!((a.kl(&b).double_value(&[0]) - want).abs() < 1e-6);
    }

    #[test]
    fn running_norm_matches_batch_statistics() {
        let vs = nn::VarStore::new(Device::Cpu);
        let mut norm = RunningNorm::new(&vs.root(), 1);
        norm.update(&Tensor::from_slice(&[1f32, 2.0]).view([2, 1]));
        norm.update(&Tensor::from_slice(&[3f32, 4.0, 5.0]).view([3, 1]));
        // mean 3, population variance 2 of 1..5
        assert!((norm.mean.double_value(&[0]) - 3.0).abs() < 1e-6);
        assert!((norm.var.double_value(&[0]) - 2.0).abs() < 1e-6);
    }

    #[test]
    fn a_squashed_gaussian_has_the_change_of_variables_log_prob() {
        // Bounds [0, 4]: center 2, half range 2; mean 0.5, std 0.5.
        let t = |v: f32| Tensor::from_slice(&[v]).view([1, 1]);
        let dist = Dist::Squashed { mean: t(0.5), log_std: t(0.5f32.ln()), center: t(2.0), half: t(2.0) };
        // a = 3: y = 0.5, u = atanh(0.5) = 0.549306, z = 0.098612;
        // log N = -z^2/2 - ln 0.5 - ln sqrt(2 pi) = -0.230654;
        // log |da/du| = ln(2 (1 - 0.25)) = ln 1.5 = 0.405465.
        let want = -0.230654 - 0.405465;
        let log_prob = dist.log_prob(&t(3.0)).double_value(&[0]);
        assert!((log_prob - want).abs() < 1e-5, "{log_prob} vs {want}");
        let (action, sampled) = dist.rsample(&t(0.098612));
        assert!((action.double_value(&[0, 0]) - 3.0).abs() < 1e-5);
        assert!((sampled.double_value(&[0]) - want).abs() < 1e-5);
        // The mode: 2 + 2 tanh(0.5).
        assert!((dist.mode().double_value(&[0, 0]) - 2.924234).abs() < 1e-5);
    }

    #[test]
    fn a_squashed_policy_acts_inside_its_bounds_with_the_log_prob_of_what_it_did() {
        let arch = PolicyArch {
            obs_dim: 2,
            action_space: Space::vector(vec![-1.0, 0.0], vec![1.0, 10.0]),
            hidden: vec![8],
            activation: Activation::Tanh,
            state_dependent_std: true,
            init_log_std: 1.0,
            normalize_observations: false,
            squash: true,
            encoder: None,
        };
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PolicyNet::new(&vs.root(), &arch, &mut Pcg64::seed_from_u64(1));
        let mut policy = TorchPolicy::from_weights(&arch, &save_vars(&vs, HashMap::new()).unwrap(), Device::Cpu).unwrap();
        policy.configure(3, false);
        let obs: Vec<f32> = (0..64).map(|i| (i as f32 * 0.37).sin()).collect();
        let (mut actions, mut log_probs) = (vec![0f32; 64], vec![0f32; 32]);
        policy.act(&obs, 32, &mut actions, &mut log_probs);
        for a in actions.chunks(2) {
            assert!(a[0].abs() <= 1.0 && (0.0..=10.0).contains(&a[1]), "{a:?}");
        }
        let recomputed = net.dist(&obs_tensor(&obs, 2, Device::Cpu)).log_prob(&Tensor::from_slice(&actions).view([32, 2]));
        let recomputed: Vec<f32> = Vec::try_from(recomputed).unwrap();
        for (sampled, again) in log_probs.iter().zip(&recomputed) {
            // atanh near the bounds loses digits in f32.
            assert!((sampled - again).abs() < 2e-3 * sampled.abs().max(1.0), "{sampled} vs {again}");
        }
    }

    #[test]
    fn weights_round_trip_and_reject_wrong_shapes() {
        let arch = PolicyArch {
            obs_dim: 4,
            action_space: Space::Discrete { n: 2 },
            hidden: vec![8],
            activation: Activation::Tanh,
            state_dependent_std: false,
            init_log_std: 0.0,
            normalize_observations: false,
            squash: false,
            encoder: None,
        };
        let vs = nn::VarStore::new(Device::Cpu);
        let net = PolicyNet::new(&vs.root(), &arch, &mut Pcg64::seed_from_u64(1));
        let bytes = save_vars(&vs, HashMap::new()).unwrap();
        let mut policy = TorchPolicy::from_weights(&arch, &bytes, Device::Cpu).unwrap();
        let obs = [0.1f32, -0.2, 0.3, 0.0];
        let want = match net.dist(&obs_tensor(&obs, 4, Device::Cpu)) {
            Dist::Categorical { log_probs } => log_probs.argmax(-1, false).int64_value(&[0]),
            _ => unreachable!(),
        };
        policy.configure(0, true);
        let (mut a, mut lp) = ([0f32], [0f32]);
        policy.act(&obs, 1, &mut a, &mut lp);
        assert_eq!(a[0] as i64, want);
        let wider = PolicyArch { hidden: vec![16], ..arch };
        assert!(TorchPolicy::from_weights(&wider, &bytes, Device::Cpu).is_err());
    }
}
