#!/usr/bin/env bash
# The test suite: install, lint, then unit, integration and end-to-end tests (all of them;
# pass `-m "not slow"` to skip the long runs locally).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/install.sh"
cd "$repo"
ruff check shared services deploy evaluation tests benchmarks
ruff format --check shared services deploy evaluation tests benchmarks
# Static types (basic mode, [tool.mypy] in pyproject.toml).
python -m mypy shared services deploy evaluation
exec python -m pytest -q "$@"
