#!/usr/bin/env python3
"""irl's SAC against Stable-Baselines3's SAC on Pendulum-v1's true reward, in
one invocation: env steps and wall-clock to an evaluation return of -200,
seed by seed (irl, then SB3, per seed, so that the shared machine's slow
spells hit both); and, with --update-rate, the learner's SAC updates per
second for 256x256 networks at batch 256.

From a fresh shell, in the repository (the irl binaries built, e.g. by
./scripts/test.sh; --bin points elsewhere):

    python3 bench/sac_sb3.py                     # seeds 1 2 3, capped at 30,000 env steps
    python3 bench/sac_sb3.py --update-rate       # SB3's updates/s and irl's (and where their time goes)
    python3 bench/sac_sb3.py --cnn-update-rate   # the same from 64x64x3 frames, CnnPolicy against [policy] encoder = "nature"
    python3 bench/sac_sb3.py --seeds 1 2 3 --cap 30000 --bin /tmp/bin --venv /tmp/venv-sb3

The orchestrator needs only Python 3.11 (tomllib). SB3 runs in its own venv,
made the first time when --venv does not exist (torch comes from PyPI, about
3 GB with its CUDA libraries; 1-2 minutes here):

    python3 -m venv /tmp/venv-sb3
    /tmp/venv-sb3/bin/pip install torch==2.15.0 gymnasium==1.4.0 stable-baselines3==2.9.2

(torch 2.15.0 is the release whose libtorch irl links, gymnasium 1.4.0 the
one irl's Pendulum-v1 is checked against. The venv lives outside the tree
because .gitignore ignores /.venv-bench and /.venv-test but no bench/.venv-*.)

To -200, irl's side: examples/sac-pendulum.toml as it is, but for
`[train] stop_at_return = -200` and `max_iterations = cap / 50`, run as
`irl run JOB --seed S --out TMP --json` (an embedded server and its 2
default workers; one actor environment stepping in stretches of 50 steps,
an evaluation of 10 deterministic episodes every 20 iterations = 1,000 env
steps, on the same 10 seeds each time). From its summary.json:
target_reached_env_steps, target_reached_train_seconds (the job's clock
minus its evaluations, at the evaluation that first reached -200), and
wall_seconds (the whole job: 100 random-policy episodes first, the
evaluations and a final 20-episode evaluation included); plus the process's
own wall time (server start, exports).

SB3's side is built from the spec.toml that irl's run wrote (the job with
every default filled in, i.e. [sac]'s defaults from jobfile/src/algo/sac.rs),
and refuses to run if the job asks for something it does not map:
SAC("MlpPolicy", gymnasium.make("Pendulum-v1"), policy_kwargs=net_arch
{pi: [policy] hidden, qf: [sac] critic_hidden}, ReLU, batch_size,
learning_rate, learning_starts, train_freq 1, gradient_steps =
updates_per_step, gamma, tau, ent_coef "auto_<initial_temperature>"
(target entropy -dim(A), as irl's default), buffer_size = [replay] capacity,
seed S, device cpu), with torch.set_num_threads(1) (irl's learner uses one
libtorch thread). A callback evaluates every 1,000 env steps with 10
deterministic episodes on a separate Pendulum-v1 (episode k reset with seed
10,000 + S + k, the same 10 seeds each time, as irl), timed and subtracted,
and stops learn() at the first mean >= -200. Train seconds to -200 are from
just before SAC(...) to the start of that evaluation, less the earlier
evaluations; wall is SAC(...) to the stop; the process wall adds Python's
start and importing torch.

Per run the script also records the CPU seconds the run's processes used
(getrusage of the children), the machine's busy cores over the run from
/proc/stat, and so how many cores the others (the background) took.

--update-rate: SB3's SAC.train(gradient_steps=N, batch_size=B) on a replay
buffer filled with 10,000 random Pendulum-shaped transitions (obs 3, action
1), torch.set_num_threads(1), after a warm-up; median over --repeats of N
updates, for 256x256 networks at batch 256 (the issue's) and 64x64 at 128
(the job above). One more pass with timers around SB3's pieces (replay
sample, actor forward, target, critic forward, the three backward passes,
optimizer steps, Polyak) says where the time goes; --profile adds
torch.profiler's top operators. irl's side is its ignored measurement test
(IRL_UPDATE_RATE below: both sizes, its update's steps timed apart), run
right after SB3's 256x256 measurement.

--cnn-update-rate: the same from 64x64x3 uint8 frames, at batches of 128
and 256: SB3's SAC("CnnPolicy") (NatureCNN, 512 features, separate
extractors for the actor and the critics as SAC's default, net_arch
[256, 256]) on a replay of 2,000 random frames, median of --repeats of 10
updates; irl's is IRL_CNN_UPDATE_RATE (`[policy] encoder = "nature"` in
the actor and in each of the four critics, 256x256 layers).
"""
import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "sac-pendulum.toml"
PINS = ["torch==2.15.0", "gymnasium==1.4.0", "stable-baselines3==2.9.2"]
TARGET = -200.0


def loadavg():
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def cpu_ticks():
    """(busy, total) jiffies of the whole machine."""
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:]]
    idle = fields[3] + fields[4]
    return sum(fields) - idle, sum(fields)


def measured(cmd, **kw):
    """Runs cmd to completion; returns (CompletedProcess, wall seconds, the
    children's CPU seconds, the machine's mean busy cores over the run)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    busy0, _ = cpu_ticks()
    t = time.perf_counter()
    proc = subprocess.run(cmd, text=True, capture_output=True, **kw)
    wall = time.perf_counter() - t
    busy1, _ = cpu_ticks()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    busy_cores = (busy1 - busy0) / os.sysconf("SC_CLK_TCK") / wall
    return proc, wall, cpu, busy_cores


# ---------------------------------------------------------------- venv


def ensure_venv(venv):
    py = venv / "bin" / "python"
    if not py.exists():
        print(f"making {venv} (python3 -m venv; pip install {' '.join(PINS)})", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(py), "-m", "pip", "install", "--quiet", *PINS], check=True)
    return py


# ---------------------------------------------------------------- irl side


def set_train_keys(text, values):
    """The job file's text with these [train] keys set (replaced in place,
    or added at the table's end)."""
    lines = text.splitlines()
    start = next(i for i, l in enumerate(lines) if l.strip() == "[train]")
    end = next((i for i in range(start + 1, len(lines)) if lines[i].lstrip().startswith("[")), len(lines))
    missing = dict(values)
    for i in range(start + 1, end):
        m = re.match(r"\s*([A-Za-z_]+)\s*=", lines[i])
        if m and m.group(1) in missing:
            lines[i] = f"{m.group(1)} = {missing.pop(m.group(1))}"
    lines[end:end] = [f"{k} = {v}" for k, v in missing.items()]
    out = "\n".join(lines) + "\n"
    parsed = tomllib.loads(out)["train"]
    assert all(parsed[k] == v for k, v in values.items()), parsed
    return out


def irl_run(bin_dir, seed, cap, tmp):
    base = tomllib.loads(EXAMPLE.read_text())
    per_iteration = base["rollout"]["num_envs"] * base["rollout"]["steps_per_env"]
    job = tmp / f"sac-pendulum-{seed}.toml"
    job.write_text(set_train_keys(EXAMPLE.read_text(), {"stop_at_return": TARGET, "max_iterations": cap // per_iteration}))
    out = tmp / f"irl-{seed}"
    load0 = loadavg()
    proc, wall, cpu, busy = measured([str(bin_dir / "irl"), "run", str(job), "--seed", str(seed), "--out", str(out), "--json"],
                                     cwd=tmp, env={**os.environ, "RUST_LOG": "warn"})
    if proc.returncode != 0:
        raise RuntimeError(f"irl run failed ({proc.returncode}): {proc.stderr[-3000:]}")
    s = json.loads((out / "summary.json").read_text())
    spec = tomllib.loads((out / "spec.toml").read_text())
    rows = (out / "metrics.csv").read_text().splitlines()
    header = rows[0].split(",")
    evals = []
    for row in rows[1:]:
        r = dict(zip(header, row.split(",")))
        if r["eval_return_mean"]:
            evals.append((int(r["env_steps"]), float(r["eval_return_mean"]), float(r["train_seconds"])))
    reached = s.get("target_reached_env_steps") is not None
    return {
        "reached": reached,
        "env_steps": s["target_reached_env_steps"] if reached else s["env_steps"],
        "train_seconds": s["target_reached_train_seconds"] if reached else s["train_seconds"],
        "job_wall": s["wall_seconds"],
        "process_wall": wall,
        "cpu": cpu,
        "busy": busy,
        "load": (load0, loadavg()),
        "evals": evals,
        "spec": spec,
    }


def sb3_config(spec):
    """SB3's SAC arguments for the job irl ran, from its spec.toml; refuses
    what it does not map one to one."""
    sac, policy, rollout, ev = spec["sac"], spec["policy"], spec["rollout"], spec["eval"]
    problems = []
    if spec["env"]["id"] != "Pendulum-v1" or len(spec["env"]) != 1:
        problems.append(f"env {spec['env']}")
    if rollout["num_envs"] != 1:
        problems.append(f"num_envs {rollout['num_envs']}")
    if policy.get("activation") != "relu":
        problems.append(f"activation {policy.get('activation')} (SB3's SAC default and irl's critics are ReLU)")
    if policy.get("normalize_observations"):
        problems.append("normalize_observations")
    if sac["updates_per_step"] != int(sac["updates_per_step"]):
        problems.append(f"updates_per_step {sac['updates_per_step']}")
    if sac.get("target_entropy") is not None:
        problems.append(f"target_entropy {sac['target_entropy']}")
    if not ev["deterministic"]:
        problems.append("stochastic evaluation")
    if problems:
        raise RuntimeError("the irl job has settings this benchmark does not map to SB3: " + "; ".join(problems))
    t = sac["initial_temperature"]
    return {
        "actor_hidden": policy["hidden"],
        "critic_hidden": sac["critic_hidden"],
        "batch_size": sac["batch_size"],
        "learning_rate": sac["learning_rate"],
        "learning_starts": sac["learning_starts"],
        "gradient_steps": int(sac["updates_per_step"]),
        "gamma": sac["gamma"],
        "tau": sac["tau"],
        "ent_coef": f"auto_{t}" if sac["tune_temperature"] else t,
        "buffer_size": spec["replay"]["capacity"],
        "eval_every": ev["every"] * rollout["num_envs"] * rollout["steps_per_env"],
        "eval_episodes": ev["episodes"],
    }


# ---------------------------------------------------------------- SB3 side (in the venv)


def sb3_child_setup():
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    return torch


def sb3_to_target(args):
    """Child process: one SB3 run to the target; prints a JSON line."""
    torch = sb3_child_setup()
    import gymnasium as gym
    import stable_baselines3
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    c = json.loads(args.config)
    seed = args.seed
    eval_env = gym.make("Pendulum-v1")

    def evaluate(model):
        returns = []
        for k in range(c["eval_episodes"]):
            obs, _ = eval_env.reset(seed=10_000 + seed + k)
            total, done = 0.0, False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, reward, terminated, truncated, _ = eval_env.step(action)
                total += float(reward)
                done = terminated or truncated
            returns.append(total)
        return sum(returns) / len(returns)

    class EvalAndStop(BaseCallback):
        def __init__(self, started):
            super().__init__()
            self.started, self.eval_seconds, self.evals, self.reached = started, 0.0, [], None

        def _on_step(self):
            if self.num_timesteps % c["eval_every"]:
                return True
            t = time.perf_counter()
            train_seconds = t - self.started - self.eval_seconds
            mean = evaluate(self.model)
            self.eval_seconds += time.perf_counter() - t
            self.evals.append((self.num_timesteps, mean, train_seconds))
            if mean >= args.target:
                self.reached = (self.num_timesteps, train_seconds)
                return False
            return True

    started = time.perf_counter()
    model = SAC(
        "MlpPolicy",
        gym.make("Pendulum-v1"),
        policy_kwargs={"net_arch": {"pi": c["actor_hidden"], "qf": c["critic_hidden"]}, "activation_fn": torch.nn.ReLU},
        learning_rate=c["learning_rate"],
        buffer_size=c["buffer_size"],
        learning_starts=c["learning_starts"],
        batch_size=c["batch_size"],
        tau=c["tau"],
        gamma=c["gamma"],
        train_freq=1,
        gradient_steps=c["gradient_steps"],
        ent_coef=c["ent_coef"],
        target_entropy="auto",
        seed=seed,
        device="cpu",
        verbose=0,
    )
    cb = EvalAndStop(started)
    model.learn(total_timesteps=args.cap, callback=cb)
    wall = time.perf_counter() - started
    steps, train_seconds = cb.reached if cb.reached else (model.num_timesteps, wall - cb.eval_seconds)
    print(json.dumps({
        "reached": cb.reached is not None,
        "env_steps": steps,
        "train_seconds": train_seconds,
        "job_wall": wall,
        "eval_seconds": cb.eval_seconds,
        "evals": cb.evals,
        "updates": model._n_updates,
        "versions": f"stable-baselines3 {stable_baselines3.__version__}, torch {torch.__version__}, gymnasium {gym.__version__}",
        "threads": torch.get_num_threads(),
    }))


def sb3_run(py, config, seed, cap, tmp):
    load0 = loadavg()
    proc, wall, cpu, busy = measured([str(py), str(Path(__file__).resolve()), "--sb3-child", "to-target", "--seed", str(seed),
                                      "--cap", str(cap), "--config", json.dumps(config)], cwd=tmp)
    if proc.returncode != 0:
        raise RuntimeError(f"the SB3 run failed ({proc.returncode}): {proc.stderr[-3000:]}")
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    r.update(process_wall=wall, cpu=cpu, busy=busy, load=(load0, loadavg()))
    return r


def sb3_update_rate(args):
    """Child process: SB3's SAC updates per second; prints a JSON line."""
    torch = sb3_child_setup()
    import gymnasium as gym
    import numpy as np
    import stable_baselines3
    import stable_baselines3.sac.sac as sac_module
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import configure

    hidden = [int(h) for h in args.hidden.split("x")]
    model = SAC("MlpPolicy", gym.make("Pendulum-v1"), policy_kwargs={"net_arch": hidden}, batch_size=args.batch,
                learning_starts=0, buffer_size=100_000, learning_rate=3e-4, ent_coef="auto", seed=0, device="cpu")
    model.set_logger(configure(folder=None, format_strings=[]))
    rb, n, rng = model.replay_buffer, 10_000, np.random.default_rng(0)
    space = model.observation_space
    rb.observations[:n, 0] = rng.uniform(space.low, space.high, (n, 3))
    rb.next_observations[:n, 0] = rng.uniform(space.low, space.high, (n, 3))
    rb.actions[:n, 0] = rng.uniform(-1, 1, (n, 1))
    rb.rewards[:n, 0] = rng.uniform(-16.3, 0, n)
    rb.dones[:n, 0] = 0
    rb.pos = n

    model.train(gradient_steps=args.warmup, batch_size=args.batch)
    rates = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        model.train(gradient_steps=args.updates, batch_size=args.batch)
        rates.append(args.updates / (time.perf_counter() - t))

    # Where the time goes: timers around SB3's pieces, one more pass.
    spent = {}
    state = {"backward": 0, "critic": 0}

    def timed(name_of, f):
        def wrapper(*a, **kw):
            name = name_of() if callable(name_of) else name_of
            t = time.perf_counter()
            try:
                return f(*a, **kw)
            finally:
                spent[name] = spent.get(name, 0.0) + time.perf_counter() - t
        return wrapper

    def backward_name():
        state["backward"] += 1
        return ["temperature backward", "critic backward", "actor backward"][(state["backward"] - 1) % 3]

    def critic_name():
        state["critic"] += 1
        return ["critic forward (replay actions) + loss glue", "critic forward for the actor loss"][(state["critic"] - 1) % 2]

    rb.sample = timed("replay sample", rb.sample)
    alp = model.actor.action_log_prob
    model.actor.action_log_prob = timed(lambda: "actor forward + log prob (s)" if torch.is_grad_enabled() else "target: actor forward (s')", alp)
    model.critic.forward = timed(critic_name, model.critic.forward)
    model.critic_target.forward = timed("target: target critics forward", model.critic_target.forward)
    for label, opt in (("temperature", model.ent_coef_optimizer), ("critic", model.critic.optimizer), ("actor", model.actor.optimizer)):
        opt.step = timed(f"{label} Adam step", opt.step)
        opt.zero_grad = timed("zero_grad (all three)", opt.zero_grad)
    polyak = sac_module.polyak_update
    sac_module.polyak_update = timed("Polyak target update", polyak)
    tensor_backward = torch.Tensor.backward
    torch.Tensor.backward = timed(backward_name, tensor_backward)
    t = time.perf_counter()
    model.train(gradient_steps=args.updates, batch_size=args.batch)
    total = time.perf_counter() - t
    torch.Tensor.backward = tensor_backward
    sac_module.polyak_update = polyak
    spent["other (losses, .item(), Python glue)"] = total - sum(spent.values())

    profile = None
    if args.profile:
        from torch.profiler import ProfilerActivity, profile as torch_profile

        with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
            model.train(gradient_steps=min(args.updates, 300), batch_size=args.batch)
        profile = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15)

    print(json.dumps({
        "rates": rates,
        "timed_rate": args.updates / total,
        "spent_per_update_us": {k: v / args.updates * 1e6 for k, v in spent.items()},
        "profile": profile,
        "versions": f"stable-baselines3 {stable_baselines3.__version__}, torch {torch.__version__}",
        "threads": torch.get_num_threads(),
    }))


def sb3_cnn_update_rate(args):
    """Child process: SB3's SAC updates per second from 64x64x3 frames
    (CnnPolicy); prints a JSON line."""
    torch = sb3_child_setup()
    import gymnasium as gym
    import numpy as np
    import stable_baselines3
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import configure

    class Frames(gym.Env):
        """A 64x64x3 camera and a 2-d action: only the spaces matter here."""
        observation_space = gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)
        action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

        def reset(self, seed=None, options=None):
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, False, False, {}

    model = SAC("CnnPolicy", Frames(), policy_kwargs={"net_arch": [256, 256]}, batch_size=args.batch, learning_starts=0,
                buffer_size=2_000, learning_rate=3e-4, ent_coef="auto", seed=0, device="cpu")
    model.set_logger(configure(folder=None, format_strings=[]))
    rb, n, rng = model.replay_buffer, 2_000, np.random.default_rng(0)
    frames = rng.integers(0, 256, (n, 1) + rb.observations.shape[2:], dtype=np.uint8)
    rb.observations[:n] = frames
    rb.next_observations[:n] = np.roll(frames, 1, axis=0)
    rb.actions[:n, 0] = rng.uniform(-1, 1, (n, 2))
    rb.rewards[:n, 0] = rng.uniform(-1, 0, n)
    rb.dones[:n, 0] = 0
    rb.full, rb.pos = True, 0
    model.train(gradient_steps=3, batch_size=args.batch)
    rates = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        model.train(gradient_steps=10, batch_size=args.batch)
        rates.append(10 / (time.perf_counter() - t))
    print(json.dumps({
        "rates": rates,
        "versions": f"stable-baselines3 {stable_baselines3.__version__}, torch {torch.__version__}",
        "threads": torch.get_num_threads(),
        "observation": str(rb.observations.shape[2:]),
    }))


def sb3_child(py, child, arguments):
    """Runs this script's SB3 child `child` in SB3's venv, measured: its
    JSON line, and the run's wall seconds, CPU seconds and busy cores."""
    proc, wall, cpu, busy = measured([str(py), str(Path(__file__).resolve()), "--sb3-child", child] + arguments)
    if proc.returncode != 0:
        raise RuntimeError(f"the SB3 {child} run failed: {proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1]), wall, cpu, busy


IRL_CNN_UPDATE_RATE = "cargo test --release -p irl-server --lib sac_cnn_update_rate -- --ignored --nocapture"


def cnn_update_rate(args, py):
    """SB3's CnnPolicy SAC at batch 128, irl's both batches, SB3's at 256."""
    print(f"{os.cpu_count()} CPUs; load average at start {loadavg()}", flush=True)
    irl = None
    for batch in (128, 256):
        r, wall, cpu, busy = sb3_child(py, "cnn-update-rate", ["--batch", str(batch), "--repeats", str(args.repeats)])
        rate = statistics.median(r["rates"])
        print(f"\n### SAC updates per second from 64x64x3 frames, NatureCNN + 256x256, batch {batch} "
              f"({r['versions']}, {r['threads']} torch thread; SB3's observation {r['observation']}; others' cores {busy - cpu / wall:.2f})\n")
        print(f"SB3 CnnPolicy: **{rate:.2f} updates/s** (median of {args.repeats} x 10; {', '.join(f'{x:.2f}' for x in r['rates'])})")
        if irl is None:
            done = subprocess.run(["bash", "-c", f"source scripts/env.sh >/dev/null && {IRL_CNN_UPDATE_RATE}"], cwd=ROOT,
                                  capture_output=True, text=True)
            if done.returncode != 0:
                raise RuntimeError(f"irl's CNN update-rate measurement failed: {done.stderr[-3000:]}")
            irl = [l for l in done.stdout.splitlines() if l.startswith("irl SAC update")]
        print(f"irl (`{IRL_CNN_UPDATE_RATE}`):")
        for line in irl:
            if f"batch {batch}," in line:
                print(line)


# ---------------------------------------------------------------- reports


def fmt_evals(evals):
    return " ".join(f"{s // 1000}k:{r:.0f}" for s, r, _ in evals)


def per_step_ms(evals, learning_starts, steps, train_seconds):
    """Train ms per env step after learning_starts, from the evaluation at
    learning_starts to the last one counted."""
    at = [e for e in evals if e[0] == learning_starts]
    if not at or steps <= learning_starts:
        return None
    return (train_seconds - at[0][2]) / (steps - learning_starts) * 1e3


def to_target(args, py):
    import shutil

    commit = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    irl_version = subprocess.run([str(args.bin / "irl"), "--version"], capture_output=True, text=True).stdout.strip()
    print(f"commit {commit}; {irl_version} ({args.bin / 'irl'}); {os.cpu_count()} CPUs; load average at start {loadavg()}", flush=True)
    print(f"job {EXAMPLE.relative_to(ROOT)} with [train] stop_at_return = {TARGET}, capped at {args.cap:,} env steps; seeds {args.seeds}", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="irl-sac-sb3-"))
    results, config = [], None
    try:
        for seed in args.seeds:
            i = irl_run(args.bin, seed, args.cap, tmp)
            c = sb3_config(i.pop("spec"))
            if config is None:
                config = c
                print(f"SB3 settings (from irl's spec.toml): {json.dumps(config)}", flush=True)
            elif c != config:
                raise RuntimeError(f"the job's settings changed between seeds: {c} vs {config}")
            s = sb3_run(py, config, seed, args.cap, tmp)
            for name, r in (("irl", i), ("SB3", s)):
                r["ms_per_step"] = per_step_ms(r["evals"], config["learning_starts"], r["env_steps"], r["train_seconds"])
                print(f"  seed {seed} {name}: {'reached' if r['reached'] else 'NOT reached'} at {r['env_steps']:,} env steps, "
                      f"train {r['train_seconds']:.2f} s, job wall {r['job_wall']:.2f} s, process wall {r['process_wall']:.2f} s, "
                      f"CPU {r['cpu']:.1f} s, machine busy {r['busy']:.2f} cores (others {r['busy'] - r['cpu'] / r['process_wall']:.2f}), "
                      f"load {r['load'][0]} -> {r['load'][1]}; evals {fmt_evals(r['evals'])}", flush=True)
            print(f"  SB3: {s['versions']}, {s['threads']} torch thread(s), {s['updates']:,} updates, "
                  f"{s['eval_seconds']:.2f} s evaluating", flush=True)
            results.append((seed, i, s))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    print(f"\nload average at end: {loadavg()}\n")
    print("| seed | stack | reached -200 | env steps | train s to -200 | ms / env step after learning_starts | job wall s | process wall s | CPU s | others' cores |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for seed, i, s in results:
        for name, r in (("irl", i), ("SB3", s)):
            ms = f"{r['ms_per_step']:.2f}" if r["ms_per_step"] is not None else "-"
            print(f"| {seed} | {name} | {'yes' if r['reached'] else f'**no** (cap {args.cap:,})'} | {r['env_steps']:,} | "
                  f"{r['train_seconds']:.2f} | {ms} | {r['job_wall']:.2f} | {r['process_wall']:.2f} | {r['cpu']:.1f} | "
                  f"{r['busy'] - r['cpu'] / r['process_wall']:.2f} |")

    def med(name_index, key):
        vals = [r[name_index][key] for r in results if r[name_index]["reached"] or key in ("process_wall", "job_wall")]
        vals = [v for v in vals if v is not None]
        return statistics.median(vals) if vals else None

    print("\n| stack | reached | median env steps | median train s | median ms / env step | median job wall s | median process wall s |")
    print("|---|---|---|---|---|---|---|")
    meds = {}
    for idx, name in ((1, "irl"), (2, "SB3")):
        meds[name] = {k: med(idx, k) for k in ("env_steps", "train_seconds", "ms_per_step", "job_wall", "process_wall")}
        m = meds[name]
        n = sum(1 for r in results if r[idx]["reached"])
        f = lambda v, spec: format(v, spec) if v is not None else "-"
        print(f"| {name} | {n}/{len(results)} | {f(m['env_steps'], ',.0f')} | {f(m['train_seconds'], '.2f')} | "
              f"{f(m['ms_per_step'], '.2f')} | {f(m['job_wall'], '.2f')} | {f(m['process_wall'], '.2f')} |")
    print("\nmedians over the seeds that reached -200 (walls: over every seed); ratios SB3 / irl:")
    for key, label in (("train_seconds", "train seconds to -200"), ("env_steps", "env steps to -200"),
                       ("ms_per_step", "ms per env step after learning_starts"), ("job_wall", "job wall"), ("process_wall", "process wall")):
        a, b = meds["SB3"][key], meds["irl"][key]
        print(f"  {label}: {a / b:.2f}x" if a and b else f"  {label}: -")
    pairs = [(s["train_seconds"] / i["train_seconds"], s["env_steps"] / i["env_steps"]) for _, i, s in results if i["reached"] and s["reached"]]
    if pairs:
        print("  per seed (both reached): train seconds " + ", ".join(f"{p[0]:.2f}x" for p in pairs)
              + "; env steps " + ", ".join(f"{p[1]:.2f}x" for p in pairs))
    if meds["SB3"]["train_seconds"] and meds["irl"]["train_seconds"]:
        ratio = meds["SB3"]["train_seconds"] / meds["irl"]["train_seconds"]
        fewer = meds["irl"]["env_steps"] <= meds["SB3"]["env_steps"]
        print(f"target (>= 5x faster wall-clock at no more env steps): {ratio:.2f}x, "
              f"{'no more' if fewer else 'MORE'} env steps -> {'met' if ratio >= 5 and fewer else 'NOT met'}")


IRL_UPDATE_RATE = "cargo test --release -p irl-server --lib sac_update_rate -- --ignored --nocapture"


def irl_update_rate():
    """irl's side, right after SB3's first size: its ignored measurement test
    (256x256 at batch 256, then 64x64 at 128, one libtorch thread). Returns
    {"256x256": [its two output lines], "64x64": [...]}."""
    proc = subprocess.run(["bash", "-c", f"source scripts/env.sh >/dev/null && {IRL_UPDATE_RATE}"], cwd=ROOT,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"irl's update-rate measurement failed: {proc.stderr[-3000:]}")
    lines = [l for l in proc.stdout.splitlines() if l.startswith(("irl SAC update", "  critic step"))]
    by_size = {}
    for header, detail in zip(lines[::2], lines[1::2]):
        size = header.split(",")[1].strip()
        by_size[size] = [f"irl (`{IRL_UPDATE_RATE}`):", header, detail]
    return by_size


def update_rate(args, py):
    print(f"{os.cpu_count()} CPUs; load average at start {loadavg()}", flush=True)
    irl_lines = None
    for hidden, batch in (("256x256", 256), ("64x64", 128)):
        load0 = loadavg()
        r, wall, cpu, busy = sb3_child(py, "update-rate", ["--hidden", hidden, "--batch", str(batch), "--updates", str(args.updates),
                                                         "--repeats", str(args.repeats), "--warmup", "200"] + (["--profile"] if args.profile else []))
        rate = statistics.median(r["rates"])
        print(f"\n### SAC updates per second, {hidden} actor and critics, batch {batch}, obs 3, action 1 "
              f"({r['versions']}, {r['threads']} torch thread; load {load0} -> {loadavg()}, "
              f"others' cores {busy - cpu / wall:.2f})\n")
        print(f"SB3: **{rate:,.0f} updates/s** (median of {args.repeats} x {args.updates:,}; "
              f"{', '.join(f'{x:,.0f}' for x in r['rates'])}) = {1e6 / rate:,.0f} µs per update")
        if irl_lines is None:
            irl_lines = irl_update_rate()
        for line in irl_lines.get(hidden, [f"irl: no {hidden} line in its output"]):
            print(line)
        print(f"\nwhere SB3's time goes (one more pass with timers, {r['timed_rate']:,.0f} updates/s under them):\n")
        print("| piece | µs per update | share |")
        print("|---|---|---|")
        total = sum(r["spent_per_update_us"].values())
        for k, v in sorted(r["spent_per_update_us"].items(), key=lambda kv: -kv[1]):
            print(f"| {k} | {v:,.0f} | {v / total:.1%} |")
        kinds = (("backward", "backward passes"), ("Adam", "optimizers (Adam steps, zero_grad)"), ("zero_grad", "optimizers (Adam steps, zero_grad)"),
                 ("forward", "forward passes"), ("replay sample", "replay sample"), ("Polyak", "Polyak"), ("", "other"))
        by_kind = {}
        for k, v in r["spent_per_update_us"].items():
            kind = next(name for word, name in kinds if word in k)
            by_kind[kind] = by_kind.get(kind, 0.0) + v
        print("\nby kind: " + ", ".join(f"{g} {v / total:.0%}" for g, v in sorted(by_kind.items(), key=lambda kv: -kv[1])))
        if r["profile"]:
            print(f"\ntorch.profiler, top operators by self CPU time:\n\n```\n{r['profile']}\n```")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--cap", type=int, default=30_000, help="env steps per run at most")
    parser.add_argument("--bin", type=Path, default=Path(os.environ.get("IRL_BIN", ROOT / "target" / "release")),
                        help="where irl is (default $IRL_BIN or target/release)")
    parser.add_argument("--venv", type=Path, default=Path("/tmp/venv-sb3"), help="SB3's venv, made when missing")
    parser.add_argument("--update-rate", action="store_true", help="measure SAC updates per second instead")
    parser.add_argument("--cnn-update-rate", action="store_true", help="measure SAC updates per second from 64x64x3 frames instead")
    parser.add_argument("--updates", type=int, default=500, help="--update-rate: updates per repeat")
    parser.add_argument("--repeats", type=int, default=5, help="--update-rate: repeats")
    parser.add_argument("--profile", action="store_true", help="--update-rate: add torch.profiler's top operators")
    # The SB3 child processes (run in the venv by the orchestrator).
    parser.add_argument("--sb3-child", choices=["to-target", "update-rate", "cnn-update-rate"], help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--config", help=argparse.SUPPRESS)
    parser.add_argument("--target", type=float, default=TARGET, help=argparse.SUPPRESS)
    parser.add_argument("--hidden", help=argparse.SUPPRESS)
    parser.add_argument("--batch", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--warmup", type=int, default=200, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.sb3_child == "to-target":
        return sb3_to_target(args)
    if args.sb3_child == "update-rate":
        return sb3_update_rate(args)
    if args.sb3_child == "cnn-update-rate":
        return sb3_cnn_update_rate(args)
    py = ensure_venv(args.venv)
    if args.cnn_update_rate:
        cnn_update_rate(args, py)
    elif args.update_rate:
        update_rate(args, py)
    else:
        if not (args.bin / "irl").exists():
            parser.error(f"no irl binary in {args.bin} (build it, or pass --bin)")
        to_target(args, py)


if __name__ == "__main__":
    main()
