#!/usr/bin/env python3
"""Env steps per second with uniformly random actions: irl's native
environments (`irl env bench`) against gymnasium 1.4.0 (box2d 2.3.10) on this
machine, in one invocation; medians of --repeats interleaved runs. Single thread, plus
irl's scaling to 2 threads (one environment per thread). Needs .venv-fixtures
(see tests/fixtures/record_gymnasium.py).

    python3 bench/env_throughput.py [--repeats 7]
"""
import argparse
import json
import os
import statistics
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GYM_PY = ROOT / ".venv-fixtures" / "bin" / "python"
GYM_SNIPPET = """
import json, sys, time, gymnasium as gym
env = gym.make(sys.argv[1], **json.loads(sys.argv[3])); env.reset(seed=0); env.action_space.seed(0)
n = int(sys.argv[2]); sample = env.action_space.sample; step = env.step
t = time.perf_counter()
for _ in range(n):
    _, _, term, trunc, _ = step(sample())
    if term or trunc:
        env.reset()
print(n / (time.perf_counter() - t))
"""
# (env id, options, gymnasium steps per run, irl steps per thread per run)
CASES = [
    ("CartPole-v1", {}, 200_000, 20_000_000),
    ("Pendulum-v1", {}, 200_000, 20_000_000),
    ("LunarLander-v3", {}, 50_000, 500_000),
    ("LunarLander-v3", {"continuous": True}, 50_000, 500_000),
]


def gymnasium_rate(env_id, options, steps):
    out = subprocess.check_output([str(GYM_PY), "-c", GYM_SNIPPET, env_id, str(steps), json.dumps(options)], text=True)
    return float(out)


def irl_rate(env_id, options, steps, threads):
    cmd = ["./target/release/irl", "env", "bench", "--env", env_id, "--steps", str(steps), "--threads", str(threads)]
    for key, value in options.items():
        cmd += ["--option", f"{key}={json.dumps(value)}"]
    env = dict(os.environ)
    env["LD_LIBRARY_PATH"] = f"{ROOT}/.libtorch/torch/lib:" + env.get("LD_LIBRARY_PATH", "")
    return json.loads(subprocess.check_output(cmd, cwd=ROOT, text=True, env=env))["steps_per_second"]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    subprocess.run(["bash", "-c", "source scripts/env.sh && cargo build --release --bins -q"], cwd=ROOT, check=True)
    print("| env | gymnasium 1.4.0 steps/s | irl steps/s, 1 thread | ratio | irl steps/s, 2 threads | scaling |")
    print("|---|---|---|---|---|---|")
    for env_id, options, gym_steps, irl_steps in CASES:
        label = env_id + "".join(f" {k}={json.dumps(v)}" for k, v in options.items())
        # Interleaved, so that the machine's slow spells hit both stacks alike.
        gyms, ones, twos = [], [], []
        for _ in range(args.repeats):
            gyms.append(gymnasium_rate(env_id, options, gym_steps))
            ones.append(irl_rate(env_id, options, irl_steps, 1))
            twos.append(irl_rate(env_id, options, irl_steps, 2))
        gym, one, two = statistics.median(gyms), statistics.median(ones), statistics.median(twos)
        print(f"| {label} | {gym:,.0f} | {one:,.0f} | {one / gym:.1f}x | {two:,.0f} | {two / one:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
