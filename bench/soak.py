#!/usr/bin/env python3
"""Soak test (docs/BENCHMARKS.md): one long job while workers join and leave.

Starts an irl-server (heartbeats every 2 s) and a PPO CartPole job that never
stops by itself (16 whole episodes per iteration in tasks of two
environments, a checkpoint every 20 iterations), then for --seconds keeps between 1 and --max-workers irl-worker
processes (one slot each) connected, starting one or killing one (kill -9
or SIGTERM, at random) every 3-10 s. Every --sample seconds it records the
server's resident memory (VmRSS) and the job's env steps and ended episodes
(its metrics.csv). At the end the job is cancelled and the server stopped
with SIGTERM.

Reported: a table of the samples, env steps/s and trajectories (episodes)/s
per interval, and memory flatness: the median RSS of the first and of the
last fifth of the run, and the least-squares slope in MB per minute after
the first minute (allocator warm-up). Written to bench/results-soak.md.

    python3 bench/soak.py [--seconds 300] [--max-workers 4] [--sample 5] [--bin-dir target/release]
"""
import argparse
import csv
import os
import random
import re
import signal
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ)
ENV["LD_LIBRARY_PATH"] = f"{ROOT}/.libtorch/torch/lib:" + ENV.get("LD_LIBRARY_PATH", "")
ENV["RUST_LOG"] = "warn"

JOB = """
name = "soak"
algo = "rl"
seed = 1
[env]
id = "CartPole-v1"
[rollout]
num_envs = 16
envs_per_task = 2
episodes_per_env = 1
[train]
max_iterations = 10000000
max_env_steps = 1000000000
checkpoint_every = 20
[eval]
every = 10
episodes = 8
final_episodes = 8
random_episodes = 8
"""


def rss_mb(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def progress(metrics_path):
    """(env_steps, episodes ended so far, iteration) from metrics.csv."""
    try:
        with open(metrics_path) as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError:
        return 0, 0, 0
    if not rows:
        return 0, 0, 0
    return int(rows[-1]["env_steps"]), sum(int(r["episodes"]) for r in rows), int(rows[-1]["iteration"])


def slope_per_minute(points):
    n = len(points)
    if n < 2:
        return float("nan")
    mt = sum(t for t, _ in points) / n
    mv = sum(v for _, v in points) / n
    var = sum((t - mt) ** 2 for t, _ in points)
    return 60 * sum((t - mt) * (v - mv) for t, v in points) / var if var else float("nan")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=300)
    p.add_argument("--max-workers", type=int, default=4)
    p.add_argument("--sample", type=float, default=5)
    p.add_argument("--bin-dir", default=str(ROOT / "target" / "release"))
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default=str(ROOT / "bench" / "results-soak.md"))
    args = p.parse_args()
    rng = random.Random(args.seed)
    bin_dir = Path(args.bin_dir)
    tmp = Path(tempfile.mkdtemp(prefix="irl-soak-"))
    data = tmp / "data"
    server_log = open(tmp / "server.log", "w")
    server = subprocess.Popen(
        [bin_dir / "irl-server", "--listen", "127.0.0.1:0", "--print-address", "--data-dir", data, "--heartbeat-seconds", "2"],
        stdout=subprocess.PIPE, stderr=server_log, env={**ENV, "RUST_LOG": "info"}, text=True)
    url = "http://" + server.stdout.readline().strip().removeprefix("listening on ")
    job = tmp / "soak.toml"
    job.write_text(JOB)
    workers = []
    joins = leaves = kills = 0

    def start_worker():
        nonlocal joins
        workers.append(subprocess.Popen([bin_dir / "irl-worker", "--server", url, "--slots", "1"], env=ENV,
                                        stderr=subprocess.DEVNULL))
        joins += 1

    def stop_worker():
        nonlocal leaves, kills
        w = workers.pop(rng.randrange(len(workers)))
        if rng.random() < 0.5:
            w.kill()
            kills += 1
        else:
            w.send_signal(signal.SIGTERM)
        w.wait()
        leaves += 1

    start_worker()
    start_worker()
    job_id = subprocess.run([bin_dir / "irl", "submit", job, "--server", url], env=ENV, capture_output=True,
                            text=True, check=True).stdout.strip()
    metrics_path = data / "jobs" / job_id / "metrics.csv"
    samples = []
    started = time.monotonic()
    next_event = started + rng.uniform(3, 10)
    next_sample = started
    last = (started, *progress(metrics_path))
    while time.monotonic() - started < args.seconds:
        now = time.monotonic()
        if now >= next_event:
            if len(workers) <= 1 or (len(workers) < args.max_workers and rng.random() < 0.5):
                start_worker()
            else:
                stop_worker()
            next_event = now + rng.uniform(3, 10)
        if now >= next_sample:
            steps, episodes, iteration = progress(metrics_path)
            dt = now - last[0]
            samples.append({
                "t": now - started, "workers": len(workers), "rss": rss_mb(server.pid), "iteration": iteration,
                "steps_per_s": (steps - last[1]) / dt if dt > 0 else 0.0,
                "episodes_per_s": (episodes - last[2]) / dt if dt > 0 else 0.0,
            })
            last = (now, steps, episodes)
            next_sample = now + args.sample
        time.sleep(0.1)
    state = subprocess.run([bin_dir / "irl", "jobs", "--server", url], env=ENV, capture_output=True, text=True).stdout
    subprocess.run([bin_dir / "irl", "cancel", job_id, "--server", url], env=ENV, capture_output=True)
    for w in workers:
        w.send_signal(signal.SIGTERM)
    for w in workers:
        w.wait()
    server.send_signal(signal.SIGTERM)
    server_rc = server.wait(timeout=60)

    total_steps, total_episodes, iterations = progress(metrics_path)
    server_log.close()
    write_ms = [float(m.group(1)) for m in re.finditer(r"checkpoint written.*?ms=([0-9.]+)", re.sub(r"\x1b\[[0-9;]*m", "", (tmp / "server.log").read_text()))]
    ckpt_bytes = [f.stat().st_size for f in (data / "jobs" / job_id / "checkpoints").glob("*.ckpt")]
    body = [s for s in samples[1:]]
    fifth = max(1, len(samples) // 5)
    rss_first = statistics.median(s["rss"] for s in samples[:fifth])
    rss_last = statistics.median(s["rss"] for s in samples[-fifth:])
    slope = slope_per_minute([(s["t"], s["rss"]) for s in samples if s["t"] >= 60])
    lines = [
        "# Soak: one job while workers join and leave",
        "",
        f"`python3 bench/soak.py --seconds {args.seconds:g} --max-workers {args.max_workers} --sample {args.sample:g}` "
        f"on {os.cpu_count()} cores, {time.strftime('%Y-%m-%d')}.",
        "",
        f"- {args.seconds:g} s, {joins} worker joins, {leaves} leaves ({kills} by kill -9, the rest SIGTERM); "
        f"the job was still running at the end: {'yes' if job_id in state and 'running' in state else 'NO'}.",
        f"- {iterations} iterations, {total_steps} env steps, {total_episodes} episodes: "
        f"{total_steps / args.seconds:.0f} env steps/s and {total_episodes / args.seconds:.1f} trajectories/s on average "
        f"(median over intervals {statistics.median(s['steps_per_s'] for s in body):.0f} and "
        f"{statistics.median(s['episodes_per_s'] for s in body):.1f}).",
        f"- Server memory (VmRSS): median {rss_first:.1f} MB over the first fifth, {rss_last:.1f} MB over the last; "
        f"slope after the first minute {slope:+.2f} MB/min. Server exit code on SIGTERM: {server_rc}.",
        f"- {len(write_ms)} checkpoints written (every 20 iterations), {statistics.median(ckpt_bytes) / 1024:.0f} KiB each, "
        f"median {statistics.median(write_ms) if write_ms else float('nan'):.2f} ms to write (fsync included).",
        "",
        "| t (s) | workers | server RSS (MB) | iteration | env steps/s | trajectories/s |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for s in samples:
        lines.append(f"| {s['t']:.0f} | {s['workers']} | {s['rss']:.1f} | {s['iteration']} | {s['steps_per_s']:.0f} | {s['episodes_per_s']:.1f} |")
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:8]))


if __name__ == "__main__":
    main()
