#!/usr/bin/env python3
"""The off-policy cells of bench/transfer.py on a kept run (--keep DIR,
made with --off-policy-steps 0), scored as transfer.py's cells are (irl
eval, the same 50 unseen episodes):

    python3 bench/transfer_off_policy.py --pair uav-payload-wind --kept DIR [--algo dac|iq_learn] [--seeds 1] [--steps 100000]

DAC (the default): trained in the train world on the kept demos, its policy
carried over to the test world, an (a) cell. IQ-Learn: trained likewise,
then a fresh PPO policy trained in the test world on its reward (`[reward]
from`), a (b) cell; its own policy carried over is printed as (a+). On the
learned-dynamics pair (air-purifier-fan-logs) the train and test worlds are
the kept run's two dynamics models, each scored on its real purifier.
"""
import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import transfer  # noqa: E402


def kept_worlds(pair, kept):
    """The pair with its job worlds the kept run's two dynamics models, as
    transfer.learned_worlds made them (the simulated pairs as they are)."""
    if not pair.get("logs"):
        return pair
    return transfer.with_models(pair, {side: kept / f"model-{side}" / "dynamics.safetensors" for side in ("train", "test")})


def one_seed(server, dir, pair, args, seed, demos):
    train, test_real = pair["train"], pair.get("test_real", pair["test"])
    job = transfer.base(args.algo, seed, train, args.steps, 50) + transfer.OFF_POLICY + f"[demos]\npath = \"{demos}\"\n"
    job_id, out, summary = server.job(dir, f"{args.algo}-{seed}", job)
    own = transfer.evaluate(out / "policy.safetensors", test_real)
    cells = {"seconds": round(summary["_seconds"])}
    if args.algo == "dac":
        cells["(a) DAC policy"] = own
        cells["DAC in the train world"] = transfer.evaluate(out / "policy.safetensors", pair.get("train_real", train))
        return cells
    cells["(a+) iq_learn's own policy"] = own
    reward = f"[reward]\nfrom = \"{job_id}\"\n"
    _, out, summary = server.job(dir, f"rl-on-iq_learn-reward-{seed}", transfer.on_policy(pair, "rl", seed, pair["test"], args.on_policy_steps, reward))
    cells["(b) RL on iq_learn's reward"] = transfer.evaluate(out / "policy.safetensors", test_real)
    cells["rl seconds"] = round(summary["_seconds"])
    return cells


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--pair", choices=sorted(transfer.PAIRS), default="uav-payload-wind")
    p.add_argument("--kept", type=Path, required=True, help="a bench/transfer.py --keep folder: its demos (and models)")
    p.add_argument("--algo", choices=["dac", "iq_learn"], default="dac")
    p.add_argument("--seeds", type=int, nargs="+", default=[1])
    p.add_argument("--steps", type=int, default=100_000, help="env steps of the off-policy job (one SAC update each)")
    p.add_argument("--on-policy-steps", type=int, default=1_000_000, help="env steps of the PPO job on IQ-Learn's reward")
    p.add_argument("--out", type=Path, help="keep the jobs' folders here")
    args = p.parse_args()
    kept = args.kept.resolve()
    pair = kept_worlds(transfer.PAIRS[args.pair], kept)
    if args.pair == "air-purifier-fan-logs" and args.on_policy_steps == 1_000_000:
        args.on_policy_steps = 384_000  # transfer.py's --steps for this pair (RESULTS.md)
    with tempfile.TemporaryDirectory(prefix="transfer-off-policy-") as tmp:
        dir = args.out or Path(tmp)
        dir.mkdir(parents=True, exist_ok=True)
        server = transfer.Server(dir / "data")
        try:
            for seed in args.seeds:
                print(f"seed {seed}: {json.dumps(one_seed(server, dir, pair, args, seed, kept / 'demos.safetensors'))}", flush=True)
        finally:
            server.close()


if __name__ == "__main__":
    sys.exit(main())
