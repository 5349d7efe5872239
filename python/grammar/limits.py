"""The ranges every input is checked against at the front door (files, API arguments, the CLI),
so that a small file cannot ask for unbounded work or memory and absurd values are refused with
a message naming the field and the value instead of being fitted.

Each limit is one constant here; readers and the API call the checks below.
"""
from __future__ import annotations

import numbers

import numpy as np

# Frame rates (Hz) a track, a BVH file or --fps may have. Below 1 Hz a 30-frame file asked to be
# resampled to 30 Hz turns into 900+ frames per frame (fps 0.01: 90,000 frames, a hang); above
# 1000 Hz is beyond any capture or video system this project reads.
MIN_FPS = 1.0
MAX_FPS = 1000.0

# Frames a track may hold, before and after resampling to 30 Hz: one hour at 30 Hz. Readers check
# the span of frame numbers (OpenPose file numbers, COCO image_id, caliscope frame_index) against
# it before allocating a frame list (an image_id of 10^12 allocated until MemoryError).
MAX_FRAMES = 108_000
# Frame numbers, ids and camera ports in a file: beyond 2^53 a float64 holds them inexactly (and
# a caliscope port of 10^400 overflowed numpy's int64: found by the caliscope fuzz target).
MAX_FILE_INTEGER = 2 ** 53

# Metres: no joint or ground plane lies further from the origin (a track of 1e30 "fitted").
MAX_COORDINATE_M = 10_000.0
# Metres: some frame of a body track spans at least this much (all zeros is no body).
MIN_BODY_SPAN_M = 0.2

# Pixels: keypoint coordinates and principal points lie within this of the image origin (1e30 px
# gave joints 1e26 m away); image sides are at most MAX_IMAGE_SIDE.
MAX_PIXEL_COORDINATE = 1e6
MAX_IMAGE_SIDE = 100_000
# Pixels: focal lengths (fx, fy) a camera may have (1e-9 px was accepted).
MIN_FOCAL_PX = 10.0
MAX_FOCAL_PX = 1e6


def number(value, what: str) -> float:
    """value as a float, or ValueError naming `what` when it is not a real number (bools, text,
    complex and arrays of more than one value are refused)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.ndarray)):
        raise ValueError(f"{what} must be a number, got {value!r}")
    a = np.asarray(value)
    if a.size != 1 or a.dtype.kind not in "iuf":
        raise ValueError(f"{what} must be a number, got {value!r}")
    return float(a.reshape(-1)[0])


def check_fps(value, what: str = "fps") -> float:
    """A frame rate within [MIN_FPS, MAX_FPS] as a float, else ValueError naming `what`."""
    fps = number(value, what)
    if not (np.isfinite(fps) and MIN_FPS <= fps <= MAX_FPS):
        raise ValueError(f"{what} must be a frame rate from {MIN_FPS:g} to {MAX_FPS:g} Hz, got {fps:g}")
    return fps


def check_frames(count: int, what: str) -> int:
    """count if it is at most MAX_FRAMES, else ValueError naming `what` (what holds that many)."""
    if count > MAX_FRAMES:
        raise ValueError(f"{what}: {count} frames, over the limit of {MAX_FRAMES} "
                         f"({MAX_FRAMES / 30 / 60:.0f} minutes at 30 Hz)")
    return count


def check_resampled_frames(frames: int, fps: float, target_fps: float, what: str) -> int:
    """The frame count a track of `frames` at fps has at target_fps, checked by check_frames."""
    resampled = int(np.ceil(frames * target_fps / fps)) if frames > 1 else frames
    if resampled > MAX_FRAMES:
        raise ValueError(f"{what}: {frames} frames at {fps:g} Hz become {resampled} frames at {target_fps:g} Hz, "
                         f"over the limit of {MAX_FRAMES}")
    return resampled


def real_array(value, what: str) -> np.ndarray:
    """value as a float64 array; ValueError naming `what` when it holds text, bytes, complex
    numbers, objects or ragged lists (numpy would cast complex with a warning or fail vaguely)."""
    try:
        a = np.asarray(value)
    except (ValueError, TypeError) as e:  # ragged nested lists
        raise ValueError(f"{what} must be an array of numbers, got {type(value).__name__} ({e})") from None
    if a.dtype.kind == "c":
        raise ValueError(f"{what} must hold real numbers, got complex values (dtype {a.dtype})")
    if a.dtype.kind == "O":
        try:
            a = a.astype(np.float64)
        except (ValueError, TypeError):
            raise ValueError(f"{what} must be an array of numbers, got objects that are not") from None
    if a.dtype.kind not in "biuf":
        raise ValueError(f"{what} must hold numbers, got dtype {a.dtype} ({_kind_name(a.dtype)})")
    return a.astype(np.float64, copy=False)


def _kind_name(dtype: np.dtype) -> str:
    return {"U": "text", "S": "bytes", "V": "raw records", "M": "dates", "m": "time spans"}.get(dtype.kind, "not numbers")


def check_joints(joints) -> np.ndarray:
    """joints as a float array, checked: T x 22 x 3, some frames, no infinities, not everything missing,
    and in metres (a span over 200 units is taken for centimetres or millimetres; no value beyond
    MAX_COORDINATE_M; some frame spans MIN_BODY_SPAN_M). Raises ValueError."""
    a = real_array(joints, "joints")
    if a.ndim != 3 or a.shape[1:] != (22, 3):
        raise ValueError(f"joints must be T x 22 x 3 (SMPL-22 joints, metres), got shape {a.shape}")
    if len(a) == 0:
        raise ValueError("joints: the track has no frames")
    if np.isinf(a).any():
        raise ValueError("joints hold infinite values; mark missing joints with NaN instead")
    missing = np.isnan(a).any(axis=2)
    if missing.all():
        raise ValueError("joints: every joint of every frame is missing (NaN)")
    seen = a[~missing]
    extent = np.ptp(seen, axis=0).max() if len(seen) > 1 else 0.0
    if extent > 200.0:
        raise ValueError(f"joints span {extent:.0f} units: they look like centimetres or millimetres; "
                         "convert them to metres")
    far = np.abs(seen).max()
    if far > MAX_COORDINATE_M:
        t = int(np.argwhere(np.nan_to_num(np.abs(a)) == far)[0][0])
        raise ValueError(f"joints: frame {t} has a joint {far:g} m from the origin; expected metres within "
                         f"{MAX_COORDINATE_M:g} m")
    span = float(_frame_spans(a, missing).max())
    if span < MIN_BODY_SPAN_M:
        raise ValueError(f"joints: no frame spans more than {span:.3g} m (all the joints at one point, such as all "
                         f"zeros, is no body); expected a body of at least {MIN_BODY_SPAN_M:g} m")
    return a


def _frame_spans(a: np.ndarray, missing: np.ndarray) -> np.ndarray:
    """The largest extent of each frame's seen joints (0 where fewer than two are seen)."""
    lo = np.where(missing[..., None], np.inf, a).min(axis=1)
    hi = np.where(missing[..., None], -np.inf, a).max(axis=1)
    ext = np.where(np.isfinite(hi - lo), hi - lo, 0.0)
    return ext.max(axis=1)


def check_ground(ground) -> np.ndarray:
    """The plane (nx, ny, nz, d) of n.p + d = 0 as 4 floats with |n| = 1, checked; raises ValueError."""
    g = real_array(ground, "ground").reshape(-1)
    if g.shape != (4,) or not np.isfinite(g).all():
        raise ValueError(f"ground must be 4 finite numbers (nx, ny, nz, d), got {ground!r}")
    n = np.linalg.norm(g[:3])
    if not (np.isfinite(n) and n >= 1e-9):
        raise ValueError(f"ground normal must be a non-zero, finite vector, got {ground!r}")
    g = g / n  # the plane n.p + d = 0 is the same after scaling
    if abs(g[3]) > MAX_COORDINATE_M:
        raise ValueError(f"ground: the plane lies {abs(g[3]):g} m from the origin; expected within "
                         f"{MAX_COORDINATE_M:g} m (nx, ny, nz, d in metres), got {ground!r}")
    return g
