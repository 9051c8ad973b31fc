"""Demonstrations in the formats people already have, from and to irl's demo
files (docs/DEMOS.md): Minari datasets and imitation's trajectory folders.

Minari (minari.farama.org) keeps each episode's T+1 observations (the last
one comes after the final action), T actions, rewards, terminations and
truncations, as HDF5 or Arrow. Both layouts are read and written here by
minari's own storage classes (`pip install './python[datasets]'` from irl's
repository), so
whatever minari writes, this reads. imitation's `serialize.save` writes a
HuggingFace `datasets` folder, an Arrow stream with one row per trajectory
(`obs` with T+1 rows, `acts`, `infos`, `terminal`, and `rews` when the
trajectories carry rewards); it is read and written here with pyarrow
alone, since imitation itself pulls torch and stable-baselines3.

Ten random CartPole episodes to a Minari dataset and back:

    >>> import gymnasium, numpy as np
    >>> from irl.datasets import from_minari, to_minari
    >>> from irl.demos import Demos, Episode
    >>> from irl.spaces import Space
    >>> env, rng = gymnasium.make("CartPole-v1"), np.random.default_rng(0)
    >>> episodes = []
    >>> for seed in range(10):
    ...     obs, _ = env.reset(seed=seed)
    ...     rows, actions, rewards, done = [], [], [], False
    ...     while not done:
    ...         rows.append(obs)
    ...         actions.append(int(rng.integers(2)))
    ...         obs, reward, terminated, truncated, _ = env.step(actions[-1])
    ...         rewards.append(reward)
    ...         done = terminated or truncated
    ...     episodes.append(Episode(np.array(rows), np.array(actions), np.array(rewards), obs, terminated))
    >>> demos = Demos("CartPole-v1", Space.from_gymnasium(env.observation_space),
    ...               Space.from_gymnasium(env.action_space), episodes)
    >>> folder = to_minari(demos, "cartpole/random-v0", root="minari-datasets", data_format="arrow")
    >>> back = from_minari(folder)
    >>> back.env_id, len(back.episodes), sum(len(e) for e in back.episodes) == sum(len(e) for e in episodes)
    ('CartPole-v1', 10, True)

The same from the command line: `irl demos export FILE --to minari
--dataset-id ID` and `irl demos import --from minari ID_OR_FOLDER --out
FILE`, which run this module (`python -m irl.datasets --help`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import sys
import warnings
from pathlib import Path
from typing import Iterator, List, Optional, Tuple, Union

import numpy as np

from .spaces import Space

MINARI_FORMATS = ("hdf5", "arrow")
# Per-step info keys whose last value says whether the episode succeeded
# (gymnasium-robotics and stable-baselines3 name it so).
SUCCESS_INFO_KEYS = ("success", "is_success")


# --------------------------------------------------------------- minari --
def from_minari(dataset, env_id: Optional[str] = None):
    """A Minari dataset as irl's `Demos`. `dataset` is a `MinariDataset`, the
    dataset's folder (the one holding `data/`, or `data/` itself), or a
    dataset id in minari's local root ($MINARI_DATASETS_PATH or
    ~/.minari/datasets). `env_id` overrides the id the dataset's env_spec
    names (required if it names none). ValueError naming the dataset, the
    episode and the field if an episode does not fit."""
    from .demos import Demos

    data, where = _open_minari(dataset)
    spec = data.env_spec
    env_id = env_id or (spec.id if spec is not None else None)
    if not env_id:
        raise ValueError(f"{where}: its env_spec names no environment; give the env id (--env)")
    observation_space = _space(data.observation_space, where, "observation_space")
    if observation_space.is_discrete:
        raise ValueError(f"{where}: observation_space is Discrete: irl's observations are Box vectors")
    action_space = _space(data.action_space, where, "action_space")
    episodes = [_from_minari_episode(episode, where) for episode in data.iterate_episodes()]
    if not episodes:
        raise ValueError(f"{where}: no episodes")
    return Demos(env_id, observation_space, action_space, episodes)


def to_minari(demos, dataset_id: str, root: Union[str, Path, None] = None, data_format: str = "hdf5",
              author: Optional[str] = None, description: Optional[str] = None) -> Path:
    """Writes `demos` (`Demos`, or an irl demo file's path) as the Minari
    dataset `dataset_id` (`namespace/name-v0`) under `root` (default
    minari's local root), in `data_format` "hdf5" or "arrow"; returns the
    dataset's folder, which `minari.load_dataset(dataset_id)` reads when
    `root` is minari's. The env's id goes into the dataset's env_spec
    (gymnasium's own spec when gymnasium knows the id)."""
    import minari

    if data_format not in MINARI_FORMATS:
        raise ValueError(f"data_format {data_format!r}: expected one of {', '.join(MINARI_FORMATS)}")
    _check_dataset_id(dataset_id)
    demos = _demos(demos)
    buffers = [_to_minari_episode(i, episode, data_format) for i, episode in enumerate(demos.episodes)]
    with _minari_root(root), warnings.catch_warnings(), _removed_on_failure(dataset_id):
        # minari warns of every metadata field left empty (code_permalink,
        # author's e-mail, eval_env): not the user's to act on here.
        warnings.simplefilter("ignore", UserWarning)
        dataset = minari.create_dataset_from_buffers(
            dataset_id, buffers, observation_space=demos.observation_space.to_gymnasium(),
            action_space=demos.action_space.to_gymnasium(), data_format=data_format,
            algorithm_name="irl demos export", author=author, description=description,
        )
        dataset.storage.update_metadata({"env_spec": _env_spec(demos.env_id).to_json()})
        return Path(minari.storage.get_dataset_path(dataset_id))


DATASET_ID = re.compile(r"^(?:[A-Za-z0-9_.-]+/){0,2}[A-Za-z0-9_.-]+-v\d+$")


def _check_dataset_id(dataset_id: str) -> None:
    """Minari's id syntax, (namespace/)(env/)name-vN, checked before minari
    makes any folder (it makes the folder first, and an id with `..` would
    put it outside the root)."""
    if not DATASET_ID.match(dataset_id) or any(part in ("", ".", "..") for part in dataset_id.split("/")):
        raise ValueError(f"--dataset-id {dataset_id!r}: expected namespace/name-v0 (letters, digits, _ . -; a version -vN at the end)")


@contextlib.contextmanager
def _removed_on_failure(dataset_id: str) -> Iterator[None]:
    """A dataset folder minari made for an export that then failed is
    removed, so the id can be used again."""
    import shutil

    from minari.storage import get_dataset_path

    folder = Path(get_dataset_path(dataset_id))
    existed = folder.exists()
    try:
        yield
    except Exception:
        if not existed and folder.exists():
            shutil.rmtree(folder)
        raise


def _open_minari(dataset) -> Tuple[object, str]:
    from minari import MinariDataset, load_dataset

    if isinstance(dataset, MinariDataset):
        return dataset, f"minari dataset {dataset.id}"
    path = Path(dataset)
    if path.is_dir():
        data = path / "data" if (path / "data").is_dir() else path
        if not (data / "metadata.json").is_file():
            raise ValueError(f"{path}: not a Minari dataset folder (no data/metadata.json)")
        return MinariDataset(data), f"minari dataset {path}"
    try:
        return load_dataset(str(dataset)), f"minari dataset {dataset}"
    except FileNotFoundError:
        from minari.storage import get_dataset_path

        raise ValueError(f"{dataset}: neither a folder nor a dataset id in minari's local root ({get_dataset_path()})") from None


def _from_minari_episode(episode, where: str):
    from .demos import Episode

    where = f"{where}, episode {episode.id}"
    steps = len(episode.rewards)
    if steps == 0:
        raise ValueError(f"{where}: no steps")
    fields = {"observations": (episode.observations, steps + 1), "actions": (episode.actions, steps),
              "terminations": (episode.terminations, steps), "truncations": (episode.truncations, steps)}
    for name, (values, expected) in fields.items():
        if not isinstance(values, np.ndarray):
            raise ValueError(f"{where}: {name} are a {type(values).__name__}: irl takes arrays (Box or Discrete spaces)")
        if len(values) != expected:
            kept = "T+1 observations, the last after the final action" if name == "observations" else "one per step"
            raise ValueError(f"{where}: {len(values)} {name} for {steps} rewards (Minari keeps {kept})")
    ends = np.flatnonzero(np.logical_or(episode.terminations, episode.truncations))
    if ends.size and ends[0] != steps - 1:
        raise ValueError(f"{where}: terminations/truncations end it at step {ends[0]} of {steps}")
    observations = np.asarray(episode.observations).reshape(steps + 1, -1)
    return Episode(observations=observations[:steps], actions=episode.actions, rewards=episode.rewards,
                   final_observation=observations[steps], terminated=bool(episode.terminations[-1]),
                   metrics=_success(episode.infos or {}, steps))


def _success(infos: dict, steps: int) -> dict:
    """The episode's last success info: minari keeps T of them, or T+1 when
    the reset's info was recorded too (its DataCollector does)."""
    for key in SUCCESS_INFO_KEYS:
        values = infos.get(key)
        if isinstance(values, np.ndarray) and len(values) in (steps, steps + 1):
            return {"success": float(values[-1])}
    return {}


def _to_minari_episode(i: int, episode, data_format: str):
    """One episode as minari's buffer; its success metric, if it has one, as
    a `success` info of T+1 entries (as DataCollector keeps infos), in
    the hdf5 layout only: minari 0.5's Arrow layout cannot read a scalar
    info back."""
    from minari.data_collector import EpisodeBuffer

    steps = len(episode)
    infos = None
    if "success" in episode.metrics and data_format == "hdf5":
        infos = {"success": np.append(np.zeros(steps), episode.metrics["success"])}
    ends = np.zeros(steps, dtype=bool)
    ends[-1] = True
    observations = np.concatenate([np.asarray(episode.observations, dtype=np.float32),
                                   np.asarray(episode.final_observation, dtype=np.float32)[None, :]])
    return EpisodeBuffer(id=i, observations=observations, actions=np.asarray(episode.actions),
                         rewards=np.asarray(episode.rewards, dtype=np.float64),
                         terminations=ends & episode.terminated, truncations=ends & (not episode.terminated), infos=infos)


@contextlib.contextmanager
def _minari_root(root) -> Iterator[None]:
    """minari finds its datasets through $MINARI_DATASETS_PATH: set it for
    the call when a root is given."""
    if root is None:
        yield
        return
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(root).resolve())
    try:
        yield
    finally:
        if before is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def _env_spec(env_id: str):
    """gymnasium's spec for an id it knows (so minari's recover_environment
    works); else a spec that only names irl's environment."""
    import gymnasium

    try:
        return gymnasium.spec(env_id)
    except gymnasium.error.Error:
        return gymnasium.envs.registration.EnvSpec(id=env_id, entry_point=None)


# ------------------------------------------------------------ imitation --
def from_imitation(path: Union[str, Path], env_id: str, observation_space: Optional[Space] = None,
                   action_space: Optional[Space] = None):
    """imitation's trajectory folder (`imitation.data.serialize.save`) as
    irl's `Demos` for `env_id`. The folder keeps no spaces: give them, or
    they are gymnasium.make(env_id)'s. Trajectories without rewards get
    zeros. ValueError naming the folder, the trajectory and the field if a
    trajectory does not fit."""
    from .demos import Demos, Episode

    path, where = Path(path), f"imitation trajectories {path}"
    if observation_space is None or action_space is None:
        observation_space, action_space = _gymnasium_spaces(env_id, where)
    table = _read_hf_table(path, where)
    episodes: List[Episode] = []
    for i in range(table.num_rows):
        row = {name: table.column(name)[i] for name in table.column_names}
        episodes.append(_from_imitation_row(row, observation_space, action_space, f"{where}, trajectory {i}"))
    if not episodes:
        raise ValueError(f"{where}: no trajectories")
    return Demos(env_id, observation_space, action_space, episodes)


def _from_imitation_row(row: dict, observation_space: Space, action_space: Space, where: str):
    from .demos import Episode

    observations, actions = _nested(row["obs"], where, "obs"), _nested(row["acts"], where, "acts")
    steps = len(actions)
    if steps == 0:
        raise ValueError(f"{where}: no steps")
    if len(observations) != steps + 1:
        raise ValueError(f"{where}: {len(observations)} obs for {steps} acts (imitation keeps T+1 observations, the last after the final action)")
    width = observations.shape[1] if observations.ndim == 2 else 1
    if width != observation_space.flat_dim:
        raise ValueError(f"{where}: obs have {width} numbers, the observation space {observation_space.flat_dim}")
    act_width = actions.shape[1] if actions.ndim == 2 else 1
    if act_width != action_space.flat_dim:
        raise ValueError(f"{where}: acts have {act_width} numbers, the action space {action_space.flat_dim}")
    rewards = _nested(row["rews"], where, "rews") if "rews" in row else np.zeros(steps)
    if len(rewards) != steps:
        raise ValueError(f"{where}: {len(rewards)} rews for {steps} acts")
    actions = actions.reshape(steps) if action_space.is_discrete else actions.reshape(steps, -1)
    return Episode(observations=observations[:steps], actions=actions, rewards=rewards,
                   final_observation=observations[steps], terminated=bool(row["terminal"].as_py()))


def to_imitation(demos, path: Union[str, Path]) -> Path:
    """Writes `demos` (`Demos`, or an irl demo file's path) as the folder
    imitation's `serialize.load` reads: TrajectoryWithRew rows (obs with
    T+1 rows, acts, empty infos, terminal, rews). The folder must not
    exist yet; returns it."""
    import pyarrow as pa

    demos, path = _demos(demos), Path(path)
    if path.exists():
        raise ValueError(f"{path} exists already: imitation's folder is written new")
    path.mkdir(parents=True)
    discrete = demos.action_space.is_discrete
    columns = {"obs": [], "acts": [], "infos": [], "terminal": [], "rews": []}
    for episode in demos.episodes:
        observations = np.concatenate([np.asarray(episode.observations, np.float32),
                                       np.asarray(episode.final_observation, np.float32)[None, :]])
        columns["obs"].append(observations.tolist())
        columns["acts"].append(np.asarray(episode.actions, np.int64 if discrete else np.float32).tolist())
        columns["infos"].append(["{}"] * len(episode))
        columns["terminal"].append(bool(episode.terminated))
        columns["rews"].append(np.asarray(episode.rewards, np.float32).tolist())
    features = {"obs": _hf_list(_hf_list("float32")), "acts": _hf_list("int64" if discrete else _hf_list("float32")),
                "infos": _hf_list("string"), "terminal": _hf_value("bool"), "rews": _hf_list("float32")}
    schema = pa.schema([("obs", pa.list_(pa.list_(pa.float32()))),
                        ("acts", pa.list_(pa.int64()) if discrete else pa.list_(pa.list_(pa.float32()))),
                        ("infos", pa.list_(pa.string())), ("terminal", pa.bool_()), ("rews", pa.list_(pa.float32()))],
                       metadata={"huggingface": json.dumps({"info": {"features": features}})})
    data_file = "data-00000-of-00001.arrow"
    with pa.OSFile(str(path / data_file), "wb") as sink, pa.ipc.new_stream(sink, schema) as writer:
        writer.write_table(pa.table(columns, schema=schema))
    (path / "dataset_info.json").write_text(json.dumps({"citation": "", "description": "", "features": features, "homepage": "", "license": ""}, indent=2))
    state = {"_data_files": [{"filename": data_file}], "_fingerprint": "irl", "_format_columns": None, "_format_kwargs": {},
             "_format_type": None, "_output_all_columns": False, "_split": None}
    (path / "state.json").write_text(json.dumps(state, indent=2))
    return path


def _hf_value(dtype: str) -> dict:
    return {"dtype": dtype, "_type": "Value"}


def _hf_list(feature) -> dict:
    """A `datasets` list feature; "Sequence", which every datasets release
    since imitation's first reads (the newer "List" is 4.0's)."""
    return {"feature": _hf_value(feature) if isinstance(feature, str) else feature, "_type": "Sequence"}


def _nested(value, where: str, name: str) -> np.ndarray:
    """A list (or list of lists) cell of an Arrow table as a 1-D or 2-D
    array; ValueError naming the field if it is empty or ragged."""
    values = value.values
    if values is None or len(values) == 0:
        return np.zeros(0)
    if not hasattr(values, "flatten"):
        return np.asarray(values.to_numpy(zero_copy_only=False))
    widths = set(values.value_lengths().to_pylist())
    if len(widths) != 1:
        raise ValueError(f"{where}: {name} rows of {sorted(w for w in widths if w is not None)} numbers: all must be alike")
    return np.asarray(values.flatten().to_numpy(zero_copy_only=False)).reshape(len(values), -1)


def _read_hf_table(path: Path, where: str):
    import pyarrow as pa

    state = path / "state.json"
    if not state.is_file():
        raise ValueError(f"{where}: no state.json: not a folder that imitation's serialize.save wrote")
    files = [path / f["filename"] for f in json.loads(state.read_text()).get("_data_files", [])]
    if not files:
        raise ValueError(f"{where}: state.json lists no data files")
    tables = []
    for file in files:
        with pa.memory_map(str(file)) as source:
            tables.append(pa.ipc.open_stream(source).read_all())
    table = pa.concat_tables(tables)
    missing = [c for c in ("obs", "acts", "terminal") if c not in table.column_names]
    if missing:
        raise ValueError(f"{where}: no {', '.join(missing)} column (it has {', '.join(table.column_names)})")
    return table


def _gymnasium_spaces(env_id: str, where: str) -> Tuple[Space, Space]:
    import gymnasium

    try:
        env = gymnasium.make(env_id)
    except Exception as e:  # noqa: BLE001 - any failure means: the spaces must be given
        raise ValueError(f"{where}: imitation's files keep no spaces, and gymnasium.make({env_id!r}) failed ({e}): give them") from None
    return Space.from_gymnasium(env.observation_space), Space.from_gymnasium(env.action_space)


# ---------------------------------------------------------------- shared --
def _demos(demos):
    from .demos import Demos, read

    return demos if isinstance(demos, Demos) else read(demos)


def _space(space, where: str, name: str) -> Space:
    try:
        return Space.from_gymnasium(space)
    except ValueError as e:
        raise ValueError(f"{where}: {name}: {e}") from None


# ------------------------------------------------------------------- cli --
def main(argv: Optional[List[str]] = None) -> int:
    """`python -m irl.datasets import|export ...`, what `irl demos import
    --from minari|imitation` and `irl demos export --to ...` run."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "import":
            demos = _import(args)
            from .demos import write

            write(args.out, demos.episodes, demos.env_id, demos.observation_space, demos.action_space)
            steps = sum(len(e) for e in demos.episodes)
            print(f"imported {len(demos.episodes)} episodes ({steps} steps) of {demos.env_id} from {args.source} to {args.out}")
        elif args.to == "minari":
            if not args.dataset_id:
                raise ValueError("--to minari needs --dataset-id (namespace/name-v0)")
            folder = to_minari(args.file, args.dataset_id, root=args.root, data_format=args.data_format)
            print(f"wrote the Minari dataset {args.dataset_id} to {folder}")
        else:
            if not args.out:
                raise ValueError("--to imitation needs --out FOLDER")
            print(f"wrote imitation's trajectories to {to_imitation(args.file, args.out)}")
    except ModuleNotFoundError as e:
        print(f"irl.datasets: this needs the Python package {e.name!r}: pip install './python[datasets]' from irl's repository", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as e:
        print(f"irl.datasets: {e}", file=sys.stderr)
        return 2
    return 0


def _import(args):
    if args.format == "minari":
        return from_minari(args.source, env_id=args.env)
    if not args.env:
        raise ValueError("--from imitation needs --env: imitation's files do not name their environment")
    spaces = json.loads(args.spaces) if args.spaces else None
    observation_space, action_space = (Space.from_json(spaces["observation_space"]), Space.from_json(spaces["action_space"])) if spaces else (None, None)
    return from_imitation(args.source, args.env, observation_space, action_space)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m irl.datasets", description="Demonstrations from and to Minari datasets and imitation's trajectory folders.")
    commands = parser.add_subparsers(dest="command", required=True)
    imports = commands.add_parser("import", help="a Minari dataset or imitation's folder to an irl demo file")
    imports.add_argument("--from", dest="format", choices=("minari", "imitation"), required=True)
    imports.add_argument("source", help="Minari: a dataset id in minari's root or a dataset folder; imitation: the folder serialize.save wrote")
    imports.add_argument("--out", required=True, help="the irl demo file to write (safetensors)")
    imports.add_argument("--env", help="the env id (Minari: instead of its env_spec's; imitation: required)")
    imports.add_argument("--spaces", help='imitation: {"observation_space": ..., "action_space": ...} as irl\'s JSON; default gymnasium.make(--env)\'s')
    exports = commands.add_parser("export", help="an irl demo file to a Minari dataset or imitation's folder")
    exports.add_argument("file", help="the irl demo file")
    exports.add_argument("--to", choices=("minari", "imitation"), required=True)
    exports.add_argument("--dataset-id", help="Minari: the dataset's id, namespace/name-v0")
    exports.add_argument("--root", help="Minari: the datasets' root (default $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    exports.add_argument("--data-format", choices=MINARI_FORMATS, default="hdf5", help="Minari: its storage (default hdf5)")
    exports.add_argument("--out", help="imitation: the folder to write")
    return parser


if __name__ == "__main__":
    sys.exit(main())
