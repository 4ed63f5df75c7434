#!/usr/bin/env bash
# Creates .venv-preprocess/ in the repo root: the face detector used by `imavatar preprocess`.
# mediapipe 0.10.21 bundles its face mesh and selfie segmentation models (runs offline) but
# needs numpy < 2, so it lives in its own environment; the main .venv keeps numpy 2.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
[ -x .venv-preprocess/bin/python ] || "$PY" -m venv .venv-preprocess
.venv-preprocess/bin/pip install -q mediapipe==0.10.21 pillow 'numpy<2'
.venv-preprocess/bin/python -c "import mediapipe, numpy; print('mediapipe', mediapipe.__version__, 'numpy', numpy.__version__)"
