#!/usr/bin/env python3
"""Mixed-initiative GAIL on uav-landing against the offline route (docs/RESULTS.md).

Offline: GAIL from the scripted pilot's 100 landings (examples/gail-uav-landing.toml);
the person's time is the time it takes to fly them (their steps x 0.1 s).
Mixed: the same job from 10 of those landings, while the scripted pilot watches
the job's policy fly live (`irl pilot --scripted`, JobService.Pilot) and takes
the controls whenever the craft drifts off the pad track; its person-time is
the 10 landings plus the time it held the controls. The pilot flies at
--clock-speed times real time to keep the benchmark short; the person-time is
counted in simulated seconds, what a person at real time would spend. The
pilot stops once it has held the controls for --budget-steps steps, or after
--max-episodes live episodes. A third run, the job from the 10 landings with
no pilot, shows what the interventions add.

Each run starts its own irl-server and two workers (4 slots) on loopback and
reports the final evaluation on 200 unseen starts (kept best policy), the env
steps, and the first evaluation that beat the pilots on both success rate and
touchdown error.

    python3 bench/mixed_initiative.py [--seed 1] [--budget-steps 1000] [--clock-speed 10] [--runs mixed,ten,offline]
"""
import argparse
import csv
import json
import os
import subprocess
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ)
ENV["LD_LIBRARY_PATH"] = f"{ROOT}/.libtorch/torch/lib:" + ENV.get("LD_LIBRARY_PATH", "")
STEP_SECONDS = 0.1


def job_toml(demos: Path, episodes: int, seed: int) -> str:
    # examples/gail-uav-landing.toml's tables, with the demos given here.
    example = (ROOT / "examples" / "gail-uav-landing.toml").read_text()
    kept = []
    skip = False
    for line in example.splitlines():
        if line.startswith("["):
            skip = line.strip() in ("[demos]", "[pilot]")
        if not skip and not line.startswith("seed ="):
            kept.append(line)
    return "\n".join(kept).replace('name = "gail-uav-landing"', f'name = "gail-uav-landing"\nseed = {seed}') + (
        f'\n[demos]\npath = "{demos}"\nepisodes = {episodes}\n'
    )


def irl(bin_dir: Path, *args, **kw):
    return subprocess.run([str(bin_dir / "irl"), *args], env=ENV, check=True, capture_output=True, text=True, **kw).stdout


def beat_pilots_at(metrics: Path, pilots: dict):
    for row in csv.DictReader(metrics.open()):
        s, e = row.get("eval_success"), row.get("eval_touchdown_error")
        if s and e and float(s) > pilots["success"] and float(e) < pilots["touchdown_error"]:
            return int(row["env_steps"])
    return None


def run(bin_dir: Path, name: str, demos: Path, episodes: int, args, pilots: dict) -> dict:
    work = Path(tempfile.mkdtemp(prefix=f"irl-mixed-{name}-"))
    server = subprocess.Popen(
        [str(bin_dir / "irl-server"), "--listen", "127.0.0.1:0", "--print-address", "--data-dir", str(work / "data")],
        env=ENV, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    url = "http://" + server.stdout.readline().split()[-1]
    workers = [subprocess.Popen([str(bin_dir / "irl-worker"), "--server", url, "--slots", "4"], env=ENV, stderr=subprocess.DEVNULL) for _ in range(2)]
    try:
        job = work / "job.toml"
        job.write_text(job_toml(demos, episodes, args.seed))
        started = time.time()
        job_id = irl(bin_dir, "submit", str(job), "--server", url).strip()
        flown = {"steps": 0, "episodes": 0, "lines": []}
        pilot_thread = None
        if name == "mixed":
            pilot_thread = threading.Thread(target=fly, args=(bin_dir, url, job_id, args, flown), daemon=True)
            pilot_thread.start()
        irl(bin_dir, "watch", job_id, "--json", "--server", url)
        if pilot_thread:
            pilot_thread.join(timeout=30)
        out = work / "out"
        irl(bin_dir, "export", job_id, "--out", str(out), "--server", url)
        summary = json.loads((out / "summary.json").read_text())
        final = summary["final_episode_metrics"]
        return {
            "run": name, "seed": args.seed, "demo_episodes": episodes,
            "final_success": final["success"], "final_touchdown_error": final["touchdown_error"],
            "env_steps": summary["env_steps"], "beat_pilots_at_env_steps": beat_pilots_at(out / "metrics.csv", pilots),
            "intervention_steps": flown["steps"], "live_episodes": flown["episodes"], "wall_seconds": round(time.time() - started),
        }
    finally:
        for w in workers:
            w.terminate()
        server.terminate()
        server.wait(timeout=30)


def fly(bin_dir: Path, url: str, job_id: str, args, flown: dict) -> None:
    """The scripted pilot, until its budget of held steps is spent."""
    pilot = subprocess.Popen(
        [str(bin_dir / "irl"), "pilot", job_id, "--scripted", "--episodes", str(args.max_episodes), "--clock-speed",
         str(args.clock_speed), "--seed", str(1000 + args.seed), "--json", "--server", url],
        env=ENV, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    for line in pilot.stdout:
        episode = json.loads(line)
        if "episode" not in episode:
            break
        flown["steps"] += episode["human_steps"]
        flown["episodes"] += 1
        if flown["steps"] >= args.budget_steps:
            break
    pilot.terminate()
    pilot.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--budget-steps", type=int, default=1000)
    parser.add_argument("--max-episodes", type=int, default=60)
    parser.add_argument("--clock-speed", type=float, default=10.0)
    parser.add_argument("--runs", default="mixed,ten,offline")
    parser.add_argument("--bin", type=Path, default=ROOT / "target" / "release")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="irl-mixed-demos-"))
    hundred = work / "pilot-100.safetensors"
    info = irl(args.bin, "demos", "pilot", "--episodes", "100", "--seed", "0", "--out", str(hundred))
    print(info.strip(), flush=True)
    # The first 10 of the 100 (the pilot's episodes and habits are seeded in order).
    ten = work / "pilot-10.safetensors"
    irl(args.bin, "demos", "pilot", "--episodes", "10", "--seed", "0", "--out", str(ten))

    def demo_steps(path: Path) -> int:
        text = irl(args.bin, "demos", "info", str(path))
        return int(text.split("steps: ")[1].split()[0])
    pilots = {"success": 0.77, "touchdown_error": 0.361}
    for line in info.splitlines():
        if "success rate" in line:
            pilots["success"] = float(line.split("success rate ")[1].split(",")[0])
            pilots["touchdown_error"] = float(line.split("touchdown error ")[1].split(" m")[0])
    human = {"offline": demo_steps(hundred) * STEP_SECONDS, "ten": demo_steps(ten) * STEP_SECONDS}
    print(json.dumps({"pilots": pilots, "demo_seconds_100": human["offline"], "demo_seconds_10": human["ten"]}), flush=True)
    for name in args.runs.split(","):
        result = run(args.bin, name, hundred, 100 if name == "offline" else 10, args, pilots)
        demo_seconds = human["offline"] if name == "offline" else human["ten"]
        result["human_minutes"] = round((demo_seconds + result["intervention_steps"] * STEP_SECONDS) / 60, 2)
        print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
