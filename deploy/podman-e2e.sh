#!/usr/bin/env bash
# The image end to end with podman: one irl-server container and two
# irl-worker containers on the host network, the tokens mounted from files;
# the client on the host runs the CartPole GAIL example against them (the
# PPO expert and its demonstrations first, then GAIL) and the script checks
# that GAIL reached its threshold (normalized return >= 0.95 of the expert).
#
#   deploy/podman-e2e.sh        # builds the image first if it is missing
# Prints the time it took; not part of the default test run (see
# deploy/README.md for how long it takes).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
START=$(date +%s)
source deploy/podman-env.sh
podman image exists localhost/irl:latest || deploy/build-image.sh
source scripts/env.sh

WORK="$(mktemp -d)"
PORT=$((40000 + RANDOM % 20000))
METRICS=$((PORT + 1))
mkdir -p "$WORK/secrets" "$WORK/data"
head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n' > "$WORK/secrets/client-token"
head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n' > "$WORK/secrets/worker-token"
chmod 644 "$WORK/secrets/"*
# The containers run as uid 10001: the data volume must be theirs.
chown -R 10001:10001 "$WORK/data"
NAMES=(irl-e2e-server-$PORT irl-e2e-worker1-$PORT irl-e2e-worker2-$PORT)
cleanup() {
    for n in "${NAMES[@]}"; do podman "${PODMAN_ARGS[@]}" rm -f -v -t 20 "$n" >/dev/null 2>&1 || true; done
    rm -rf "$WORK"
}
trap cleanup EXIT

run() { podman "${PODMAN_ARGS[@]}" run -d --network host -v "$WORK/secrets:/secrets:ro" "$@"; }
run --name "${NAMES[0]}" -v "$WORK/data:/data" localhost/irl:latest \
    irl-server --listen "127.0.0.1:$PORT" --data-dir /data \
    --client-token-file /secrets/client-token --worker-token-file /secrets/worker-token \
    --metrics-listen "127.0.0.1:$METRICS" >/dev/null
for n in "${NAMES[@]:1}"; do
    run --name "$n" localhost/irl:latest \
        irl-worker --server "http://127.0.0.1:$PORT" --token-file /secrets/worker-token --slots 1 --name "$n" >/dev/null
done
for _ in $(seq 1 60); do
    target/release/irl health --server "http://127.0.0.1:$PORT" >/dev/null 2>&1 && break
    sleep 0.5
done
target/release/irl health --server "http://127.0.0.1:$PORT"

export IRL_TOKEN="$(cat "$WORK/secrets/client-token")"
OUT="$WORK/out"
# The example with its demo file in the scratch directory, so the expert is
# always trained (in the containers) first.
sed "s#^path = .*#path = \"$WORK/demos.safetensors\"#" examples/gail-cartpole.toml > "$WORK/gail-cartpole.toml"
target/release/irl run "$WORK/gail-cartpole.toml" --server "http://127.0.0.1:$PORT" --out "$OUT" --json > "$WORK/progress.jsonl"
python3 - "$OUT/summary.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1]))
print(f"GAIL CartPole in containers: normalized {s['final_normalized_return']:.3f}, "
      f"return {s['final_return_mean']:.1f}, {s['iterations']} iterations, {s['env_steps']} env steps")
assert s["final_normalized_return"] >= 0.95, "below the example's threshold"
PY
curl -s "http://127.0.0.1:$METRICS/metrics" | grep -E '^irl_(workers_connected|env_steps_total|jobs\{state="succeeded"\})' || true
echo "podman end to end: ok in $(( $(date +%s) - START )) s"
