#!/usr/bin/env bash
# Installs the npm package three (pinned) where `imavatar export --html` looks for it:
# <python environment>/share/imavatar/web/node_modules/three, beside the environment's other shared files.
# The page inlines it, so the exported .html needs no network when it is opened.
# Usage: scripts/setup_three.sh [PYTHON]   (default .venv/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."

THREE_VERSION=0.170.0  # imavatar/export/web.py THREE_VERSION
PY=${1:-.venv/bin/python}
[ -x "$PY" ] || { echo "error: $PY is missing; run scripts/setup.sh first (or pass the python of your environment)" >&2; exit 1; }
command -v npm >/dev/null 2>&1 || { echo "error: npm is missing; install Node.js (Debian: nodejs npm) and rerun" >&2; exit 1; }
DIR=$("$PY" -c "from imavatar.export.web import default_three_dir; print(default_three_dir().parents[1])")
mkdir -p "$DIR"
[ -f "$DIR/package.json" ] || printf '{\n  "name": "imavatar-web",\n  "private": true,\n  "description": "three.js for imavatar export --html"\n}\n' > "$DIR/package.json"
npm install --prefix "$DIR" --no-audit --no-fund --loglevel=error --save-exact "three@$THREE_VERSION"
"$PY" -c "from imavatar.export.web import find_three, three_version; print('three.js', three_version(find_three()), 'in', find_three())"
