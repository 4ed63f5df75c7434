#!/usr/bin/env bash
# Creates .venv/ in the repo root and installs everything the project needs:
# Debian packages (as root, only what is missing), the CPU build of torch, then the project.
set -euo pipefail
cd "$(dirname "$0")/.."

DEB_PACKAGES="xvfb xauth xdotool imagemagick libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri"
missing=""
for p in $DEB_PACKAGES; do
  dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"
done
if [ -n "$missing" ]; then
  if [ "$(id -u)" = "0" ]; then
    echo "installing Debian packages:$missing"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing >/dev/null
  else
    echo "warning: missing Debian packages:$missing (run as root to install them)" >&2
  fi
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
# the pinned CPU wheel first, so no dependency can pull a CUDA build of torch
.venv/bin/python -c "import torch, sys; sys.exit(0 if torch.__version__.startswith('2.13.0') else 1)" 2>/dev/null \
  || .venv/bin/pip install -q torch==2.13.0
.venv/bin/pip install -q -e ".[test,video]"
# the browser and glTF-validator used by the export tests (Debian chromium, npm packages)
bash scripts/setup_web.sh || echo "warning: web test dependencies (chromium, npm packages) not installed; the browser tests will skip" >&2
# mediapipe wants numpy < 2: it lives in its own environment, used by `imavatar preprocess`
bash scripts/setup_preprocess.sh || echo "warning: mediapipe (.venv-preprocess) not installed; the preprocess detection tests will skip" >&2
touch .venv/.installed
