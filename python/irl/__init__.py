"""irl: the Python side of the irl training service.

- irl.client: submit, list, watch, cancel and export jobs (as the `irl` CLI);
  its Client, IrlError and state_name are irl's too (`from irl import Client`).
- irl.worker: serve any gymnasium-API environment to the server as a
  rollout worker (`irl.worker.serve`).
- irl.policy: the learned policy and reward in numpy, computed exactly as
  the Rust side computes them (policy.safetensors, reward.safetensors).
- irl.demos: read and write demo files (docs/DEMOS.md) from numpy arrays.
- irl.spaces: observation and action spaces as the job file, demo files
  and the protocol describe them.

The distribution is `irl-service` (`pip install "./python[gymnasium]"` from
a clone of irl: python/README.md); the package it installs is `irl`.
"""

__version__ = "0.2.0"

from .client import Client, IrlError, state_name  # noqa: E402  (after __version__, which irl.worker imports)

__all__ = ["Client", "IrlError", "state_name", "__version__"]
