#!/usr/bin/env python3
"""SQIL on gymnasium's Acrobot-v1 (it ends only on success: the tip above
the bar; else at 500 steps) through the Python worker, with and without
the absorbing state (issue 27, Python user's defect 4), per seed; the
evaluations' returns as the job went (metrics.csv) and summary.json.

    .venv-test/bin/python bench/sqil_acrobot.py [--seeds 1 2 3] [--iterations 400] [--absorbing false true]

Demos: 10 episodes (seeds 100-109) of a heuristic expert, the torque
following the second joint's velocity (tests/python/success_envs.py:
-72 to -138, mean -93.7; random: -500). Each run: a fresh irl-server
on a free loopback port, one `python -m irl.worker --slots 2` serving
Acrobot-v1, and one SQIL job, the CartPole example's SAC settings
(examples/sqil-cartpole.toml), 50 env steps an iteration, an evaluation
of 10 episodes every 20 iterations (1,000 env steps), a final one of 20.
"""
import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
BIN = ROOT / "target" / "release"
ENV = dict(os.environ, RUST_LOG="warn", PYTHONPATH=str(ROOT / "tests" / "python"))

JOB = """algo = "sqil"
seed = {seed}
[env]
id = "external:Acrobot-v1"
max_episode_steps = 500
observation_space = {{ type = "box", low = [-1, -1, -1, -1, -12.567, -28.275], high = [1, 1, 1, 1, 12.567, 28.275] }}
action_space = {{ type = "discrete", n = 3 }}
termination = "success"
[demos]
path = "{demos}"
[rollout]
num_envs = 1
envs_per_task = 1
steps_per_env = 50
[train]
max_iterations = {iterations}
[eval]
episodes = 10
every = 20
final_episodes = 20
[policy]
hidden = [64, 64]
activation = "relu"
[sac]
learning_starts = 500
critic_hidden = [64, 64]
batch_size = 128
learning_rate = 0.001
[sqil]
absorbing = {absorbing}
"""


def run(seed, absorbing, iterations, demos, out):
    server = subprocess.Popen([BIN / "irl-server", "--listen", "127.0.0.1:0", "--print-address", "--data-dir", out / "data"],
                              stdout=subprocess.PIPE, text=True, env=ENV)
    url = "http://" + server.stdout.readline().split()[-1]
    worker = subprocess.Popen([PY, "-m", "irl.worker", "--server", url, "--slots", "2", "--log-level", "warning",
                               "--env", "Acrobot-v1"], env=ENV)
    try:
        job = out / "job.toml"
        job.write_text(JOB.format(seed=seed, demos=demos, iterations=iterations, absorbing=absorbing))
        irl = [BIN / "irl", "--server", url]
        job_id = subprocess.run(irl + ["submit", job], check=True, capture_output=True, text=True, env=ENV).stdout.split()[-1]
        started = time.time()
        subprocess.run(irl + ["watch", job_id, "--json"], check=True, capture_output=True, env=ENV)
        subprocess.run(irl + ["export", job_id, "--out", out / "export"], check=True, capture_output=True, env=ENV)
        seconds = time.time() - started
    finally:
        worker.terminate()
        server.terminate()
        worker.wait()
        server.wait()
    with open(out / "export" / "metrics.csv") as f:
        evals = [(int(r["env_steps"]), float(r["eval_return_mean"])) for r in csv.DictReader(f) if r.get("eval_return_mean")]
    summary = json.loads((out / "export" / "summary.json").read_text())
    keep = ["final_return_mean", "final_return_std", "final_normalized_return", "final_episode_metrics", "env_steps", "expert_return"]
    print(f"absorbing = {absorbing}, seed {seed} ({seconds:.0f} s): {json.dumps({k: summary.get(k) for k in keep})}")
    print("  evaluations (env steps: return): " + ", ".join(f"{s}: {r:.0f}" for s, r in evals), flush=True)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--iterations", type=int, default=400)
    p.add_argument("--absorbing", nargs="+", default=["false", "true"])
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="sqil-acrobot-") as tmp:
        tmp = Path(tmp)
        demos = tmp / "acrobot-demos.safetensors"
        made = subprocess.run([PY, ROOT / "tests" / "python" / "success_envs.py", "acrobot-demos", demos, "10"],
                              check=True, capture_output=True, text=True, env=ENV)
        print(f"demos: {made.stdout.strip()}")
        for i, seed in enumerate(args.seeds):  # a seed may repeat: the learner's timing varies
            for absorbing in args.absorbing:
                run(seed, absorbing, args.iterations, demos, tmp / f"{i}-seed{seed}-{absorbing}")


if __name__ == "__main__":
    main()
