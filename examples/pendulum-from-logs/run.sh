#!/usr/bin/env bash
# The logged-data workflow's cross-check on a classic environment
# (docs/RESULTS.md): a PPO expert's noisy episodes are the logs (50 of them,
# sampling, 30% of the actions random), a dynamics model is fitted on them
# alone, and GAIL learns from 25 deterministic demonstrations through that
# model; the policy is then scored on the real Pendulum-v1, on 200 seeded
# episodes, normalized between the random policy and the expert.
#   examples/pendulum-from-logs/run.sh        (about 4 minutes on 2 cores)
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"
./scripts/setup.sh >&2
source scripts/env.sh
cargo build --release --bins >&2
IRL="$ROOT/target/release/irl"
EX=examples/pendulum-from-logs
OUT=runs/pendulum-from-logs
mkdir -p "$OUT"

[ -f "$OUT/expert/policy.safetensors" ] || "$IRL" run "$EX/expert.toml" --out "$OUT/expert" > /dev/null
"$IRL" logs record --env Pendulum-v1 --controller "$OUT/expert/policy.safetensors" --epsilon 0.3 --episodes 50 --seed 0 --out "$OUT/logs.parquet" > "$OUT/logs.json"
"$IRL" demos record --policy "$OUT/expert/policy.safetensors" --env Pendulum-v1 --episodes 25 --seed 5000 --deterministic --out "$OUT/demos.safetensors" >&2
"$IRL" run "$EX/dynamics.toml" --out "$OUT/dynamics" > /dev/null
"$IRL" plot dynamics "$OUT/dynamics" --out "$OUT/dynamics.png" > /dev/null
"$IRL" run "$EX/gail.toml" --out "$OUT/gail" > /dev/null

score() { "$IRL" eval --env Pendulum-v1 --controller "$1" --episodes 200 --seed 1000 2>/dev/null | python3 -c "import json,sys; print(json.load(sys.stdin)['mean_return'])"; }
random=$(score random)
expert=$(score "$OUT/expert/policy.safetensors")
gail=$(score "$OUT/gail/policy.safetensors")
python3 -c "print(f'GAIL through the learned model: true return {$gail:.1f}, normalized {($gail - $random) / ($expert - $random):.3f} (expert {$expert:.1f}, random {$random:.1f})')"
