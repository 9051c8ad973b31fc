#!/usr/bin/env bash
# IRL from logged product data, end to end (docs/RESULTS.md, "air-purifier
# from logs"): today's rule-based controller writes the field logs; a
# dynamics model is fitted on them alone; GCL and GAIL learn a controller
# in that learned environment, without one step of the simulator; the
# learned controllers, behavioural cloning and today's controller are then
# scored on the real air-purifier, on the same 200 seeded episodes.
#   examples/air-purifier-from-logs/run.sh        (about 6 minutes on 2 cores)
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"
./scripts/setup.sh >&2
source scripts/env.sh
cargo build --release --bins >&2
IRL="$ROOT/target/release/irl"
EX=examples/air-purifier-from-logs
OUT=runs/air-purifier-from-logs
mkdir -p "$OUT"

# 1. The field logs: 500 cooking sessions under today's "auto sense".
"$IRL" logs record --env air-purifier --controller rule --episodes 500 --seed 0 --out "$OUT/logs.parquet" > "$OUT/logs.json"
# 2. The dynamics model, from the logs alone, and its held-out rollouts drawn.
"$IRL" run "$EX/dynamics.toml" --out "$OUT/dynamics" > /dev/null
"$IRL" plot dynamics "$OUT/dynamics" --out "$OUT/dynamics.png" > /dev/null
# 3. The expert: PPO on the true reward (examples/ppo-air-purifier.toml, the
#    same as the job files' [expert] tables), and its 50 demonstrations.
[ -f "$OUT/expert/policy.safetensors" ] || "$IRL" run examples/ppo-air-purifier.toml --out "$OUT/expert" > /dev/null
"$IRL" demos record --policy "$OUT/expert/policy.safetensors" --env air-purifier --episodes 50 --seed 12345 --deterministic --out "$OUT/demos.safetensors" >&2
# 4. GCL, GAIL and BC on those demonstrations, in the learned environment.
for algo in gcl gail bc; do
    "$IRL" run "$EX/$algo.toml" --out "$OUT/$algo" > /dev/null
done
# 5. Every controller on the real air-purifier, seeds 1000-1199.
printf "| controller | true return | normalized | exposure (ppm·min) | energy (Wh) |\n|---|---|---|---|---|\n"
score() { "$IRL" eval --env air-purifier --controller "$1" --episodes 200 --seed 1000 2>/dev/null; }
random=$(score random | python3 -c "import json,sys; print(json.load(sys.stdin)['mean_return'])")
expert=$(score "$OUT/expert/policy.safetensors" | python3 -c "import json,sys; print(json.load(sys.stdin)['mean_return'])")
for pair in "today's rule controller=rule" "PPO expert (true reward)=$OUT/expert/policy.safetensors" \
            "GCL in the learned env=$OUT/gcl/policy.safetensors" "GAIL in the learned env=$OUT/gail/policy.safetensors" \
            "BC=$OUT/bc/policy.safetensors" "random=random"; do
    score "${pair#*=}" | python3 -c "
import json, sys
r = json.load(sys.stdin); m = r['episode_metrics']
n = (r['mean_return'] - $random) / ($expert - $random)
print(f\"| ${pair%%=*} | {r['mean_return']:.2f} | {n:.3f} | {m['exposure_ppm_min']:.2f} | {m['energy_wh']:.2f} |\")"
done
