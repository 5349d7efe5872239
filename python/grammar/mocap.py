"""Motion capture to training data: one BVH file in, a clean SMPL-22 clip at 30 Hz out.

The steps, all native: retarget onto SMPL-22 (metres, z up, added T-pose frames dropped), find
the floor and move it to z = 0, label contacts (HuMoR's rule, plus a real
pelvis label) on the motion resampled to 30 Hz with an anti-alias filter.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from . import _native, limits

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
    fk_error_30hz: np.ndarray         # the same after resampling both, in the segments only (m)
    segments: list                    # [begin, end) 30 Hz frame ranges free of capture glitches
    glitches: int                     # source frames entered by an impossible jump


GLITCH_MARGIN_S = 0.1   # seconds dropped on each side of a capture glitch
MIN_SEGMENT_S = 0.5     # shorter glitch-free pieces are dropped (training windows are 10 steps)


def convert_bvh(path: str, fps: float = 0.0, target_fps: float = TARGET_FPS) -> CaptureClip:
    """Converts one BVH file. ``fps`` overrides the header's frame rate (0: trust the header).

    Raises ``grammar.FileFormatError`` for malformed files and unknown rigs, ValueError for a frame
    rate or length outside grammar.limits."""
    fps = 0.0 if limits.number(fps, "fps") == 0 else limits.check_fps(fps)
    motion = _native.read_bvh(path)
    if fps == 0.0:
        try:
            limits.check_fps(1.0 / motion.frame_time, "the frame rate its Frame Time gives")
        except ValueError as e:
            raise _native.FileFormatError(f"{path}: {e}") from None
    rt = _native.retarget_bvh(motion, fps=fps)
    clip = rt.clip
    try:
        limits.check_frames(len(clip), "the motion")
        limits.check_resampled_frames(len(clip), clip.fps, target_fps, "the motion")
    except ValueError as e:
        raise _native.FileFormatError(f"{path}: {e}") from None
    floor = _native.estimate_floor(clip)
    clip = _native.shift_vertically(clip, -floor)
    source = rt.source_joints.copy()
    source[..., 2] -= floor
    fk_error = np.linalg.norm(clip.joints - source, axis=-1)

    out = _native.resample(clip, target_fps)
    # Labelled on the filtered 30 Hz motion: HuMoR's 5 mm per frame at 30 Hz is 0.15 m/s, and at
    # 120 Hz capture jitter alone pushes resting toes past that speed (salsa: 13% of frames in
    # contact at 120 Hz against 26% at 30 Hz; Bandai, captured at 30 Hz, is unchanged).
    contacts = _native.contact_labels(out).astype(np.uint8)
    source_30 = _native.resample_signal(source.reshape(len(source), -1), clip.fps, target_fps).reshape(-1, 22, 3)

    glitch = _native.glitch_frames(source, clip.fps)
    segments = _clean_segments(glitch, clip.fps, target_fps, len(out))
    err30 = [np.linalg.norm(out.joints[a:b] - source_30[a:b], axis=-1) for a, b in segments]
    fk_error_30 = np.concatenate(err30) if err30 else np.zeros((0, 22))
    return CaptureClip(out, contacts, rt.rig, rt.unit, clip.fps, rt.trimmed_frames, -floor, fk_error, fk_error_30,
                       segments, int(glitch.sum()))


def _clean_segments(glitch: np.ndarray, fps: float, target_fps: float, frames_out: int) -> list:
    """Glitch-free [begin, end) ranges in output frames, each at least MIN_SEGMENT_S long."""
    bad = np.zeros(frames_out + 1, bool)
    margin = GLITCH_MARGIN_S * target_fps
    for t in np.flatnonzero(glitch):
        at = t * target_fps / fps
        bad[max(0, int(np.floor(at - margin))):min(frames_out, int(np.ceil(at + margin)) + 1)] = True
    bad[frames_out] = True
    segments, begin = [], None
    for t in range(frames_out + 1):
        if not bad[t] and begin is None:
            begin = t
        elif bad[t] and begin is not None:
            if t - begin >= MIN_SEGMENT_S * target_fps:
                segments.append((begin, t))
            begin = None
    return segments
