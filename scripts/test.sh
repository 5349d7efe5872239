#!/usr/bin/env bash
# Runs every test on a fresh machine: installs what is needed, builds the native library and its
# GoogleTest suite (gradient checks, weight files, a short training run among them), installs the
# Python package, then runs pytest (bindings, importers, data, `grammar train` and `sample`).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/install_deps.sh

jobs=$(nproc)
cmake -S . -B build/native -G Ninja -DCMAKE_BUILD_TYPE=Release -DGRAMMAR_BUILD_TESTS=ON -DGRAMMAR_NATIVE_ARCH=ON
cmake --build build/native -j "$jobs"
ctest --test-dir build/native --output-on-failure -j "$jobs"

python3 -m pip install -q --disable-pip-version-check --no-build-isolation .
python3 -m pytest -q tests/python
