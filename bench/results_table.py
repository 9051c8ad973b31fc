#!/usr/bin/env python3
"""The results table of docs/RESULTS.md: for each environment and algorithm,
`irl study` over 1, 4, 10 and 25 demonstrations and 3 seeds (one job per
cell, in parallel over the embedded workers), then one markdown table of
normalized return (mean +- std, and the mean true return in brackets) per
number of demos, median env steps to the
jobs' target, median env steps and training seconds to 90% normalized,
and the learned-reward correlation.

    python3 bench/results_table.py [--envs cartpole pendulum lunarlander lunarlander-continuous]
        [--algos gail airl gcl bc] [--seeds 3] [--irl PATH]

--irl runs a copy of the binary (so the tree can be rebuilt while a long
grid runs); without it the script builds target/release/irl first.
"""
import argparse
import csv
import json
import statistics
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
JOBS = {
    "cartpole": "examples/imitation-cartpole.toml",
    "pendulum": "examples/imitation-pendulum.toml",
    "lunarlander": "examples/gail-lunarlander.toml",
    "lunarlander-continuous": "examples/gail-lunarlander-continuous.toml",
}
# Where an algorithm needs its own settings on an environment.
ALGO_JOBS = {
    ("pendulum", "gcl"): "examples/gcl-pendulum.toml",
    ("lunarlander", "gcl"): "examples/gcl-lunarlander.toml",
    ("lunarlander-continuous", "gcl"): "examples/gcl-lunarlander-continuous.toml",
}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(JOBS))
    parser.add_argument("--algos", nargs="+", default=["gail", "airl", "gcl", "bc"])
    parser.add_argument("--demos", default="1,4,10,25")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--irl", help="the irl binary to run (default: build target/release/irl)")
    parser.add_argument("--table-only", action="store_true", help="re-print the table from runs/results without running")
    args = parser.parse_args()
    irl = args.irl
    if irl is None and not args.table_only:
        subprocess.run(["bash", "-c", "./scripts/setup.sh && source scripts/env.sh && cargo build --release --bins -q"], cwd=ROOT, check=True)
        irl = "./target/release/irl"
    counts = [int(n) for n in args.demos.split(",")]
    print("| env | algo | " + " | ".join(f"{n} demos" for n in counts) + " | median env steps to target | median train seconds to target | median env steps to 90% | median train seconds to 90% | reward correlation |")
    print("|---|---|" + "---|" * len(counts) + "---|---|---|---|---|")
    for env in args.envs:
        for algo in args.algos:
            out = ROOT / "runs" / "results" / f"{env}-{algo}"
            job = ALGO_JOBS.get((env, algo), JOBS[env])
            cmd = f"source scripts/env.sh && {irl} study {job} --algo {algo} --demos {args.demos} --seeds {args.seeds} --out {out}"
            if not args.table_only:
                subprocess.run(["bash", "-c", cmd], cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
            rows = list(csv.DictReader(open(out / "study.csv")))
            cells = []
            for n in counts:
                values = [float(r["normalized_return"]) for r in rows if int(r["demos"]) == n]
                returns = [float(r["final_return"]) for r in rows if int(r["demos"]) == n]
                std = statistics.pstdev(values) if len(values) > 1 else 0.0
                cells.append(f"{statistics.mean(values):.3f} ± {std:.3f} ({statistics.mean(returns):.1f})")
            steps = [int(r["env_steps_to_target"]) for r in rows if r["env_steps_to_target"]]
            seconds = [float(r["train_seconds_to_target"]) for r in rows if r.get("train_seconds_to_target")]
            steps_90 = [int(r["env_steps_to_90"]) for r in rows if r.get("env_steps_to_90")]
            seconds_90 = [float(r["train_seconds_to_90"]) for r in rows if r.get("train_seconds_to_90")]
            corr = []
            for job in (out / "jobs").iterdir():
                c = json.loads((job / "summary.json").read_text()).get("learned_reward_correlation")
                if c is not None:
                    corr.append(c)
            median_steps = f"{statistics.median(steps):,.0f} ({len(steps)}/{len(rows)})" if steps else f"- (0/{len(rows)})"
            corr_text = f"{statistics.mean(corr):.2f}" if corr else "-"
            median_seconds = f"{statistics.median(seconds):.2f}" if seconds else "-"
            median_steps_90 = f"{statistics.median(steps_90):,.0f} ({len(steps_90)}/{len(rows)})" if steps_90 else f"- (0/{len(rows)})"
            median_seconds_90 = f"{statistics.median(seconds_90):.1f}" if seconds_90 else "-"
            print(f"| {env} | {algo} | " + " | ".join(cells) + f" | {median_steps} | {median_seconds} | {median_steps_90} | {median_seconds_90} | {corr_text} |", flush=True)


if __name__ == "__main__":
    main()
