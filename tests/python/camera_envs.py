"""Environments that observe a camera frame in a dict, for the Python
worker's tests of image and dict observation spaces."""

import gymnasium
import numpy as np


class PixelSide(gymnasium.Env):
    """Each step a 4x4 grey frame lights its left or right half; the action
    that names the lit side (0 left, 1 right) earns 1. The state vector
    beside the frame is noise, so only the pixels tell."""

    def __init__(self, drop=None):
        self.observation_space = gymnasium.spaces.Dict({
            "state": gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32),
            "camera": gymnasium.spaces.Box(0, 255, (4, 4, 1), np.uint8),
        })
        self.action_space = gymnasium.spaces.Discrete(2)
        self.drop = drop

    def _observe(self):
        self.side = int(self.np_random.integers(2))
        frame = np.full((4, 4, 1), 20, np.uint8)
        frame[:, 2 * self.side:2 * self.side + 2] = 230
        obs = {"state": self.np_random.uniform(-1, 1, 2).astype(np.float32), "camera": frame}
        obs.pop(self.drop, None)
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._observe(), {}

    def step(self, action):
        reward = float(int(action) == self.side)
        return self._observe(), reward, False, False, {}


class PixelSideWithoutCamera(PixelSide):
    """PixelSide whose observations lack the "camera" key its space has."""

    def __init__(self):
        super().__init__(drop="camera")
