"""Learned policies and rewards in numpy, computed as the Rust side does.

policy.safetensors (an exported job's artifact; the same tensors travel to
workers as PolicyWeights) holds a multilayer perceptron and its metadata:
"format" = "irl-policy/1", "arch" = JSON of the architecture:

    {"obs_dim": 4, "action_space": {...}, "hidden": [64, 64],
     "activation": "tanh" | "relu", "state_dependent_std": false,
     "init_log_std": 0.0, "normalize_observations": false}

The network, tensor by tensor (weights are [out, in]: y = x W^T + b):

    x  = clip((obs - obs_norm.mean) / sqrt(obs_norm.var + 1e-8), -10, 10)
         when normalize_observations, else obs
    h  = activation(x W_layer0^T + b_layer0), ... for net.layer0, net.layer1, ...
    out = h W_out^T + b_out                                   (net.out)

Discrete(n): out are logits; log pi(a|s) = log_softmax(out)[a]; the
deterministic action is the argmax. Box(d): a Gaussian with mean out[:d]
and log-std either the shared vector `log_std` or, with
state_dependent_std, clip(out[d:] + init_log_std, -20, 2); log pi(a|s) =
sum over d of -(a - mean)^2 / (2 std^2) - log std - log sqrt(2 pi); the
deterministic action is the mean. Actions are not clipped here: irl.worker
clips them to the Box before stepping an environment (as irl's own
environments clip), and demo files and trajectories carry them unclipped.

With "encoder" (observations with camera frames: {"observation_space":
the space, "cnn": {"layers": [{"channels", "kernel", "stride"}, ...],
"features": f}}), the network's input is not obs but the encoder's
features: each image part of the space (a box of shape [h, w, c], or a
uint8 one of [h, w]) is scaled to [0, 1] by its bounds, (x - low) / (high
- low), and read by its own convolutions under "encoder.<key>." (key
"frame" for a space that is one image): conv0, conv1, ... (weights [out,
in, k, k], no padding, the layer's stride, then ReLU, on the frame as
channels x height x width), then out (linear to f, ReLU). The features of
the frames come first, in the space's order, then every other column
(normalized by obs_norm, over those columns only, when
normalize_observations).

With "squash": true (SAC's policies), the Gaussian's draw u is squashed
into the box: a = center + half * tanh(u), center = (low + high) / 2,
half = (high - low) / 2; log pi(a|s) = log N(u) - sum over d of
log(half (1 - tanh(u)^2) + 1e-6); the deterministic action is
center + half * tanh(mean).

reward.safetensors: "format" = "irl-reward/1", "arch" = JSON with "kind":

    gail: logit = net([norm(s), onehot(a)]); reward = softplus(logit)
          ("neg_log_one_minus_d", -log(1 - D)), -softplus(-logit) ("log_d", log D)
          or the logit itself ("logit", DAC's, whose net takes a last input,
          the absorbing-state flag, 0 for real states: "absorbing_flag": true)
    airl: reward = g(norm(s)) (state_only) or g([norm(s), onehot(a)]);
          h, the shaping potential, is not part of the reward. Trained with
          an absorbing state ("absorbing_gamma": gamma), g takes the flag
          as a last input, 0 for real states
    gcl:  reward = -cost([norm(s), onehot(a), 0]) (the last input is the
          absorbing-state flag, 0 for real states)
    iq_learn: r(s, a, s') = min Q(s, a) - gamma (1 - done) V(s') from the twin
          critics q1, q2 (ReLU networks on the raw observation, one output
          per action) and the policy (its tensors under "policy."), with
          V(s) = sum over a of pi(a|s) (min Q(s, a) - temperature log pi(a|s));
          the reward of a lone (s, a) takes s' = s, done = 0, as `irl demos
          score` does (LearnedReward.transition for real transitions).
          Discrete actions only: a continuous policy's V(s) is an average
          over draws of irl's Rust generator, which numpy does not reproduce

where norm is the reward network's own obs_norm (always present) and
onehot(a) is the action index one-hot for Discrete spaces, the action
vector for boxes.

Where the arch has "absorbing_gamma" (AIRL with one; GCL), a terminal
transition's reward (LearnedReward.transition, done = 1) adds the value
of staying in the absorbing state for ever, gamma / (1 - gamma) r(s_a),
with r(s_a) the network on a zero state and action and the flag 1:
g(s_a), or -cost(s_a).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Dict, Optional, Tuple, Union

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load as load_bytes

from .spaces import Space

POLICY_FORMAT = "irl-policy/1"
REWARD_FORMAT = "irl-reward/1"
LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
SQUASH_EPS = 1e-6

Source = Union[str, Path, bytes]


def _read(source: Source) -> Tuple[Dict[str, np.ndarray], Dict[str, str]]:
    """Tensors and metadata of a safetensors file (a path or its bytes)."""
    if isinstance(source, (bytes, bytearray)):
        tensors = load_bytes(bytes(source))
        header_len = int.from_bytes(source[:8], "little")
        metadata = json.loads(source[8 : 8 + header_len]).get("__metadata__", {}) or {}
        return tensors, metadata
    with safe_open(str(source), "np") as f:
        return {k: f.get_tensor(k) for k in f.keys()}, f.metadata() or {}


class Mlp:
    """`prefix`.layer0, .layer1, ... with an activation, then `prefix`.out."""

    def __init__(self, tensors: Dict[str, np.ndarray], prefix: str, activation: str):
        pattern = re.compile(re.escape(prefix) + r"\.layer(\d+)\.weight$")
        indices = sorted(int(m.group(1)) for k in tensors if (m := pattern.match(k)))
        names = [f"{prefix}.layer{i}" for i in indices] + [f"{prefix}.out"]
        try:
            self.layers = [(tensors[f"{n}.weight"].astype(np.float64), tensors[f"{n}.bias"].astype(np.float64)) for n in names]
        except KeyError as missing:
            raise ValueError(f"the file has no tensor {missing}: not a network of this kind") from None
        if activation not in ("tanh", "relu"):
            raise ValueError(f"activation {activation!r}: expected 'tanh' or 'relu'")
        self.activation = np.tanh if activation == "tanh" else (lambda x: np.maximum(x, 0.0))

    @property
    def input_dim(self) -> int:
        return self.layers[0][0].shape[1]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        for i, (w, b) in enumerate(self.layers):
            x = x @ w.T + b
            if i < len(self.layers) - 1:
                x = self.activation(x)
        return x


class Normalizer:
    """Running input statistics stored with the weights (prefix.mean, .var)."""

    def __init__(self, tensors: Dict[str, np.ndarray], prefix: str):
        self.mean = tensors[f"{prefix}.mean"].astype(np.float64)
        self.var = tensors[f"{prefix}.var"].astype(np.float64)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.clip((x - self.mean) / np.sqrt(self.var + 1e-8), -10.0, 10.0)


def _frame_shape(space: Space) -> Optional[Tuple[int, int, int]]:
    shape = tuple(space.shape)
    if len(shape) == 3:
        return shape
    if len(shape) == 2 and space.dtype == "uint8":
        return shape + (1,)
    return None


def _conv2d(x: np.ndarray, weight: np.ndarray, bias: np.ndarray, stride: int) -> np.ndarray:
    """x [n, c, h, w], weight [o, c, k, k]: the valid convolution (torch's
    cross-correlation) at `stride`."""
    k = weight.shape[-1]
    windows = np.lib.stride_tricks.sliding_window_view(x, (k, k), axis=(2, 3))[:, :, ::stride, ::stride]
    return np.einsum("ncijkl,ockl->noij", windows, weight, optimize=True) + bias[None, :, None, None]


class Encoder:
    """How a network with an "encoder" arch reads observations (as
    irl_core::nets::ObsEncoder): frames through their convolutions, the
    rest through the optional running statistics."""

    def __init__(self, tensors: Dict[str, np.ndarray], prefix: str, arch: dict, input_dim: int, normalize: bool):
        space = Space.from_json(arch["observation_space"])
        layers = arch["cnn"]["layers"]
        low = np.concatenate([np.asarray(p.low, np.float64) for _, p in space.parts()])
        high = np.concatenate([np.asarray(p.high, np.float64) for _, p in space.parts()])
        self.frames, self.vector, offset = [], [], 0
        for key, part in space.parts():
            width, shape = part.flat_dim, _frame_shape(part)
            if shape is None:
                self.vector.append((offset, width))
            else:
                name = f"{prefix}encoder.{key or 'frame'}"
                span = slice(offset, offset + width)
                finite = (high[span] > low[span]) & np.isfinite(high[span] - low[span])
                inv_range = np.where(finite, 1.0 / np.where(finite, high[span] - low[span], 1.0), 1.0)
                convs = [(tensors[f"{name}.conv{i}.weight"].astype(np.float64), tensors[f"{name}.conv{i}.bias"].astype(np.float64),
                          int(layer["stride"])) for i, layer in enumerate(layers)]
                out = (tensors[f"{name}.out.weight"].astype(np.float64), tensors[f"{name}.out.bias"].astype(np.float64))
                self.frames.append((span, shape, np.where(np.isfinite(low[span]), low[span], 0.0), inv_range, convs, out))
            offset += width
        if input_dim > offset:
            self.vector.append((offset, input_dim - offset))
        vector_dim = sum(w for _, w in self.vector)
        self.normalizer = Normalizer(tensors, f"{prefix}obs_norm") if normalize and vector_dim else None
        self.width = len(self.frames) * int(arch["cnn"]["features"]) + vector_dim

    def __call__(self, x: np.ndarray) -> np.ndarray:
        columns = []
        for span, (h, w, c), low, inv_range, convs, (out_w, out_b) in self.frames:
            y = ((x[:, span] - low) * inv_range).reshape(-1, h, w, c).transpose(0, 3, 1, 2)
            for weight, bias, stride in convs:
                y = np.maximum(_conv2d(y, weight, bias, stride), 0.0)
            columns.append(np.maximum(y.reshape(len(x), -1) @ out_w.T + out_b, 0.0))
        if self.vector:
            vector = np.concatenate([x[:, o:o + w] for o, w in self.vector], axis=1)
            columns.append(self.normalizer(vector) if self.normalizer is not None else vector)
        return np.concatenate(columns, axis=1)


def _rows(x, width: int, what: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x.reshape(1, -1) if x.size == width else x.reshape(-1, 1)
    if x.ndim != 2 or x.shape[1] != width:
        raise ValueError(f"{what}: expected rows of {width} numbers, got shape {np.shape(x)}")
    return x


def encode_actions(actions, space: Space) -> np.ndarray:
    """Network encoding of flat actions: one-hot for Discrete, as is for boxes."""
    if space.is_discrete:
        index = np.asarray(actions).reshape(-1).astype(np.int64)
        if index.size and (index.min() < 0 or index.max() >= space.n):
            raise ValueError(f"actions outside Discrete({space.n})")
        return np.eye(space.n)[index]
    return _rows(actions, space.flat_dim, "actions")


class Policy:
    """A policy read from policy.safetensors (or PolicyWeights' bytes)."""

    def __init__(self, arch: dict, tensors: Dict[str, np.ndarray]):
        self.arch = arch
        self.obs_dim = int(arch["obs_dim"])
        self.action_space = Space.from_json(arch["action_space"])
        self.net = Mlp(tensors, "net", arch["activation"])
        normalize = bool(arch.get("normalize_observations"))
        self.encoder = Encoder(tensors, "", arch["encoder"], self.obs_dim, normalize) if arch.get("encoder") else None
        self.normalizer = Normalizer(tensors, "obs_norm") if normalize and self.encoder is None else None
        self.state_dependent_std = bool(arch.get("state_dependent_std", False))
        self.init_log_std = float(arch.get("init_log_std", 0.0))
        self.log_std = None
        self.squash = None
        if arch.get("squash"):
            low, high = np.asarray(self.action_space.low, np.float64), np.asarray(self.action_space.high, np.float64)
            self.squash = ((low + high) / 2.0, (high - low) / 2.0)
        if not self.action_space.is_discrete and not self.state_dependent_std:
            self.log_std = tensors["log_std"].astype(np.float64)
        width = self.encoder.width if self.encoder is not None else self.obs_dim
        if self.net.input_dim != width:
            raise ValueError(f"the network takes {self.net.input_dim} inputs, the arch says {width}")

    @staticmethod
    def load(source: Source, arch_json: Optional[str] = None) -> "Policy":
        """From a file or bytes; `arch_json` where the file has no "arch"
        metadata (the weights a worker receives)."""
        tensors, metadata = _read(source)
        arch = arch_json or metadata.get("arch")
        if arch is None:
            raise ValueError("no architecture: the file has no 'arch' metadata and none was given")
        if "format" in metadata and metadata["format"] != POLICY_FORMAT:
            raise ValueError(f"format {metadata['format']!r} is not {POLICY_FORMAT}")
        return Policy(json.loads(arch), tensors)

    def distribution(self, observations) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        """(log-probabilities [n, k], None) for Discrete; (mean, log_std)
        [n, d] each for boxes."""
        x = _rows(observations, self.obs_dim, "observations")
        if self.encoder is not None:
            x = self.encoder(x)
        elif self.normalizer is not None:
            x = self.normalizer(x)
        out = self.net(x)
        if self.action_space.is_discrete:
            shifted = out - out.max(axis=1, keepdims=True)
            return shifted - np.log(np.exp(shifted).sum(axis=1, keepdims=True)), None
        d = self.action_space.flat_dim
        if self.state_dependent_std:
            return out[:, :d], np.clip(out[:, d:] + self.init_log_std, -20.0, 2.0)
        return out, np.broadcast_to(self.log_std, out.shape)

    def log_prob(self, observations, actions) -> np.ndarray:
        """log pi(a|s) per row."""
        first, log_std = self.distribution(observations)
        if log_std is None:
            index = np.asarray(actions).reshape(-1).astype(np.int64)
            return first[np.arange(len(index)), index]
        a = _rows(actions, self.action_space.flat_dim, "actions")
        if self.squash is None:
            z = (a - first) / np.exp(log_std)
            return (-0.5 * z * z - log_std - LOG_SQRT_2PI).sum(axis=1)
        center, half = self.squash
        y = np.clip((a - center) / half, -1.0 + SQUASH_EPS, 1.0 - SQUASH_EPS)
        z = (np.arctanh(y) - first) / np.exp(log_std)
        return (-0.5 * z * z - log_std - LOG_SQRT_2PI).sum(axis=1) - _squash_log_det(y, half)

    def act(self, observations, rng: np.random.Generator, deterministic: bool = False) -> Tuple[np.ndarray, np.ndarray]:
        """Actions for a batch of observations and their log-probabilities:
        int64 indices [n] for Discrete, float32 [n, d] for boxes."""
        first, log_std = self.distribution(observations)
        if log_std is None:
            if deterministic:
                index = first.argmax(axis=1)
            else:
                cumulative = np.exp(first).cumsum(axis=1)
                u = rng.random((first.shape[0], 1)) * cumulative[:, -1:]
                index = np.minimum((cumulative <= u).sum(axis=1), first.shape[1] - 1)
            return index.astype(np.int64), first[np.arange(len(index)), index].astype(np.float32)
        z = np.zeros_like(first) if deterministic else rng.standard_normal(first.shape)
        actions = first + z * np.exp(log_std)
        log_probs = (-0.5 * z * z - log_std - LOG_SQRT_2PI).sum(axis=1)
        if self.squash is not None:
            center, half = self.squash
            y = np.tanh(actions)
            actions = center + half * y
            log_probs = log_probs - _squash_log_det(y, half)
        return actions.astype(np.float32), log_probs.astype(np.float32)


def _squash_log_det(y: np.ndarray, half: np.ndarray) -> np.ndarray:
    """log |da/du| of a = center + half tanh(u), summed, from y = tanh(u)."""
    return np.log(half * (1.0 - y * y) + SQUASH_EPS).sum(axis=1)


class LearnedReward:
    """A learned reward read from reward.safetensors."""

    def __init__(self, arch: dict, tensors: Dict[str, np.ndarray]):
        self.arch = arch
        self.kind = arch["kind"]
        self.obs_dim = int(arch["obs_dim"])
        self.action_space = Space.from_json(arch["action_space"])
        if arch.get("encoder") or (arch.get("policy") or {}).get("encoder"):
            raise ValueError("a reward whose networks read camera frames through a convolutional encoder: "
                             "the Python package reads MLP rewards only so far (irl's own `irl demos score` reads it)")
        if self.kind == "iq_learn":
            self.iq = _IqLearnReward(arch, tensors, self.action_space)
            return
        self.normalizer = Normalizer(tensors, "obs_norm")
        activation = arch["activation"]
        if self.kind == "gail":
            self.net = Mlp(tensors, "net", activation)
            if arch["reward"] not in ("neg_log_one_minus_d", "log_d", "logit"):
                raise ValueError(f"gail reward {arch['reward']!r}")
        elif self.kind == "airl":
            self.net = Mlp(tensors, "g", activation)
        elif self.kind == "gcl":
            self.net = Mlp(tensors, "cost", activation)
        else:
            raise ValueError(f"reward kind {self.kind!r}: expected gail, airl, gcl or iq_learn")

    @staticmethod
    def load(source: Source) -> "LearnedReward":
        tensors, metadata = _read(source)
        if metadata.get("format") != REWARD_FORMAT:
            raise ValueError(f"format {metadata.get('format')!r} is not {REWARD_FORMAT}")
        return LearnedReward(json.loads(metadata["arch"]), tensors)

    def __call__(self, observations, actions) -> np.ndarray:
        """The learned reward of each (observation, action) row."""
        if self.kind == "iq_learn":
            obs = _rows(observations, self.obs_dim, "observations")
            return self.iq.reward(obs, actions, obs, np.zeros(obs.shape[0]))
        s = self.normalizer(_rows(observations, self.obs_dim, "observations"))
        a = encode_actions(actions, self.action_space)
        if self.kind == "gail":
            # DAC's discriminator takes the absorbing-state flag last (0 here).
            flag = [np.zeros((s.shape[0], 1))] if self.arch.get("absorbing_flag") else []
            logit = self.net(np.concatenate([s, a, *flag], axis=1))[:, 0]
            if self.arch["reward"] == "neg_log_one_minus_d":
                return np.logaddexp(0.0, logit)
            if self.arch["reward"] == "logit":
                return logit
            return -np.logaddexp(0.0, -logit)
        if self.kind == "airl":
            flag = [np.zeros((s.shape[0], 1))] if "absorbing_gamma" in self.arch else []
            x = np.concatenate([s, *([] if self.arch["state_only"] else [a]), *flag], axis=1)
            return self.net(x)[:, 0]
        flag = np.zeros((s.shape[0], 1))
        return -self.net(np.concatenate([s, a, flag], axis=1))[:, 0]

    def absorbing_value(self) -> float:
        """What ending an episode is worth: gamma / (1 - gamma) r(s_a) where
        the reward learned an absorbing state ("absorbing_gamma"), else 0."""
        gamma = self.arch.get("absorbing_gamma")
        if gamma is None or self.kind not in ("airl", "gcl"):
            return 0.0
        width = self.obs_dim + (0 if self.kind == "airl" and self.arch["state_only"] else self.action_space.encoded_dim)
        row = np.zeros((1, width + 1))
        row[0, width] = 1.0
        r = self.net(row)[0, 0]
        return float(gamma / (1.0 - gamma) * (r if self.kind == "airl" else -r))

    def transition(self, observations, actions, next_observations, dones) -> np.ndarray:
        """The learned reward of each transition (s, a, s', done): IQ-Learn's
        min Q(s, a) - gamma (1 - done) V(s'); the others' (s, a) reward,
        plus `absorbing_value()` where done."""
        if self.kind != "iq_learn":
            ended = np.asarray(dones, dtype=np.float64).reshape(-1)
            return self(observations, actions) + ended * self.absorbing_value()
        obs = _rows(observations, self.obs_dim, "observations")
        next_obs = _rows(next_observations, self.obs_dim, "next_observations")
        return self.iq.reward(obs, actions, next_obs, np.asarray(dones, dtype=np.float64).reshape(-1))


class _IqLearnReward:
    """IQ-Learn's reward from its critics and policy (core/src/nets.rs IqNets)."""

    def __init__(self, arch: dict, tensors: Dict[str, np.ndarray], space: Space):
        if not space.is_discrete:
            raise ValueError(
                "an iq_learn reward of continuous actions: its V(s) averages draws of irl's Rust generator, "
                "which numpy does not reproduce; irl reads it (irl demos score, irl plot reward)"
            )
        self.space, self.gamma, self.temperature = space, float(arch["gamma"]), float(arch["temperature"])
        self.q1, self.q2 = Mlp(tensors, "q1", "relu"), Mlp(tensors, "q2", "relu")
        prefix = "policy."
        self.policy = Policy(arch["policy"], {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)})

    def _min_q(self, obs: np.ndarray) -> np.ndarray:
        return np.minimum(self.q1(obs), self.q2(obs))

    def soft_value(self, obs: np.ndarray) -> np.ndarray:
        """V(s) = E_pi[min Q(s, a) - temperature log pi(a|s)], exact over the actions."""
        log_pi, _ = self.policy.distribution(obs)
        return (np.exp(log_pi) * (self._min_q(obs) - self.temperature * log_pi)).sum(axis=1)

    def reward(self, obs: np.ndarray, actions, next_obs: np.ndarray, dones: np.ndarray) -> np.ndarray:
        index = np.argmax(encode_actions(actions, self.space), axis=1)
        q = self._min_q(obs)[np.arange(obs.shape[0]), index]
        return q - (1.0 - dones) * self.gamma * self.soft_value(next_obs)
