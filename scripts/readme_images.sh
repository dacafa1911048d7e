#!/usr/bin/env bash
# Regenerate the README pictures that the headless commands make (the editor screenshots come
# from the GUI tests' helper: python -m pytest tests/app -k screenshot under xvfb-run).
set -euo pipefail
cd "$(dirname "$0")/.."
out=docs/images
mkdir -p "$out"
PY=${PYTHON:-python3}
"$PY" -m nurbsface render --force --out $out/head_front.png --size 640x640 --view front
"$PY" -m nurbsface render --force --out $out/head_three_quarter.png --size 640x640 --view three-quarter
"$PY" -m nurbsface render --force --out $out/head_side.png --size 640x640 --view side
tmp=$(mktemp -d)
"$PY" -m nurbsface render --force --all-expressions --out-dir "$tmp/expr" --size 480x480
cp "$tmp/expr/contact_sheet.png" $out/expressions.png
"$PY" -m nurbsface lipsync ../shared/data/video/single_face.mp4 --out "$tmp/ls.mp4" --quiet --force
"$PY" - "$tmp/ls.mp4" $out/lipsync_frames.png <<'PYEOF'
import sys, cv2, numpy as np
cap = cv2.VideoCapture(sys.argv[1]); frames = []
i = 0
while True:
    ok, f = cap.read()
    if not ok: break
    if i in (3, 24, 46, 64): frames.append(f)
    i += 1
cv2.imwrite(sys.argv[2], np.vstack([np.hstack(frames[:2]), np.hstack(frames[2:])]))
PYEOF
rm -rf "$tmp"
echo "README images written to $out"
