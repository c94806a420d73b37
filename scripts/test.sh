#!/usr/bin/env bash
# Run the linter and the whole test suite (creates/updates .venv first). Extra arguments go to pytest.
source "$(dirname "${BASH_SOURCE[0]}")/_env.sh"
ruff check .
python -m pytest -q "$@"
