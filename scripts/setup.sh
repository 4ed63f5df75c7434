#!/usr/bin/env bash
# `make setup`: .venv/ (the CPU build of torch, then the project) and .venv-preprocess/ (the face detector of
# `imavatar preprocess`), with the Debian libraries of headless OpenGL. Any failure stops here with one line,
# and .venv/.installed is written only when everything is in place, so the next `make` tries again.
set -uo pipefail
cd "$(dirname "$0")/.."

fail() { echo "setup failed: $*" >&2; exit 1; }
# shellcheck source=scripts/debian.sh
source scripts/debian.sh
need_debian "libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri" || fail "Debian packages for headless OpenGL (EGL, Mesa) are missing; run as root or install them"

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv || fail "'$PY -m venv .venv' did not work (install python3-venv)"
# The pinned wheel first, so no dependency can pull a CUDA build of torch. It is a CPU build; for a GPU,
# replace it yourself in .venv with the CUDA build of torch 2.13.0 (`--device cuda` then uses it).
.venv/bin/python -c "import torch, sys; sys.exit(0 if torch.__version__.startswith('2.13.0') else 1)" 2>/dev/null \
  || .venv/bin/pip install -q torch==2.13.0 || fail "pip could not install torch==2.13.0 into .venv"
.venv/bin/pip install -q -e ".[video]" || fail "pip could not install the project into .venv (pip install -e '.[video]')"
.venv/bin/python -c "import torch; print('torch', torch.__version__, '(CUDA build)' if torch.version.cuda else '(CPU build)')"
# mediapipe wants numpy < 2: it lives in its own environment, used by `imavatar preprocess`
bash scripts/setup_preprocess.sh || fail "mediapipe could not be installed into .venv-preprocess (scripts/setup_preprocess.sh)"
# three.js for `imavatar export --html` (optional: only the web page needs it, at export time)
bash scripts/setup_three.sh || echo "setup: warning: three.js not installed (scripts/setup_three.sh); export --html needs it" >&2
touch .venv/.installed
