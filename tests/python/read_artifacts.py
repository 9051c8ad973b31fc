"""Reads irl's demo file and exported weights with numpy + safetensors only,
as a user would, and prints a JSON summary for the Rust test to check."""
import json
import sys

import numpy as np
from safetensors.numpy import load_file
from safetensors import safe_open

demos_path, policy_path = sys.argv[1], sys.argv[2]
demos = load_file(demos_path)
with safe_open(demos_path, "np") as f:
    meta = f.metadata()
lengths = demos["episode_lengths"]
starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
returns = [float(demos["rewards"][s:s + n].sum()) for s, n in zip(starts, lengths)]
policy = load_file(policy_path)
print(json.dumps({
    "format": meta["format"],
    "env_id": meta["env_id"],
    "episodes": int(len(lengths)),
    "steps": int(lengths.sum()),
    "obs_shape": list(demos["observations"].shape),
    "actions_dtype": str(demos["actions"].dtype),
    "min_return": min(returns),
    "policy_tensors": sorted(policy.keys()),
}))
