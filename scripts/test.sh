#!/usr/bin/env bash
# Install what the tests need and run the checks and the whole suite:
#   1. the layer contracts (import-linter, [tool.importlinter] in pyproject.toml),
#   2. mypy on core ([tool.mypy]),
#   3. ruff format --check,
#   4. pytest: core tests, then GUI tests on Xvfb.
#   bash scripts/test.sh [pytest args...]
# Every step runs even when an earlier one fails; the exit code is non-zero if any failed.
# NURBSFACE_SKIP_CHECKS=1 skips steps 1-3 (a quick pytest run while working).
# With NURBSFACE_REQUIRE_SHARED=1 (set by .ci/run) a test skipped because ../shared/data is
# missing fails the run.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh --test
PY=${PYTHON:-python3}
export PYTHONFAULTHANDLER=1
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}
status=0
step() {  # step NAME CMD...: run CMD, remember a failure
  echo "== $1" >&2
  shift
  "$@" || { echo "== FAILED: $*" >&2; status=1; }
}
# Files ruff format checks: the whole tree (formatted once with `ruff format .`).
FORMAT_CHECK=(.)
if [ "${NURBSFACE_SKIP_CHECKS:-0}" != 1 ]; then
  # import-linter and mypy on the installed layout (nurbsface.core = core/, ...): see the script
  step "layer contracts (import-linter)" "$PY" scripts/installed_layout.py lint-imports
  step "types (mypy on core)" "$PY" scripts/installed_layout.py mypy
  step "format (ruff format --check)" "$PY" -m ruff format --check "${FORMAT_CHECK[@]}"
fi
# The GUI tests need an X server: xvfb-run provides one with Mesa's software OpenGL.
step "tests (pytest)" xvfb-run -a -s "-screen 0 1920x1080x24" "$PY" -m pytest -p no:cacheprovider "$@"
exit $status
