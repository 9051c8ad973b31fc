#!/usr/bin/env bash
# The test suite: installs what it needs (scripts/setup.sh), builds the
# workspace once in release mode (learning tests are seeded and short, and
# the integration tests start the real binaries), then runs every test.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
source scripts/env.sh
export IRL_TEST_PYTHON="$PWD/.venv-test/bin/python"
cargo build --release --workspace --bins --tests
cargo test --release --workspace "$@"
