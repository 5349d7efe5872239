"""Motion capture to training data: one BVH file in, a clean SMPL-22 clip at 30 Hz out.

The steps, all native: retarget onto SMPL-22 (metres, z up, added T-pose frames dropped), find
the floor and move it to z = 0, label contacts at the file's own rate (HuMoR's rule, plus a real
pelvis label), then resample to 30 Hz with an anti-alias filter.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from . import _native

TARGET_FPS = 30.0


@dataclasses.dataclass
class CaptureClip:
    """A converted capture clip and what was measured on the way."""

    clip: _native.MotionClip          # 30 Hz, floor at z = 0
    contacts: np.ndarray              # T x 9 in {0, 1}, CONTACT_JOINTS order
    rig: str
    unit: float                       # metres per file unit
    source_fps: float
    trimmed_frames: int               # added T-pose frames dropped
    floor_offset: float               # metres the motion was moved up
    fk_error: np.ndarray              # per joint: |FK - source point| at the source rate, T x 22 (m)
    fk_error_30hz: np.ndarray         # the same after resampling both, T x 22 (m)


def convert_bvh(path: str, fps: float = 0.0, target_fps: float = TARGET_FPS) -> CaptureClip:
    """Converts one BVH file. ``fps`` overrides the header's frame rate (0: trust the header).

    Raises ``grammar.FileFormatError`` for malformed files and unknown rigs."""
    motion = _native.read_bvh(path)
    rt = _native.retarget_bvh(motion, fps=fps)
    clip = rt.clip
    floor = _native.estimate_floor(clip)
    clip = _native.shift_vertically(clip, -floor)
    source = rt.source_joints.copy()
    source[..., 2] -= floor
    fk_error = np.linalg.norm(clip.joints - source, axis=-1)

    contacts_native = _native.contact_labels(clip)
    out = _native.resample(clip, target_fps)
    contacts = (_native.resample_signal(contacts_native, clip.fps, target_fps) > 0.5).astype(np.uint8)
    source_30 = _native.resample_signal(source.reshape(len(source), -1), clip.fps, target_fps)
    fk_error_30 = np.linalg.norm(out.joints - source_30.reshape(-1, 22, 3), axis=-1)
    return CaptureClip(out, contacts, rt.rig, rt.unit, clip.fps, rt.trimmed_frames, -floor, fk_error, fk_error_30)
