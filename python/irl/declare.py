"""Write an external environment's `[env]` table from a gymnasium id.

A job on an environment that only the Python worker steps
(`id = "external:NAME"`) declares what the learner needs: both spaces and
the time limit. Nobody should type 27 bounds by hand: this makes the
environment as `python -m irl.worker --env NAME` would (the same id, or
ID=MODULE:FUNCTION, and the same --option values), reads its spaces and
its time limit, steps one episode of random actions to see which episode
metrics it reports (`info["episode_metrics"]` on its last step), and prints
the table, ready for a job file or `irl check`:

    python -m irl.declare CartPole-v1
    python -m irl.declare Hopper-v5 >> my-job.toml     # pip install "./python[mujoco]"
    python -m irl.declare LunarLander-v3 --option continuous=true

From Python, `declaration("CartPole-v1")` returns the same text:

>>> text = declaration("CartPole-v1")
>>> print(text.split("\\n", 1)[1])  # the first line says how it was written
[env]
id = "external:CartPole-v1"
max_episode_steps = 500
observation_space = { type = "box", low = [-4.8, -inf, -0.41887903, -inf], high = [4.8, inf, 0.41887903, inf] }
action_space = { type = "discrete", n = 2 }
<BLANKLINE>
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any, Dict, Optional

import numpy as np

from .spaces import Space
from .worker import _factory, _option, _with_options


def declaration(env_id: str, options: Optional[Dict[str, Any]] = None, probe: bool = True, seed: int = 0) -> str:
    """The `[env]` table of `env_id` made with `options` (as the worker's
    --option); with `probe`, after one seeded episode of random actions,
    its `episode_metrics`."""
    options = dict(options or {})
    try:
        served, make = _factory(env_id, options)
    except SystemExit as e:  # the worker's words for its --env
        raise ValueError(str(e.code).removeprefix("--env ")) from None
    env = _with_options(make, options)()
    try:
        obs, act = Space.from_gymnasium(env.observation_space), Space.from_gymnasium(env.action_space)
        limit = _time_limit(env)
        metrics = _episode_metrics(env, seed, limit) if probe else []
    finally:
        env.close()
    if limit is None:
        raise ValueError(f"{env_id}: no time limit (env.spec.max_episode_steps): give one with --option max_episode_steps=N")
    how = f"python -m irl.declare {env_id}" + "".join(f" --option {k}={_json(v)}" for k, v in options.items())
    lines = [
        f"# Written by `{how}`: its spaces and time limit, as its workers make it.",
        "[env]",
        f"id = {_toml(f'external:{served}')}",
        f"max_episode_steps = {limit}",
        f"observation_space = {_toml(_bounds_with_inf(obs.to_json()))}",
        f"action_space = {_toml(_bounds_with_inf(act.to_json()))}",
    ]
    if metrics:
        lines.append(f"episode_metrics = {_toml(metrics)}")
    lines += [f"{k} = {_toml(v)}" for k, v in options.items() if k != "max_episode_steps"]
    return "\n".join(lines) + "\n"


def _time_limit(env) -> Optional[int]:
    spec = getattr(env, "spec", None)
    steps = getattr(spec, "max_episode_steps", None)
    return int(steps) if steps else None


def _episode_metrics(env, seed: int, limit: Optional[int]) -> list:
    """The keys of `info["episode_metrics"]` at the end of one episode of
    random actions (cut at the time limit, or 10,000 steps)."""
    env.action_space.seed(seed)
    env.reset(seed=seed)
    for _ in range(limit or 10_000):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        if terminated or truncated:
            return sorted(str(k) for k in info.get("episode_metrics", {}))
    return []


def _json(value: Any) -> str:
    import json

    return json.dumps(value) if not isinstance(value, str) else value


def _toml(value: Any) -> str:
    """A TOML value: inline tables, arrays, strings, booleans and numbers;
    JSON's null bounds (infinite) as TOML's inf; float32 numbers in their
    shortest form."""
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if value is None:
        raise ValueError("a null outside a box's bounds")
    if math.isnan(value):
        raise ValueError("a NaN bound")
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return np.format_float_positional(np.float32(value), unique=True, trim="-")


def _bounds_with_inf(space_json: Any, side: str = "") -> Any:
    """to_json's null bounds, back to infinities of their side."""
    if isinstance(space_json, dict):
        return {k: _bounds_with_inf(v, k if k in ("low", "high") else side) for k, v in space_json.items()}
    if isinstance(space_json, list):
        return [_bounds_with_inf(v, side) for v in space_json]
    if space_json is None and side:
        return -math.inf if side == "low" else math.inf
    return space_json


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m irl.declare", description=__doc__.split("\n\n")[0])
    p.add_argument("env", metavar="ID", help="a gymnasium id, or ID=MODULE:FUNCTION (as python -m irl.worker --env)")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="a keyword option of the environment (VALUE as JSON when it parses); repeatable")
    p.add_argument("--no-probe", action="store_true", help="do not step an episode to find its episode metrics")
    p.add_argument("--seed", type=int, default=0, help="the probing episode's seed")
    args = p.parse_args(argv)
    try:
        sys.stdout.write(declaration(args.env, dict(_option(o) for o in args.option), probe=not args.no_probe, seed=args.seed))
    except ValueError as e:
        raise SystemExit(f"python -m irl.declare: {e}") from None


if __name__ == "__main__":
    main()
