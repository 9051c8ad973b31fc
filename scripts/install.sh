#!/usr/bin/env bash
# Puts irl, irl-server and irl-worker on your PATH: builds them (after
# scripts/setup.sh, if needed) and links them into PREFIX/bin, ~/.local/bin
# by default. They find libtorch through the RUNPATH the build gave them
# (this clone's .libtorch), so no LD_LIBRARY_PATH is needed; keep the clone.
#
#   ./scripts/install.sh [--prefix DIR] [--no-build]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PREFIX="$HOME/.local"
BUILD=1
while [ $# -gt 0 ]; do
    case "$1" in
        --prefix) PREFIX="$2"; shift 2 ;;
        --no-build) BUILD=0; shift ;;
        -h|--help) sed -n '2,8p' "$0"; exit 0 ;;
        *) echo "install.sh: unknown argument '$1' (try --help)" >&2; exit 2 ;;
    esac
done
built() { for bin in irl irl-server irl-worker; do [ -x "$ROOT/target/release/$bin" ] || return 1; done; }
if [ "$BUILD" = 1 ] && ! command -v cargo >/dev/null 2>&1 && [ ! -x "$HOME/.cargo/bin/cargo" ] && built; then
    echo "install.sh: cargo not found, so not rebuilding: linking the binaries already in target/release (they may be older than the source)" >&2
    BUILD=0
fi
if [ "$BUILD" = 1 ]; then
    cd "$ROOT"
    bash scripts/setup.sh
    source scripts/env.sh
    cargo build --release --bins
fi
mkdir -p "$PREFIX/bin"
for bin in irl irl-server irl-worker; do
    if [ ! -x "$ROOT/target/release/$bin" ]; then
        echo "install.sh: $ROOT/target/release/$bin is not built (run without --no-build)" >&2
        exit 1
    fi
    ln -sf "$ROOT/target/release/$bin" "$PREFIX/bin/$bin"
done
echo "linked irl, irl-server and irl-worker into $PREFIX/bin"
case ":$PATH:" in
    *":$PREFIX/bin:"*) ;;
    *) echo "$PREFIX/bin is not on your PATH yet: export PATH=\"$PREFIX/bin:\$PATH\"" ;;
esac
