#!/usr/bin/env bash
# Fuzz the job-file parser, the demo-file reader, the checkpoint reader and
# the hub's checks of worker messages for a bounded time each
# (default 60 s; FUZZ_SECONDS overrides), starting from the example job
# files and a real demo file; crashes land in tests/fuzz/artifacts/ and,
# once fixed, belong in tests/fuzz/regressions/ (replayed by this script
# first). Needs nightly Rust and cargo-fuzz, which it installs.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup.sh
source scripts/env.sh
rustup toolchain list | grep -q nightly || rustup toolchain install nightly --profile minimal
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz
SECONDS_EACH="${FUZZ_SECONDS:-60}"
FUZZ="cargo +nightly fuzz run --fuzz-dir tests/fuzz --sanitizer none --release"

mkdir -p tests/fuzz/corpus/job_spec tests/fuzz/corpus/demo_file tests/fuzz/corpus/checkpoint tests/fuzz/corpus/hub_messages
for f in examples/*.toml examples/*/*.toml; do cp "$f" "tests/fuzz/corpus/job_spec/$(echo "$f" | tr / _)"; done
ls runs/demos/*.safetensors >/dev/null 2>&1 && cp runs/demos/cartpole-expert-10.safetensors tests/fuzz/corpus/demo_file/ || true
for target in job_spec demo_file checkpoint hub_messages; do
    if [ -d "tests/fuzz/regressions/$target" ] && [ -n "$(ls -A "tests/fuzz/regressions/$target")" ]; then
        $FUZZ "$target" tests/fuzz/regressions/$target/* -- -runs=0
    fi
    $FUZZ "$target" "tests/fuzz/corpus/$target" -- -max_total_time="$SECONDS_EACH" -max_len=65536
done
