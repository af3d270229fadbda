#!/usr/bin/env bash
# The main job: install, then two robots patrol the default home; a run folder appears.
# Extra arguments go to `nao-home run` (e.g. --duration 300 --out runs/mine).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/install.sh"
cd "$repo"
exec nao-home run --robots 2 --duration "${NAO_HOME_DURATION:-120}" "$@"
