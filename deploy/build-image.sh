#!/usr/bin/env bash
# Builds localhost/irl:latest with podman, from the package registries
# alone: the release binaries (scripts/setup.sh + cargo build), the libtorch
# libraries they link (found with ldd), and a Debian bookworm base made with
# debootstrap from deb.debian.org and imported into podman when no
# debian:bookworm-slim image is at hand (no registry pull is needed).
#
#   deploy/build-image.sh            # about 3 minutes after a cargo build
# Needs root (debootstrap, podman); installs podman, runc and debootstrap
# from Debian if missing.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
source deploy/podman-env.sh

bash scripts/setup.sh
source scripts/env.sh
cargo build --release --bins

STAGE="$ROOT/deploy/stage"
rm -rf "$STAGE"
mkdir -p "$STAGE/bin" "$STAGE/lib"
cp target/release/irl target/release/irl-server target/release/irl-worker "$STAGE/bin/"
# Every shared library the binaries load from the libtorch install.
for bin in "$STAGE"/bin/*; do
    ldd "$bin" | awk '/=> \// {print $3}' | grep "^$ROOT/.libtorch" || true
done | sort -u | while read -r lib; do cp -L "$lib" "$STAGE/lib/"; done
cp deploy/Containerfile "$STAGE/Containerfile"
echo "staged: $(du -sh "$STAGE" | cut -f1)"

BASE=docker.io/library/debian:bookworm-slim
if ! podman image exists "$BASE"; then
    BASE=localhost/debian-bookworm-minbase
    if ! podman image exists "$BASE"; then
        command -v debootstrap >/dev/null || { apt-get update -qq && apt-get install -y -qq debootstrap >/dev/null; }
        ROOTFS="$(mktemp -d)"
        echo "debootstrap: a minimal bookworm into $ROOTFS" >&2
        debootstrap --variant=minbase bookworm "$ROOTFS" http://deb.debian.org/debian >/dev/null
        rm -rf "$ROOTFS"/var/cache/apt/archives/*.deb "$ROOTFS"/var/lib/apt/lists/*
        tar -C "$ROOTFS" -c . | podman import - "$BASE" >/dev/null
        rm -rf "$ROOTFS"
    fi
fi
podman "${PODMAN_ARGS[@]}" build --build-arg "BASE=$BASE" -t localhost/irl:latest "$STAGE"
podman image ls localhost/irl:latest
