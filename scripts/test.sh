#!/usr/bin/env bash
# The test suite: installs what it needs (scripts/setup.sh), checks the house
# style (rustfmt, clippy with warnings as errors), builds the workspace once
# in release mode (learning tests are seeded and short, and the integration
# tests start the real binaries), then runs every test.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
# Headless Chromium and its WebDriver for the web console's browser test
# (tests/tests/console.rs).
if ! command -v chromium >/dev/null 2>&1 || ! command -v chromedriver >/dev/null 2>&1; then
    echo "test: installing chromium and chromium-driver (Debian) for the console's browser test" >&2
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null
fi
source scripts/env.sh
export IRL_TEST_PYTHON="$PWD/.venv-test/bin/python"
cargo fmt --all -- --check
cargo clippy --release --workspace --all-targets -- -D warnings
# The client without libtorch (its feature "embedded" off): no tch in its
# dependency tree, and a binary of it, irl-lean, for tests/tests/lean_client.rs.
if cargo tree -p irl-client --no-default-features -e normal -i tch >/dev/null 2>&1; then
    echo "irl-client without its embedded feature depends on tch" >&2
    exit 1
fi
cargo build --release -p irl-client --no-default-features
cp target/release/irl target/release/irl-lean
cargo build --release --workspace --bins --tests
cargo test --release --workspace "$@"
