#!/usr/bin/env bash
# Install the programs the tests open our files with (tests/test_clients.py; docs/avatar.md):
#   * the Khronos glTF validator, npm package gltf-validator, into .tools/ (ignored by git), run with node;
#   * three.js, npm package three (pinned, its tarball's sha512 checked against the one recorded here), into
#     .tools/, loaded by scripts/avatar_viewer.html from the test's local server (never a CDN);
#   * Blender, Debian's package, with python3-numpy for its glTF importer (needs apt-get and root or sudo);
#   * Chromium, Debian's package, run headless with software WebGL (SwiftShader) for the three.js page, and its
#     chromium-driver, through which selenium drives the `mgt app` page.
# Idempotent: when all are there it only checks and returns (well under a second), so scripts/test.sh calls it.
# MGT_NO_BLENDER=1 skips Blender (about 250 MB of packages), MGT_NO_CHROMIUM=1 skips Chromium (about 115 MB to
# download, 360 MB installed); a missing node or apt-get is reported, not fatal: the tests that need the program
# then skip and say why.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
TOOLS="$ROOT/.tools"
VALIDATOR="gltf-validator@2.0.0-dev.3.10"
THREE_VERSION="0.188.0"
# `npm view three@0.188.0 dist.integrity`; npm writes the checksum of the tarball it installed into the lock
THREE_SHA512="sha512-GaivmqgAanchd5Jcw3qV2BY6HwWjkJsYDIuG7MHFNAiVFqrJJjgUtZR+wfCNNIfoWb7pFGcI5nywzfeyvCamYg=="

three_ok() {  # the pinned three.js is in .tools/ and npm's lock holds the recorded checksum
  grep -q "\"version\": \"$THREE_VERSION\"" "$TOOLS/node_modules/three/package.json" 2>/dev/null \
    && grep -qF "\"integrity\": \"$THREE_SHA512\"" "$TOOLS/package-lock.json" 2>/dev/null
}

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

if three_ok; then
  :
elif command -v npm >/dev/null 2>&1; then
  echo "[mgt] installing three@$THREE_VERSION into .tools/" >&2
  mkdir -p "$TOOLS"
  npm install --prefix "$TOOLS" --no-audit --no-fund --loglevel=error --save-exact "three@$THREE_VERSION" >&2 \
    || echo "[mgt] warning: could not install three@$THREE_VERSION (the Chromium tests will skip)" >&2
  if [ -d "$TOOLS/node_modules/three" ] && ! three_ok; then
    echo "[mgt] warning: three in .tools/ is not $THREE_VERSION with sha512 $THREE_SHA512: removed" >&2
    rm -rf "$TOOLS/node_modules/three"
  fi
else
  echo "[mgt] warning: npm not found: install Node.js (Debian: apt-get install nodejs npm) for three.js" >&2
fi

APT=()  # the Debian packages still missing
if [ "${MGT_NO_BLENDER:-0}" != "1" ]; then
  if ! { command -v blender >/dev/null 2>&1 && /usr/bin/python3 -c "import numpy" >/dev/null 2>&1; }; then
    APT+=(blender python3-numpy)
  fi
fi
if [ "${MGT_NO_CHROMIUM:-0}" != "1" ]; then
  command -v chromium >/dev/null 2>&1 || APT+=(chromium)
  command -v chromedriver >/dev/null 2>&1 || APT+=(chromium-driver)  # selenium drives the web page (tests/test_app_browser.py)
fi
if [ ${#APT[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null 2>&1; then
    SUDO=""
    if [ "$(id -u)" != "0" ]; then
      if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
        echo "[mgt] warning: installing ${APT[*]} needs root (apt-get install ${APT[*]})" >&2; exit 0; fi
    fi
    echo "[mgt] installing ${APT[*]} from the Debian archive (once)" >&2
    { $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq \
        --no-install-recommends "${APT[@]}"; } >/dev/null \
      || echo "[mgt] warning: could not install ${APT[*]} (the tests that need them will skip)" >&2
  else
    echo "[mgt] warning: apt-get not found: install ${APT[*]} yourself for the Blender / Chromium tests" >&2
  fi
fi
exit 0
