"""Writes examples/cmu_01_01_openpose/: the example capture (CMU 01_01, retargeted to SMPL-22 by
`grammar data convert`) as an OpenPose BODY_25 detector would report it from a static camera,
one `*_keypoints.json` per frame. Synthetic, reproducible from the seed:

  camera    1920 x 1080, focal length 1400 px, 1.6 m above the floor, pitched 8 degrees down,
            rolled 3 degrees, 5 m from the person's mean position, seeing them from the side-front
  keypoints the SMPL joints that have a BODY_25 counterpart (grammar/io/keypoints.py), the face points and
            toes placed from the head and ankles; Gaussian noise of 4 px, 3% of keypoints 30 to 120 px
            off, confidences 0.6 to 1 (0 where dropped)

    python3 scripts/make_example_2d.py examples/output/walk_smpl22.npz examples/cmu_01_01_openpose
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "python"))
from grammar.eval.video import look_rotation, project  # noqa: E402
from grammar.io.keypoints import LAYOUTS  # noqa: E402

NAMES = ("pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
         "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
         "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist")


def body25(joints: np.ndarray) -> np.ndarray:
    """T x 25 x 3 BODY_25 points from SMPL-22 joints (T x 22 x 3): the detector's joints where SMPL
    has them, face points around the head, toes and heels around the ankles and toe joints."""
    J = {n: joints[:, i] for i, n in enumerate(NAMES)}
    up = J["head"] - J["neck"]
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    side = J["left_shoulder"] - J["right_shoulder"]
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    front = np.cross(side, up)
    head = J["head"]
    out = {
        "nose": head + 0.10 * front, "neck": J["neck"], "mid_hip": J["pelvis"],
        "left_eye": head + 0.07 * front + 0.03 * side + 0.03 * up,
        "right_eye": head + 0.07 * front - 0.03 * side + 0.03 * up,
        "left_ear": head + 0.07 * side, "right_ear": head - 0.07 * side,
    }
    for s in ("left", "right"):
        for part in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"):
            out[f"{s}_{part}"] = J[f"{s}_{part}"]
        toe, ankle = J[f"{s}_foot"], J[f"{s}_ankle"]
        out[f"{s}_big_toe"] = toe + 0.04 * (toe - ankle) / np.linalg.norm(toe - ankle, axis=1, keepdims=True)
        out[f"{s}_small_toe"] = out[f"{s}_big_toe"] + (0.04 if s == "left" else -0.04) * side
        out[f"{s}_heel"] = ankle - 0.06 * front - np.array([0, 0, 0.05])
    return np.stack([out[n] for n in LAYOUTS["openpose"]], axis=1)


def main(source: str, folder: str, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    with np.load(source) as f:
        joints = f["joints"].astype(np.float64)
    points3d = body25(joints)
    centre = joints[:, 0, :2].mean(axis=0)
    azimuth = np.radians(-60.0)
    C = np.array([*(centre + 5.0 * np.array([np.cos(azimuth), np.sin(azimuth)])), 1.6])
    R = look_rotation(centre - C[:2], np.radians(-8.0), np.radians(3.0))
    t = -R @ C
    K = np.array([[1400.0, 0, 960], [0, 1400, 540], [0, 0, 1]])
    uv, _ = project(points3d, K, R, t)
    uv += rng.normal(0.0, 4.0, uv.shape)
    off = rng.random(uv.shape[:2]) < 0.03
    angle = rng.uniform(0, 2 * np.pi, uv.shape[:2])
    size = rng.uniform(30, 120, uv.shape[:2])
    uv[off] += (size[..., None] * np.stack([np.cos(angle), np.sin(angle)], -1))[off]
    conf = rng.uniform(0.6, 1.0, uv.shape[:2])
    conf[rng.random(uv.shape[:2]) < 0.02] = 0.0
    os.makedirs(folder, exist_ok=True)
    for old in os.listdir(folder):
        if old.endswith("_keypoints.json"):
            os.remove(os.path.join(folder, old))
    for k in range(len(uv)):
        flat = np.concatenate([np.where(conf[k, :, None] > 0, uv[k], 0.0), conf[k, :, None]], axis=1)
        with open(os.path.join(folder, f"walk_{k:012d}_keypoints.json"), "w") as f:
            json.dump({"version": 1.3, "people": [{"person_id": [-1],
                                                    "pose_keypoints_2d": [round(float(v), 2) for v in flat.ravel()]}]},
                      f)
    with open(os.path.join(folder, "camera.json"), "w") as f:
        json.dump({"note": "the camera the keypoints were made with (world: z up, floor z = 0; OpenCV axes)",
                   "K": K.tolist(), "R": R.tolist(), "t": t.tolist(), "image_size": [1920, 1080]}, f, indent=1)
    print(f"wrote {len(uv)} frames to {folder}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
