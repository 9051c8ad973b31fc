#!/usr/bin/env bash
# The main job: GAIL on CartPole-v1 end to end in one process (embedded
# server and workers): trains a PPO expert, records 10 demos, trains GAIL to
# 95% of the expert, evaluates, and writes the artifacts to runs/gail-cartpole.
# Extra arguments go to `irl run` (see `irl run --help`).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
source scripts/env.sh
cargo build --release --bins
exec ./target/release/irl run examples/gail-cartpole.toml "$@"
