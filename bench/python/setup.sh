#!/usr/bin/env bash
# Idempotent set-up of the Python-stack baseline (imitation 1.0.1 GAIL + SB3 PPO).
# Creates /work/main/.venv-bench (or $VENV) and installs the pinned packages from PyPI.
#
# torch: PyPI only serves the CUDA build of torch for Linux. To avoid a second
# 1.3 GB copy, the venv reuses the torch 2.15.0 that scripts/setup.sh put into
# .libtorch (via a .pth file) and installs only the CUDA .so files that torch's
# Python extension links against (about 3 GB unpacked, ~35 s download here).
# If .libtorch is absent, torch 2.15.0 is installed into the venv itself.
# Everything is installed with --no-deps from fully pinned lists, so pip never
# re-resolves (and never pulls triton / cuda-bindings).
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
VENV="${VENV:-$ROOT/.venv-bench}"
PY="${PYTHON:-python3}"
TORCH_VERSION=2.15.0
CUDA_RT_VERSION=13.2.86
LIBTORCH_DIR="$ROOT/.libtorch"
STAMP="$VENV/.bench-installed"
PIP=("$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps)

# Content hash of everything that decides the install: rerun when it changes.
want="$(cat "$HERE/requirements.txt" "$HERE/requirements-torch.txt" "$HERE/setup.sh" | sha256sum | cut -d' ' -f1)"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && "$VENV/bin/python" -c "import torch, imitation" 2>/dev/null; then
    echo "setup: $VENV is up to date" >&2
    exit 0
fi

if [ ! -x "$VENV/bin/python" ]; then
    echo "setup: creating $VENV with $("$PY" --version)" >&2
    "$PY" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "pip==25.3"

SITE="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["platlib"])')"
if [ -f "$LIBTORCH_DIR/.irl-installed-$TORCH_VERSION" ]; then
    echo "setup: reusing torch $TORCH_VERSION from $LIBTORCH_DIR" >&2
    echo "$LIBTORCH_DIR" > "$SITE/irl-libtorch.pth"
else
    echo "setup: $LIBTORCH_DIR missing; installing torch $TORCH_VERSION into the venv" >&2
    rm -f "$SITE/irl-libtorch.pth"
    "${PIP[@]}" "torch==$TORCH_VERSION" "nvidia-cuda-runtime==$CUDA_RT_VERSION" "nvidia-cuda-cupti==$CUDA_RT_VERSION"
fi

echo "setup: installing CUDA libraries torch needs to load" >&2
"${PIP[@]}" -r "$HERE/requirements-torch.txt"
echo "setup: installing imitation, stable-baselines3, gymnasium and their pinned deps" >&2
"${PIP[@]}" -r "$HERE/requirements.txt"

"$VENV/bin/python" - <<'PY'
import numpy, torch, gymnasium, stable_baselines3, imitation
from imitation.algorithms.adversarial.gail import GAIL  # noqa: F401
print(f"setup: ok: python torch {torch.__version__} (cuda available: {torch.cuda.is_available()}), "
      f"numpy {numpy.__version__}, gymnasium {gymnasium.__version__}, "
      f"stable-baselines3 {stable_baselines3.__version__}, imitation {imitation.__version__}")
PY
echo "$want" > "$STAMP"
