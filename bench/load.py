#!/usr/bin/env python3
"""The hub's scale test (docs/BENCHMARKS.md "The hub's scale").

Starts one irl-server on loopback with --jobs PPO CartPole jobs that never
stop by themselves (each iteration --tasks tasks of one environment and
--steps steps, one PPO epoch: the learner's share stays small), then for
each count in --workers runs `irl-load` (fake workers that answer every task
at once with trajectories of its shape) for --seconds, and measures from the
server's /metrics and /proc:

- tasks dispatched and completed per second (irl_tasks_done_total);
- segment ingest in MB/s (the protobuf bytes of the trajectories sent);
- p50 and p99 of a task's wait from queueing to dispatch
  (irl_task_queue_wait_seconds, interpolated within its buckets);
- the server's resident memory per connected worker (VmRSS with the workers
  connected, less VmRSS before they connected, over their count);
- the server's CPU (user + system seconds per second) and its CPU per task;
- the learners' share (irl_learner_update_seconds' sum per second).

Writes a Markdown table (--out) and a PNG of the curves (--figure; needs
matplotlib: .venv-bench has it). Every run is bounded: irl-load refuses
more than 2,000 workers or an hour, and the server is stopped at the end.

    python3 bench/load.py [--workers 10,30,100,300,1000] [--slots 4] [--seconds 30] \
        [--repeats 3] [--jobs 4] [--tasks 1024] [--steps 8] [--bin-dir target/release] \
        [--out bench/results-load.md] [--figure docs/figures/hub-load.png] \
        [--baseline OLD-RESULTS.md] [--replot RESULTS.md]

--baseline draws an earlier run's curves (other binaries: --bin-dir)
dashed beside these; --replot redraws a results file's figure.
"""
import argparse
import json
import os
import re
import socket
import statistics
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

from soak import rss_mb  # bench/soak.py: a process's VmRSS in MB

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ)
ENV["LD_LIBRARY_PATH"] = f"{ROOT}/.libtorch/torch/lib:" + ENV.get("LD_LIBRARY_PATH", "")
ENV["RUST_LOG"] = "warn"
TICKS = os.sysconf("SC_CLK_TCK")

JOB = """
name = "load-{k}"
algo = "rl"
seed = {k}
[env]
id = "CartPole-v1"
[rollout]
num_envs = {tasks}
envs_per_task = 1
steps_per_env = {steps}
task_timeout_seconds = 600
[train]
max_iterations = 10000000
max_env_steps = 1000000000
[ppo]
epochs = 1
minibatch_size = {batch}
[eval]
every = 1000000
episodes = 1
final_episodes = 1
random_episodes = 1
"""


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid):
    """The process's user + system CPU seconds: (all, its tokio runtime's
    threads': the hub, the RPCs and the ingest; the rest is the learners',
    libtorch's and the job threads')."""
    total = runtime = 0.0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            comm, rest = task.joinpath("stat").read_text().rsplit(")", 1)
        except OSError:
            continue  # a thread that just ended
        fields = rest.split()
        seconds = (int(fields[11]) + int(fields[12])) / TICKS
        total += seconds
        if comm.split("(", 1)[1].startswith("tokio-rt"):
            runtime += seconds
    return total, runtime


def scrape(url):
    """{name: value} of the plain samples, and the queue-wait buckets."""
    text = urllib.request.urlopen(url, timeout=10).read().decode()
    samples, buckets = {}, {}
    for line in text.splitlines():
        m = re.match(r'^(\w+)(\{[^}]*\})? ([0-9.eE+-]+|\+Inf|NaN)$', line)
        if not m:
            continue
        name, labels, value = m.group(1), m.group(2) or "", float(m.group(3))
        if name == "irl_task_queue_wait_seconds_bucket":
            le = re.search(r'le="([^"]+)"', labels).group(1)
            buckets[float("inf") if le == "+Inf" else float(le)] = value
        elif not labels:
            samples[name] = value
    return samples, buckets


def quantile(before, after, q):
    """The q-quantile of the observations between two scrapes of a
    cumulative histogram, linear within its bucket."""
    edges = sorted(after)
    counts = [after[e] - before.get(e, 0.0) for e in edges]
    total = counts[-1]
    if total <= 0:
        return float("nan")
    target, lower, below = q * total, 0.0, 0.0
    for edge, cumulative in zip(edges, counts):
        if cumulative >= target:
            if edge == float("inf"):
                return lower
            inside = cumulative - below
            return lower + (edge - lower) * ((target - below) / inside if inside else 1.0)
        lower, below = edge, cumulative
    return lower


def start_server(bins, data_dir, metrics_port):
    server = subprocess.Popen(
        [f"{bins}/irl-server", "--listen", "127.0.0.1:0", "--print-address", "--data-dir", data_dir,
         "--metrics-listen", f"127.0.0.1:{metrics_port}", "--max-connections", "4096"],
        stdout=subprocess.PIPE, text=True, env=ENV)
    return server, "http://" + server.stdout.readline().strip().removeprefix("listening on ")


def submit_jobs(bins, url, args, work):
    for k in range(args.jobs):
        path = Path(work) / f"load-{k}.toml"
        path.write_text(JOB.format(k=k + 1, tasks=args.tasks, steps=args.steps, batch=args.tasks * args.steps))
        subprocess.run([f"{bins}/irl", "--server", url, "submit", str(path)], check=True, env=ENV, stdout=subprocess.DEVNULL)


def measure(bins, url, metrics_url, pid, workers, args):
    before, buckets_before = scrape(metrics_url)
    rss_before, t0 = rss_mb(pid), time.monotonic()
    load = subprocess.Popen(
        [f"{bins}/irl-load", "--server", url, "--workers", str(workers), "--slots", str(args.slots),
         "--seconds", str(args.seconds), "--ramp-seconds", str(args.ramp)],
        stdout=subprocess.PIPE, text=True, env=ENV)
    # The steady part: after the ramp, until just before the workers leave.
    time.sleep(args.ramp + 1)
    steady, steady_buckets = scrape(metrics_url)
    cpu_steady, t_steady = cpu_seconds(pid), time.monotonic()
    rss_peak = rss_before
    while time.monotonic() - t0 < args.seconds - 1:
        rss_peak = max(rss_peak, rss_mb(pid))
        time.sleep(0.5)
    end, end_buckets = scrape(metrics_url)
    cpu_end, t_end = cpu_seconds(pid), time.monotonic()
    report = json.loads(load.communicate()[0])
    span = t_end - t_steady
    delta = lambda name: end.get(name, 0.0) - steady.get(name, 0.0)
    return {
        "workers": workers,
        "connected": report["connected"],
        "errors": report["errors"],
        "first_error": report["first_error"],
        "tasks_per_s": delta("irl_tasks_done_total") / span,
        "segments_per_s": delta("irl_trajectories_total") / span,
        "ingest_mb_per_s": report["trajectory_bytes"] / report["seconds"] / 1e6,
        "weights_mb_per_s": delta("irl_weights_sent_bytes_total") / span / 1e6,
        "wait_p50_ms": 1e3 * quantile(steady_buckets, end_buckets, 0.50),
        "wait_p99_ms": 1e3 * quantile(steady_buckets, end_buckets, 0.99),
        "rss_before_mb": rss_before,
        "rss_peak_mb": rss_peak,
        "server_cpu": (cpu_end[0] - cpu_steady[0]) / span,
        "runtime_cpu": (cpu_end[1] - cpu_steady[1]) / span,
        "runtime_us_per_task": 1e6 * (cpu_end[1] - cpu_steady[1]) / max(delta("irl_tasks_done_total"), 1.0),
        "learner_share": delta("irl_learner_update_seconds_sum") / span,
        "queued": end.get("irl_tasks_queued", 0.0),
        "all_before": before.get("irl_tasks_done_total", 0.0),
    }


def run_load(bins, url, workers, seconds, args):
    """irl-load's JSON report of `workers` fake workers for `seconds`."""
    out = subprocess.run(
        [f"{bins}/irl-load", "--server", url, "--workers", str(workers), "--slots", str(args.slots),
         "--seconds", str(seconds), "--ramp-seconds", str(args.ramp)],
        stdout=subprocess.PIPE, text=True, env=ENV, check=True)
    return json.loads(out.stdout)


def idle_memory(bins, url, pid, workers, args):
    """KB of server memory per connected worker that has no task: VmRSS
    with them all connected, less VmRSS before, over their count."""
    before = rss_mb(pid)
    load = subprocess.Popen(
        [f"{bins}/irl-load", "--server", url, "--workers", str(workers), "--slots", str(args.slots),
         "--seconds", str(int(args.ramp) + 4), "--ramp-seconds", str(args.ramp)],
        stdout=subprocess.PIPE, text=True, env=ENV)
    time.sleep(args.ramp + 2)
    connected = rss_mb(pid)
    report = json.loads(load.communicate()[0])
    time.sleep(1)
    return {"workers": workers, "connected": report["connected"], "rss_before_mb": before, "rss_connected_mb": connected,
            "rss_after_mb": rss_mb(pid), "idle_kb_per_worker": 1024 * (connected - before) / workers}


def write_table(rows, args, path):
    lines = [
        "# The hub's scale: fake workers against one server",
        "",
        f"`python3 bench/load.py --workers {args.workers} --slots {args.slots} --seconds {args.seconds} --repeats {args.repeats} "
        f"--bin-dir {args.bin_dir} "
        f"--jobs {args.jobs} --tasks {args.tasks} --steps {args.steps}` on {os.cpu_count()} cores, "
        f"{time.strftime('%Y-%m-%d')}; server and load generator share the machine.",
        "",
        f"{args.jobs} PPO CartPole jobs, each iteration {args.tasks} tasks of one env and {args.steps} steps; "
        f"every fake worker has {args.slots} slots and answers a task at once. Rates are over the steady part "
        "(after the ramp, before the workers leave); each row is the median of --repeats runs.",
        "",
        "| workers | slots | tasks/s | segments/s | ingest MB/s | weights out MB/s | wait p50 (ms) | wait p99 (ms) | server CPU | runtime CPU | runtime µs/task | learner share | peak RSS (MB) | idle KB/worker | errors |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['workers']} | {r['workers'] * args.slots} | {r['tasks_per_s']:.0f} | {r['segments_per_s']:.0f} | "
            f"{r['ingest_mb_per_s']:.2f} | {r.get('weights_mb_per_s', float('nan')):.1f} | {r['wait_p50_ms']:.2f} | {r['wait_p99_ms']:.1f} | {r['server_cpu']:.2f} | "
            f"{r['runtime_cpu']:.2f} | {r['runtime_us_per_task']:.0f} | {r['learner_share']:.2f} | {r['rss_peak_mb']:.0f} | "
            f"{r['idle_kb_per_worker']:.0f} | {r['errors']} |")
    lines += ["", "Raw rows (JSON):", "", "```"] + [json.dumps(r) for r in rows] + ["```", ""]
    Path(path).write_text("\n".join(lines))


def rows_of(path):
    """The rows of a results file this script wrote (its raw JSON lines)."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.startswith("{")]


def plot(rows, path, baseline=None):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    w = [r["workers"] for r in rows]
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    panels = [
        ("tasks dispatched / s", [("tasks/s", [r["tasks_per_s"] for r in rows])]),
        ("MB/s", [("segments in", [r["ingest_mb_per_s"] for r in rows]),
                  ("weights out", [r.get("weights_mb_per_s", float("nan")) for r in rows])]),
        ("queue → dispatch (ms)", [("p50", [r["wait_p50_ms"] for r in rows]), ("p99", [r["wait_p99_ms"] for r in rows])]),
        ("server memory per idle worker (KB)", [("KB", [r["idle_kb_per_worker"] for r in rows])]),
    ]
    before = {}
    if baseline:
        bw = [r["workers"] for r in baseline]
        pick = lambda key: [r.get(key, float("nan")) for r in baseline]  # noqa: E731
        before = {"tasks/s": pick("tasks_per_s"), "segments in": pick("ingest_mb_per_s"),
                  "p50": pick("wait_p50_ms"), "p99": pick("wait_p99_ms")}
    for ax, (title, series) in zip(axes, panels):
        for label, ys in series:
            line = ax.plot(w, ys, marker="o", label=label + (" (after)" if label in before else ""))[0]
            if label in before:
                ax.plot(bw, before[label], marker="x", linestyle="--", color=line.get_color(), alpha=0.6, label=label + " (before)")
        ax.set_xscale("log")
        ax.set_xlabel("fake workers")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        if title.startswith("queue") or title == "MB/s":
            ax.set_yscale("log")
        else:
            ax.set_ylim(bottom=0)
        if len(series) > 1 or before:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", default="10,30,100,300,1000", help="the counts of fake workers, comma-separated")
    p.add_argument("--slots", type=int, default=4, help="slots of each fake worker")
    p.add_argument("--seconds", type=int, default=30, help="how long each run's workers stay connected")
    p.add_argument("--ramp", type=float, default=3.0, help="seconds over which a run's workers connect (not measured)")
    p.add_argument("--repeats", type=int, default=3, help="runs per worker count; the table gives their medians")
    p.add_argument("--jobs", type=int, default=4, help="PPO CartPole jobs on the server")
    p.add_argument("--tasks", type=int, default=1024, help="tasks of each job's iteration (one environment each)")
    p.add_argument("--steps", type=int, default=8, help="env steps of each task")
    p.add_argument("--bin-dir", default=str(ROOT / "target/release"), help="where irl-server, irl and irl-load are")
    p.add_argument("--out", default=str(ROOT / "bench/results-load.md"))
    p.add_argument("--figure", default=str(ROOT / "docs/figures/hub-load.png"))
    p.add_argument("--baseline", help="a results file of an earlier run (other binaries): its curves drawn dashed beside these")
    p.add_argument("--replot", help="draw the figure of this results file instead of measuring")
    args = p.parse_args()
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        venv = ROOT / ".venv-bench/bin/python"
        if not venv.exists():
            p.error("the figure needs matplotlib: run bench/python/setup.sh (it makes .venv-bench), or install it")
        os.execv(venv, [str(venv), __file__, *os.sys.argv[1:]])
    baseline = rows_of(args.baseline) if args.baseline else None
    if args.replot:
        plot(rows_of(args.replot), args.figure, baseline)
        print(f"wrote {args.figure}")
        return
    if args.seconds < args.ramp + 5:
        p.error("--seconds must leave at least 5 s after --ramp")
    metrics_port = free_port()
    with tempfile.TemporaryDirectory() as work:
        server, url = start_server(args.bin_dir, f"{work}/data", metrics_port)
        rows = []
        counts = [int(x) for x in args.workers.split(",")]
        try:
            idle = {n: idle_memory(args.bin_dir, url, server.pid, n, args) for n in counts}
            submit_jobs(args.bin_dir, url, args, work)
            run_load(args.bin_dir, url, counts[0], int(args.ramp) + 8, args)  # warm-up: the jobs' first iterations
            for workers in counts:
                runs = []
                for _ in range(args.repeats):
                    runs.append(measure(args.bin_dir, url, f"http://127.0.0.1:{metrics_port}/metrics", server.pid, workers, args))
                    print(json.dumps(runs[-1]), flush=True)
                    time.sleep(2)
                row = {k: statistics.median(r[k] for r in runs) if isinstance(v, (int, float)) else v for k, v in runs[0].items()}
                row["errors"] = sum(r["errors"] for r in runs)
                row.update({k: v for k, v in idle[workers].items() if k.startswith("idle")})
                rows.append(row)
        finally:
            server.terminate()
            server.wait(timeout=60)
    write_table(rows, args, args.out)
    plot(rows, args.figure, baseline)
    print(f"wrote {args.out} and {args.figure}")


if __name__ == "__main__":
    main()
