#!/usr/bin/env bash
# Idempotent set-up for building and running irl on a fresh Debian machine.
# Installs libtorch from the PyPI torch wheel (pytorch.org is unreachable here),
# and writes scripts/env.sh, which the run and test scripts source.
# Safe to run again: every step checks whether it is already done.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

TORCH_VERSION=2.15.0
CUDA_RT_VERSION=13.2.86   # libtorch_cpu.so links libcudart/libcupti even on CPU
LIBTORCH_DIR="$ROOT/.libtorch"
STAMP="$LIBTORCH_DIR/.irl-installed-$TORCH_VERSION"

# Rust comes first (rustup.rs); a shell that has not sourced ~/.cargo/env
# still finds it there, and env.sh puts it on the scripts' PATH.
CARGO="$(command -v cargo || true)"
if [ -z "$CARGO" ] && [ -x "$HOME/.cargo/bin/cargo" ]; then
    CARGO="$HOME/.cargo/bin/cargo"
fi
if [ -z "$CARGO" ]; then
    echo "setup: cargo not found (not on PATH, not in ~/.cargo/bin): install Rust first (https://rustup.rs), or put cargo on PATH" >&2
    exit 1
fi

# pip and venv are part of most Python installs; Debian splits them out.
if ! python3 -m pip --version >/dev/null 2>&1 || ! python3 -c "import venv, ensurepip" >/dev/null 2>&1; then
    echo "setup: installing python3-pip and python3-venv (Debian)" >&2
    apt-get update -qq && apt-get install -y -qq python3-pip python3-venv >/dev/null
fi

# cmake builds the Box2D 2.3 sources bundled in the wrapped2d crate (LunarLander).
if ! command -v cmake >/dev/null 2>&1 || ! command -v c++ >/dev/null 2>&1; then
    echo "setup: installing cmake and g++ (Debian) for Box2D" >&2
    apt-get update -qq && apt-get install -y -qq cmake g++ >/dev/null
fi

# tmux drives the teleop command through a pseudo-terminal in the tests.
if ! command -v tmux >/dev/null 2>&1; then
    echo "setup: installing tmux (Debian) for the teleop test" >&2
    apt-get update -qq && apt-get install -y -qq tmux >/dev/null
fi

if [ ! -f "$STAMP" ]; then
    echo "setup: installing libtorch $TORCH_VERSION from PyPI into .libtorch (about 1.3 GB, once)" >&2
    rm -rf "$LIBTORCH_DIR"
    python3 -m pip install --quiet --disable-pip-version-check --no-deps --target "$LIBTORCH_DIR" \
        "torch==$TORCH_VERSION" "nvidia-cuda-runtime==$CUDA_RT_VERSION" "nvidia-cuda-cupti==$CUDA_RT_VERSION"
    touch "$STAMP"
fi

# IRL_CUDA=1: the CUDA libraries libtorch's CUDA half loads (cuBLAS, cuDNN,
# NCCL, ...; about 3 GB), the versions torch $TORCH_VERSION's wheel asks for,
# from PyPI. They go where libtorch_cuda.so's RPATH looks, .libtorch/nvidia/,
# beside the runtime installed above (pip --target would not merge into an
# existing directory, so they are staged and copied in). Without them the
# learner trains on the CPU: `irl-server --print-device --device cuda` says
# why not.
CUDA_STAMP="$LIBTORCH_DIR/.irl-cuda-installed-$TORCH_VERSION"
if [ "${IRL_CUDA:-0}" = "1" ] && [ ! -f "$CUDA_STAMP" ]; then
    echo "setup: IRL_CUDA=1: installing libtorch's CUDA libraries from PyPI into .libtorch/nvidia (about 3 GB, once)" >&2
    STAGING="$LIBTORCH_DIR/.cuda-staging"
    rm -rf "$STAGING"
    python3 -m pip install --quiet --disable-pip-version-check --target "$STAGING" \
        "cuda-toolkit[cublas,cudart,cufft,cufile,cupti,cusolver,cusparse,nvjitlink,nvrtc,nvtx]==13.2.2" \
        "nvidia-cudnn-cu13==9.26.0.51" "nvidia-cusparselt-cu13==0.8.1" "nvidia-nccl-cu13==2.30.7" "nvidia-nvshmem-cu13==3.7.2"
    mkdir -p "$LIBTORCH_DIR/nvidia"
    cp -a "$STAGING/nvidia/." "$LIBTORCH_DIR/nvidia/"
    rm -rf "$STAGING"
    touch "$CUDA_STAMP"
fi

# A small venv for the tests that read our files back from Python the way
# users will (numpy + safetensors; TensorBoard's own event reader), write
# logs as they would (pyarrow's Parquet), check the deployment manifests
# against the Kubernetes and Compose schemas, offline, and run exported
# ONNX policies (onnx's checker, onnxruntime).
TEST_VENV="$ROOT/.venv-test"
if [ ! -x "$TEST_VENV/bin/python" ] || ! "$TEST_VENV/bin/python" -c "import numpy, safetensors, pyarrow, tensorboard, kubernetes_validate, check_jsonschema, onnx, onnxruntime" >/dev/null 2>&1; then
    echo "setup: creating .venv-test with numpy, safetensors, pyarrow, tensorboard, kubernetes-validate, check-jsonschema, onnx and onnxruntime" >&2
    python3 -m venv "$TEST_VENV"
    "$TEST_VENV/bin/python" -m pip install --quiet --disable-pip-version-check "numpy==2.*" "safetensors==0.*" "pyarrow>=20" "tensorboard==2.*" "kubernetes-validate==1.*" "check-jsonschema==0.*" "onnx==1.*" "onnxruntime==1.*"
fi

# The Python SDK (python/, with gymnasium, the AirSim adapter's msgpack and
# irl.datasets' minari and pyarrow), installed into the test venv the way
# users install it; again whenever its sources or the proto change.
SDK_HASH="$(cat python/pyproject.toml python/setup.py proto/irl/v1/irl.proto $(find python/irl -name '*.py' | sort) | sha256sum | cut -c1-16)"
SDK_STAMP="$TEST_VENV/.irl-sdk-$SDK_HASH"
if [ ! -f "$SDK_STAMP" ]; then
    echo "setup: installing the irl Python package (./python[gymnasium,airsim,datasets], distribution irl-service) into .venv-test" >&2
    # Installed before its rename as the distribution `irl`: that one goes first.
    "$TEST_VENV/bin/python" -m pip uninstall --quiet --yes irl >/dev/null 2>&1 || true
    "$TEST_VENV/bin/python" -m pip install --quiet --disable-pip-version-check --force-reinstall --no-deps ./python
    "$TEST_VENV/bin/python" -m pip install --quiet --disable-pip-version-check "./python[gymnasium,airsim,datasets]"
    rm -f "$TEST_VENV"/.irl-sdk-*
    touch "$SDK_STAMP"
fi

cat > "$ROOT/scripts/env.sh" <<ENV
# Generated by scripts/setup.sh: the environment tch's build and binaries need.
export LIBTORCH="$LIBTORCH_DIR/torch"
export LIBTORCH_BYPASS_VERSION_CHECK=1
export LD_LIBRARY_PATH="$LIBTORCH_DIR/torch/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
export PATH="$(dirname "$CARGO"):\$PATH"
ENV
