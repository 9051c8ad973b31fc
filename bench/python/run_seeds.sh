#!/usr/bin/env bash
# Runs the GAIL CartPole baseline for the given seeds (default 0 1 2), one after the
# other (never in parallel: the timing assumes the 2 cores are otherwise idle), then
# prints per-seed results and medians. Logs and JSON lines go to bench/python/results/.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
PY="${VENV:-$ROOT/.venv-bench}/bin/python"
MAX_STEPS="${MAX_STEPS:-400000}"
OUT="$HERE/results"
mkdir -p "$OUT"
seeds=("$@"); [ ${#seeds[@]} -gt 0 ] || seeds=(0 1 2)
for s in "${seeds[@]}"; do
    echo "run: seed $s" >&2
    # TQDM_DISABLE: no progress bar from imitation's round loop in the logs.
    TQDM_DISABLE=1 "$PY" "$HERE/gail_cartpole.py" --seed "$s" --max-steps "$MAX_STEPS" \
        2> "$OUT/seed$s.log" | tail -n 1 > "$OUT/seed$s.json"
    cat "$OUT/seed$s.json"
done
"$PY" - "$OUT" "${seeds[@]}" <<'PY'
import json, statistics, sys
out, seeds = sys.argv[1], sys.argv[2:]
rs = [json.load(open(f"{out}/seed{s}.json")) for s in seeds]
for r in rs:
    print(f"seed {r['seed']}: reached={r['reached']} env_steps={r['env_steps']} "
          f"train_seconds={r['train_seconds']} final_normalized={r['final_normalized']}")
print(f"median over {len(rs)} seeds (a seed that did not reach counts as >= its cap): "
      f"env_steps={statistics.median(r['env_steps'] for r in rs)} "
      f"train_seconds={statistics.median(r['train_seconds'] for r in rs):.3f} "
      f"reached={sum(r['reached'] for r in rs)}/{len(rs)}")
PY
