#!/usr/bin/env python3
"""The learned rewards of a kept bench/transfer.py run (--keep DIR), trained
on again with `[reward] entropy_bonus` (r - τ log π, the maximum-entropy
objective AIRL's and GCL's own policies maximized), by `[reward] path`, in
the train and the test world; scored as transfer.py's cells are (irl eval,
the same 50 unseen episodes):

    python3 bench/transfer_entropy.py --pair lunarlander-wind --kept DIR [--seeds 1 2 3] [--tau 1.0]
"""
import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import transfer  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--pair", choices=sorted(transfer.PAIRS), default="lunarlander-wind")
    p.add_argument("--kept", type=Path, required=True, help="a --keep folder of bench/transfer.py")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--rewards", nargs="+", default=["airl", "airl-state-only", "gcl"])
    p.add_argument("--tau", type=float, default=1.0)
    p.add_argument("--steps", type=int, default=1_000_000)
    args = p.parse_args()
    pair = transfer.PAIRS[args.pair]
    with tempfile.TemporaryDirectory(prefix="transfer-entropy-") as tmp:
        dir = Path(tmp)
        server = transfer.Server(dir / "data")
        try:
            for seed in args.seeds:
                cells = {}
                for name in args.rewards:
                    reward = args.kept.resolve() / f"{name}-{seed}" / "reward.safetensors"
                    table = f"[reward]\npath = \"{reward}\"\nentropy_bonus = {args.tau}"
                    for side in ("train", "test"):
                        job = transfer.on_policy(pair, "rl", seed, pair[side], args.steps, table)
                        _, out, _ = server.job(dir, f"{name}-{side}-{seed}", job)
                        cells[f"{name}'s reward - {args.tau} log pi, {side} world"] = transfer.evaluate(out / "policy.safetensors", pair[side])
                print(f"seed {seed}: {json.dumps(cells)}", flush=True)
        finally:
            server.close()


if __name__ == "__main__":
    sys.exit(main())
