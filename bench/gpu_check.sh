#!/usr/bin/env bash
# The learner on a GPU against the same learner on the CPU, on one machine
# (issue 29): SAC's update rate (256x256 MLPs, and the Nature CNN on 64x64x3
# frames), and a short pixel DAC job (uav-landing from its 64x64 camera, the
# learner on the device, the workers on the CPU as always). Prints each rate
# on cuda and on cpu, and their ratio.
#
#   bench/gpu_check.sh              # on a machine with an NVIDIA GPU and its driver
#   IRL_GPU=cuda:1 bench/gpu_check.sh
#
# It installs libtorch's CUDA libraries first (IRL_CUDA=1 ./scripts/setup.sh,
# about 3 GB, once) and builds the release binaries. Without a GPU it says
# why (the loader's or libtorch's words), measures the CPU side only and
# exits 2. About 10 minutes with a GPU; the CPU's DAC job is most of it.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
GPU="${IRL_GPU:-cuda}"

IRL_CUDA=1 ./scripts/setup.sh
source scripts/env.sh
cargo build --release --quiet -p irl-server -p irl-worker -p irl-client --bins
export PATH="$ROOT/target/release:$PATH"

if gpu=$(irl-server --print-device --device "$GPU" 2>&1); then
    devices="$gpu cpu"
else
    echo "gpu_check: ${gpu#error: }" >&2
    echo "gpu_check: no GPU here: measuring the CPU side only" >&2
    devices="cpu"
fi

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# uav-landing from its camera, DAC with the default encoder and DrQ's shift:
# 1,000 env steps of the random policy, then 2,000 steps at one update per
# 2 steps (1,000 updates of batch 128), on 10 of the pilot's camera demos.
dac_job() {
    cat <<EOF
name = "gpu-check-dac-$1"
algo = "dac"
seed = 1
[env]
id = "uav-landing"
clock_speed = 0.0
camera = { width = 64, height = 64 }
[demos]
path = "demos-camera64-10.safetensors"
[pilot]
episodes = 10
seed = 0
[rollout]
num_envs = 2
envs_per_task = 1
steps_per_env = 50
[train]
max_iterations = 30
max_env_steps = 3000
[eval]
episodes = 2
every = 0
final_episodes = 2
random_episodes = 2
[policy]
hidden = [256, 256]
activation = "relu"
[learner]
device = "$1"
[sac]
learning_starts = 1000
critic_hidden = [256, 256]
batch_size = 128
updates_per_step = 0.5
[replay]
capacity = 10000
EOF
}

declare -A rate
for device in $devices; do
    echo "== $device"
    for test in sac_update_rate sac_cnn_update_rate; do
        IRL_BENCH_DEVICE=$device cargo test --release --quiet -p irl-server --lib "$test" -- --ignored --nocapture 2>&1 |
            grep -E "^irl SAC update|^  critic step" | tee -a "$work/updates-$device"
    done
    dac_job "$device" > "$work/dac-$device.toml"
    irl run "$work/dac-$device.toml" --out "$work/run-$device" --json > "$work/dac-$device.log" 2>&1 ||
        { tail -20 "$work/dac-$device.log" >&2; exit 1; }
    rate[$device]=$(python3 - "$work/run-$device/summary.json" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
updates = (s["env_steps"] - 1000) * 0.5
print(f'{updates / s["train_seconds"]:.2f}')
print(f'DAC-CNN 64x64 camera, learner on {s["device"]}: {s["env_steps"]} env steps, {updates:.0f} updates in {s["train_seconds"]:.0f} s of training '
      f'= {updates / s["train_seconds"]:.2f} updates/s (collection and the random phase included)', file=sys.stderr)
EOF
    )
done

if [ "$devices" = "cpu" ]; then
    echo "gpu_check: the cuda side was not measured (no GPU)" >&2
    exit 2
fi
echo "== ratios, $gpu over cpu"
python3 - "$work/updates-$gpu" "$work/updates-cpu" "${rate[$gpu]}" "${rate[cpu]}" <<'EOF'
import re, sys
def rates(path):
    out = {}
    for line in open(path):
        m = re.match(r"irl SAC update on \S+, (.*?), 1 thread: .*?= ([\d.]+) updates/s", line)
        if m:
            out[m.group(1)] = float(m.group(2))
    return out
gpu, cpu = rates(sys.argv[1]), rates(sys.argv[2])
for what in gpu:
    print(f"SAC update, {what}: {gpu[what]:.1f} against {cpu[what]:.1f} updates/s = {gpu[what] / cpu[what]:.2f}x")
print(f"DAC-CNN job: {float(sys.argv[3]):.2f} against {float(sys.argv[4]):.2f} updates/s = {float(sys.argv[3]) / float(sys.argv[4]):.2f}x")
EOF
