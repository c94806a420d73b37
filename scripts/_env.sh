# Sourced by the other scripts: create .venv if missing and (re)install the project when pyproject.toml changed.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  echo "[mgt] creating virtual environment in .venv" >&2
  "$PYTHON" -m venv .venv
fi
STAMP=".venv/.mgt-install-stamp"
# dev: the test tools; ray: the cluster engine of `--ray` (tests/test_ray.py runs it on a local 2-CPU cluster);
# app: `mgt app`, the local web page; browser: selenium, which drives that page in Chromium in the tests
EXTRAS="${MGT_EXTRAS:-dev,ray,app,browser}"
WANT="$( (cat pyproject.toml; echo "$EXTRAS") | sha256sum | cut -d' ' -f1)"
if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "$WANT" ]; then
  echo "[mgt] installing the project and its dependencies into .venv (first run takes a few minutes)" >&2
  .venv/bin/python -m pip install --quiet --upgrade pip
  # The package takes a torch range; the set-up pins the CPU build (a plain `torch` would pull a multi-GB CUDA
  # build). Installed first, so the range in pyproject.toml is already satisfied and pip adds nothing.
  if ! .venv/bin/python -c "import torch" 2>/dev/null; then
    .venv/bin/python -m pip install --quiet "torch==${MGT_TORCH_VERSION:-2.13.0}"
  fi
  .venv/bin/python -m pip install --quiet -e ".[$EXTRAS]"
  echo "$WANT" > "$STAMP"
fi
export PATH="$ROOT/.venv/bin:$PATH"
# The detector's model files (BlazePose, from the mediapipe 0.10.21 wheel; checksummed) are fetched once into the
# cache. Offline, this warns and goes on: everything but `mgt detect` and photo-only reconstruction works.
MODELS="${MGT_CACHE_DIR:-$HOME/.cache/mgt}/models/mediapipe-0.10.21"
if [ ! -f "$MODELS/pose_landmark_full.tflite" ] || [ ! -f "$MODELS/pose_detection.tflite" ]; then
  echo "[mgt] fetching the detector's model files (once)" >&2
  python -m mgt.cli fetch-models >/dev/null || echo "[mgt] warning: could not fetch the detector models (see above)" >&2
fi
