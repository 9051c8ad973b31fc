#!/usr/bin/env python3
"""GAIL and GCL on uav-landing from the 100 scripted-pilot demos
(docs/RESULTS.md): for each algorithm and seed, `irl run
examples/<algo>-uav-landing.toml --seed S`, then one markdown row with the
policy's success rate and mean touchdown error over the 200 unseen final
episodes against the pilots' own, and the iteration, env steps and seconds
at the first evaluation (50 episodes) that beat the pilots on both.

    python3 bench/uav_landing.py [--algos gail gcl] [--seeds 1 2 3] [--parallel 3] [--irl PATH]
"""
import argparse
import csv
import json
import os
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ)
ENV["LD_LIBRARY_PATH"] = f"{ROOT}/.libtorch/torch/lib:" + ENV.get("LD_LIBRARY_PATH", "")


def run(irl, algo, seed):
    out = ROOT / "runs" / "uav" / f"{algo}-seed{seed}"
    subprocess.run([irl, "run", f"examples/{algo}-uav-landing.toml", "--seed", str(seed), "--out", out, "--json"],
                   cwd=ROOT, env=ENV, check=True, stdout=subprocess.DEVNULL)
    return out


def row(algo, seed, out):
    summary = json.loads((out / "summary.json").read_text())
    final, pilot = summary["final_episode_metrics"], summary["expert_episode_metrics"]
    first = None
    with open(out / "metrics.csv") as f:
        for r in csv.DictReader(f):
            if r["eval_success"] and float(r["eval_success"]) > pilot["success"] and float(r["eval_touchdown_error"]) < pilot["touchdown_error"]:
                first = r
                break
    beat = f"{first['iteration']} / {int(first['env_steps']):,} / {float(first['train_seconds']):.0f} s" if first else "never"
    return (f"| {algo.upper()} | {seed} | {final['success']:.3f} | {final['touchdown_error']:.3f} | "
            f"{pilot['success']:.3f} | {pilot['touchdown_error']:.3f} | {beat} | {summary['iterations']} / {summary['env_steps']:,} / {summary['train_seconds']:.0f} s |")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", nargs="+", default=["gail", "gcl"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--parallel", type=int, default=3)
    parser.add_argument("--irl", default=None, help="the irl binary (default: build target/release/irl)")
    args = parser.parse_args()
    irl = args.irl
    if irl is None:
        subprocess.run(["bash", "-c", "source scripts/env.sh && cargo build --release --bins -q"], cwd=ROOT, check=True)
        irl = str(ROOT / "target" / "release" / "irl")
    # The demo file first, once, so parallel jobs do not all fly it.
    run(irl, args.algos[0], args.seeds[0])
    cells = [(a, s) for a in args.algos for s in args.seeds][1:]
    with ThreadPoolExecutor(args.parallel) as pool:
        outs = dict(zip(cells, pool.map(lambda c: run(irl, *c), cells)))
    outs[(args.algos[0], args.seeds[0])] = ROOT / "runs" / "uav" / f"{args.algos[0]}-seed{args.seeds[0]}"
    print("| algorithm | seed | success rate | touchdown error (m) | pilots' success | pilots' error (m) | beat the pilots at (iteration / env steps / train s) | whole run |")
    print("|---|---|---|---|---|---|---|---|")
    for cell in [(a, s) for a in args.algos for s in args.seeds]:
        print(row(*cell, outs[cell]), flush=True)


if __name__ == "__main__":
    main()
