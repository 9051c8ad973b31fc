#!/usr/bin/env python3
"""(a) for DAC on a kept bench/transfer.py run (--keep DIR, made with
--off-policy-steps 0): DAC trained in the train world on the kept demos,
its policy carried over to the test world and scored as transfer.py's
cells are (irl eval, the same 50 unseen episodes):

    python3 bench/transfer_dac.py --pair uav-payload-wind --kept DIR [--seeds 1] [--steps 100000]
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
    p.add_argument("--pair", choices=sorted(transfer.PAIRS), default="uav-payload-wind")
    p.add_argument("--kept", type=Path, required=True)
    p.add_argument("--seeds", type=int, nargs="+", default=[1])
    p.add_argument("--steps", type=int, default=100_000)
    args = p.parse_args()
    pair = transfer.PAIRS[args.pair]
    demos = args.kept.resolve() / "demos.safetensors"
    with tempfile.TemporaryDirectory(prefix="transfer-dac-") as tmp:
        dir = Path(tmp)
        server = transfer.Server(dir / "data")
        try:
            for seed in args.seeds:
                job = transfer.base("dac", seed, pair["train"], args.steps, 50) + transfer.OFF_POLICY + f"[demos]\npath = \"{demos}\"\n"
                _, out, summary = server.job(dir, f"dac-{seed}", job)
                cells = {"(a) DAC policy": transfer.evaluate(out / "policy.safetensors", pair["test"]),
                         "DAC in the train world": transfer.evaluate(out / "policy.safetensors", pair["train"]),
                         "seconds": round(summary["_seconds"])}
                print(f"seed {seed}: {json.dumps(cells)}", flush=True)
        finally:
            server.close()


if __name__ == "__main__":
    sys.exit(main())
