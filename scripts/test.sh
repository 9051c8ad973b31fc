#!/usr/bin/env bash
# The test suite: installs what it needs (scripts/setup.sh), checks the house
# style (rustfmt, and clippy with warnings as errors during the build),
# builds the workspace once in release mode (learning tests are seeded and
# short, and the integration tests start the real binaries), then runs every
# test.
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
# Clippy runs inside the build rather than as a check build of its own
# (clippy-driver is rustc plus the lints, documented as a drop-in for it;
# cargo applies RUSTC_WORKSPACE_WRAPPER to this workspace's crates only), so a
# clean clone compiles its dependencies once, not once to check and once to
# build. The tests below run under the same wrapper, so nothing is rebuilt.
export RUSTC_WORKSPACE_WRAPPER="$(rustc --print sysroot)/bin/clippy-driver"
export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"
cargo build --release --workspace --bins --tests
# The client without libtorch (its feature "embedded" off): no tch in its
# dependency tree, and a binary of it, irl-lean, for tests/tests/lean_client.rs.
if cargo tree -p irl-client --no-default-features -e normal -i tch >/dev/null 2>&1; then
    echo "irl-client without its embedded feature depends on tch" >&2
    exit 1
fi
# Built after the full build, it compiles only this workspace's crates again:
# irl-workspace-hack gives its dependencies the full build's features. A
# third-party crate compiled here means that list fell behind. Its binary
# replaces target/release/irl, so the full one is put back after it.
rm -f target/release/irl-full
cp target/release/irl target/release/irl-full
lean_rebuilt=$(cargo build --release -p irl-client --no-default-features --message-format=json-render-diagnostics \
    | python3 scripts/rebuilt_dependencies.py)
if [ -n "$lean_rebuilt" ]; then
    echo "the lean client compiled these dependencies a second time: $lean_rebuilt" >&2
    echo "give them the full build's features in workspace-hack/Cargo.toml (see its comment)" >&2
    exit 1
fi
# Copies, not cargo's hard links: on a second run in the same tree cargo
# links target/release/irl to the lean binary irl-lean already is, and mv
# refuses two names of one file.
rm -f target/release/irl-lean
cp target/release/irl target/release/irl-lean
mv -f target/release/irl-full target/release/irl
cargo test --release --workspace "$@"
