#!/usr/bin/env python3
"""Single-thread env steps per second with uniformly random actions: irl's
native environments (`irl env bench`) against gymnasium 1.4.0 on this machine,
in one invocation. Needs .venv-fixtures (see tests/fixtures/record_gymnasium.py).

    python3 bench/env_throughput.py [--repeats 3]
"""
import argparse
import json
import statistics
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GYM_PY = ROOT / ".venv-fixtures" / "bin" / "python"
GYM_SNIPPET = """
import sys, time, gymnasium as gym
env = gym.make(sys.argv[1]); env.reset(seed=0); env.action_space.seed(0)
n = int(sys.argv[2]); sample = env.action_space.sample; step = env.step
t = time.perf_counter()
for _ in range(n):
    _, _, term, trunc, _ = step(sample())
    if term or trunc:
        env.reset()
print(n / (time.perf_counter() - t))
"""


def gymnasium_rate(env_id, steps):
    return float(subprocess.check_output([str(GYM_PY), "-c", GYM_SNIPPET, env_id, str(steps)], text=True))


def irl_rate(env_id, steps):
    cmd = f"source scripts/env.sh && ./target/release/irl env bench --env {env_id} --steps {steps} --threads 1"
    return json.loads(subprocess.check_output(["bash", "-c", cmd], cwd=ROOT, text=True))["steps_per_second"]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    subprocess.run(["bash", "-c", "source scripts/env.sh && cargo build --release --bins -q"], cwd=ROOT, check=True)
    print("| env | gymnasium 1.4.0 steps/s | irl steps/s | ratio |")
    print("|---|---|---|---|")
    for env_id in ["CartPole-v1", "Pendulum-v1"]:
        gym = statistics.median(gymnasium_rate(env_id, 200_000) for _ in range(args.repeats))
        irl = statistics.median(irl_rate(env_id, 20_000_000) for _ in range(args.repeats))
        print(f"| {env_id} | {gym:,.0f} | {irl:,.0f} | {irl / gym:.0f}x |")


if __name__ == "__main__":
    main()
