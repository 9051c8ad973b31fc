#!/usr/bin/env python3
"""AIRL's transfer protocol (issue 28): rewards learned in one world train a
fresh policy in a changed one, against the policies learned in the first
world carried over, RL on the changed world's true reward, and random.

    python3 bench/transfer.py --pair lunarlander-wind [--seeds 1 2 3] [--steps 1000000] [--demos 10]
        [--off-policy-steps 0] [--variants] [--same-world] [--keep DIR]
        [--rewards airl-absorbing gcl ...] [--demos-file KEPT/demos.safetensors]
    python3 bench/transfer.py --pair lunarlander-wind --rescore DIR   # the cells again, from a --keep folder

For each seed, on one irl-server with two Rust workers (a fresh data
directory per pair):
  (a) BC, GAIL and DAC trained in the train world, their policies carried
      over to the test world;
  (b) AIRL (state-only), AIRL, GAIL (its discriminator), GCL and IQ-Learn
      trained in the train world; then an `algo = "rl"` PPO job in the test
      world with `[reward] from` each of them;
  (c) PPO on the test world's true reward (the ceiling);
  (d) the random policy.
Every cell is scored the same way, in the test world on its true reward:
`irl eval`, deterministic, the same 50 episodes (seeds 10000-10049), none
of which any job saw.
Every on-policy job trains for the same env-step budget (--steps; DAC and
IQ-Learn, one SAC update per step, for --off-policy-steps), with no stopping
rule on the true return and no keep-best, so no cell peeks at the truth.
Cells are normalized against (c) and (d): (x - d) / (c - d). The demos:
the train world's PPO expert (trained once per pair, stopped at --expert-
return), --demos of its deterministic episodes. Prints one line per job
and, at the end, the table in docs/RESULTS.md's form.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = ROOT / "target" / "release"
ENV = dict(os.environ, RUST_LOG="warn")

# train world, test world: (env id, options as TOML lines); the PPO settings
# every job of the pair shares; the expert's stopping return.
# The lander's settings (examples/gail-lunarlander.toml's), its train world
# the default one.
LANDER = {
    "train": ("LunarLander-v3", ""),
    "ppo": "learning_rate = 0.0005\nepochs = 4\nminibatch_size = 256\ngamma = 0.999\ngae_lambda = 0.98\nentropy_coef = 0.01",
    "rollout": "num_envs = 16\nsteps_per_env = 256\nenvs_per_task = 4",
    "expert_return": 250,
}

PAIRS = {
    "lunarlander-wind": {**LANDER, "test": ("LunarLander-v3", "enable_wind = true\nwind_power = 15.0\nturbulence_power = 1.5")},
    # The craft with a 0.5 kg payload its controller was not told of, in a
    # steady 2 m/s wind; demos: the scripted pilot's landings (`irl demos pilot`).
    "uav-payload-wind": {
        "train": ("uav-landing", "clock_speed = 0.0"),
        "test": ("uav-landing", "clock_speed = 0.0\npayload = 0.5\nsteady_wind = [2.0, 0.0]"),
        "ppo": "learning_rate = 0.0003\ngamma = 0.99\ngae_lambda = 0.95\nminibatch_size = 256",
        "rollout": "num_envs = 16\nsteps_per_env = 256\nenvs_per_task = 8",
        "demos": "pilot",
    },
    # Next year's purifier: twice the flow for twice the power, on a flatter
    # power curve; demos: a PPO expert of the old one.
    "air-purifier-fan": {
        "train": ("air-purifier", ""),
        "test": ("air-purifier", "fan_max_flow = 800.0\nfan_max_watts = 90.0\nfan_power_exponent = 2.0"),
        "ppo": "learning_rate = 0.0003\ngamma = 0.99\nminibatch_size = 256",
        "rollout": "num_envs = 16\nsteps_per_env = 80\nenvs_per_task = 8",
        "policy": "[policy]\nnormalize_observations = true",
        "expert_steps": 1_000_000,
    },
    "lunarlander-gravity": {**LANDER, "test": ("LunarLander-v3", "gravity = -5.0")},
}
# The learned-dynamics route of the same product change: each purifier is
# known only by its logs (today's rule controller, 500 sessions), through a
# dynamics model fitted on them (docs/LOGS.md). The rewards are learned in
# the old purifier's model, the fresh policies trained in the new one's;
# every policy is scored on the real new purifier, and (c) is PPO on it.
# The IRL settings are examples/air-purifier-from-logs/'s.
PAIRS["air-purifier-fan-logs"] = {**PAIRS["air-purifier-fan"], "logs": True, "rewards": {
    "airl": ("airl", "[airl]\nstate_only = false\nupdates_per_iteration = 16\nlearning_rate = 0.001"),
    "gail": ("gail", "[gail]\nreward = \"neg_log_one_minus_d\"\nupdates_per_iteration = 16\nlearning_rate = 0.001"),
    "gcl": ("gcl", "[gcl]\nloss = \"discriminator\"\nupdates_per_iteration = 16\nlearning_rate = 0.001\nentropy_weight = 0.1"),
}}
DYNAMICS = """algo = "dynamics"
seed = 1
[logs]
path = "{logs}"
states = ["voc_ppb", "fan_speed", "minutes"]
actions = ["fan_command"]
timestamp = "time_s"
discrete_actions = 5
[dynamics]
history = 2
"""

ON_POLICY_REWARDS = {
    "airl-state-only": ("airl", "[airl]\nstate_only = true"),
    "airl": ("airl", "[airl]\nstate_only = false"),
    "gail": ("gail", "[gail]\nreward = \"neg_log_one_minus_d\""),
    "gcl": ("gcl", "[gcl]\nloss = \"discriminator\""),
}
# --rewards may also name these: AIRL with an absorbing state ([airl]
# absorbing), whose reward values an episode's end.
MORE_REWARDS = {
    "airl-absorbing": ("airl", "[airl]\nstate_only = false\nabsorbing = true"),
    "airl-state-only-absorbing": ("airl", "[airl]\nstate_only = true\nabsorbing = true"),
}
# --variants: other readings of the same reward files ([reward] airl_reward,
# gail_reward): AIRL's shaped f, and GAIL's D as log D (a cost per step).
VARIANTS = {
    "airl": ("airl's f", "airl_reward = \"f\""),
    "airl-state-only": ("airl-state-only's f", "airl_reward = \"f\""),
    "gail": ("gail's log D", "gail_reward = \"log_d\""),
}
# One actor: the two-slot worker's other slot runs the evaluations.
OFF_POLICY = "[rollout]\nnum_envs = 1\nenvs_per_task = 1\nsteps_per_env = 50\n[policy]\nhidden = [256, 256]\nactivation = \"relu\"\n[sac]\nlearning_starts = 5000\ncritic_hidden = [256, 256]\nbatch_size = 256\nlearning_rate = 0.0007\n"


class Server:
    """An irl-server and two workers on loopback ports, for one pair."""

    def __init__(self, data):
        self.proc = subprocess.Popen([BIN / "irl-server", "--listen", "127.0.0.1:0", "--print-address", "--data-dir", data],
                                     stdout=subprocess.PIPE, text=True, env=ENV)
        self.url = "http://" + self.proc.stdout.readline().split()[-1]
        self.worker = subprocess.Popen([BIN / "irl-worker", "--server", self.url, "--slots", "2"], env=ENV)

    def irl(self, *args):
        done = subprocess.run([BIN / "irl", *map(str, args), "--server", self.url], capture_output=True, text=True, env=ENV)
        if done.returncode != 0:
            raise RuntimeError(f"irl {' '.join(map(str, args))}: {done.stderr.strip()}")
        return done.stdout

    def job(self, dir, name, text):
        """Runs a job file to its end; its exported folder and summary."""
        path = dir / f"{name}.toml"
        path.write_text(text)
        started = time.time()
        job_id = self.irl("submit", path).split()[-1]
        self.irl("watch", job_id, "--json")
        out = dir / name
        self.irl("export", job_id, "--out", out)
        summary = json.loads((out / "summary.json").read_text())
        summary["_seconds"] = time.time() - started
        return job_id, out, summary

    def close(self):
        for p in (self.worker, self.proc):
            p.terminate()
            p.wait()


def world(env):
    """The `[env]` table of (id, options as TOML lines)."""
    return f"[env]\nid = \"{env[0]}\"\n{env[1]}\n"


def base(algo, seed, env, steps, evaluate_every=10):
    return (f"algo = \"{algo}\"\nseed = {seed}\n{world(env)}"
            f"[train]\nmax_iterations = 100000\nmax_env_steps = {steps}\n"
            f"[eval]\nepisodes = 10\nevery = {evaluate_every}\nfinal_episodes = 20\n")


def on_policy(pair, algo, seed, env, steps, extra=""):
    return base(algo, seed, env, steps) + f"[rollout]\n{pair['rollout']}\n[ppo]\n{pair['ppo']}\n{pair.get('policy', '')}\n{extra}\n"


def cli_options(env):
    return [a for line in env[1].splitlines() if line for a in ("--option", line.replace(" ", ""))]


def learned_worlds(server, pair, dir):
    """The logs route: a dynamics model of each world's logs; the pair with
    its job worlds those models (each scored on its real world), and the
    real ones kept for `evaluate` and (c)."""
    worlds = {}
    for side in ("train", "test"):
        real = pair[side]
        logs = dir / f"logs-{side}.parquet"
        subprocess.run([BIN / "irl", "logs", "record", "--env", real[0], *cli_options(real), "--controller", "rule", "--episodes", "500",
                        "--seed", "0", "--out", logs], check=True, capture_output=True, env=ENV)
        _, out, summary = server.job(dir, f"model-{side}", DYNAMICS.format(logs=logs))
        print(f"model of the {side} world's logs: {summary['_seconds']:.0f} s", flush=True)
        worlds[side] = out / "dynamics.safetensors"
    return with_models(pair, worlds)


def with_models(pair, models):
    """The pair with its job worlds the dynamics models `models` (side:
    path), each job evaluated on its real world, and the real ones kept
    for `evaluate` and (c)."""
    def world(side):
        real = pair[side]
        eval_env = "\n".join(["residual_noise = true", "[eval.env]", f"id = \"{real[0]}\"", real[1]])
        return (f"learned:{models[side]}", eval_env)
    return {**pair, "train": world("train"), "test": world("test"), "train_real": pair["train"], "test_real": pair["test"]}


# Every cell's episodes: the same unseen seeds for every policy.
EVAL_EPISODES, EVAL_SEED = 50, 10_000


def evaluate(policy, env):
    """The deterministic return of a policy (a file, or "random") in `env`
    over the cells' episodes."""
    out = subprocess.run([BIN / "irl", "eval", "--env", env[0], *cli_options(env), "--controller", policy,
                          "--episodes", str(EVAL_EPISODES), "--seed", str(EVAL_SEED)], check=True, capture_output=True, text=True, env=ENV).stdout
    return json.loads(out)["mean_return"]


def expert_demos(server, pair, dir, count, expert_steps):
    """The train world's PPO expert and `count` of its deterministic
    episodes; or, for uav-landing, the scripted pilot's landings."""
    env = pair["train"]
    assert not env[0].startswith("learned:"), "the expert is trained in the real world"
    demos = dir / "demos.safetensors"
    if pair.get("demos") == "pilot":
        subprocess.run([BIN / "irl", "demos", "pilot", "--episodes", str(count), "--seed", "500", "--out", demos], check=True, capture_output=True, env=ENV)
        return demos
    expert_steps = pair.get("expert_steps", expert_steps)
    stop = f"\nstop_at_return = {pair['expert_return']}" if "expert_return" in pair else ""
    text = on_policy(pair, "rl", 100, env, expert_steps).replace("max_iterations = 100000", "max_iterations = 100000" + stop)
    _, out, summary = server.job(dir, "expert", text)
    print(f"expert: {json.dumps({k: summary[k] for k in ('final_return_mean', 'env_steps')})} ({summary['_seconds']:.0f} s)", flush=True)
    subprocess.run([BIN / "irl", "demos", "record", "--policy", out / "policy.safetensors", "--env", env[0], "--episodes", str(count),
                    "--deterministic", "--seed", "500", "--out", demos], check=True, capture_output=True, env=ENV)
    return demos


def one_seed(server, pair, dir, demos, seed, budgets, options):
    (steps, off_steps), (train, test) = budgets, (pair["train"], pair["test"])
    cells = {}
    demo_table = f"[demos]\npath = \"{demos}\"\n"
    # (a) policies carried over.
    _, out, summary = server.job(dir, f"bc-{seed}", f"algo = \"bc\"\nseed = {seed}\n{world(train)}[eval]\nfinal_episodes = 20\n{demo_table}")
    print(f"  seed {seed} bc in the train world: {summary['final_return_mean']:.1f} ({summary['_seconds']:.0f} s)", flush=True)
    test_real = pair.get("test_real", test)
    cells["(a) BC policy"] = evaluate(out / "policy.safetensors", test_real)
    rewards = {}
    for name, (algo, table) in chosen_rewards(pair, options.rewards).items():
        job_id, out, summary = server.job(dir, f"{name}-{seed}", on_policy(pair, algo, seed, train, steps, table + "\n" + demo_table))
        rewards[name] = job_id
        print(f"  seed {seed} {name} in the train world: {summary['final_return_mean']:.1f} ({summary['_seconds']:.0f} s)", flush=True)
        if name == "gail":
            cells["(a) GAIL policy"] = evaluate(out / "policy.safetensors", test_real)
    for algo in ("dac", "iq_learn") if off_steps > 0 else ():
        job_id, out, summary = server.job(dir, f"{algo}-{seed}", base(algo, seed, train, off_steps, 50) + OFF_POLICY + demo_table)
        print(f"  seed {seed} {algo} in the train world: {summary['final_return_mean']:.1f} ({summary['_seconds']:.0f} s)", flush=True)
        if algo == "dac":
            cells["(a) DAC policy"] = evaluate(out / "policy.safetensors", test_real)
        else:
            rewards["iq_learn"] = job_id
    # (b) fresh policies in the test world on each learned reward (and
    # with --variants, on its other readings).
    readings = [(f"{name}'s reward", name, job_id, "") for name, job_id in rewards.items()]
    if options.variants:
        readings += [(VARIANTS[name][0], name, job_id, VARIANTS[name][1]) for name, job_id in rewards.items() if name in VARIANTS]
    for label, name, job_id, choice in readings:
        reward = f"[reward]\nfrom = \"{job_id}\"\n{choice}"
        tag = label.replace("'s ", "-").replace(" ", "-")
        _, out, summary = server.job(dir, f"rl-on-{tag}-{seed}", on_policy(pair, "rl", seed, test, steps, reward))
        cells[f"(b) RL on {label}"] = evaluate(out / "policy.safetensors", test_real)
        if options.same_world:
            # Re-optimized where it was learned: whether the reward trains a
            # fresh policy at all, apart from the change of world.
            _, _, summary = server.job(dir, f"rl-train-world-on-{tag}-{seed}", on_policy(pair, "rl", seed, train, steps, reward))
            print(f"  seed {seed} RL on {label} in the train world: {summary['final_return_mean']:.1f}", flush=True)
    # (c) the ceiling, (d) random.
    _, out, summary = server.job(dir, f"rl-true-{seed}", on_policy(pair, "rl", seed, test_real, steps))
    cells["(c) RL on the true reward"] = evaluate(out / "policy.safetensors", test_real)
    cells["(d) random"] = evaluate("random", test_real)
    print(f"seed {seed}: {json.dumps(cells)}", flush=True)
    return cells


def chosen_rewards(pair, names):
    """The pair's reward learners (name: (algo, table)), or those `names`
    (--rewards) choose of them and of MORE_REWARDS."""
    every = {**pair.get("rewards", ON_POLICY_REWARDS), **MORE_REWARDS}
    if not names:
        return pair.get("rewards", ON_POLICY_REWARDS)
    unknown = [n for n in names if n not in every]
    if unknown:
        sys.exit(f"--rewards: {', '.join(unknown)} unknown; choose from {', '.join(every)}")
    return {n: every[n] for n in names}


def label_of(tag):
    """A (b) row's label from its folder's tag: "airl-reward" (or, from
    before the variants, "airl"), "airl-f", "gail-log-D"."""
    for name in [*ON_POLICY_REWARDS, *MORE_REWARDS, "iq_learn"]:
        if tag in (name, f"{name}-reward"):
            return f"{name}'s reward"
    for label, _ in VARIANTS.values():
        if tag == label.replace("'s ", "-").replace(" ", "-"):
            return label
    return tag


def rescore(pair, dir, seeds):
    """The cells of seeds' kept folders (--keep), each policy scored again
    as `evaluate` scores them."""
    test = pair["test"]
    per_seed = []
    for seed in seeds:
        cells = {}
        for name, row in (("bc", "(a) BC policy"), ("gail", "(a) GAIL policy"), ("dac", "(a) DAC policy")):
            if (dir / f"{name}-{seed}" / "policy.safetensors").exists():
                cells[row] = evaluate(dir / f"{name}-{seed}" / "policy.safetensors", test)
        # Not the protocol's (a), but what it begs: the IRL jobs' own
        # policies, carried over as BC's and GAIL's are.
        for name in ("airl", "airl-state-only", "gcl", *MORE_REWARDS):
            if (dir / f"{name}-{seed}" / "policy.safetensors").exists():
                cells[f"(a+) {name}'s own policy"] = evaluate(dir / f"{name}-{seed}" / "policy.safetensors", test)
        for folder in sorted(dir.glob(f"rl-on-*-{seed}")):
            tag = folder.name[len("rl-on-"):-len(f"-{seed}")]
            cells[f"(b) RL on {label_of(tag)}"] = evaluate(folder / "policy.safetensors", test)
        cells["(c) RL on the true reward"] = evaluate(dir / f"rl-true-{seed}" / "policy.safetensors", test)
        cells["(d) random"] = evaluate("random", test)
        print(f"seed {seed}: {json.dumps(cells)}", flush=True)
        per_seed.append(cells)
    return per_seed


def train_world_scores(pair, dir, seeds):
    """What the policies learned in the train world score there (the same
    episodes), normalized by the expert and random there: how much of (a)'s
    loss is the change of world."""
    train = pair["train"]
    if (dir / "expert").exists():
        expert, whose = evaluate(dir / "expert" / "policy.safetensors", train), "the PPO expert"
    else:  # the scripted pilot's demos: their own mean return
        info = subprocess.run([BIN / "irl", "demos", "info", dir / "demos.safetensors"], check=True, capture_output=True, text=True).stdout
        expert, whose = float(info.split("return: mean ")[1].split(",")[0]), "the demos' mean return"
    random = evaluate("random", train)
    print(f"\nin the train world: {whose} {expert:.1f}, random {random:.1f}")
    print("| policy in the train world | " + " | ".join(f"seed {s}" for s in seeds) + " | mean normalized |")
    print("|---|" + "---|" * (len(seeds) + 1))
    for name in ["bc", *ON_POLICY_REWARDS, *MORE_REWARDS, "dac"]:
        folders = [dir / f"{name}-{s}" / "policy.safetensors" for s in seeds]
        if not all(f.exists() for f in folders):
            continue
        scores = [evaluate(f, train) for f in folders]
        normalized = [(x - random) / (expert - random) for x in scores]
        cells = " | ".join(f"{x:.1f} ({n:.2f})" for x, n in zip(scores, normalized))
        print(f"| {name}'s own policy | {cells} | {statistics.mean(normalized):.2f} |")


def table(per_seed, seeds):
    rows = [r for r in per_seed[0] if all(r in cells for cells in per_seed)]
    print("\n| policy | " + " | ".join(f"seed {s}" for s in seeds) + " | mean normalized |")
    print("|---|" + "---|" * (len(per_seed) + 1))
    for row in rows:
        normalized = []
        cells = []
        for cells_of in per_seed:
            c, d = cells_of["(c) RL on the true reward"], cells_of["(d) random"]
            n = (cells_of[row] - d) / (c - d) if c != d else float("nan")
            normalized.append(n)
            cells.append(f"{cells_of[row]:.1f} ({n:.2f})")
        print(f"| {row} | " + " | ".join(cells) + f" | {statistics.mean(normalized):.2f} |")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--pair", choices=sorted(PAIRS), default="lunarlander-wind")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--steps", type=int, default=1_000_000, help="env steps of every job (the expert's excepted)")
    p.add_argument("--off-policy-steps", type=int, default=100_000, help="env steps of DAC and IQ-Learn (one SAC update each); 0 leaves them out")
    p.add_argument("--demos", type=int, default=10)
    p.add_argument("--expert-steps", type=int, default=3_000_000, help="the expert's budget (it stops at the pair's expert return)")
    p.add_argument("--keep", type=Path, help="keep the jobs' folders here instead of a temporary directory")
    p.add_argument("--variants", action="store_true", help="also train on AIRL's shaped f and on GAIL's D as log D")
    p.add_argument("--same-world", action="store_true", help="also train on each reward in the train world (printed, not tabled)")
    p.add_argument("--rescore", type=Path, help="score the policies of a --keep folder again, training nothing")
    p.add_argument("--rewards", nargs="+", metavar="NAME",
                   help=f"only these reward learners (of {', '.join([*ON_POLICY_REWARDS, *MORE_REWARDS])}); GAIL's policy is carried over only if gail is one")
    p.add_argument("--demos-file", type=Path, help="these demos (e.g. a kept run's demos.safetensors) instead of training an expert")
    args = p.parse_args()
    pair = PAIRS[args.pair]
    if args.rescore:
        print(f"{args.pair}: {pair['train']} -> {pair['test']}, rescored from {args.rescore}, {EVAL_EPISODES} episodes from seed {EVAL_SEED}")
        table(rescore(pair, args.rescore, args.seeds), args.seeds)
        if not pair.get("logs"):
            train_world_scores(pair, args.rescore, args.seeds)
        return
    with tempfile.TemporaryDirectory(prefix="transfer-") as tmp:
        dir = args.keep or Path(tmp)
        dir.mkdir(parents=True, exist_ok=True)
        server = Server(dir / "data")
        try:
            demos = args.demos_file.resolve() if args.demos_file else expert_demos(server, pair, dir, args.demos, args.expert_steps)
            if pair.get("logs"):
                pair = learned_worlds(server, pair, dir)
            per_seed = [one_seed(server, pair, dir, demos, seed, (args.steps, args.off_policy_steps), args) for seed in args.seeds]
        finally:
            server.close()
    worlds = (pair.get("train_real", pair["train"]), pair.get("test_real", pair["test"]))
    route = " (each known by a model of its logs)" if pair.get("logs") else ""
    print(f"\n{args.pair}: {worlds[0]} -> {worlds[1]}{route}, {args.steps} env steps a job, {args.demos} demos")
    table(per_seed, args.seeds)


if __name__ == "__main__":
    sys.exit(main())
