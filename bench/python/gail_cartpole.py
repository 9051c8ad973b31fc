#!/usr/bin/env python3
"""Python-stack baseline: imitation 1.0.1 GAIL with an SB3 PPO generator on CartPole-v1.

Phases (only phase 3 is timed):
  1. train an expert with SB3 PPO on the true reward (rl-zoo CartPole-v1 settings);
  2. record 10 expert episodes, keep those with return >= 475; measure a uniform
     random policy over 100 episodes;
  3. train GAIL with the settings of imitation's GAIL CartPole example; after every
     round, evaluate the learner (20 episodes, deterministic, true reward) and stop
     at the first round whose normalized return reaches the threshold, or at the cap.

Prints diagnostics to stderr and one JSON line to stdout.
"""

import argparse
import json
import os
import sys
import tempfile
import time

import gymnasium as gym
import numpy as np
import torch
from imitation.algorithms.adversarial.gail import GAIL
from imitation.data import rollout
from imitation.data.wrappers import RolloutInfoWrapper
from imitation.rewards.reward_nets import BasicRewardNet
from imitation.util import logger as imit_logger
from imitation.util.networks import RunningNorm
from imitation.util.util import make_vec_env
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.ppo import MlpPolicy

ENV_ID = "CartPole-v1"
N_ENVS = 8
N_DEMO_EPISODES = 10
DEMO_MIN_RETURN = 475.0
N_RANDOM_EPISODES = 100
N_EVAL_EPISODES = 20
N_EVAL_ENVS = 4


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def linear(start: float):
    """rl-zoo's ``lin_<x>``: decays linearly from ``start`` to 0 over training."""
    return lambda progress_remaining: progress_remaining * start


def vec_env(seed: int, n_envs: int = N_ENVS):
    return make_vec_env(
        ENV_ID,
        rng=np.random.default_rng(seed),
        n_envs=n_envs,
        post_wrappers=[lambda env, _: RolloutInfoWrapper(env)],
    )


def train_expert(seed: int, max_rounds: int = 4):
    """PPO on the true reward with rl-zoo's CartPole-v1 hyperparameters (1e5 steps).

    Trains further in 1e5-step chunks (up to ``max_rounds`` of them) until the
    deterministic policy scores >= DEMO_MIN_RETURN on 20 episodes.
    """
    env = vec_env(seed + 10_000)
    expert = PPO(
        MlpPolicy,
        env,
        n_steps=32,
        batch_size=256,
        gae_lambda=0.8,
        gamma=0.98,
        n_epochs=20,
        ent_coef=0.0,
        learning_rate=linear(1e-3),
        clip_range=linear(0.2),
        seed=seed,
        verbose=0,
    )
    eval_env = vec_env(seed + 20_000, n_envs=N_EVAL_ENVS)
    for i in range(max_rounds):
        expert.learn(100_000, reset_num_timesteps=(i == 0))
        mean, std = evaluate_policy(expert, eval_env, n_eval_episodes=20, deterministic=True)
        log(f"expert: {expert.num_timesteps} steps, eval return {mean:.1f} +- {std:.1f}")
        if mean >= DEMO_MIN_RETURN:
            break
    return expert


def record_demos(expert, seed: int):
    env = vec_env(seed + 30_000)
    trajs = rollout.rollout(
        expert,
        env,
        rollout.make_sample_until(min_timesteps=None, min_episodes=N_DEMO_EPISODES),
        rng=np.random.default_rng(seed + 30_000),
    )[:N_DEMO_EPISODES]
    returns = [float(np.sum(t.rews)) for t in trajs]
    kept = [t for t, r in zip(trajs, returns) if r >= DEMO_MIN_RETURN]
    log(f"demos: recorded returns {returns}; kept {len(kept)} with return >= {DEMO_MIN_RETURN}")
    if not kept:
        raise SystemExit("no expert episode reached the demo threshold")
    return kept, float(np.mean([np.sum(t.rews) for t in kept]))


def random_return(seed: int) -> float:
    env = gym.make(ENV_ID)
    env.action_space.seed(seed + 40_000)
    total = []
    for ep in range(N_RANDOM_EPISODES):
        env.reset(seed=seed + 40_000 + ep)
        ret, done = 0.0, False
        while not done:
            _, r, term, trunc, _ = env.step(env.action_space.sample())
            ret += float(r)
            done = term or trunc
        total.append(ret)
    env.close()
    return float(np.mean(total))


def machine_busy_seconds() -> float:
    """CPU seconds the whole machine has spent busy (incl. steal) since boot, from /proc/stat."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except OSError:
        return float("nan")
    user, nice, system, _idle, _iowait, irq, softirq, steal = (fields + [0] * 8)[:8]
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


class ReachedTarget(Exception):
    pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=400_000,
                    help="cap on GAIL generator env steps (whole rounds only)")
    ap.add_argument("--threshold", type=float, default=0.95,
                    help="normalized return that counts as reaching the expert")
    args = ap.parse_args()
    seed = args.seed

    log(f"torch {torch.__version__}, torch.get_num_threads() = {torch.get_num_threads()} (default, unchanged)")

    # ---- untimed: expert, demos, random baseline -------------------------------
    t = time.perf_counter()
    expert = train_expert(seed)
    demos, expert_ret = record_demos(expert, seed)
    rand_ret = random_return(seed)
    log(f"expert return {expert_ret:.1f}, random return {rand_ret:.2f} "
        f"(untimed preparation took {time.perf_counter() - t:.1f} s)")

    def normalized(mean: float) -> float:
        return (mean - rand_ret) / (expert_ret - rand_ret)

    # ---- timed: GAIL ---------------------------------------------------------------
    eval_env = vec_env(seed + 50_000, n_envs=N_EVAL_ENVS)
    eval_seconds = 0.0
    eval_cpu = 0.0
    eval_busy = 0.0
    state = {"reached": False, "env_steps": 0, "train_seconds": 0.0, "norm": float("nan"),
             "other_cpu": 0.0}

    t0 = time.perf_counter()
    c0 = time.process_time()
    b0 = machine_busy_seconds()
    env = vec_env(seed)
    learner = PPO(
        env=env,
        policy=MlpPolicy,
        batch_size=64,
        ent_coef=0.0,
        learning_rate=0.0004,
        gamma=0.95,
        n_epochs=5,
        seed=seed,
        verbose=0,
    )
    reward_net = BasicRewardNet(
        observation_space=env.observation_space,
        action_space=env.action_space,
        normalize_input_layer=RunningNorm,
    )
    log_dir = tempfile.mkdtemp(prefix="gail-cartpole-")
    trainer = GAIL(
        demonstrations=demos,
        demo_batch_size=1024,
        gen_replay_buffer_capacity=512,
        n_disc_updates_per_round=8,
        venv=env,
        gen_algo=learner,
        reward_net=reward_net,
        # gymnasium CartPole-v1 ends episodes early on failure (seals' CartPole does not).
        allow_variable_horizon=True,
        log_dir=log_dir,
        custom_logger=imit_logger.configure(log_dir, format_strs=[]),
    )

    def on_round(round_num: int) -> None:
        nonlocal eval_seconds, eval_cpu, eval_busy
        te, ce, be = time.perf_counter(), time.process_time(), machine_busy_seconds()
        train_s = te - t0 - eval_seconds
        train_cpu = ce - c0 - eval_cpu
        # CPU time other processes (and the hypervisor, as steal) took while we trained.
        other_cpu = max(0.0, (be - b0 - eval_busy) - train_cpu)
        mean, std = evaluate_policy(learner, eval_env, n_eval_episodes=N_EVAL_EPISODES,
                                    deterministic=True)
        eval_seconds += time.perf_counter() - te
        eval_cpu += time.process_time() - ce
        eval_busy += machine_busy_seconds() - be
        norm = normalized(mean)
        state.update(env_steps=int(learner.num_timesteps), train_seconds=train_s, norm=norm,
                     other_cpu=other_cpu)
        # other_cpu > 0 means something else competed for the 2 cores: the wall time of
        # this run is then inflated (torch's idle threads also spin, raising our cpu).
        log(f"round {round_num}: {learner.num_timesteps} steps, {train_s:.1f} s train "
            f"({train_cpu:.1f} s cpu, other processes {other_cpu:.1f} s cpu), "
            f"return {mean:.1f} +- {std:.1f}, normalized {norm:.3f}")
        if norm >= args.threshold:
            state["reached"] = True
            raise ReachedTarget

    try:
        trainer.train(args.max_steps, callback=on_round)
    except ReachedTarget:
        pass

    print(json.dumps({
        "seed": seed,
        "reached": state["reached"],
        "env_steps": state["env_steps"],
        "train_seconds": round(state["train_seconds"], 3),
        "expert_return": expert_ret,
        "random_return": rand_ret,
        "final_normalized": round(float(state["norm"]), 4),
        # extra: CPU seconds used by other processes during the timed part (contention).
        "other_cpu_seconds": round(state["other_cpu"], 1),
    }), flush=True)


if __name__ == "__main__":
    main()
