"""Result files: FitResult (a fitted motion with its ground, camera and window records) and its
.npz layout (DESIGN.md's fields: save, from_arrays, load), and the safe reading of any .npz file
(read_npz: arrays only, never pickles; every numeric field checked to hold numbers)."""
from __future__ import annotations

import dataclasses
import os

import numpy as np

from .. import _native, limits
from ..atomic import atomic_write
from .errors import TrackFormatError

DEFAULT_FPS = 30.0
RESULT_FIELDS = ("trans", "root_orient", "pose_body", "offsets")
# Arrays of a track or result file that must hold numbers (checked before any is used).
NUMERIC_FIELDS = RESULT_FIELDS + ("joints", "fps", "contacts", "interaction", "ground", "initial_joints",
                                  "bone_lengths", "camera_K", "camera_R", "camera_t", "ground_camera",
                                  "initial_ground_camera", "seed", "window_iterations", "window_initial_cost",
                                  "window_final_cost")
# The solver's summary per rollout window (FitSummary in fit.h), saved where the fit gave one.
SOLVER_FIELDS = ("window_termination", "window_iterations", "window_initial_cost", "window_final_cost")


def read_npz(path: str) -> tuple[dict, float]:
    """(the arrays of a .npz file, its fps or DEFAULT_FPS), the numeric fields checked; raises
    TrackFormatError naming the file."""
    if not os.path.isfile(path):
        raise TrackFormatError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except Exception as e:  # zipfile.BadZipFile, ValueError (pickled arrays), OSError
        raise TrackFormatError(f"{path}: not a readable .npz file ({_npz_problem(e)})") from None
    for name in NUMERIC_FIELDS:
        if name in data:
            try:
                limits.real_array(data[name], repr(name))
            except ValueError as e:
                raise TrackFormatError(f"{path}: {e}") from None
    return data, _fps_field(path, data)


def is_result(data: dict) -> bool:
    """Whether the arrays of a file are a result (a motion), not joints alone."""
    return all(k in data for k in RESULT_FIELDS)


def result_of_file(path: str, data: dict, fps: float) -> "FitResult":
    """FitResult.from_arrays of a file's arrays; raises TrackFormatError naming the file."""
    try:
        limits.check_frames(len(np.atleast_1d(data["trans"])), "the result")
        return FitResult.from_arrays(data, fps)
    except ValueError as e:
        raise TrackFormatError(f"{path}: {e}") from None


def _fps_field(path: str, data: dict) -> float:
    if "fps" not in data:
        return DEFAULT_FPS
    try:
        return limits.check_fps(data["fps"], "'fps'")
    except ValueError as e:
        raise TrackFormatError(f"{path}: {e}") from None


def _npz_problem(e: Exception) -> str:
    """What np.load's error means, in words (its pickle message speaks of allow_pickle)."""
    text = str(e)
    if "pickle" in text.lower():
        return "it holds pickled Python objects, which are never loaded; save plain arrays"
    return text or type(e).__name__


@dataclasses.dataclass
class FitResult:
    """A fitted motion at the input's frame rate, in the input's world frame (metres, z up).

    trans T x 3 (pelvis), root_orient T x 3 and pose_body T x 63 (axis-angle, AMASS layout),
    joints T x 22 x 3, contacts T x 9 (probabilities, CONTACT_JOINT_NAMES order), interaction
    T x 22 x 2 (signed distance to the ground and its rate), ground (nx, ny, nz, d), offsets 22 x 3
    and bone_lengths 22 (pelvis 0) of the fitted skeleton, fps, prior, timings (seconds; also the
    number of rollout windows and of those that kept the initialiser's motion, `fallbacks`) and
    whether it was cancelled. `initial` holds the initialiser's joints (T x 22 x 3).
    window_kept (bools) and window_reason (words: "kept", "ran away: data error 1.4 times the
    initialiser's", "non-finite rollout", "cancelled", "not fitted") say per rollout window
    whether the prior's rollout was kept or the initialiser's motion stands in its place, and
    why; both are empty when no prior was used and None for result files that predate them.
    prior_kept counts the kept windows and prior_summary() says it in a line. The solver's summary
    of each window (its batch's, as windows are solved together): window_termination (Ceres's
    termination type and message), window_iterations (L-BFGS iterations over all stages), and
    window_initial_cost, window_final_cost (the window's own loss before and after); None where
    no prior was used or the file predates them.
    For 2D keypoints also the camera: camera_K (3 x 3 intrinsics), camera_R and camera_t (world to
    camera, OpenCV axes: x right, y down, z forward), `joints_camera` (T x 22 x 3 in its frame), and
    the ground in the camera's frame, fitted (ground_camera) and the initialiser's first estimate
    (initial_ground_camera), each (nx, ny, nz, d). seed: the seed the fit was given (the fit is
    deterministic: it is a record, `grammar fit --seed`), None for files without one.
    lifter: for 2D keypoints, the lifter weight file whose 3D pose and up direction the
    initialiser and the first ground estimate used, or "none"; None for 3D fits and older files.
    focal: for 2D keypoints, where camera_K's focal length came from: "given", "lifter" (chosen
    among candidates by the lifter's reprojection, grammar.lifter.choose_focal) or "image size"
    (the default, the image's larger side); None for 3D fits and older files.
    seated_share: for 2D keypoints with a lifter, the share of frames whose lifted body sits or
    crouches (grammar.lifter.seated_share), which the lifters hardly saw in training;
    grammar.lifter.seated_note says what that means for the ground. None without a lifter and for
    older files."""
    trans: np.ndarray
    root_orient: np.ndarray
    pose_body: np.ndarray
    joints: np.ndarray
    contacts: np.ndarray
    interaction: np.ndarray
    ground: np.ndarray
    offsets: np.ndarray
    bone_lengths: np.ndarray
    fps: float
    prior: str
    initial: np.ndarray
    timings: dict
    cancelled: bool = False
    camera_K: np.ndarray | None = None
    camera_R: np.ndarray | None = None
    camera_t: np.ndarray | None = None
    window_kept: np.ndarray | None = None
    window_reason: tuple | None = None
    ground_camera: np.ndarray | None = None
    initial_ground_camera: np.ndarray | None = None
    seed: int | None = None
    window_termination: tuple | None = None
    window_iterations: np.ndarray | None = None
    window_initial_cost: np.ndarray | None = None
    window_final_cost: np.ndarray | None = None
    lifter: str | None = None
    focal: str | None = None
    seated_share: float | None = None
    batch_key: str | None = None  # grammar.batch's content key of the input and options (its reruns skip)

    @property
    def num_frames(self) -> int:
        return len(self.trans)

    @property
    def prior_kept(self) -> int | None:
        """How many rollout windows kept the prior's rollout (None where not recorded)."""
        return None if self.window_kept is None else int(np.count_nonzero(self.window_kept))

    @property
    def windows(self) -> int | None:
        return None if self.window_kept is None else len(self.window_kept)

    def prior_summary(self) -> str:
        """One line on the prior: "prior kept on 3 of 4 windows; the initialiser's motion stands in
        for the others (window 2: ran away: data error 1.4 times the initialiser's)"."""
        if self.window_kept is None:
            return "prior kept: not recorded (a result file without window records)"
        if self.windows == 0:
            return f"prior not used (prior {self.prior!r}): the motion is the initialiser's"
        text = f"prior kept on {self.prior_kept} of {self.windows} windows"
        by_reason: dict[str, list[int]] = {}
        for i, (kept, reason) in enumerate(zip(self.window_kept, self.window_reason)):
            if not kept:
                by_reason.setdefault(reason, []).append(i + 1)
        if not by_reason:
            return text
        parts = []
        for reason, numbers in list(by_reason.items())[:4]:
            listed = ", ".join(map(str, numbers[:6])) + (f" and {len(numbers) - 6} more" if len(numbers) > 6 else "")
            parts.append(f"window{'s' if len(numbers) > 1 else ''} {listed}: {reason}")
        if len(by_reason) > 4:
            parts.append(f"{sum(len(v) for v in list(by_reason.values())[4:])} more windows")
        return text + "; the initialiser's motion stands in for the others (" + "; ".join(parts) + ")"

    @property
    def joints_camera(self) -> np.ndarray | None:
        """The joints in the camera's frame (T x 22 x 3), for results of 2D keypoints."""
        if self.camera_R is None:
            return None
        return self.joints @ self.camera_R.T + self.camera_t

    @classmethod
    def load(cls, path: str) -> "FitResult":
        """Reads a result file written by save() (or by `grammar data convert`); raises
        TrackFormatError naming the file for anything else."""
        path = os.fspath(path)
        data, fps = read_npz(path)
        if not is_result(data):
            raise TrackFormatError(f"{path}: not a result file (it has no {', '.join(RESULT_FIELDS)})")
        return result_of_file(path, data, fps)

    @classmethod
    def from_arrays(cls, data: dict, fps: float) -> "FitResult":
        """A result from the arrays of a result file; fields older files lack are derived
        (interaction from the motion and ground, bone lengths from the offsets)."""
        def field(name, shape):
            a = np.asarray(data[name], dtype=np.float64)
            if a.shape[1:] != shape[1:] or (shape[0] is not None and len(a) != shape[0]):
                want = " x ".join("T" if n is None else str(n) for n in shape)
                raise ValueError(f"{name!r} must be {want}, got {' x '.join(map(str, a.shape))}")
            if not np.isfinite(a).all():
                raise ValueError(f"{name!r} holds NaN or infinite values")
            return a
        trans = field("trans", (None, 3))
        T = len(trans)
        if T == 0:
            raise ValueError("the result has no frames")
        root = field("root_orient", (T, 3))
        body = field("pose_body", (T, 63))
        offsets = field("offsets", (22, 3))
        ground = limits.check_ground(data["ground"]) if "ground" in data else np.array([0.0, 0.0, 1.0, 0.0])
        rotations = np.concatenate([root[:, None], body.reshape(T, 21, 3)], axis=1)
        clip = _native.MotionClip(fps, offsets, trans, rotations)
        contacts = field("contacts", (T, 9)) if "contacts" in data else np.zeros((T, 9))
        interaction = (field("interaction", (T, 22, 2)) if "interaction" in data
                       else _native.interaction_states(clip, ground))
        initial = field("initial_joints", (T, 22, 3)) if "initial_joints" in data else clip.joints
        prior = str(data["prior"]) if "prior" in data else "capture"
        camera = {}
        if "camera_R" in data:
            camera = dict(camera_K=field("camera_K", (3, 3)), camera_R=field("camera_R", (3, 3)),
                          camera_t=field("camera_t", (3,)))
        for name in ("ground_camera", "initial_ground_camera"):
            if name in data:
                camera[name] = field(name, (4,))
        return cls(trans=trans, root_orient=root, pose_body=body, joints=clip.joints, contacts=contacts,
                   interaction=interaction, ground=ground, offsets=offsets, bone_lengths=np.linalg.norm(offsets, axis=1),
                   fps=float(fps), prior=prior, initial=initial, timings={},
                   cancelled=bool(data["cancelled"]) if "cancelled" in data else False, **camera,
                   **_window_records(data), **_solver_records(data), seed=_seed(data),
                   batch_key=str(data["batch_key"]) if "batch_key" in data else None,
                   lifter=str(data["lifter"]) if "lifter" in data else None,
                   focal=str(data["focal"]) if "focal" in data else None,
                   seated_share=float(data["seated_share"]) if "seated_share" in data else None)

    def save(self, path: str) -> None:
        """Writes the result as .npz with DESIGN.md's fields, atomically (grammar.atomic)."""
        camera = {}
        if self.camera_R is not None:
            camera = dict(camera_K=self.camera_K, camera_R=self.camera_R, camera_t=self.camera_t,
                          joints_camera=self.joints_camera)
        for name in ("ground_camera", "initial_ground_camera"):
            if getattr(self, name) is not None:
                camera[name] = getattr(self, name)
        if self.seed is not None:
            camera["seed"] = np.int64(self.seed)
        if self.batch_key is not None:
            camera["batch_key"] = np.array(str(self.batch_key))
        if self.lifter is not None:
            camera["lifter"] = np.array(str(self.lifter))
        if self.focal is not None:
            camera["focal"] = np.array(str(self.focal))
        if self.seated_share is not None:
            camera["seated_share"] = np.float64(self.seated_share)
        if self.window_kept is not None:
            camera.update(window_kept=np.asarray(self.window_kept, dtype=bool),
                          window_reason=np.array(list(self.window_reason), dtype=np.str_))
        if self.window_termination is not None:
            camera.update(window_termination=np.array(list(self.window_termination), dtype=np.str_),
                          window_iterations=np.asarray(self.window_iterations, dtype=np.int64),
                          window_initial_cost=np.asarray(self.window_initial_cost, dtype=np.float64),
                          window_final_cost=np.asarray(self.window_final_cost, dtype=np.float64))
        atomic_write(path, lambda f: np.savez(f, **camera, trans=self.trans, root_orient=self.root_orient, pose_body=self.pose_body, joints=self.joints,
                 contacts=self.contacts, interaction=self.interaction, ground=self.ground,
                 bone_lengths=self.bone_lengths, offsets=self.offsets, fps=np.float64(self.fps),
                 joint_names=np.array(_native.JOINT_NAMES), contact_joint_names=np.array(
                     [_native.JOINT_NAMES[j] for j in _native.CONTACT_JOINTS]),
                 initial_joints=self.initial, prior=np.array(self.prior), cancelled=np.bool_(self.cancelled)))


def _seed(data) -> int | None:
    """The recorded seed of a result file, checked to be a whole number; None for files without one."""
    if "seed" not in data:
        return None
    seed = limits.number(data["seed"], "'seed'")
    if not (np.isfinite(seed) and seed == int(seed) and abs(seed) <= limits.MAX_FILE_INTEGER):
        raise ValueError(f"'seed' must be a whole number, got {seed:g}")
    return int(seed)


def _window_records(data) -> dict:
    """window_kept and window_reason of a result file, checked; none for older files."""
    if "window_kept" not in data and "window_reason" not in data:
        return {}
    if "window_kept" not in data or "window_reason" not in data:
        raise ValueError("a result file needs both 'window_kept' and 'window_reason', or neither")
    kept, reason = np.asarray(data["window_kept"]), np.asarray(data["window_reason"])
    if kept.ndim != 1 or kept.dtype != np.bool_:
        raise ValueError(f"'window_kept' must be one bool per window, got {kept.dtype} of shape {kept.shape}")
    if reason.ndim != 1 or reason.dtype.kind != "U" or len(reason) != len(kept):
        raise ValueError(f"'window_reason' must be one string per window ({len(kept)}), got {reason.dtype} "
                         f"of shape {reason.shape}")
    return dict(window_kept=kept, window_reason=tuple(str(r) for r in reason))


def _solver_records(data) -> dict:
    """The solver's summary per window (SOLVER_FIELDS) of a result file, checked; none for files
    without them."""
    present = [name for name in SOLVER_FIELDS if name in data]
    if not present:
        return {}
    if len(present) != len(SOLVER_FIELDS):
        raise ValueError(f"a result file needs all of {', '.join(SOLVER_FIELDS)}, or none")
    termination = np.asarray(data["window_termination"])
    if termination.ndim != 1 or termination.dtype.kind != "U":
        raise ValueError(f"'window_termination' must be one string per window, got {termination.dtype} "
                         f"of shape {termination.shape}")
    out = dict(window_termination=tuple(str(t) for t in termination))
    for name in SOLVER_FIELDS[1:]:
        a = np.asarray(data[name])
        if a.shape != termination.shape:
            raise ValueError(f"{name!r} must be one number per window ({len(termination)}), got shape {a.shape}")
        out[name] = a.astype(np.int64 if name == "window_iterations" else np.float64)
    return out
