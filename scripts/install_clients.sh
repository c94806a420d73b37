#!/usr/bin/env bash
# Install the programs the tests open our files with (tests/test_clients.py; docs/avatar.md):
#   * the Khronos glTF validator, npm package gltf-validator, into .tools/ (ignored by git), run with node;
#   * Blender, Debian's package, with python3-numpy for its glTF importer (needs apt-get and root or sudo).
# Idempotent: when both are there it only checks and returns (well under a second), so scripts/test.sh calls it.
# MGT_NO_BLENDER=1 skips Blender (about 250 MB of packages); a missing node or apt-get is reported, not fatal:
# the tests that need the program then skip and say why.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
TOOLS="$ROOT/.tools"
VALIDATOR="gltf-validator@2.0.0-dev.3.10"

if [ -f "$TOOLS/node_modules/gltf-validator/package.json" ]; then
  :
elif command -v npm >/dev/null 2>&1; then
  echo "[mgt] installing $VALIDATOR into .tools/" >&2
  mkdir -p "$TOOLS"
  npm install --prefix "$TOOLS" --no-audit --no-fund --loglevel=error "$VALIDATOR" >&2 \
    || echo "[mgt] warning: could not install $VALIDATOR (the validator tests will skip)" >&2
else
  echo "[mgt] warning: npm not found: install Node.js (Debian: apt-get install nodejs npm) for the glTF validator" >&2
fi

if [ "${MGT_NO_BLENDER:-0}" != "1" ]; then
  if command -v blender >/dev/null 2>&1 && /usr/bin/python3 -c "import numpy" >/dev/null 2>&1; then
    :
  elif command -v apt-get >/dev/null 2>&1; then
    SUDO=""
    if [ "$(id -u)" != "0" ]; then
      if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
        echo "[mgt] warning: installing Blender needs root (apt-get install blender python3-numpy)" >&2; exit 0; fi
    fi
    echo "[mgt] installing Blender and python3-numpy from the Debian archive (once)" >&2
    { $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq \
        --no-install-recommends blender python3-numpy; } >/dev/null \
      || echo "[mgt] warning: could not install Blender (the Blender tests will skip)" >&2
  else
    echo "[mgt] warning: apt-get not found: install Blender yourself for the Blender tests" >&2
  fi
fi
exit 0
