#!/usr/bin/env bash
# Runs the GAIL CartPole baseline for the given seeds (default 0 1 2), one after the
# other (never in parallel: the timing assumes the 2 cores are otherwise idle), then
# prints per-seed results and medians. Logs and JSON lines go to bench/python/results/.
#
# The machine may be shared: each run reports other_cpu_seconds, the CPU time that
# other processes took during its timed part. A run where that exceeds
# MAX_OTHER_FRACTION (default 0.05) of its train_seconds is repeated, up to TRIES
# (default 3) runs per seed; the least disturbed run is kept. env_steps and returns
# are deterministic for a seed, so a repeat changes only the timing.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
PY="${VENV:-$ROOT/.venv-bench}/bin/python"
MAX_STEPS="${MAX_STEPS:-400000}"
TRIES="${TRIES:-3}"
MAX_OTHER_FRACTION="${MAX_OTHER_FRACTION:-0.05}"
OUT="$HERE/results"
mkdir -p "$OUT"
seeds=("$@"); [ ${#seeds[@]} -gt 0 ] || seeds=(0 1 2)

# prints the run's disturbance: other_cpu_seconds / train_seconds
disturbance() { "$PY" -c 'import json,sys; r=json.load(open(sys.argv[1])); print(r["other_cpu_seconds"]/max(r["train_seconds"],1e-9))' "$1"; }

for s in "${seeds[@]}"; do
    best=""
    for t in $(seq 1 "$TRIES"); do
        echo "run: seed $s, try $t" >&2
        # TQDM_DISABLE: no progress bar from imitation's round loop in the logs.
        TQDM_DISABLE=1 "$PY" "$HERE/gail_cartpole.py" --seed "$s" --max-steps "$MAX_STEPS" \
            2> "$OUT/seed$s.try$t.log" | tail -n 1 > "$OUT/seed$s.try$t.json"
        d="$(disturbance "$OUT/seed$s.try$t.json")"
        echo "run: seed $s, try $t: $(cat "$OUT/seed$s.try$t.json") (disturbance $d)" >&2
        if [ -z "$best" ] || "$PY" -c 'import sys; sys.exit(not float(sys.argv[1]) < float(sys.argv[2]))' "$d" "$bestd"; then
            best="$t"; bestd="$d"
        fi
        "$PY" -c 'import sys; sys.exit(not float(sys.argv[1]) <= float(sys.argv[2]))' "$d" "$MAX_OTHER_FRACTION" && break
    done
    cp "$OUT/seed$s.try$best.json" "$OUT/seed$s.json"
    cp "$OUT/seed$s.try$best.log" "$OUT/seed$s.log"
    echo "run: seed $s: kept try $best (disturbance $bestd)" >&2
done
"$PY" - "$OUT" "${seeds[@]}" <<'PY'
import json, statistics, sys
out, seeds = sys.argv[1], sys.argv[2:]
rs = [json.load(open(f"{out}/seed{s}.json")) for s in seeds]
for r in rs:
    print(f"seed {r['seed']}: reached={r['reached']} env_steps={r['env_steps']} "
          f"train_seconds={r['train_seconds']} final_normalized={r['final_normalized']} "
          f"other_cpu_seconds={r['other_cpu_seconds']}")
print(f"median over {len(rs)} seeds (a seed that did not reach counts as >= its cap): "
      f"env_steps={statistics.median(r['env_steps'] for r in rs)} "
      f"train_seconds={statistics.median(r['train_seconds'] for r in rs):.3f} "
      f"reached={sum(r['reached'] for r in rs)}/{len(rs)}")
PY
