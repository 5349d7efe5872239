#!/usr/bin/env bash
# The main job on the shipped example: install, build, then turn the example BVH capture into a
# clean SMPL-22 motion (examples/output/walk_smpl22.npz) and a picture of it (front and side, floor).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/install_deps.sh
python3 -m pip install -q --disable-pip-version-check --no-build-isolation .
mkdir -p examples/output
grammar data convert examples/cmu_01_01_walk.bvh --out examples/output/walk_smpl22.npz
python3 -m grammar.figures --bvh examples/cmu_01_01_walk.bvh examples/output/walk_smpl22.png
echo "wrote examples/output/walk_smpl22.npz and examples/output/walk_smpl22.png"
