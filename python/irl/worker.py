"""A rollout worker for any gymnasium-API environment: from a shell,
`python -m irl.worker --server URL --env CartPole-v1` (an env id it cannot
make is an error naming it, before it connects), or from Python, here in a
thread of a notebook that stops it when it is done:

    >>> import threading, time, gymnasium, irl.worker
    >>> from irl import Client
    >>> envs = {"CartPole-v1": lambda **options: gymnasium.make("CartPole-v1", **options)}
    >>> stop = threading.Event()  # serve() returns once it is set (or on SIGTERM/SIGINT)
    >>> worker = threading.Thread(target=irl.worker.serve,  # server: $IRL_SERVER, else the default
    ...                           kwargs=dict(envs=envs, slots=2, name="notebook", stop=stop))
    >>> worker.start()
    >>> client = Client()
    >>> for _ in range(600):  # until the server lists it (a minute at most)
    ...     if any(w.name == "notebook" for w in client.workers()):
    ...         break
    ...     time.sleep(0.1)
    >>> [w.slots for w in client.workers() if w.name == "notebook"]
    [2]
    >>> stop.set(); worker.join()

Jobs name what it serves `external:ID` (`[env] id = "external:CartPole-v1"`,
with the spaces declared): its ids live apart from irl's built-in
environments, which the Rust workers serve under the bare ids, so that a
job never runs on a simulator it did not name.

It speaks the protocol of docs/PROTOCOL.md as the Rust worker does: it
says which envs it serves (and their spaces), runs each task's
environments batched through the numpy policy (irl.policy), streams each
segment as it ends, answers TaskDone, stops a task the server takes back,
reconnects with backoff when the server goes away, pings every 10 s, and on
SIGTERM/SIGINT stops its tasks and leaves. Off-policy jobs' actor tasks
(SAC, SQIL, DAC) run as stretches of steps that continue their episodes,
each with the newest weights received (`_Slot._run_actor`).

Actions. A Box action is clipped to the environment's action_space bounds
(its finite ones) before env.step, as an unsquashed Gaussian policy's
draws fall outside them and not every simulator clips (gymnasium's Box2D
and classic-control envs do, PyFlyt does not; SB3 clips too). The
trajectory sent to the server carries the policy's action unclipped, the
one whose log-probability the learner uses. This is what the Rust worker
does: its environments clip each action to their bounds when they step
(core/src/envs), and core/src/rollout.rs records the action as the policy
gave it.

A job's environment options reach `make_env(**options)`; the option
`max_episode_steps` is the job's time limit, which this worker applies
itself (gymnasium's TimeLimit: truncated at that step), so it is not
passed on — except to a factory with `takes_time_limit = True` (the
`--env ID` ones: gymnasium.make(ID, max_episode_steps=N), whose registered
limit would otherwise end episodes first). An environment reports per-episode measurements by putting a
dict `info["episode_metrics"]` in the info of the step that ends an
episode.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import queue
import signal
import socket
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Optional, Tuple

import grpc
import numpy as np

from . import __version__, _channel
from .policy import Policy
from .spaces import Space
from .v1 import irl_pb2 as pb
from .v1 import irl_pb2_grpc as rpc

log = logging.getLogger("irl.worker")

EnvFactory = Callable[..., Any]
# Statuses after which reconnecting cannot help: the worker stops. (Only
# before the server's Welcome: after it, INVALID_ARGUMENT ends a session
# over one bad message, and the next session goes on.)
FATAL = (grpc.StatusCode.UNAUTHENTICATED, grpc.StatusCode.PERMISSION_DENIED, grpc.StatusCode.FAILED_PRECONDITION, grpc.StatusCode.INVALID_ARGUMENT)


class Unsupported(Exception):
    """This worker cannot run the task (FAILURE_KIND_UNSUPPORTED)."""


class Stopped(Exception):
    """The task was taken back, or the worker is stopping."""


DEFAULT_SERVER = "http://127.0.0.1:50051"


EXTERNAL = "external:"


def external_id(env_id: str) -> str:
    """The id a simulator served by this worker goes by on the wire:
    `external:` and its name (jobs name it so; irl's built-in environments
    have the bare ids, and the two never meet).

    >>> external_id("CartPole-v1"), external_id("external:CartPole-v1")
    ('external:CartPole-v1', 'external:CartPole-v1')
    """
    return env_id if env_id.startswith(EXTERNAL) else EXTERNAL + env_id


def serve(
    server: Optional[str] = None,
    envs: Optional[Dict[str, EnvFactory]] = None,
    slots: int = 1,
    token: Optional[str] = None,
    token_file=None,
    name: Optional[str] = None,
    tls_ca=None,
    tls_cert=None,
    tls_key=None,
    stop: Optional[threading.Event] = None,
    handle_signals: bool = True,
    describe: bool = True,
) -> None:
    """Serves `envs` (id -> a function making the environment from keyword
    options) to `server` (None: $IRL_SERVER, else DEFAULT_SERVER) until
    `stop` is set or SIGTERM/SIGINT (signals only when called from the main
    thread); reconnects whenever the server goes away. Raises RuntimeError
    when the server refuses the worker for good (a bad token, another
    release).

    Each id is served as `external:ID` (an id given with the prefix keeps
    it): the jobs it runs say `[env] id = "external:ID"` and declare the
    spaces, and a job of irl's built-in environment of the same name
    (`id = "CartPole-v1"`) runs on the Rust workers only (docs/PROTOCOL.md,
    "Two namespaces")."""
    server = server or os.environ.get("IRL_SERVER") or DEFAULT_SERVER
    if not envs or slots < 1:
        raise ValueError("serve needs at least one environment and one slot")
    stop = stop or threading.Event()
    if handle_signals and threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
    envs = {external_id(env_id): make for env_id, make in envs.items()}
    worker = _Worker(envs, slots, name or f"{socket.gethostname()}-{os.getpid()}", describe)
    creds = dict(tls_ca=tls_ca, tls_cert=tls_cert, tls_key=tls_key)
    metadata = _channel.metadata(_channel.read_token(token, token_file))
    backoff = 0.5
    while not stop.is_set():
        started = time.monotonic()
        try:
            worker.session(_channel.channel(server, **creds), metadata, stop)
        except grpc.RpcError as e:
            if e.code() in FATAL and not worker.welcomed:
                raise RuntimeError(f"the server refused this worker: {e.code().name}: {e.details()}") from None
            log.warning("session ended: %s: %s", e.code().name, e.details())
        if time.monotonic() - started > 10:
            backoff = 0.5
        if stop.wait(backoff):
            break
        backoff = min(backoff * 2, 10.0)
    log.info("worker stopped")


@dataclass
class _Task:
    task: pb.RolloutTask
    weights: Optional[pb.PolicyWeights]
    stop: threading.Event
    latest: "_Weights"


class _Weights:
    """The newest PolicyWeights of each job, and how many came: an actor
    switches to newer ones between stretches, and a waiting actor
    (RolloutTask.actor_waits) steps on at the next message."""

    def __init__(self):
        self._changed = threading.Condition()
        self._by_job: Dict[str, Tuple[pb.PolicyWeights, int]] = {}

    def put(self, weights: pb.PolicyWeights) -> None:
        with self._changed:
            count = self._by_job.get(weights.job_id, (None, 0))[1] + 1
            self._by_job[weights.job_id] = (weights, count)
            self._changed.notify_all()

    def get(self, job_id: str) -> Tuple[Optional[pb.PolicyWeights], int]:
        with self._changed:
            return self._by_job.get(job_id, (None, 0))

    def wait_after(self, job_id: str, seen: int, stop: threading.Event) -> int:
        """Blocks until a message of the job after the `seen`-th; its count."""
        with self._changed:
            while self._by_job.get(job_id, (None, 0))[1] <= seen:
                if stop.is_set():
                    raise Stopped()
                self._changed.wait(0.05)
            return self._by_job[job_id][1]


class _Worker:
    def __init__(self, envs: Dict[str, EnvFactory], slots: int, name: str, describe: bool):
        self.envs, self.slots, self.name = envs, slots, name
        self.descriptions = [d for d in (self._describe(i) for i in envs) if d is not None] if describe else []
        self.welcomed = False

    def _describe(self, env_id: str) -> Optional[pb.EnvDescription]:
        """The spaces of env_id, from an instance made with no options."""
        try:
            env = self.envs[env_id]()
            obs, act = Space.from_gymnasium(env.observation_space), Space.from_gymnasium(env.action_space)
            env.close()
        except Exception as e:  # a factory that needs options: no description
            log.info("not describing %s: %s", env_id, e)
            return None
        return pb.EnvDescription(env_id=env_id, observation_space=obs.to_proto(pb), action_space=act.to_proto(pb))

    def hello(self) -> pb.WorkerMessage:
        h = pb.WorkerHello(name=self.name, slots=self.slots, env_ids=list(self.envs), version=__version__, envs=self.descriptions)
        return pb.WorkerMessage(hello=h)

    def session(self, channel: grpc.Channel, metadata, stop: threading.Event) -> None:
        """One session: until the stream ends or `stop` is set."""
        outbox: "queue.Queue[Optional[pb.WorkerMessage]]" = queue.Queue(maxsize=1024)
        outbox.put(self.hello())
        self.welcomed = False
        tasks: "queue.Queue[Optional[_Task]]" = queue.Queue()
        running: Dict[int, threading.Event] = {}
        weights = _Weights()
        session_over = threading.Event()
        slots = [threading.Thread(target=_Slot(self.envs, outbox, running).loop, args=(tasks,), daemon=True) for _ in range(self.slots)]
        for t in slots:
            t.start()

        def requests():
            while True:
                msg = outbox.get()
                if msg is None:
                    return
                yield msg

        call = rpc.RolloutServiceStub(channel).Session(requests(), metadata=metadata)

        def on_stop():
            stop.wait()
            session_over.set()
            for flag in list(running.values()):
                flag.set()
            # Let the slots send their TaskFailed(STOPPED) first.
            deadline = time.monotonic() + 5
            while running and time.monotonic() < deadline:
                time.sleep(0.02)
            outbox.put(None)

        threading.Thread(target=on_stop, daemon=True).start()
        try:
            for msg in call:
                kind = msg.WhichOneof("msg")
                if kind == "welcome":
                    self.welcomed = True
                    log.info("connected as %s with %d slots", msg.welcome.worker_id, self.slots)
                elif kind == "weights":
                    weights.put(msg.weights)
                elif kind == "task":
                    flag = threading.Event()
                    running[msg.task.task_id] = flag
                    tasks.put(_Task(msg.task, weights.get(msg.task.job_id)[0], flag, weights))
                elif kind == "cancel":
                    flag = running.get(msg.cancel.task_id)
                    if flag is not None:
                        flag.set()
                # env_model: learned environments are the Rust worker's.
        except grpc.RpcError as e:
            if not session_over.is_set():
                raise
            log.debug("stream closed on stop: %s", e.code())
        finally:
            session_over.set()
            for flag in list(running.values()):
                flag.set()
            for _ in slots:
                tasks.put(None)
            outbox.put(None)
            channel.close()


class _Slot:
    """Runs tasks one at a time, keeping environments and the policy between them."""

    def __init__(self, factories: Dict[str, EnvFactory], outbox: queue.Queue, running: Dict[int, threading.Event]):
        self.factories, self.outbox, self.running = factories, outbox, running
        self.envs: Dict[Tuple[str, str], List[Any]] = {}
        self.policy: Optional[Tuple[str, int, Policy]] = None

    def loop(self, tasks: queue.Queue) -> None:
        while True:
            item = tasks.get()
            if item is None:
                return
            task_id = item.task.task_id
            try:
                done = self.run(item)
                msg = pb.WorkerMessage(done=done)
            except Unsupported as e:
                msg = _failed(task_id, str(e), pb.FAILURE_KIND_UNSUPPORTED)
            except Stopped:
                msg = _failed(task_id, "stopped: the server took the task back", pb.FAILURE_KIND_STOPPED)
            except Exception as e:
                log.warning("task %d failed: %s", task_id, e)
                self.envs.clear()  # an environment that raised may be broken
                msg = _failed(task_id, f"{type(e).__name__}: {e} ({_where(e)})", pb.FAILURE_KIND_UNSPECIFIED)
            self.running.pop(task_id, None)
            self.outbox.put(msg)

    def _environments(self, task: pb.RolloutTask):
        if task.live:
            # Live tasks (a person watching, JobService.Pilot) stream a
            # LiveFrame per step; this SDK does not yet: another worker runs them.
            raise Unsupported("this worker does not run live tasks (the Python SDK streams no LiveFrame yet)")
        factory = self.factories.get(task.env_id)
        if factory is None:
            builtin = "" if task.env_id.startswith(EXTERNAL) else " (irl's built-in environment: the Rust workers serve it)"
            raise Unsupported(f"this worker serves {', '.join(self.factories)}, not {task.env_id}{builtin}")
        try:
            options = json.loads(task.env_options_json or "{}")
        except ValueError as e:
            raise Unsupported(f"env_options_json: {e}") from None
        max_steps = options.pop("max_episode_steps", None)
        if max_steps is not None and getattr(factory, "takes_time_limit", False):
            # gymnasium.make's own TimeLimit would otherwise cut episodes at
            # the registered limit, before the job's.
            options["max_episode_steps"] = max_steps
        envs = self.envs.setdefault((task.env_id, task.env_options_json), [])
        while len(envs) < task.num_envs:
            try:
                envs.append(factory(**options))
            except Exception as e:
                raise Unsupported(f"cannot make {task.env_id} with options {options}: {type(e).__name__}: {e}") from None
        return envs[: task.num_envs], max_steps

    def _actor(self, task: pb.RolloutTask, weights: Optional[pb.PolicyWeights], obs_space: Space, act_space: Space, rng=None):
        rng = rng if rng is not None else np.random.default_rng(task.seed)
        if task.random_policy:
            return _RandomActor(act_space, rng)
        usable = weights is not None and (weights.version == task.policy_version or (task.actor and weights.version > task.policy_version))
        if not usable:
            raise RuntimeError(f"no weights for job {task.job_id} version {task.policy_version}")
        if self.policy is None or self.policy[:2] != (weights.job_id, weights.version):
            self.policy = (weights.job_id, weights.version, Policy.load(weights.safetensors, weights.arch_json))
        policy = self.policy[2]
        fits = policy.obs_dim == obs_space.flat_dim and policy.action_space.is_discrete == act_space.is_discrete
        if not fits or policy.action_space.encoded_dim != act_space.encoded_dim:
            raise Unsupported(
                f"the policy takes {policy.obs_dim} numbers and acts in {policy.action_space.describe()}; "
                f"{task.env_id} here observes {obs_space.flat_dim} and acts in {act_space.describe()}"
            )
        return lambda obs: policy.act(obs, rng, deterministic=task.deterministic)

    def run(self, item: _Task) -> pb.TaskDone:
        task = item.task
        envs, max_steps = self._environments(task)
        obs_space = Space.from_gymnasium(envs[0].observation_space)
        act_space = Space.from_gymnasium(envs[0].action_space)
        if (task.steps_per_env > 0) == (task.episodes_per_env > 0) or (task.actor and task.episodes_per_env > 0):
            raise RuntimeError("exactly one of steps_per_env and episodes_per_env must be positive (actors: steps)")
        rollout = _Rollout(task, envs, max_steps, obs_space, act_space, self._send, item.stop)
        rollout.begin()
        if task.actor:
            self._run_actor(item, rollout, obs_space, act_space)
        act = self._actor(task, item.weights, obs_space, act_space)
        budget = task.steps_per_env or task.episodes_per_env
        steps = rollout.run(act, budget, by_steps=task.steps_per_env > 0)
        return pb.TaskDone(task_id=task.task_id, segments=rollout.sent, env_steps=steps)

    def _run_actor(self, item: _Task, rollout: "_Rollout", obs_space: Space, act_space: Space) -> None:
        """An actor task: stretches of steps_per_env steps that continue their
        episodes, each with the newest weights received, until stopped
        (which raises Stopped)."""
        task, weights = item.task, item.weights
        seen = item.latest.get(task.job_id)[1]
        act, acting_version = None, None
        while True:
            newest = item.latest.get(task.job_id)[0]
            if newest is not None and weights is not None and newest.version > weights.version:
                weights = newest
            if weights is not None and weights.version != acting_version:
                # Each version samples its own stream, as the Rust worker's.
                rng = np.random.default_rng([task.seed, weights.version])
                act, acting_version = self._actor(task, weights, obs_space, act_space, rng), weights.version
            rollout.version = acting_version
            rollout.run(act, task.steps_per_env, by_steps=True)
            if task.actor_waits:
                seen = item.latest.wait_after(task.job_id, seen, item.stop)

    def _send(self, trajectory: pb.Trajectory) -> None:
        self.outbox.put(pb.WorkerMessage(trajectory=trajectory))


class _RandomActor:
    """Uniform actions, with the log-probability the Rust worker gives them:
    -log n, or -sum log(high - low) over the bounded box dimensions
    (unbounded ones are drawn from [-1, 1] and left out)."""

    def __init__(self, space: Space, rng: np.random.Generator):
        self.space, self.rng = space, rng
        if space.is_discrete:
            self.log_prob = -np.log(space.n)
        else:
            low, high = np.asarray(space.low), np.asarray(space.high)
            bounded = np.isfinite(low) & np.isfinite(high)
            self.low, self.high = np.where(bounded, low, -1.0), np.where(bounded, high, 1.0)
            self.log_prob = -np.log(high[bounded] - low[bounded]).sum()

    def __call__(self, obs: np.ndarray):
        n = obs.shape[0]
        lp = np.full(n, self.log_prob, dtype=np.float32)
        if self.space.is_discrete:
            return self.rng.integers(0, self.space.n, size=n), lp
        return self.rng.uniform(self.low, self.high, size=(n, len(self.low))).astype(np.float32), lp


class _Rollout:
    """One task's environments stepped together, as core/src/rollout.rs does:
    environment i is first reset with seed + i, later resets continue its
    stream; each episode is a segment, and with a step budget the last,
    unfinished piece of each environment's experience is one too."""

    def __init__(self, task, envs, max_steps, obs_space: Space, act_space: Space, send, stop: threading.Event):
        self.task, self.envs, self.max_steps, self.send, self.stop = task, envs, max_steps, send, stop
        self.obs_space, self.obs_dim, self.act_space = obs_space, obs_space.flat_dim, act_space
        # Box actions are clipped to these before env.step (module docstring).
        if not act_space.is_discrete:
            self.act_low, self.act_high = np.asarray(act_space.low, np.float32), np.asarray(act_space.high, np.float32)
        self.sent = 0
        # The version its trajectories carry (an actor's changes).
        self.version = task.policy_version

    def _observe(self, obs) -> np.ndarray:
        try:
            flat = self.obs_space.flatten(obs)
        except ValueError as e:
            raise RuntimeError(f"{self.task.env_id} gave an observation that is not of its space {self.obs_space.describe()}: {e}") from None
        if flat.shape[0] != self.obs_dim or not np.all(np.isfinite(flat)):
            raise RuntimeError(f"{self.task.env_id} gave an observation of {flat.shape[0]} numbers that are not all finite: {flat[:8]}")
        return flat

    def begin(self) -> None:
        """Resets environment i with seed + i."""
        n = len(self.envs)
        self.obs = [self._observe(env.reset(seed=self.task.seed + i)[0]) for i, env in enumerate(self.envs)]
        self.elapsed, self.starts, self.needs_reset = [0] * n, [True] * n, [False] * n

    def run(self, act, budget: int, by_steps: bool) -> int:
        """Steps on from where the last run left the environments (a run
        after `begin` starts their first episodes)."""
        n, obs, elapsed = len(self.envs), self.obs, self.elapsed
        for i in range(n):
            if self.needs_reset[i]:
                obs[i], elapsed[i], self.starts[i], self.needs_reset[i] = self._observe(self.envs[i].reset()[0]), 0, True, False
        segments = [_Segment(i, self.starts[i]) for i in range(n)]
        left, steps = [budget] * n, 0
        active = list(range(n))
        while active:
            if self.stop.is_set():
                raise Stopped()
            actions, log_probs = act(np.stack([obs[i] for i in active]))
            still = []
            for j, i in enumerate(active):
                action = actions[j]
                segments[i].add(obs[i], action, log_probs[j])
                step_action = int(action) if self.act_space.is_discrete else self._clipped(action)
                next_obs, reward, terminated, truncated, info = self.envs[i].step(step_action)
                obs[i], steps, elapsed[i] = self._observe(next_obs), steps + 1, elapsed[i] + 1
                if not np.isfinite(reward):
                    raise RuntimeError(f"{self.task.env_id} gave a reward of {reward}")
                segments[i].rewards.append(float(reward))
                truncated = bool(truncated) or (self.max_steps is not None and elapsed[i] >= self.max_steps)
                keep = True
                if terminated or truncated:
                    segments[i].end(obs[i], bool(terminated), truncated, info.get("episode_metrics", {}))
                    self._emit(segments[i])
                    segments[i] = _Segment(i, True)
                    self.starts[i] = True
                    if not by_steps:
                        left[i] -= 1
                        keep = left[i] > 0
                    if keep:
                        obs[i], elapsed[i] = self._observe(self.envs[i].reset()[0]), 0
                    else:
                        self.needs_reset[i] = True
                if by_steps:
                    left[i] -= 1
                    if left[i] == 0:
                        keep = False
                        if segments[i].observations:
                            segments[i].final = obs[i]
                            self._emit(segments[i])
                            self.starts[i] = False
                if keep:
                    still.append(i)
            active = still
        return steps

    def _clipped(self, action) -> np.ndarray:
        """The action the environment steps with; the segment keeps `action`."""
        return np.clip(np.asarray(action, dtype=np.float32), self.act_low, self.act_high)

    def _emit(self, segment: "_Segment") -> None:
        self.send(segment.to_proto(self.task, self.sent, self.act_space, self.version))
        self.sent += 1


class _Segment:
    def __init__(self, env_index: int, starts_episode: bool):
        self.env_index, self.starts_episode = env_index, starts_episode
        self.observations: List[np.ndarray] = []
        self.actions: List[Any] = []
        self.log_probs: List[float] = []
        self.rewards: List[float] = []
        self.final: Optional[np.ndarray] = None
        self.terminated = self.truncated = False
        self.metrics: Dict[str, float] = {}

    def add(self, obs, action, log_prob) -> None:
        self.observations.append(obs)
        self.actions.append(action)
        self.log_probs.append(float(log_prob))

    def end(self, final, terminated: bool, truncated: bool, metrics: Dict[str, Any]) -> None:
        self.final, self.terminated, self.truncated = final, terminated, truncated
        self.metrics = {str(k): float(v) for k, v in metrics.items()}
        if not all(np.isfinite(v) for v in self.metrics.values()):
            raise RuntimeError(f"episode_metrics hold a value that is not finite: {self.metrics}")

    def to_proto(self, task: pb.RolloutTask, index: int, space: Space, version: int) -> pb.Trajectory:
        t = pb.Trajectory(
            task_id=task.task_id,
            policy_version=version,
            env_index=self.env_index,
            segment_index=index,
            length=len(self.rewards),
            observations=np.concatenate(self.observations).tolist(),
            log_probs=self.log_probs,
            env_rewards=self.rewards,
            final_observation=self.final.tolist(),
            terminated=self.terminated,
            truncated=self.truncated,
            starts_episode=self.starts_episode,
        )
        if space.is_discrete:
            t.discrete_actions.extend(int(a) for a in self.actions)
        else:
            t.continuous_actions.extend(np.concatenate([np.asarray(a, np.float32).reshape(-1) for a in self.actions]).tolist())
        for k, v in self.metrics.items():
            t.episode_metrics[k] = v
        return t


def _failed(task_id: int, reason: str, kind: int) -> pb.WorkerMessage:
    return pb.WorkerMessage(failed=pb.TaskFailed(task_id=task_id, reason=reason[:2000], kind=kind))


def _where(e: Exception) -> str:
    frames = traceback.extract_tb(e.__traceback__)
    return f"{frames[-1].filename}:{frames[-1].lineno}" if frames else "?"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m irl.worker", description="Serve gymnasium environments to an irl server as a rollout worker.")
    p.add_argument("--server", default=os.environ.get("IRL_SERVER", "http://127.0.0.1:50051"))
    p.add_argument("--env", action="append", required=True, metavar="ID", help="a gymnasium id to serve, as external:ID (repeatable); ID=MODULE:FUNCTION serves what that function makes")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="a keyword option of this worker's environments, over the job's (VALUE as JSON when it parses: port=41452); repeatable")
    p.add_argument("--slots", type=int, default=1, help="tasks run at once (one thread each)")
    p.add_argument("--token-file", help="the worker token (irl-server --worker-token-file)")
    p.add_argument("--name", help="shown in the server's logs (default: host-pid)")
    p.add_argument("--tls-ca", help="CA that signed the server's certificate (https:// servers)")
    p.add_argument("--tls-cert", help="this worker's certificate, for mutual TLS")
    p.add_argument("--tls-key", help="this worker's key, for mutual TLS")
    p.add_argument("--log-level", default=os.environ.get("IRL_LOG", "info"))
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    fixed = dict(_option(pair) for pair in args.option)
    envs = {env_id: _with_options(make, fixed) for env_id, make in (_factory(spec, fixed) for spec in args.env)}
    serve(args.server, envs, slots=args.slots, token_file=args.token_file, name=args.name, tls_ca=args.tls_ca, tls_cert=args.tls_cert, tls_key=args.tls_key)


def _option(pair: str) -> Tuple[str, Any]:
    key, sep, value = pair.partition("=")
    if not sep or not key:
        raise SystemExit(f"--option {pair}: expected KEY=VALUE")
    try:
        return key, json.loads(value)
    except ValueError:
        return key, value


def _with_options(make: EnvFactory, fixed: Dict[str, Any]) -> EnvFactory:
    return (lambda **options: make(**{**options, **fixed})) if fixed else make


def _factory(spec: str, fixed: Dict[str, Any]) -> Tuple[str, EnvFactory]:
    """ID (a gymnasium id) or ID=module:function; SystemExit naming the
    --env when it cannot be made (with the --option values `fixed`): a
    worker serving nothing would leave its jobs waiting for ever."""
    if "=" in spec:
        env_id, target = spec.split("=", 1)
        module, sep, function = target.partition(":")
        if not (env_id and module and sep and function):
            raise SystemExit(f"--env {spec}: expected a gymnasium id, or ID=MODULE:FUNCTION")
        import importlib

        try:
            return env_id, getattr(importlib.import_module(module), function)
        except (ImportError, AttributeError) as e:
            raise SystemExit(f"--env {spec}: cannot load {target}: {type(e).__name__}: {e}") from None
    import gymnasium

    def make(**options):
        return gymnasium.make(spec, **options)

    try:
        make(**fixed).close()
    except Exception as e:  # a typo, a missing extra (box2d, mujoco), a broken install
        raise SystemExit(f"--env {spec}: {_unknown_id(spec) or 'gymnasium cannot make it'}: {type(e).__name__}: {e}") from None
    make.takes_time_limit = True
    return spec, make


def _unknown_id(spec: str) -> Optional[str]:
    """What to say of an id gymnasium has not registered (the nearest one it
    has), else None."""
    import difflib

    import gymnasium

    env_id = spec.rpartition(":")[2]  # gymnasium.make takes MODULE:ID too
    if env_id in gymnasium.envs.registry:
        return None
    near = difflib.get_close_matches(env_id, list(gymnasium.envs.registry), n=1)
    return f"gymnasium has no environment {env_id}" + (f" (did you mean {near[0]}?)" if near else "")


if __name__ == "__main__":
    main()
