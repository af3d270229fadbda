#!/usr/bin/env bash
# The test suite: install, lint, then unit, integration and end-to-end tests (all of them;
# pass `-m "not slow"` to skip the long runs locally).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/install.sh"
cd "$repo"
# The headless Rerun screenshot test needs a Vulkan driver (Mesa's software one); best effort,
# the test skips with its reason where it cannot be had.
if ! dpkg -s mesa-vulkan-drivers >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
  (apt-get update -qq && apt-get install -y -qq mesa-vulkan-drivers) >/dev/null 2>&1 || true
fi
ruff check shared services deploy tests benchmarks
ruff format --check shared services deploy tests benchmarks
# Static types (basic mode, [tool.mypy] in pyproject.toml); evaluation/ once it exists.
python -m mypy shared services deploy $([ -d evaluation ] && echo evaluation)
exec python -m pytest -q "$@"
