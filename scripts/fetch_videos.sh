#!/usr/bin/env bash
# The real test videos, into build/videos (not committed: 4 MB): the sports2d demo
# (sports2d==0.8.34's wheel, Sports2D/Demo/demo.mp4; BSD-3-Clause, David Pagnon): 230 frames at
# 30 fps, 1768 x 994, a static side view; a man on a box jumps off it, a woman walks across.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${PYTHON:-python3}"
out="$here/build/videos"
mkdir -p "$out"
if [ ! -s "$out/sports2d_demo.mp4" ]; then
  tmp="$(mktemp -d)"
  trap 'rm -rf "$tmp"' EXIT
  "$PY" -m pip download -q --disable-pip-version-check --no-deps sports2d==0.8.34 -d "$tmp"
  "$PY" - "$tmp" "$out/sports2d_demo.mp4" <<'PYEOF'
import glob, sys, zipfile
wheel = glob.glob(sys.argv[1] + "/sports2d-0.8.34-*.whl")[0]
with zipfile.ZipFile(wheel) as z, open(sys.argv[2] + ".part", "wb") as f:
    f.write(z.read("Sports2D/Demo/demo.mp4"))
import os; os.replace(sys.argv[2] + ".part", sys.argv[2])
PYEOF
  echo "fetch_videos: $out/sports2d_demo.mp4"
fi
