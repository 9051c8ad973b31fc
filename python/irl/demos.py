"""Demo files (docs/DEMOS.md, format irl-demos/1) from and to numpy arrays.

Record demonstrations in your own simulator, write them with `write`, and
submit them with a job (irl.client.Client.submit(demos=...)); here three
episodes of random play in gymnasium's CartPole, which a behavioural
cloning job then learns from:

    >>> import gymnasium, numpy as np
    >>> from irl import Client, state_name
    >>> from irl.demos import Episode, read, write
    >>> from irl.spaces import Space
    >>> env, rng = gymnasium.make("CartPole-v1"), np.random.default_rng(0)
    >>> episodes = []
    >>> for seed in range(3):  # your simulator and demonstrator here
    ...     obs, _ = env.reset(seed=seed)
    ...     rows, actions, rewards, done = [], [], [], False
    ...     while not done:
    ...         action = int(rng.integers(2))
    ...         rows.append(obs)
    ...         actions.append(action)
    ...         obs, reward, terminated, truncated, _ = env.step(action)
    ...         rewards.append(reward)
    ...         done = terminated or truncated
    ...     episodes.append(Episode(observations=np.array(rows), actions=np.array(actions),
    ...                             rewards=np.array(rewards), final_observation=obs, terminated=terminated))
    >>> write("cartpole-random.safetensors", episodes, env_id="CartPole-v1",
    ...       observation_space=Space.from_gymnasium(env.observation_space),
    ...       action_space=Space.from_gymnasium(env.action_space))
    >>> demos = read("cartpole-random.safetensors")
    >>> len(demos.episodes), demos.action_space
    (3, Space(Discrete(2)))
    >>> job = {"algo": "bc", "seed": 1, "env": {"id": "CartPole-v1"},
    ...        "demos": {"episodes": 3},  # no path: the demos go with the job
    ...        "bc": {"gradient_steps": 200},  # a quick clone; the default takes a minute
    ...        "eval": {"episodes": 2, "final_episodes": 2, "random_episodes": 2}}
    >>> client = Client()
    >>> job_id = client.submit(job, demos="cartpole-random.safetensors")
    >>> state_name(client.wait(job_id).state)
    'succeeded'

Infinite space bounds are written as JSON null (JSON has no infinity) and
read back as -inf (low) and +inf (high). Every number in the arrays must be
finite, as the server refuses a file with a NaN or an infinity.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Union

import numpy as np
from safetensors.numpy import save, load

from .spaces import Space

FORMAT = "irl-demos/1"
METRIC_PREFIX = "episode_metric."


@dataclass
class Episode:
    """One whole episode: T steps."""

    observations: np.ndarray  # [T, obs_dim]
    actions: np.ndarray  # [T] indices (Discrete) or [T, act_dim] (Box), unclipped
    rewards: np.ndarray  # [T], the environment's
    final_observation: np.ndarray  # [obs_dim], after the last action
    terminated: bool  # False: cut by the time limit
    log_probs: Optional[np.ndarray] = None  # [T], the demonstrator's log pi(a|s) if known
    metrics: Dict[str, float] = field(default_factory=dict)  # e.g. {"success": 1.0}

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def total_reward(self) -> float:
        return float(np.sum(self.rewards))


@dataclass
class Demos:
    env_id: str
    observation_space: Space
    action_space: Space
    episodes: List[Episode]


def to_bytes(episodes: Sequence[Episode], env_id: str, observation_space: Space, action_space: Space) -> bytes:
    """The demo file's bytes; ValueError naming the episode and array if an
    episode does not fit the spaces."""
    if not episodes:
        raise ValueError("a demo file holds at least one episode")
    obs_dim = observation_space.flat_dim
    columns: Dict[str, list] = {k: [] for k in ("observations", "actions", "next_observations", "rewards", "log_probs")}
    lengths, terminated = [], []
    for i, ep in enumerate(episodes):
        obs, acts, rews, last, lps = _checked(i, ep, obs_dim, action_space)
        columns["observations"].append(obs)
        columns["next_observations"].append(np.concatenate([obs[1:], last[None, :]], axis=0))
        columns["actions"].append(acts)
        columns["rewards"].append(rews)
        columns["log_probs"].append(lps)
        lengths.append(len(rews))
        terminated.append(1 if ep.terminated else 0)
    arrays = {k: np.ascontiguousarray(np.concatenate(v, axis=0)) for k, v in columns.items()}
    if observation_space.has_frames:
        finals = np.stack([np.asarray(ep.final_observation, dtype=np.float32).reshape(-1) for ep in episodes])
        steps = arrays.pop("observations")
        del arrays["next_observations"]
        arrays.update(_framed(observation_space, steps, finals))
    arrays["episode_lengths"] = np.asarray(lengths, dtype=np.int64)
    arrays["terminated"] = np.asarray(terminated, dtype=np.uint8)
    for name in episodes[0].metrics:
        if all(name in ep.metrics for ep in episodes):
            arrays[METRIC_PREFIX + name] = np.asarray([ep.metrics[name] for ep in episodes], dtype=np.float32)
    metadata = {
        "format": FORMAT,
        "env_id": env_id,
        "observation_space": json.dumps(observation_space.to_json()),
        "action_space": json.dumps(action_space.to_json()),
    }
    return save(arrays, metadata=metadata)


# A framed file's arrays of the steps' observations and of each episode's
# last one, part by part: `<prefix>.<key>`, or `<prefix>` for one box.
STEPS, FINALS = "observations", "final_observations"


def _name(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if key else prefix


def _framed(space: Space, steps: np.ndarray, finals: np.ndarray) -> Dict[str, np.ndarray]:
    """A framed space's observations part by part, in each part's dtype and
    shape (irl_core::demos): the steps' and the episodes' final ones."""
    arrays, offset = {}, 0
    for key, part in space.parts():
        width = part.flat_dim
        dtype = np.uint8 if part.dtype == "uint8" else np.float32
        for name, rows in ((_name(STEPS, key), steps), (_name(FINALS, key), finals)):
            values = rows[:, offset:offset + width]
            if dtype is np.uint8:
                values = np.clip(np.round(values), 0, 255)
            arrays[name] = np.ascontiguousarray(values.astype(dtype).reshape((len(rows),) + part.element_shape))
        offset += width
    return arrays


def _unframed(space: Space, arrays: Dict[str, np.ndarray], prefix: str) -> np.ndarray:
    """The flat float32 rows of a framed file's STEPS or FINALS arrays."""
    parts = [arrays[_name(prefix, key)] for key, _ in space.parts()]
    return np.concatenate([p.reshape(len(p), -1).astype(np.float32) for p in parts], axis=1)


def _checked(i: int, ep: Episode, obs_dim: int, action_space: Space):
    where = f"episode {i}"
    rews = np.asarray(ep.rewards, dtype=np.float32).reshape(-1)
    t = len(rews)
    if t == 0:
        raise ValueError(f"{where}: no steps")
    obs = np.asarray(ep.observations, dtype=np.float32).reshape(t, -1)
    if obs.shape[1] != obs_dim:
        raise ValueError(f"{where}: observations have {obs.shape[1]} numbers, the space {obs_dim}")
    last = np.asarray(ep.final_observation, dtype=np.float32).reshape(-1)
    if last.shape[0] != obs_dim:
        raise ValueError(f"{where}: final_observation has {last.shape[0]} numbers, the space {obs_dim}")
    if action_space.is_discrete:
        acts = np.asarray(ep.actions).reshape(-1)
        if len(acts) != t or np.any(acts != np.round(acts)) or acts.min() < 0 or acts.max() >= action_space.n:
            raise ValueError(f"{where}: actions must be {t} indices in 0..{action_space.n}")
        acts = acts.astype(np.int64)
    else:
        acts = np.asarray(ep.actions, dtype=np.float32).reshape(t, -1)
        if acts.shape[1] != action_space.flat_dim:
            raise ValueError(f"{where}: actions have {acts.shape[1]} numbers, the space {action_space.flat_dim}")
    lps = np.zeros(t, np.float32) if ep.log_probs is None else np.asarray(ep.log_probs, dtype=np.float32).reshape(-1)
    if len(lps) != t:
        raise ValueError(f"{where}: {len(lps)} log_probs for {t} steps")
    for name, array in (("observations", obs), ("actions", acts), ("rewards", rews), ("final_observation", last), ("log_probs", lps)):
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{where}: {name} hold a NaN or an infinity")
    return obs, acts, rews, last, lps


def write(path: Union[str, Path], episodes: Sequence[Episode], env_id: str, observation_space: Space, action_space: Space) -> None:
    """Writes a demo file atomically (a temporary file, then a rename)."""
    data = to_bytes(episodes, env_id, observation_space, action_space)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)


def from_bytes(data: bytes) -> Demos:
    header_len = int.from_bytes(data[:8], "little")
    metadata = json.loads(data[8 : 8 + header_len]).get("__metadata__") or {}
    if metadata.get("format") != FORMAT:
        raise ValueError(f"format {metadata.get('format')!r} is not {FORMAT}")
    arrays = load(data)
    observation_space = Space.from_json(json.loads(metadata["observation_space"]))
    action_space = Space.from_json(json.loads(metadata["action_space"]))
    ends = np.cumsum(arrays["episode_lengths"])
    starts = np.concatenate([[0], ends[:-1]])
    metric_names = [k[len(METRIC_PREFIX) :] for k in arrays if k.startswith(METRIC_PREFIX)]
    if observation_space.has_frames:
        steps, finals = _unframed(observation_space, arrays, STEPS), _unframed(observation_space, arrays, FINALS)
    else:
        steps, finals = arrays["observations"], arrays["next_observations"][ends - 1]
    episodes = []
    for e, (a, b) in enumerate(zip(starts, ends)):
        episodes.append(
            Episode(
                observations=steps[a:b],
                actions=arrays["actions"][a:b],
                rewards=arrays["rewards"][a:b],
                final_observation=finals[e],
                terminated=bool(arrays["terminated"][e]),
                log_probs=arrays["log_probs"][a:b],
                metrics={m: float(arrays[METRIC_PREFIX + m][e]) for m in metric_names},
            )
        )
    return Demos(metadata["env_id"], observation_space, action_space, episodes)


def read(path: Union[str, Path]) -> Demos:
    return from_bytes(Path(path).read_bytes())
