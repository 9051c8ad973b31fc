#!/usr/bin/env python3
"""Real-time rollout scaling on uav-landing (docs/BENCHMARKS.md).

With clock_speed 1.0 every simulated step takes its 99 ms of wall time, as in
AirSim, so one simulator yields one episode per episode length and the CPU
idles: throughput can only come from running many simulators at once. This
starts an irl-server and N irl-worker processes (one slot each) on loopback,
runs a PPO job whose every iteration asks for whole episodes from
N x envs_per_task simulators for 256 steps each (25.3 s of simulated time)
and measures the trajectories per minute the learner receives: the
episodes that ended in an iteration's rollouts (metrics.csv's `episodes`)
over that iteration's wall time, median over the iterations after the
first. (A whole-episodes budget would measure the slowest episode instead:
each iteration waits for its last straggler.) The baseline, in the same invocation, is the
one-worker run: the scaling ratio is throughput / (N x one worker's).
Also the system-wide CPU use while the rollouts ran, and with clock_speed 0
the simulator's env steps per second on one core and on two.

    python3 bench/uav_realtime.py [--workers 1 2 4 8] [--envs-per-task 8] [--wide 64 256] [--iterations 4] [--light-update]
"""
import argparse
import csv
import json
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ)
ENV["LD_LIBRARY_PATH"] = f"{ROOT}/.libtorch/torch/lib:" + ENV.get("LD_LIBRARY_PATH", "")
BIN = ROOT / "target" / "release"


def cpu_times():
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:]]
    idle = fields[3] + fields[4]
    return sum(fields), idle


def job_toml(num_envs, envs_per_task, iterations, light_update):
    # A light update (one pass, large minibatches) keeps the learner's serial
    # PPO step from hiding the rollouts' scaling; off, it is the whole loop.
    ppo = "[ppo]\nepochs = 1\nminibatch_size = 4096\n" if light_update else ""
    return f"""
name = "uav-realtime-bench"
algo = "rl"
seed = 1
[env]
id = "uav-landing"
clock_speed = 1.0
[rollout]
num_envs = {num_envs}
envs_per_task = {envs_per_task}
steps_per_env = 256
[train]
max_iterations = {iterations}
[eval]
every = 0
random_episodes = 1
final_episodes = 1
{ppo}"""


def run(workers, envs_per_task, iterations, light_update):
    """Trajectories per minute and CPU busy fraction for one configuration."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        server = subprocess.Popen(
            [BIN / "irl-server", "--listen", "127.0.0.1:0", "--print-address", "--data-dir", tmp / "data"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=ENV)
        address = server.stdout.readline().split()[-1]
        url = f"http://{address}"
        procs = [subprocess.Popen([BIN / "irl-worker", "--server", url, "--slots", "1"], env=ENV,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for _ in range(workers)]
        try:
            job = tmp / "job.toml"
            job.write_text(job_toml(workers * envs_per_task, envs_per_task, iterations, light_update))
            job_id = subprocess.check_output([BIN / "irl", "submit", job, "--server", url], text=True, env=ENV).split()[-1]
            total0, idle0 = cpu_times()
            subprocess.run([BIN / "irl", "watch", job_id, "--server", url, "--json"], stdout=subprocess.DEVNULL, env=ENV, check=True)
            total1, idle1 = cpu_times()
            out = tmp / "export"
            subprocess.run([BIN / "irl", "export", job_id, "--server", url, "--out", out], stdout=subprocess.DEVNULL, env=ENV, check=True)
            with open(out / "metrics.csv") as f:
                rows = list(csv.DictReader(f))
            rates = [int(b["episodes"]) / (float(b["wall_seconds"]) - float(a["wall_seconds"])) * 60 for a, b in zip(rows, rows[1:])]
            per_minute = statistics.median(rates)
            busy = 1 - (idle1 - idle0) / max(total1 - total0, 1)
            return per_minute, busy
        finally:
            for p in procs:
                p.terminate()
            server.terminate()
            for p in procs + [server]:
                p.wait()


def steps_per_second(threads):
    out = subprocess.check_output(
        [BIN / "irl", "env", "bench", "--env", "uav-landing", "--option", "clock_speed=0", "--steps", "200000", "--threads", str(threads)],
        text=True, env=ENV)
    return json.loads(out)["steps_per_second"]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--envs-per-task", type=int, default=8)
    parser.add_argument("--wide", type=int, nargs="+", default=[64, 256], help="envs per task for the one-worker, many-environments rows")
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5, help="runs of the clock_speed 0 measurement")
    parser.add_argument("--light-update", action="store_true", help="one PPO pass with 4096-step minibatches, so the table measures the rollouts")
    args = parser.parse_args()
    subprocess.run(["bash", "-c", "source scripts/env.sh && cargo build --release --bins -q"], cwd=ROOT, check=True)

    print("| worker processes | simulators each | trajectories / minute | scaling vs 1 worker | CPU busy (2 cores) |")
    print("|---|---|---|---|---|")
    base = None
    for workers in args.workers:
        rate, busy = run(workers, args.envs_per_task, args.iterations, args.light_update)
        base = base or rate / workers
        print(f"| {workers} | {args.envs_per_task} | {rate:,.0f} | {rate / (workers * base):.2f} | {busy:.0%} |", flush=True)
    for wide in args.wide:
        rate, busy = run(1, wide, args.iterations, args.light_update)
        print(f"| 1 | {wide} | {rate:,.0f} | {rate / (wide / args.envs_per_task * base):.2f} | {busy:.0%} |", flush=True)

    ones = [steps_per_second(1) for _ in range(args.repeats)]
    twos = [steps_per_second(2) for _ in range(args.repeats)]
    one, two = statistics.median(ones), statistics.median(twos)
    print()
    print("| clock_speed 0 | env steps / s | physics steps / s | simulated seconds per wall second |")
    print("|---|---|---|---|")
    for label, rate in [("1 thread", one), ("2 threads", two)]:
        print(f"| {label} | {rate:,.0f} | {rate * 33:,.0f} | {rate * 0.099:,.0f} |")


if __name__ == "__main__":
    main()
