#!/usr/bin/env bash
# Install what the tests need and run the whole suite (core tests, then GUI tests on Xvfb).
#   bash scripts/test.sh [pytest args...]
# With NURBSFACE_REQUIRE_SHARED=1 (set by .ci/run) a test skipped because ../shared/data is
# missing fails the run.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh --test
PY=${PYTHON:-python3}
export PYTHONFAULTHANDLER=1
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}
# The GUI tests need an X server: xvfb-run provides one with Mesa's software OpenGL.
exec xvfb-run -a -s "-screen 0 1920x1080x24" "$PY" -m pytest -p no:cacheprovider "$@"
