#!/usr/bin/env bash
# Install nurbsface and what it needs on a Debian machine (run as root, or with sudo available).
#   bash scripts/install.sh          # the application
#   bash scripts/install.sh --test   # plus the test tools (pytest, pytest-qt, geomdl, ...) and Xvfb
set -euo pipefail
cd "$(dirname "$0")/.."
want_test=0
[ "${1:-}" = "--test" ] && want_test=1

# System libraries: OpenGL (Mesa, software rendering without a GPU) for VTK, the X/xcb libraries
# Qt's xcb platform plugin loads, and Xvfb for a virtual screen (tests, headless use of the editor).
pkgs="libgl1 libegl1 libglx-mesa0 libgl1-mesa-dri libosmesa6 libxrender1 libxkbcommon0 libxkbcommon-x11-0
      libxcb-cursor0 libxcb-icccm4 libxcb-keysyms1 libxcb-image0 libxcb-render-util0 libxcb-xinerama0
      libxcb-shape0 libxcb-randr0 libxcb-xfixes0 libxcb-xkb1 libdbus-1-3 libfontconfig1 libxt6 xvfb xauth"
missing=""
if command -v dpkg-query >/dev/null 2>&1; then
  for p in $pkgs; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
  done
fi
if [ -n "$missing" ]; then
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    echo "installing system packages:$missing"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    # shellcheck disable=SC2086
    apt-get install -y -qq --no-install-recommends $missing >/dev/null
  else
    echo "warning: missing system packages:$missing (install them with apt-get as root)" >&2
  fi
fi

PY=${PYTHON:-python3}
if [ $want_test = 1 ]; then
  "$PY" -m pip install -q --disable-pip-version-check -e '.[test]'
else
  "$PY" -m pip install -q --disable-pip-version-check -e .
fi
"$PY" -m nurbsface --version
