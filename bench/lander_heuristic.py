#!/usr/bin/env python3
"""Statistical parity of LunarLander-v3: gymnasium's heuristic controller on
gymnasium 1.4.0 + box2d 2.3.10 against irl's re-implementation on the native
environment (`irl env heuristic`), over the same seeds (episode i reset with
seed i). Needs .venv-fixtures (see tests/fixtures/record_gymnasium.py).

    python3 bench/lander_heuristic.py [--episodes 1000]
"""
import argparse
import json
import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GYM_PY = ROOT / ".venv-fixtures" / "bin" / "python"
GYM_SNIPPET = """
import json, sys, time
import gymnasium as gym, numpy as np
from gymnasium.envs.box2d.lunar_lander import heuristic
continuous, episodes = sys.argv[1] == "1", int(sys.argv[2])
env = gym.make("LunarLander-v3", continuous=continuous)
returns, started = [], time.perf_counter()
for seed in range(episodes):
    obs, _ = env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, _ = env.step(heuristic(env, obs))
        total += reward
        done = terminated or truncated
    returns.append(total)
r = np.array(returns)
print(json.dumps({"mean_return": r.mean(), "std_return": r.std(), "solved_fraction": float((r >= 200).mean()),
                  "seconds": time.perf_counter() - started, "returns": returns}))
"""


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=1000)
    args = parser.parse_args()
    subprocess.run(["bash", "-c", "source scripts/env.sh && cargo build --release --bins -q"], cwd=ROOT, check=True)
    env = dict(os.environ)
    env["LD_LIBRARY_PATH"] = f"{ROOT}/.libtorch/torch/lib:" + env.get("LD_LIBRARY_PATH", "")
    notes = []
    print("| action space | stack | episodes | mean return | std | solved (>= 200) | seconds |")
    print("|---|---|---|---|---|---|---|")
    for continuous in [False, True]:
        gym = json.loads(subprocess.check_output([str(GYM_PY), "-c", GYM_SNIPPET, "1" if continuous else "0", str(args.episodes)], text=True))
        cmd = ["./target/release/irl", "env", "heuristic", "--episodes", str(args.episodes), "--seed", "0", "--per-episode"]
        irl = json.loads(subprocess.check_output(cmd + (["--continuous"] if continuous else []), cwd=ROOT, text=True, env=env))
        space = "continuous" if continuous else "discrete"
        for name, r in [("gymnasium 1.4.0", gym), ("irl", irl)]:
            print(f"| {space} | {name} | {args.episodes} | {r['mean_return']:.1f} | {r['std_return']:.1f} | {r['solved_fraction']:.3f} | {r['seconds']:.1f} |", flush=True)
        same = sum(abs(a - b) < 1e-3 for a, b in zip(gym["returns"], irl["returns"]))
        notes.append(f"{space}: {same} of {args.episodes} episodes have the same return to 1e-3 on both stacks")

    print()
    for note in notes:
        print(note)


if __name__ == "__main__":
    main()
