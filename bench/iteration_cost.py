#!/usr/bin/env python3
"""What one iteration of the flagship example costs, against its recorded
figure: GAIL on CartPole-v1 (examples/gail-cartpole.toml, `irl run`, two
embedded workers, 2,048 env steps per iteration).

For each seed and repeat it runs `irl run examples/gail-cartpole.toml --seed S`
and reads the job's metrics.csv: training seconds per iteration (evaluation
excluded, as the job counts them), the process's CPU seconds per iteration,
and, where metrics.csv has them, the seconds of each phase (collect, reward
update, policy update, evaluation, checkpoint, waiting for workers). The
median over all runs is compared with bench/iteration_cost.json; when it is
more than `margin` times the recorded figure the script says REGRESSION in
large letters and exits 1. The machine's load is printed beside the figures:
the recorded one was measured on a quiet machine, and a busy one is slower
without any regression (the CPU seconds per iteration move less than the wall
seconds do).

    python3 bench/iteration_cost.py                  # seeds 0 1 2, 2 repeats
    python3 bench/iteration_cost.py --seeds 3 --repeats 5
    python3 bench/iteration_cost.py --irl path/to/irl # another build (a git worktree's)

Standard library only; run it after ./scripts/run-example.sh (or any build).
"""
import argparse
import csv
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RECORDED = Path(__file__).resolve().parent / "iteration_cost.json"
PHASES = ["collect", "reward_update", "policy_update", "evaluation", "checkpoint", "waiting_for_workers"]


def children_cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_once(irl: Path, seed: int, out: Path) -> dict:
    env = dict(os.environ)
    libtorch_lib = ROOT / ".libtorch" / "torch" / "lib"
    env["LD_LIBRARY_PATH"] = f"{libtorch_lib}:{env.get('LD_LIBRARY_PATH', '')}"
    cpu_before = children_cpu_seconds()
    started = time.monotonic()
    cmd = [str(irl), "run", "examples/gail-cartpole.toml", "--seed", str(seed), "--out", str(out), "--json"]
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    process_seconds = time.monotonic() - started
    cpu = children_cpu_seconds() - cpu_before
    summary = json.loads((out / "summary.json").read_text())
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    iterations = len(rows)
    phases = {}
    for phase in PHASES:
        column = f"{phase}_seconds"
        if rows and column in rows[0]:
            phases[phase] = sum(float(r[column] or 0) for r in rows) / iterations
    return {
        "seed": seed,
        "iterations": iterations,
        "train_seconds_per_iteration": summary["train_seconds"] / iterations,
        # The whole process (expert demos reused, random baseline, final
        # evaluation included): a coarse figure, for the CPU ratio only.
        "process_cpu_seconds_per_iteration": cpu / iterations,
        "process_seconds": process_seconds,
        "phases": phases,
        "final_normalized": summary.get("final_normalized_return"),
    }


def banner(text: str) -> str:
    line = "!" * (len(text) + 8)
    return f"\n{line}\n!!! {text} !!!\n{line}\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--irl", type=Path, default=ROOT / "target" / "release" / "irl", help="the irl binary to measure")
    args = parser.parse_args()
    recorded = json.loads(RECORDED.read_text())
    load_before = os.getloadavg()[0]
    runs = []
    for repeat in range(args.repeats):
        for seed in args.seeds:
            out = ROOT / "runs" / "bench" / f"iteration-cost-seed{seed}-r{repeat}"
            run = run_once(args.irl, seed, out)
            runs.append(run)
            phases = " ".join(f"{k}={v:.3f}" for k, v in run["phases"].items())
            print(f"seed {seed} repeat {repeat}: {run['iterations']} iterations, "
                  f"{run['train_seconds_per_iteration']:.3f} s/iteration, "
                  f"{run['process_cpu_seconds_per_iteration']:.3f} CPU s/iteration {phases}", flush=True)
    load_after = os.getloadavg()[0]
    median = statistics.median(r["train_seconds_per_iteration"] for r in runs)
    cpu_median = statistics.median(r["process_cpu_seconds_per_iteration"] for r in runs)
    limit = recorded["train_seconds_per_iteration"] * recorded["margin"]
    print(f"\nmedian over {len(runs)} runs: {median:.3f} s/iteration, {cpu_median:.3f} CPU s/iteration "
          f"(1-minute load {load_before:.1f} before, {load_after:.1f} after)")
    print(f"recorded: {recorded['train_seconds_per_iteration']:.3f} s/iteration on {recorded['measured']} "
          f"({recorded['commit']}); limit {limit:.3f} (x{recorded['margin']})")
    phase_medians = {p: statistics.median(r["phases"][p] for r in runs) for p in PHASES if all(p in r["phases"] for r in runs)}
    if phase_medians:
        print("median seconds per iteration by phase: " + ", ".join(f"{p} {v:.3f}" for p, v in phase_medians.items()))
    print(json.dumps({"median_train_seconds_per_iteration": median, "median_cpu_seconds_per_iteration": cpu_median,
                      "load": [load_before, load_after], "runs": runs}))
    if median > limit:
        busy = " (the machine was busy: measure again on a quiet one)" if max(load_before, load_after) > 1.5 else ""
        print(banner(f"REGRESSION: {median:.3f} s per iteration, over {limit:.3f}{busy}"))
        return 1
    print("ok: within the recorded figure's margin")
    return 0


if __name__ == "__main__":
    sys.exit(main())
