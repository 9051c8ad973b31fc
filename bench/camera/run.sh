#!/bin/bash
# uav-landing from its downward camera (docs/RESULTS.md, issue 29): BC-CNN
# and DAC-CNN from the scripted pilot's camera demos, seeds 1-3.
#   bench/camera/run.sh ALGO CAMERA DEMOS SEEDS...   e.g. bench/camera/run.sh dac 32 10 1 2 3
# ALGO is a template's name: bc, dac, dacaug (the shift), dacue4 (update_every = 4),
# daccrit (the actor on the critics' encoder); CAMERA 32 or 64 (bc only has a 64 template). Each run's
# summary line is appended to results-CAMERA.out in the working directory;
# the pilot's demos are flown into demosCAMERA-DEMOS.safetensors first ([pilot]).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
algo=$1 camera=$2 demos=$3; shift 3
for seed in "$@"; do
  name=$algo-$camera-$demos-$seed
  sed "s/DEMOS/$demos/g; s/SEED/$seed/g" "$here/$algo-$camera.toml.in" > "$name.toml"
  start=$(date +%s)
  irl run "$name.toml" --out "run-$name" > "$name.log" 2>&1
  summary=$(python3 -c "import json;s=json.load(open('run-$name/summary.json'));print(json.dumps({k:s.get(k) for k in ['final_episode_metrics','expert_episode_metrics','final_normalized_return','env_steps','train_seconds','wall_seconds']}))")
  echo "$algo camera=$camera demos=$demos seed=$seed seconds=$(( $(date +%s) - start )) $summary" >> "results-$camera.out"
done
