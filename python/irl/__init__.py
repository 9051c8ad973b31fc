"""irl: the Python side of the irl training service.

- irl.client: submit, list, watch, cancel and export jobs (as the `irl` CLI).
- irl.worker: serve any gymnasium-API environment to the server as a
  rollout worker (`irl.worker.serve`).
- irl.policy: the learned policy and reward in numpy, computed exactly as
  the Rust side computes them (policy.safetensors, reward.safetensors).
- irl.demos: read and write demo files (docs/DEMOS.md) from numpy arrays.
- irl.spaces: observation and action spaces as the job file, demo files
  and the protocol describe them.
"""

__version__ = "0.2.0"
