#!/usr/bin/env bash
# Installs the video detector's environment (requirements-detect.txt) where grammar.detect looks
# for it: $XDG_DATA_HOME/grammar/detect-venv (default ~/.local/share/grammar/detect-venv). Another
# folder given as $1 is found only through GRAMMAR_DETECT_PYTHON=$1/bin/python. Idempotent;
# afterwards detection runs offline. Also fetches the test videos
# into build/videos (the sports2d demo, BSD-3, from its wheel).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${PYTHON:-python3}"
venv="${1:-${XDG_DATA_HOME:-$HOME/.local/share}/grammar/detect-venv}"
probe="import mediapipe.python.solutions.pose, cv2, numpy; assert numpy.__version__.startswith('1.')"
if ! "$venv/bin/python" -c "$probe" 2>/dev/null; then
  echo "install_detector: $venv (mediapipe 0.10.21)"
  "$PY" -m venv "$venv"
  "$venv/bin/python" -m pip install -q --disable-pip-version-check --no-deps -r "$here/requirements-detect.txt"
  "$venv/bin/python" -c "$probe"
fi
bash "$here/scripts/fetch_videos.sh"
