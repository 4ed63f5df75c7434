#!/usr/bin/env bash
# Installs what the glTF export's browser tests need: Debian chromium (as root, when missing)
# and the pinned npm packages three and gltf-validator into tests/export/web/node_modules.
set -euo pipefail
cd "$(dirname "$0")/.."

if [ ! -x /usr/bin/chromium ]; then
  if [ "$(id -u)" = "0" ]; then
    echo "installing Debian package: chromium"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "error: /usr/bin/chromium is missing (run as root to install it)" >&2
    exit 1
  fi
fi

if ! command -v npm >/dev/null 2>&1; then
  echo "error: npm is missing; install Node.js (Debian: nodejs npm) and rerun" >&2
  exit 1
fi
(cd tests/export/web && npm install --no-audit --no-fund --loglevel=error)
echo "web test dependencies ready: $(/usr/bin/chromium --version 2>/dev/null || echo 'no chromium'), node $(node --version)"
