#!/usr/bin/env python3
"""IRL from logged data over seeds (docs/RESULTS.md): for each seed, fit the
dynamics model on the logs with that seed, train each algorithm in the
learned environment with that seed, and score every policy on the real
environment on the same 200 seeded episodes (1000-1199) as the baselines.
Needs the logs, the expert and its demos that the example scripts make:

    examples/air-purifier-from-logs/run.sh; examples/pendulum-from-logs/run.sh
    python3 bench/from_logs.py [--cases air-purifier pendulum] [--seeds 1 2 3] [--parallel 2] [--reuse]

Writes the dynamics errors and the score table to bench/results-from-logs.md.
"""
import argparse
import json
import os
import statistics
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ)
ENV["LD_LIBRARY_PATH"] = f"{ROOT}/.libtorch/torch/lib:" + ENV.get("LD_LIBRARY_PATH", "")
CASES = {
    "air-purifier": {"example": "air-purifier-from-logs", "env": "air-purifier", "algos": ["gcl", "gail", "bc"], "baselines": {"today's rule controller": "rule"}},
    "pendulum": {"example": "pendulum-from-logs", "env": "Pendulum-v1", "algos": ["gail", "bc"], "baselines": {}},
}


def irl(*args, stdout=subprocess.PIPE):
    return subprocess.run([str(ROOT / "target/release/irl"), *map(str, args)], cwd=ROOT, env=ENV, check=True, stdout=stdout, stderr=subprocess.DEVNULL, text=True).stdout


def score(env, controller):
    return json.loads(irl("eval", "--env", env, "--controller", controller, "--episodes", 200, "--seed", 1000))


def job_file(case, algo, model, out):
    """The example's job file with the model and demos paths made absolute."""
    example = ROOT / "examples" / case["example"]
    text = (example / f"{algo}.toml").read_text()
    text = text.replace(f"../../runs/{case['example']}/dynamics/dynamics.safetensors", str(model))
    text = text.replace("../../runs/", f"{ROOT}/runs/")
    path = out / f"{algo}.toml"
    path.write_text(text)
    return path


def run_seed(name, case, seed, reuse):
    out = ROOT / "runs" / "from-logs-bench" / name / f"seed{seed}"
    out.mkdir(parents=True, exist_ok=True)
    example = ROOT / "examples" / case["example"]
    irl("run", example / "dynamics.toml", "--seed", seed, "--out", out / "dynamics", stdout=subprocess.DEVNULL)
    dynamics = json.loads((out / "dynamics" / "summary.json").read_text())
    scores = {}
    for algo in case["algos"]:
        # --reuse: keep a policy already trained (the dynamics fit is seeded
        # and deterministic, so it is the same model).
        if not (reuse and (out / algo / "policy.safetensors").exists()):
            irl("run", job_file(case, algo, out / "dynamics" / "dynamics.safetensors", out), "--seed", seed, "--out", out / algo, stdout=subprocess.DEVNULL)
        scores[algo] = score(case["env"], out / algo / "policy.safetensors")
    return seed, dynamics, scores


def fmt(values, digits):
    mean = statistics.mean(values)
    return f"{mean:.{digits}f} ± {statistics.pstdev(values):.{digits}f}" if len(values) > 1 else f"{mean:.{digits}f}"


def report(name, case, runs):
    data = ROOT / "runs" / case["example"]
    random = score(case["env"], "random")["mean_return"]
    expert = score(case["env"], data / "expert" / "policy.safetensors")
    normalize = lambda r: (r - random) / (expert["mean_return"] - random)
    lines = [f"## {name}", "", f"Seeds {', '.join(str(s) for s, _, _ in runs)}; true return on {case['env']} seeds 1000-1199 (200 episodes), "
             f"normalized between the random policy ({random:.2f}) and the PPO expert ({expert['mean_return']:.2f}).", ""]
    names = list(runs[0][1]["one_step_rmse"].keys())
    lines += ["| held-out error | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for key, label in [("one_step_rmse", "one-step RMSE"), ("one_step_rmse_persistence", "one-step, persistence"),
                       ("rollout_rmse", f"{runs[0][1]['rollout_horizon']}-step open-loop RMSE"), ("rollout_rmse_persistence", "open-loop, persistence"),
                       ("rollout_rmse_step_mean", "open-loop, logged mean at each step")]:
        if key not in runs[0][1]:
            continue
        lines.append(f"| {label} | " + " | ".join(fmt([d[key][n] for _, d, _ in runs], 4) for n in names) + " |")
    metric_names = sorted(expert["episode_metrics"].keys())
    lines += ["", "| controller | true return | normalized |" + "".join(f" {m} |" for m in metric_names), "|---" * (3 + len(metric_names)) + "|"]

    def row(label, results):
        returns = [r["mean_return"] for r in results]
        metrics = "".join(f" {fmt([r['episode_metrics'][m] for r in results], 2)} |" for m in metric_names)
        per_seed = " (" + ", ".join(f"{normalize(r):.3f}" for r in returns) + ")" if len(returns) > 1 else ""
        lines.append(f"| {label} | {fmt(returns, 2)} | {fmt([normalize(r) for r in returns], 3)}{per_seed} |{metrics}")

    for label, controller in case["baselines"].items():
        row(label, [score(case["env"], controller)])
    row("PPO expert (true reward, simulator)", [expert])
    for algo in case["algos"]:
        row(f"{algo.upper()} in the learned environment" if algo != "bc" else "BC (no environment)", [s[algo] for _, _, s in runs])
    return "\n".join(lines) + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--reuse", action="store_true", help="refit the dynamics, but keep policies already trained")
    args = parser.parse_args()
    sections = []
    for name in args.cases:
        case = CASES[name]
        with ThreadPoolExecutor(args.parallel) as pool:
            runs = sorted(pool.map(lambda s: run_seed(name, case, s, args.reuse), args.seeds))
        sections.append(report(name, case, runs))
        print(sections[-1], flush=True)
    header = "# IRL from logged data\n\n`python3 bench/from_logs.py " + " ".join(["--cases", *args.cases, "--seeds", *map(str, args.seeds)]) + "`\n\n"
    (ROOT / "bench" / "results-from-logs.md").write_text(header + "\n".join(sections))


if __name__ == "__main__":
    main()
