#!/usr/bin/env bash
# Installs everything the project needs on a fresh Debian 12 machine, idempotently:
# native libraries and Blender 3.4 (with numpy and pytest for its Python) from Debian, Python tools
# from PyPI (pinned in requirements.txt), build/bpy-venv with PyPI's bpy (requirements-bpy.txt), and the
# video detector's environment (scripts/install_detector.sh).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

debs=(build-essential cmake ninja-build pkg-config libeigen3-dev libceres-dev libgtest-dev libgmock-dev
      libopenblas0-pthread blender python3-numpy python3-pytest xvfb xauth assimp-testmodels xz-utils clang libclang-rt-14-dev)
missing=()
for p in "${debs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "install_deps: apt-get install ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PY="${PYTHON:-python3}"
"$PY" -m pip install -q --disable-pip-version-check -r "$here/requirements.txt"

# Blender as a Python module, for the add-on's tests against current Blender (its own numpy < 2).
venv="$here/build/bpy-venv"
if ! "$venv/bin/python" -c "import bpy" 2>/dev/null; then
  echo "install_deps: $venv with $(grep -m1 '^bpy' "$here/requirements-bpy.txt")"
  "$PY" -m venv "$venv"
  "$venv/bin/python" -m pip install -q --disable-pip-version-check -r "$here/requirements-bpy.txt"
fi

# The video detector (grammar detect, fit --video): MediaPipe in an environment of its own (numpy < 2),
# and the test videos.
bash "$here/scripts/install_detector.sh"
