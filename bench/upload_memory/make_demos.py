"""A valid CartPole-v1 demo file of about MB megabytes (48 bytes a step)."""
import json, sys
import numpy as np
from safetensors.numpy import save_file
mb, out = float(sys.argv[1]), sys.argv[2]
ep_len = 500
n = int(mb * (1 << 20) / 48) // ep_len * ep_len
e = n // ep_len
rng = np.random.default_rng(0)
obs = rng.uniform(-0.05, 0.05, (n, 4)).astype(np.float32)
save_file({
    "observations": obs,
    "actions": (np.arange(n) % 2).astype(np.int64),
    "next_observations": obs,
    "rewards": np.ones(n, np.float32),
    "log_probs": np.zeros(n, np.float32),
    "episode_lengths": np.full(e, ep_len, np.int64),
    "terminated": np.zeros(e, np.uint8),
}, out, metadata={"format": "irl-demos/1", "env_id": "CartPole-v1",
    "observation_space": json.dumps({"type": "box", "low": [-4.8, None, -0.42, None], "high": [4.8, None, 0.42, None]}),
    "action_space": json.dumps({"type": "discrete", "n": 2})})
