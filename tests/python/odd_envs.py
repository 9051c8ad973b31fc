"""Environments that misbehave, for the Python worker's tests."""

import gymnasium


class NanReward(gymnasium.Wrapper):
    """CartPole whose every reward is NaN."""

    def __init__(self, **options):
        super().__init__(gymnasium.make("CartPole-v1", **options))

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        return obs, float("nan"), terminated, truncated, info
