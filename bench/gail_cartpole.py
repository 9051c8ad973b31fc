#!/usr/bin/env python3
"""GAIL on CartPole-v1: irl against imitation 1.0.1 + Stable-Baselines3, in one
invocation on this machine, seed by seed, so the ratio is measured, not
remembered. Standard library only; the Python stack runs in .venv-bench
(bench/python/setup.sh makes it).

For each seed, irl runs `irl run examples/gail-cartpole.toml --seed S` (demos
from one expert, made on the first run and reused) and imitation runs
bench/python/gail_cartpole.py --seed S. Both report the env steps and the
training seconds (evaluation excluded) at the first evaluation whose
normalized return (20 deterministic episodes) reaches 0.95.

    python3 bench/gail_cartpole.py --seeds 1 2 3
"""
import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run_irl(seed: int) -> dict:
    out = ROOT / "runs" / "bench" / f"irl-seed{seed}"
    cmd = ["bash", "-c", f"source scripts/env.sh && ./target/release/irl run examples/gail-cartpole.toml --seed {seed} --out {out} --json"]
    started = time.monotonic()
    subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    elapsed = time.monotonic() - started
    s = json.loads((out / "summary.json").read_text())
    return {
        "seed": seed,
        "reached": s.get("target_reached_env_steps") is not None,
        "env_steps": s.get("target_reached_env_steps"),
        "train_seconds": s.get("target_reached_train_seconds"),
        "job_wall_seconds": s["wall_seconds"],
        "process_seconds": elapsed,
        "final_normalized": s.get("final_normalized_return"),
        "expert_return": s["expert_return"],
        "random_return": s["random_return"],
    }


def run_imitation(seed: int, max_steps: int) -> dict:
    python = ROOT / ".venv-bench" / "bin" / "python"
    cmd = [str(python), str(ROOT / "bench" / "python" / "gail_cartpole.py"), "--seed", str(seed), "--max-steps", str(max_steps)]
    result = subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def median(rows, key):
    values = [r[key] for r in rows if r.get(key) is not None]
    return statistics.median(values) if values else None


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--max-steps", type=int, default=400_000, help="cap for the Python stack")
    parser.add_argument("--skip-imitation", action="store_true")
    args = parser.parse_args()

    subprocess.run(["bash", "-c", "bash scripts/setup.sh && source scripts/env.sh && cargo build --release --bins -q"], cwd=ROOT, check=True)
    if not args.skip_imitation:
        subprocess.run(["bash", "bench/python/setup.sh"], cwd=ROOT, check=True)
    irl_rows, py_rows = [], []
    for seed in args.seeds:
        irl_rows.append(run_irl(seed))
        print("irl", json.dumps(irl_rows[-1]), file=sys.stderr, flush=True)
        if not args.skip_imitation:
            py_rows.append(run_imitation(seed, args.max_steps))
            print("imitation", json.dumps(py_rows[-1]), file=sys.stderr, flush=True)

    print(f"| stack | seeds | reached 95% | median env steps | median train seconds |")
    print(f"|---|---|---|---|---|")
    for name, rows in [("irl", irl_rows), ("imitation 1.0.1 + SB3", py_rows)]:
        if rows:
            reached = sum(1 for r in rows if r["reached"])
            print(f"| {name} | {' '.join(str(r['seed']) for r in rows)} | {reached}/{len(rows)} | {median(rows, 'env_steps')} | {median(rows, 'train_seconds'):.2f} |")
    if irl_rows and py_rows:
        ts = median(py_rows, "train_seconds") / median(irl_rows, "train_seconds")
        st = median(py_rows, "env_steps") / median(irl_rows, "env_steps")
        print(f"\nspeed-up in training wall-clock (median/median): {ts:.1f}x; env steps ratio: {st:.1f}x fewer for irl")
    print(json.dumps({"irl": irl_rows, "imitation": py_rows}))


if __name__ == "__main__":
    main()
