#!/usr/bin/env python3
"""The Python rollout worker's env steps per second against gymnasium's own
raw rate, on CartPole-v1 and LunarLander-v3 (continuous=True), in one
invocation; medians of --repeats interleaved runs (raw, then worker, per
environment per repeat, so that the shared machine's slow spells hit both).

    .venv-test/bin/python bench/python_worker.py [--repeats 5] [--iterations 6] [--profile]

Raw rate: a fresh Python process (this interpreter) makes the environment
with gymnasium.make (the same wrappers the worker gets), resets it with
seed 0 and times a plain loop of `step(env.action_space.sample())`,
resetting on terminated or truncated; steps / perf_counter seconds.

Worker rate, as the server sees it: an irl-server on a free loopback port
(fresh temp --data-dir, --metrics-listen on another free port), one
`python -m irl.worker --slots 1` (LunarLander: `--option continuous=true`,
see below), and one `algo = "rl"` PPO job of --iterations iterations, each
one task of 8 environments x 512 steps (4096 env steps), PPO epochs 1,
minibatch 1024, evaluation of 1 episode per iteration. metrics.csv has no
per-iteration rollout time: it has cumulative `env_steps` and
`train_seconds` (the job's wall clock minus the time spent evaluating).
The server's Prometheus histogram irl_learner_update_seconds gives the
policy updates' total time and count (one per iteration; one job per
server, so all of it is this job's). Per iteration i >= 2 (iteration 1 is
dropped: it includes making the environments), rollout seconds =
delta train_seconds - mean update seconds; the worker's rate =
sum of delta env_steps / sum of rollout seconds. That rollout time is what
the learner waits for: publishing the weights, the task's dispatch, the
worker loading the weights and stepping 8 environments batched through the
numpy policy, the trajectories' encoding, transfer and decoding, and
building the batch.

The worker describes its environments as made with no options, so a worker
serving plain `LunarLander-v3` says Discrete(4); servers before fd51d39
never routed it a continuous job (the job waited for a worker forever).
The worker's `--option continuous=true` makes the description Box(2), so
the benchmark runs against either server.

The raw figures come in two: the plain loop above (the target's
denominator), and step + reset alone (the same loop over actions sampled
beforehand; gymnasium's Box.sample is a large part of a LunarLander step).

When LunarLander's ratio is below 0.5 (with --profile: for every
environment), one more run has the worker under
cProfile (its slot thread, where the rollouts run) and prints the top
functions; the profiler slows Python calls, so read shares, not rates.
"""
import argparse
import csv
import io
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
BIN = ROOT / "target" / "release"
ENV = dict(os.environ)
ENV["LD_LIBRARY_PATH"] = f"{ROOT}/.libtorch/torch/lib:" + ENV.get("LD_LIBRARY_PATH", "")
ENV["RUST_LOG"] = "warn"

# What a job says of the Python worker's simulators (their ids are
# external:ID, apart from irl's built-in environments of the same names).
DECLARED = {
    "CartPole-v1": 'max_episode_steps = 500\nobservation_space = { type = "box", low = [-4.8, -inf, -0.42, -inf], '
                   'high = [4.8, inf, 0.42, inf] }\naction_space = { type = "discrete", n = 2 }',
    "LunarLander-v3": 'max_episode_steps = 1000\nobservation_space = { type = "box", low = [-inf, -inf, -inf, -inf, -inf, -inf, 0, 0], '
                      'high = [inf, inf, inf, inf, inf, inf, 1, 1] }\naction_space = { type = "box", low = [-1, -1], high = [1, 1] }',
}

# (label, gymnasium id, options, worker arguments, raw steps per run)
CASES = [
    ("CartPole-v1", "CartPole-v1", {}, [], 200_000),
    ("LunarLander-v3 continuous", "LunarLander-v3", {"continuous": True}, ["--option", "continuous=true"], 50_000),
]

RAW = """
import json, sys, time, gymnasium as gym
env = gym.make(sys.argv[1], **json.loads(sys.argv[3])); env.reset(seed=0); env.action_space.seed(0)
n = int(sys.argv[2]); sample = env.action_space.sample; step = env.step
t = time.perf_counter()
for _ in range(n):
    _, _, term, trunc, _ = step(sample())
    if term or trunc:
        env.reset()
loop = n / (time.perf_counter() - t)
actions = [sample() for _ in range(n)]
env.reset(seed=0)
t = time.perf_counter()
for a in actions:
    _, _, term, trunc, _ = step(a)
    if term or trunc:
        env.reset()
print(json.dumps([loop, n / (time.perf_counter() - t)]))
"""


JOB = """
name = "python-worker-bench"
algo = "rl"
seed = {seed}
[env]
id = "external:{env_id}"
{env_options}
{declared}
[rollout]
num_envs = 8
steps_per_env = 512
envs_per_task = 8
[train]
max_iterations = {iterations}
checkpoint_every = 1000
[ppo]
epochs = 1
minibatch_size = 1024
[eval]
episodes = 1
final_episodes = 1
random_episodes = 1
"""

# The worker under cProfile: the rollouts run in its slot threads, which
# cProfile does not follow, so each task's _Slot.run is profiled in place.
PROFILED_WORKER = """
import cProfile, pstats, sys
import irl.worker as w
profile = cProfile.Profile()
run = w._Slot.run
def profiled(self, item):
    profile.enable()
    try:
        return run(self, item)
    finally:
        profile.disable()
w._Slot.run = profiled
try:
    w.main(sys.argv[2:])
finally:
    profile.dump_stats(sys.argv[1])
"""


def loadavg():
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def raw_rate(env_id, options, steps):
    """(the plain loop's rate, the rate of step and reset alone: the same
    loop over actions sampled beforehand)."""
    return json.loads(subprocess.check_output([PY, "-c", RAW, env_id, str(steps), json.dumps(options)], text=True))


NO_PROXY = urllib.request.build_opener(urllib.request.ProxyHandler({}))


def scrape(metrics_url, tries=50):
    """The server's Prometheus metrics by name (its listener may come up
    just after the gRPC one)."""
    for attempt in range(tries):
        try:
            with NO_PROXY.open(metrics_url, timeout=5) as r:
                text = r.read().decode()
            break
        except OSError:
            if attempt == tries - 1:
                raise
            time.sleep(0.1)
    values = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            name, _, value = line.rpartition(" ")
            values[name] = float(value)
    return values


def stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def irl(*args, **kw):
    return subprocess.run([str(BIN / "irl"), *args], cwd=ROOT, env=ENV, text=True, capture_output=True, check=True, **kw).stdout


def worker_run(env_id, options, worker_args, iterations, seed, profile_to=None):
    """One job served by one Python worker; returns the run's figures."""
    with tempfile.TemporaryDirectory(prefix="irl-pyworker-") as tmp:
        tmp = Path(tmp)
        metrics_url = f"http://127.0.0.1:{free_port()}/metrics"
        server_log = open(tmp / "server.log", "w")
        server = subprocess.Popen(
            [str(BIN / "irl-server"), "--listen", "127.0.0.1:0", "--print-address", "--data-dir", str(tmp / "data"),
             "--metrics-listen", metrics_url.split("/")[2]],
            cwd=tmp, env=ENV, stdout=subprocess.PIPE, stderr=server_log, text=True,
        )
        worker = None
        try:
            line = server.stdout.readline()
            if not line.startswith("listening on "):
                raise RuntimeError(f"irl-server did not start: {line!r}; see its log: {(tmp / 'server.log').read_text()}")
            url = "http://" + line.split()[-1]
            worker_cmd = ["-m", "irl.worker", "--server", url, "--env", env_id, "--slots", "1", "--log-level", "warning", *worker_args]
            if profile_to is not None:
                worker_cmd = ["-c", PROFILED_WORKER, str(profile_to), *worker_cmd[2:]]
            worker = subprocess.Popen([PY, *worker_cmd], cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL, stderr=open(tmp / "worker.log", "w"))
            deadline = time.monotonic() + 60
            while scrape(metrics_url).get("irl_workers_connected", 0) < 1:
                if time.monotonic() > deadline or worker.poll() is not None:
                    raise RuntimeError(f"the worker did not connect: {(tmp / 'worker.log').read_text()}")
                time.sleep(0.1)
            env_options = "\n".join(f"{k} = {json.dumps(v)}" for k, v in options.items())
            (tmp / "job.toml").write_text(JOB.format(seed=seed, env_id=env_id, env_options=env_options, declared=DECLARED[env_id], iterations=iterations))
            job_id = irl("submit", str(tmp / "job.toml"), "--server", url).strip()
            watched = irl("watch", job_id, "--json", "--server", url, timeout=900).strip().splitlines()
            last = json.loads(watched[-1])
            if last.get("state") != "succeeded":
                raise RuntimeError(f"job {job_id} ended {last}; worker log: {(tmp / 'worker.log').read_text()[-2000:]}")
            m = scrape(metrics_url)
            irl("export", job_id, "--out", str(tmp / "export"), "--server", url)
            rows = list(csv.DictReader(io.StringIO((tmp / "export" / "metrics.csv").read_text())))
            summary = json.loads((tmp / "export" / "summary.json").read_text())
        finally:
            if worker is not None:
                stop(worker)
            stop(server)
            server_log.close()
    updates, update_total = m["irl_learner_update_seconds_count"], m["irl_learner_update_seconds_sum"]
    if updates != len(rows) or len(rows) != iterations:
        raise RuntimeError(f"{len(rows)} metrics rows, {updates} updates, {iterations} iterations: cannot attribute the update time")
    update = update_total / updates
    steps = [int(b["env_steps"]) - int(a["env_steps"]) for a, b in zip(rows, rows[1:])]
    train = [float(b["train_seconds"]) - float(a["train_seconds"]) for a, b in zip(rows, rows[1:])]
    rollout = sum(train) - update * len(train)
    return {
        "rate": sum(steps) / rollout,
        "rollout_per_iteration": rollout / len(train),
        "update": update,
        "update_share": update * len(train) / sum(train),
        "steps": sum(steps),
        "summary_env_steps": summary.get("env_steps"),
        "summary_wall_seconds": summary.get("wall_seconds"),
        "watch": {k: last.get(k) for k in ("env_steps", "train_seconds", "wall_seconds")},
    }


def profile(env_id, options, worker_args, iterations, top=20):
    import pstats

    with tempfile.TemporaryDirectory(prefix="irl-pyworker-prof-") as tmp:
        out = Path(tmp) / "worker.prof"
        run = worker_run(env_id, options, worker_args, iterations, seed=99, profile_to=out)
        stats = pstats.Stats(str(out))
        total = stats.total_tt
        text = io.StringIO()
        stats.stream = text
        stats.sort_stats("tottime").print_stats(top)
        stats.sort_stats("cumulative").print_stats(r"irl/(worker|policy)\.py", 15)
    print(f"\n### cProfile of the worker's slot thread, {env_id} {options} ({run['rate']:,.0f} steps/s under the profiler; "
          f"{total:.2f} s profiled)\n")
    print("```")
    print(text.getvalue().replace(str(Path(sys.prefix)), "<venv>"))
    print("```")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--iterations", type=int, default=6, help="iterations per job; the first is not measured")
    parser.add_argument("--profile", action="store_true", help="profile one LunarLander worker run whatever the ratio")
    args = parser.parse_args()
    if args.repeats < 1 or args.iterations < 2:
        parser.error("needs --repeats >= 1 and --iterations >= 2")
    import gymnasium
    import irl.worker

    # The venv holds a copy of the package (pip install ./python), not the tree.
    installed, tree = Path(irl.worker.__file__), ROOT / "python" / "irl" / "worker.py"
    if installed.read_bytes() != tree.read_bytes():
        print(f"WARNING: {installed} differs from {tree}: this measures the installed copy "
              f"(reinstall with .venv-test/bin/pip install ./python)", flush=True)
    commit = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    print(f"commit {commit}; worker {installed}", flush=True)
    loads = [loadavg()]
    print(f"load average (1, 5, 15 min) at start: {loads[0]}; {os.cpu_count()} CPUs; gymnasium {gymnasium.__version__}; "
          f"{args.repeats} repeats, {args.iterations} iterations of 4096 steps per job", flush=True)
    results = {}
    for label, env_id, options, worker_args, raw_steps in CASES:
        raws, steps_only, runs = [], [], []
        for r in range(args.repeats):
            loop, alone = raw_rate(env_id, options, raw_steps)
            raws.append(loop)
            steps_only.append(alone)
            runs.append(worker_run(env_id, options, worker_args, args.iterations, seed=r + 1))
            loads.append(loadavg())
            w = runs[-1]
            print(f"  {label} run {r + 1}: raw {loop:,.0f}/s (step alone {alone:,.0f}/s), worker {w['rate']:,.0f}/s "
                  f"(rollout {w['rollout_per_iteration']:.3f} s/iteration, update {w['update']:.3f} s; "
                  f"summary.json env_steps {w['summary_env_steps']}, wall_seconds {w['summary_wall_seconds']:.1f}), load {loads[-1]}",
                  flush=True)
        results[label] = (env_id, options, worker_args, raws, steps_only, runs)

    print(f"\nload average at end: {loads[-1]}; highest 1-min load seen: {max(float(l.split()[0]) for l in loads):.2f}\n")
    print("| env | gymnasium raw steps/s (sample + step) | raw, step alone | Python worker steps/s | worker / raw | worker / step alone "
          "| rollout s / iteration (4096 steps) | update s / iteration | update share of train time |")
    print("|---|---|---|---|---|---|---|---|---|")
    ratios = {}
    for label, (env_id, options, worker_args, raws, steps_only, runs) in results.items():
        raw, alone = statistics.median(raws), statistics.median(steps_only)
        rate = statistics.median(w["rate"] for w in runs)
        ratios[label] = rate / raw
        print(f"| {label} | {raw:,.0f} | {alone:,.0f} | {rate:,.0f} | **{rate / raw:.2f}** | {rate / alone:.2f} | "
              f"{statistics.median(w['rollout_per_iteration'] for w in runs):.3f} | "
              f"{statistics.median(w['update'] for w in runs):.3f} | "
              f"{statistics.median(w['update_share'] for w in runs):.1%} |")
    print(f"\nmedians of {args.repeats} runs each; the ratios are of the medians.")
    lander = "LunarLander-v3 continuous"
    print(f"LunarLander's worker / raw ratio {ratios[lander]:.2f} {'is below' if ratios[lander] < 0.5 else 'meets'} the 0.5 target.")
    for label, (env_id, options, worker_args, *_) in results.items():
        if args.profile or (label == lander and ratios[label] < 0.5):
            profile(env_id, options, worker_args, args.iterations)


if __name__ == "__main__":
    main()
