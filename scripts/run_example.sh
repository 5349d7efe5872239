#!/usr/bin/env bash
# The main job on the shipped example: install, build, then turn the example BVH capture into a
# clean SMPL-22 motion (examples/output/walk_smpl22.npz) and a picture of it (front and side, floor),
# then sample 5 s of motion from the shipped GraMMaR model starting from that walk, and fit clean
# motion to the walk's joints with noise added; then the same in Blender, for the walk, the 2D
# example track and a video file.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/install_deps.sh
python3 -m pip install -q --disable-pip-version-check --no-build-isolation .
mkdir -p examples/output
grammar data convert examples/cmu_01_01_walk.bvh --out examples/output/walk_smpl22.npz
python3 -m grammar.figures --bvh examples/cmu_01_01_walk.bvh examples/output/walk_smpl22.png
grammar sample models/grammar.grmw --start examples/output/walk_smpl22.npz --seconds 5 --seed 1 \
  --out examples/output/walk_continued.npz
# A noisy 3D joint track (the walk's joints, at most 300 frames, with 4 cm of Gaussian noise, seed 0), fitted.
python3 - <<'PY'
import numpy as np
with np.load("examples/output/walk_smpl22.npz") as f:
    joints = f["joints"][:300]
noisy = joints + np.random.default_rng(0).normal(0.0, 0.04, joints.shape)
np.savez("examples/output/walk_noisy_joints3d.npz", joints=noisy, fps=30.0)
PY
grammar fit --joints3d examples/output/walk_noisy_joints3d.npz --out examples/output/walk_fit.npz
# The same track reconstructed inside Blender by the add-on, headless: a .blend and a preview render.
bash scripts/build_addon.sh
BLENDER_USER_SCRIPTS="$(mktemp -d)" blender -b --factory-startup --python-exit-code 1 \
  --python scripts/blender_example.py -- examples/output/walk_noisy_joints3d.npz examples/output
# The 2D example track (OpenPose BODY_25 from a camera of 1400 px focal length), knowing only the
# image's size (the lifter picks the focal length): fitted, then reconstructed in Blender with its
# camera, a preview through the camera and from the side (docs/video_example.png).
grammar fit --keypoints2d examples/cmu_01_01_openpose --format openpose --image-size 1920,1080 \
  --out examples/output/walk_2d_fit.npz
BLENDER_USER_SCRIPTS="$(mktemp -d)" blender -b --factory-startup --python-exit-code 1 \
  --python scripts/blender_example.py -- examples/cmu_01_01_openpose examples/output \
  format=openpose width=1920 height=1080
# A video file (the sports2d demo, fetched by the set-up into build/videos), from video to scene in
# headless Blender: the person detected, fitted, and the scene with the video behind the camera.
BLENDER_USER_SCRIPTS="$(mktemp -d)" blender -b --factory-startup --python-exit-code 1 \
  --python scripts/blender_example.py -- build/videos/sports2d_demo.mp4 examples/output format=video
echo "wrote examples/output/walk_smpl22.npz, walk_smpl22.png, walk_continued.npz, walk_noisy_joints3d.npz, walk_fit.npz,"
echo "      walk_noisy_joints3d.blend, walk_noisy_joints3d_preview.png, walk_2d_fit.npz, cmu_01_01_openpose.blend"
echo "      cmu_01_01_openpose_preview.png, sports2d_demo.blend and sports2d_demo_preview.png"
