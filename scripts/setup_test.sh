#!/usr/bin/env bash
# `make test`'s extras on top of `make setup`: pytest, Xvfb and xdotool for the real-window viewer test,
# ImageMagick, Chromium and the npm packages of the glTF browser tests. Stops with one line on a failure.
set -uo pipefail
cd "$(dirname "$0")/.."

fail() { echo "test setup failed: $*" >&2; exit 1; }
# shellcheck source=scripts/debian.sh
source scripts/debian.sh
need_debian "xvfb xauth xdotool imagemagick" || fail "Debian packages for the window tests (xvfb xauth xdotool imagemagick) are missing"
.venv/bin/pip install -q -e ".[test,video]" || fail "pip could not install the test extras into .venv"
bash scripts/setup_web.sh || fail "the browser-test dependencies (Chromium, npm packages) could not be installed (scripts/setup_web.sh)"
# the export page's tests need three.js where `imavatar export --html` finds it (only a warning in `make setup`)
bash scripts/setup_three.sh || fail "three.js for the export page could not be installed (scripts/setup_three.sh)"
touch .venv/.test-installed
