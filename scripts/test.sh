#!/usr/bin/env bash
# Runs every test on a fresh machine: installs what is needed, builds the native library and its
# GoogleTest suite (gradient checks, weight files, a short training run among them), installs the
# Python package, then runs pytest (bindings, importers, data, `grammar train`, `sample`, `fit`),
# builds the Blender add-on's packages and runs its tests headless twice: in PyPI's bpy (Blender
# 5.x, the 4.2+ extension) and inside Debian's Blender 3.4 binary (the legacy add-on).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
mark() { echo "test.sh: $1 by ${SECONDS} s"; }  # where CI's 30 minutes go
bash scripts/install_deps.sh
mark "dependencies"

jobs=$(nproc)
# The portable configuration, the one that ships (no -march=native: -DGRAMMAR_NATIVE_ARCH=ON is for
# local benchmarks only). The tests include the finite-difference checks against the library's
# double flavour (grammar_core_double).
cmake -S . -B build/native -G Ninja -DCMAKE_BUILD_TYPE=Release -DGRAMMAR_BUILD_TESTS=ON -DGRAMMAR_NATIVE_ARCH=OFF
cmake --build build/native -j "$jobs"
ctest --test-dir build/native --output-on-failure -j "$jobs"
mark "native build and ctest"

python3 -m pip install -q --disable-pip-version-check --no-build-isolation .
bash scripts/build_addon.sh
mark "package and add-on"
# Every core runs pytest, a test file per worker (module fixtures are fitted once) and one OpenMP
# thread per fit, so two workers do not oversubscribe two cores: 5 min here against 9.7 one by one.
# The native suite above runs its fits on all cores.
OMP_NUM_THREADS=1 python3 -m pytest -q -n "$jobs" --dist loadfile tests/python
mark "pytest"
bash scripts/fuzz.sh 4  # a smoke pass of each fuzz target (8 x 4 s; scripts/fuzz.sh)
# The two Blender runs side by side, a core and a thread each (they are independent: own user
# folders, own pytest temp folders), their logs printed after; either failing fails the run.
mkdir -p build/test-logs
OMP_NUM_THREADS=1 build/bpy-venv/bin/python -m pytest -q -p no:cacheprovider --basetemp=build/test-logs/tmp-bpy \
  tests/blender > build/test-logs/blender-bpy.log 2>&1 &
bpy=$!
OMP_NUM_THREADS=1 BLENDER_USER_SCRIPTS="$(mktemp -d)" blender -b --factory-startup --python-exit-code 1 \
  --python tests/blender/run_pytest.py -- -q --basetemp=build/test-logs/tmp-blender34 tests/blender \
  > build/test-logs/blender-3.4.log 2>&1 &
b34=$!
status=0
wait $bpy || status=1
wait $b34 || status=1
for log in build/test-logs/blender-bpy.log build/test-logs/blender-3.4.log; do
  echo "== $log"
  grep -v -e '^Fra:' -e '^Read blend' -e '^ Time:' "$log" | tail -n 200
done
mark "Blender suites"
exit $status
