#!/usr/bin/env bash
# The main job on the shipped example: install, build, then turn the example BVH capture into a
# clean SMPL-22 motion (examples/output/walk_smpl22.npz) and a picture of it (front and side, floor),
# then sample 5 s of motion from the shipped GraMMaR model starting from that walk.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/install_deps.sh
python3 -m pip install -q --disable-pip-version-check --no-build-isolation .
mkdir -p examples/output
grammar data convert examples/cmu_01_01_walk.bvh --out examples/output/walk_smpl22.npz
python3 -m grammar.figures --bvh examples/cmu_01_01_walk.bvh examples/output/walk_smpl22.png
grammar sample models/grammar.grmw --start examples/output/walk_smpl22.npz --seconds 5 --seed 1 \
  --out examples/output/walk_continued.npz
echo "wrote examples/output/walk_smpl22.npz, walk_smpl22.png and walk_continued.npz"
