"""Minari datasets written and read by the minari package itself, for
tests/tests/datasets.rs (MINARI_DATASETS_PATH names the root):

    python minari_files.py make      # random CartPole and Pendulum play, hdf5 and arrow
    python minari_files.py broken    # an hdf5 dataset whose episode 1 has one action too few
    python minari_files.py same A B  # whether datasets A and B hold the same episodes
    python minari_files.py schema A B  # whether two imitation folders' Arrow columns have the same types

`make` writes the datasets with minari's own create_dataset_from_buffers and
prints, as JSON, what minari reads back from each (per episode: steps,
whether it terminated, sums of its arrays, first and last observation).
`same` prints {"episodes": n, "max_error": e} or fails naming the
difference.
"""
import json
import sys
from pathlib import Path

import gymnasium
import h5py
import minari
import numpy as np
import pyarrow as pa
from minari.data_collector import EpisodeBuffer

DATASETS = {"cartpole": ("CartPole-v1", 4, 500), "pendulum": ("Pendulum-v1", 3, 25)}


def episodes(env_id, count, max_steps, infos=True):
    env = gymnasium.make(env_id)
    env.action_space.seed(11)
    for seed in range(count):
        obs, _ = env.reset(seed=seed)
        rows, actions, rewards, terminations, truncations = [obs], [], [], [], []
        for step in range(max_steps):
            action = env.action_space.sample()
            obs, reward, terminated, truncated, _ = env.step(action)
            truncated = truncated or step == max_steps - 1
            rows.append(obs)
            actions.append(action)
            rewards.append(reward)
            terminations.append(terminated)
            truncations.append(truncated and not terminated)
            if terminated or truncated:
                break
        # A success info as minari's DataCollector keeps infos: the reset's
        # too, so T+1 of them; the last says whether the episode was cut
        # (survived) rather than ended. (Minari 0.5.4's Arrow layout cannot
        # read back a scalar info: hdf5 only.)
        success = [False] * len(rewards) + [bool(truncations[-1])]
        yield EpisodeBuffer(id=seed, observations=np.array(rows), actions=np.array(actions), rewards=rewards,
                            terminations=terminations, truncations=truncations,
                            infos={"is_success": np.array(success)} if infos else None)


def summary(dataset):
    return [{"steps": len(e), "terminated": bool(e.terminations[-1]), "obs_sum": float(np.sum(e.observations, dtype=np.float64)),
             "acts_sum": float(np.sum(e.actions, dtype=np.float64)), "rews_sum": float(np.sum(e.rewards, dtype=np.float64)),
             "first_obs": e.observations[0].tolist(), "last_obs": e.observations[-1].tolist(),
             "success": float(e.infos["is_success"][-1]) if "is_success" in e.infos else None} for e in dataset.iterate_episodes()]


def make():
    report = {}
    for name, (env_id, count, max_steps) in DATASETS.items():
        for data_format in ("hdf5", "arrow"):
            dataset_id = f"made/{name}-{data_format}-v0"
            minari.create_dataset_from_buffers(dataset_id, list(episodes(env_id, count, max_steps, data_format == "hdf5")), env=env_id,
                                               data_format=data_format, author="irl tests", description="random play")
            report[dataset_id] = {"env_id": env_id, "episodes": summary(minari.load_dataset(dataset_id))}
    print(json.dumps(report))


def broken():
    dataset_id = "made/broken-v0"
    dataset = minari.create_dataset_from_buffers(dataset_id, list(episodes("CartPole-v1", 3, 500)), env="CartPole-v1")
    with h5py.File(dataset.storage.data_path / "main_data.hdf5", "a") as f:
        actions = f["episode_1/actions"][:]
        del f["episode_1/actions"]
        f["episode_1/actions"] = actions[:-1]
    print(json.dumps({"dataset_id": dataset_id}))


def same(a, b):
    a, b = minari.load_dataset(a), minari.load_dataset(b)
    assert a.total_episodes == b.total_episodes, (a.total_episodes, b.total_episodes)
    assert a.observation_space == b.observation_space or np.allclose(a.observation_space.low, b.observation_space.low), (a.observation_space, b.observation_space)
    error = 0.0
    for x, y in zip(a.iterate_episodes(), b.iterate_episodes()):
        for field in ("terminations", "truncations"):
            assert np.array_equal(getattr(x, field), getattr(y, field)), (x.id, field)
        for field in ("observations", "actions", "rewards"):
            u, v = np.asarray(getattr(x, field), np.float64), np.asarray(getattr(y, field), np.float64)
            assert u.shape == v.shape, (x.id, field, u.shape, v.shape)
            error = max(error, float(np.max(np.abs(u - v) / np.maximum(1.0, np.abs(u)))))
    print(json.dumps({"episodes": a.total_episodes, "max_error": error, "env_id": b.env_spec.id}))


def schema(a, b):
    types = []
    for folder in (a, b):
        name = json.loads((Path(folder) / "state.json").read_text())["_data_files"][0]["filename"]
        with pa.memory_map(str(Path(folder) / name)) as source:
            types.append({f.name: str(f.type) for f in pa.ipc.open_stream(source).schema})
    print(json.dumps({"same": types[0] == types[1], "a": types[0], "b": types[1]}))


if __name__ == "__main__":
    {"make": make, "broken": broken, "same": same, "schema": schema}[sys.argv[1]](*sys.argv[2:])
