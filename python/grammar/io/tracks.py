"""Reading 3D joint tracks and result files, for the command line and the Blender add-on.

    >>> track = grammar.read_track("walk.csv")          # or .npz: joints, or a `grammar fit` result
    >>> track.joints.shape, track.fps, track.is_result   # (T, 22, 3), 30.0, False

Two kinds of file hold 3D joints (metres, z up, SMPL-22 order, NaN or an empty cell for a missing joint):
- `.npz` with `joints` (T x 22 x 3) and optionally `fps`. A file that also has `trans`, `root_orient`,
  `pose_body` and `offsets` is a result (of `grammar fit` or `grammar data convert`) and is read whole.
- `.csv`: one row per frame. With a header, the columns `<joint>_x, <joint>_y, <joint>_z` for the 22
  joint names are used (in any order; others such as `frame` are ignored); without one, 66 numbers
  per row, or 67 with a leading frame index. A first line `# fps: 25` gives the frame rate.
Errors are TrackFormatError (a grammar.FileFormatError, so a ValueError) naming the file, the line
and column or the array, and the offending value.
"""
from __future__ import annotations

import csv
import dataclasses
import os

import numpy as np

from .. import _native, limits
from .errors import TrackFormatError
from .results import DEFAULT_FPS, FitResult, is_result, read_npz, result_of_file


@dataclasses.dataclass
class Track:
    """3D joints (T x 22 x 3, NaN where missing) at fps; `result` is the FitResult when the file is one."""
    joints: np.ndarray
    fps: float
    path: str
    result: FitResult | None = None

    @property
    def is_result(self) -> bool:
        return self.result is not None

    @property
    def num_frames(self) -> int:
        return len(self.joints)


def read_track(path: str, fps: float | None = None) -> Track:
    """Reads a `.npz` or `.csv` track (see the module's text). fps overrides the file's rate."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise TrackFormatError(f"{path}: no such file")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npz":
        track = _read_npz(path)
    elif ext == ".csv":
        track = _read_csv(path)
    else:
        raise TrackFormatError(f"{path}: unknown track format {ext or '(no extension)'!r}; expected .npz or .csv")
    if fps is not None:
        try:
            fps = limits.check_fps(fps)
        except ValueError as e:
            raise TrackFormatError(f"{path}: {e}") from None
        track.fps = fps
        if track.result is not None:
            track.result.fps = float(fps)
    return track


def _read_npz(path: str) -> Track:
    data, fps = read_npz(path)
    if is_result(data):
        result = result_of_file(path, data, fps)
        return Track(result.joints, result.fps, path, result)
    if "joints" not in data:
        raise TrackFormatError(f"{path}: no 'joints' array (T x 22 x 3); it holds {', '.join(data) or 'nothing'}")
    joints = np.asarray(data["joints"], dtype=np.float64)
    if joints.ndim == 2 and joints.shape[1] == 66:
        joints = joints.reshape(-1, 22, 3)
    if joints.ndim != 3 or joints.shape[1:] != (22, 3):
        raise TrackFormatError(f"{path}: 'joints' must be T x 22 x 3 (SMPL-22 joints), got {joints.shape}")
    return Track(_checked(path, joints), fps, path)


def _read_csv(path: str) -> Track:
    fps = DEFAULT_FPS
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            lines = f.read().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise TrackFormatError(f"{path}: cannot read it as text ({e})") from None
    rows = []
    for number, line in enumerate(lines, 1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            key, _, value = s[1:].partition(":")
            if key.strip().lower() == "fps":
                try:
                    fps = float(value)
                except ValueError:
                    raise TrackFormatError(f"{path}, line {number}: fps {value.strip()!r} is not a number") from None
                try:
                    fps = limits.check_fps(fps)
                except ValueError as e:
                    raise TrackFormatError(f"{path}, line {number}: {e}") from None
            continue
        rows.append((number, next(csv.reader([line]))))
    if not rows:
        raise TrackFormatError(f"{path}: no rows")
    header = None
    if not _is_number(rows[0][1][0]) and rows[0][1][0].strip().lower() not in ("nan", ""):
        header = [c.strip().lower() for c in rows[0][1]]
        rows = rows[1:]
    if header is not None:
        columns = []
        for name in _native.JOINT_NAMES:
            for axis in "xyz":
                key = f"{name}_{axis}"
                if key not in header:
                    raise TrackFormatError(f"{path}: the header has no column {key!r} (expected "
                                           "<joint>_x, <joint>_y, <joint>_z for the 22 SMPL joints)")
                columns.append(header.index(key))
    else:
        width = len(rows[0][1]) if rows else 0
        if width not in (66, 67):
            raise TrackFormatError(f"{path}, line {rows[0][0]}: expected 66 numbers (22 joints x, y, z) or 67 "
                                   f"with a frame index, got {width}")
        columns = list(range(width - 66, width))
    if not rows:
        raise TrackFormatError(f"{path}: a header but no frames")
    joints = np.empty((len(rows), 66))
    for i, (number, cells) in enumerate(rows):
        if len(cells) <= max(columns):
            raise TrackFormatError(f"{path}, line {number}: {len(cells)} columns, expected {max(columns) + 1}")
        for k, c in enumerate(columns):
            cell = cells[c].strip()
            if cell == "" or cell.lower() == "nan":
                joints[i, k] = np.nan
                continue
            try:
                joints[i, k] = float(cell)
            except ValueError:
                raise TrackFormatError(f"{path}, line {number}, column {c + 1}: {cell!r} is not a number") from None
    return Track(_checked(path, joints.reshape(-1, 22, 3)), fps, path)


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _checked(path: str, joints: np.ndarray) -> np.ndarray:
    try:
        limits.check_frames(len(joints), "the track")
        return limits.check_joints(joints)
    except ValueError as e:
        raise TrackFormatError(f"{path}: {e}") from None
