"""Environments whose episodes end only on success, and expert demos of
them, for the learning tests of SQIL's absorbing state and GAIL's reward
sign (tests/tests/off_policy.rs, docs/ALGORITHMS.md).

Corridor: cells 0 to 7 of a line; the agent starts in cell 0, 1 or 2 and
steps left (action 0) or right (1); entering cell 7 ends the episode (the
goal), nothing else does but the job's time limit. The observation is the
cell / 7; the reward -1 per step. The expert steps right: 5 to 7 steps.

    python success_envs.py corridor-demos OUT.safetensors EPISODES
    python success_envs.py acrobot-demos OUT.safetensors EPISODES

write the expert's episodes (acrobot: gymnasium's Acrobot-v1 with the
torque following the second joint's velocity, about -78 a episode against
-500 at random), seeds 100 on.
"""

import sys

import gymnasium
import numpy as np

GOAL = 7


class Corridor(gymnasium.Env):
    """The line of cells above; `episode_metrics` says whether the goal was reached."""

    def __init__(self, **_options):
        self.observation_space = gymnasium.spaces.Box(0.0, 1.0, (1,), np.float32)
        self.action_space = gymnasium.spaces.Discrete(2)
        self.cell = 0

    def _obs(self):
        return np.array([self.cell / GOAL], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.cell = int(self.np_random.integers(3))
        return self._obs(), {}

    def step(self, action):
        self.cell = max(0, self.cell + (1 if int(action) == 1 else -1))
        terminated = self.cell == GOAL
        info = {"episode_metrics": {"success": 1.0}} if terminated else {}
        return self._obs(), -1.0, terminated, False, info


def _record(env, expert, episodes, max_steps):
    from irl.demos import Episode

    out = []
    for seed in range(100, 100 + episodes):
        obs, _ = env.reset(seed=seed)
        rows, actions, rewards, terminated = [], [], [], False
        while not terminated and len(rows) < max_steps:
            action = expert(obs)
            rows.append(obs)
            actions.append(action)
            obs, reward, terminated, _, _ = env.step(action)
            rewards.append(reward)
        out.append(Episode(observations=np.array(rows), actions=np.array(actions), rewards=np.array(rewards),
                           final_observation=obs, terminated=bool(terminated)))
    return out


def main(argv):
    from irl.demos import write
    from irl.spaces import Space

    kind, path, episodes = argv[0], argv[1], int(argv[2])
    if kind == "corridor-demos":
        env, expert, max_steps, env_id = Corridor(), lambda obs: 1, 50, "external:Corridor-v0"
    elif kind == "acrobot-demos":
        env, expert, max_steps, env_id = gymnasium.make("Acrobot-v1").unwrapped, lambda obs: 2 if obs[5] > 0 else 0, 500, "external:Acrobot-v1"
    else:
        raise SystemExit(f"unknown {kind}")
    eps = _record(env, expert, episodes, max_steps)
    write(path, eps, env_id=env_id, observation_space=Space.from_gymnasium(env.observation_space),
          action_space=Space.from_gymnasium(env.action_space))
    print(f"{len(eps)} episodes, returns {min(e.total_reward for e in eps):.0f} to {max(e.total_reward for e in eps):.0f}")


if __name__ == "__main__":
    main(sys.argv[1:])
