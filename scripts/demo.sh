#!/usr/bin/env bash
# The main job on the embedded default (creates/updates .venv first). Extra arguments go to `mgt demo`.
source "$(dirname "${BASH_SOURCE[0]}")/_env.sh"
mgt demo "$@"
