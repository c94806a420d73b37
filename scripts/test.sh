#!/usr/bin/env bash
# Run the linter, the import-layer contracts and the whole test suite (creates/updates .venv first).
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -m "not slow"` for the quick inner loop.
source "$(dirname "${BASH_SOURCE[0]}")/_env.sh"
bash scripts/install_clients.sh  # glTF validator, three.js, Blender, Chromium for tests/test_clients.py (fast when installed)
ruff check .
lint-imports --no-cache
python -m pytest -q "$@"
