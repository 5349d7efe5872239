"""The fitting API: noisy 3D joint tracks in, clean ground-aware motion out.

    >>> import grammar
    >>> result = grammar.fit_joints3d(joints, fps=30.0)            # joints: T x 22 x 3, metres, z up
    >>> result.joints, result.contacts, result.ground               # T x 22 x 3, T x 9, (n, d)
    >>> result.save("fit.npz")

The fit runs natively at 30 Hz with the GIL released; other rates are resampled to 30 Hz and the
result is returned at the input's rate. `progress` is called with a dict after every optimiser
iteration, and `cancel` (a threading.Event or anything with is_set()) stops the fit between
iterations: the result is then the initialiser's motion with `cancelled` set.
"""
from __future__ import annotations

import dataclasses
import os
from typing import Callable

import numpy as np

from . import _native, limits
from .atomic import atomic_write

FIT_RATE = 30.0
PRIORS = ("grammar", "humor", "none")
# FitOptions per quality preset: "draft" is about 4x faster than "standard" and smoother; "high" runs
# the rollout optimisation twice as long.
QUALITY = {
    "draft": {"iterations": 60, "warmup_iterations": 10, "init": {"max_iterations": 5}},
    "standard": {},
    "high": {"iterations": 600, "warmup_iterations": 60, "init": {"max_iterations": 20}},
}


def models_dir() -> str:
    """Where the shipped weights are: $GRAMMAR_MODELS, else the installed package's models/ folder,
    else the checkout's models/ folder (running from python/ with PYTHONPATH)."""
    env = os.environ.get("GRAMMAR_MODELS")
    if env:
        return env
    here = os.path.dirname(os.path.abspath(__file__))
    installed = os.path.join(here, "models")
    if os.path.exists(os.path.join(installed, "pose_prior.grmw")):
        return installed
    return os.path.abspath(os.path.join(here, "..", "..", "models"))


_cache: dict = {}


def load_prior(name: str):
    """(motion model or None, pose prior) for a prior name: grammar, humor or none."""
    if name not in PRIORS:
        raise ValueError(f"unknown prior {name!r}; expected one of {', '.join(PRIORS)}")
    d = models_dir()
    key = (d, name)
    if key not in _cache:
        pose = _native.PosePrior.load(os.path.join(d, "pose_prior.grmw"))
        model = None
        if name != "none":
            path = os.path.join(d, f"{name}.grmw")
            model = _native.MotionModel.load(path)
            check_model(model, pose, path)
        _cache[key] = (model, pose)
    return _cache[key]


def check_model(model, pose, path: str) -> dict:
    """The sanity check every fit runs first (_native.check_rollout: the model's rollout from a
    body standing still stays finite and near where it started); raises ValueError naming the
    file when the model fails it. Returns the check's numbers."""
    check = _native.check_rollout(model, pose)
    if not check["ok"]:
        raise ValueError(f"{path}: motion model refused: {check['problem']}")
    return check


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
    prior_kept counts the kept windows and prior_summary() says it in a line.
    For 2D keypoints also the camera: camera_K (3 x 3 intrinsics), camera_R and camera_t (world to
    camera, OpenCV axes: x right, y down, z forward) and `joints_camera` (T x 22 x 3 in its frame)."""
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
        """Reads a result file written by save() (or by `grammar data convert`)."""
        from .tracks import read_track
        track = read_track(path)
        if track.result is None:
            raise ValueError(f"{path}: not a result file (it has joints but no trans, root_orient, pose_body, offsets)")
        return track.result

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
        ground = _check_ground(data["ground"]) if "ground" in data else np.array([0.0, 0.0, 1.0, 0.0])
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
        return cls(trans=trans, root_orient=root, pose_body=body, joints=clip.joints, contacts=contacts,
                   interaction=interaction, ground=ground, offsets=offsets, bone_lengths=np.linalg.norm(offsets, axis=1),
                   fps=float(fps), prior=prior, initial=initial, timings={},
                   cancelled=bool(data["cancelled"]) if "cancelled" in data else False, **camera,
                   **_window_records(data))

    def save(self, path: str) -> None:
        """Writes the result as .npz with DESIGN.md's fields, atomically (grammar.atomic)."""
        camera = {}
        if self.camera_R is not None:
            camera = dict(camera_K=self.camera_K, camera_R=self.camera_R, camera_t=self.camera_t,
                          joints_camera=self.joints_camera)
        if self.window_kept is not None:
            camera.update(window_kept=np.asarray(self.window_kept, dtype=bool),
                          window_reason=np.array(list(self.window_reason), dtype=np.str_))
        atomic_write(path, lambda f: np.savez(f, **camera, trans=self.trans, root_orient=self.root_orient, pose_body=self.pose_body, joints=self.joints,
                 contacts=self.contacts, interaction=self.interaction, ground=self.ground,
                 bone_lengths=self.bone_lengths, offsets=self.offsets, fps=np.float64(self.fps),
                 joint_names=np.array(_native.JOINT_NAMES), contact_joint_names=np.array(
                     [_native.JOINT_NAMES[j] for j in _native.CONTACT_JOINTS]),
                 initial_joints=self.initial, prior=np.array(self.prior), cancelled=np.bool_(self.cancelled)))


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


def check_joints(joints) -> np.ndarray:
    """joints as a float array, checked: T x 22 x 3, some frames, no infinities, not everything missing,
    and in metres (a span over 200 units is taken for centimetres or millimetres; no value beyond
    limits.MAX_COORDINATE_M; some frame spans limits.MIN_BODY_SPAN_M). Raises ValueError."""
    a = limits.real_array(joints, "joints")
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
    if far > limits.MAX_COORDINATE_M:
        t = int(np.argwhere(np.nan_to_num(np.abs(a)) == far)[0][0])
        raise ValueError(f"joints: frame {t} has a joint {far:g} m from the origin; expected metres within "
                         f"{limits.MAX_COORDINATE_M:g} m")
    span = float(_frame_spans(a, missing).max())
    if span < limits.MIN_BODY_SPAN_M:
        raise ValueError(f"joints: no frame spans more than {span:.3g} m (all the joints at one point, such as all "
                         f"zeros, is no body); expected a body of at least {limits.MIN_BODY_SPAN_M:g} m")
    return a


def _frame_spans(a: np.ndarray, missing: np.ndarray) -> np.ndarray:
    """The largest extent of each frame's seen joints (0 where fewer than two are seen)."""
    lo = np.where(missing[..., None], np.inf, a).min(axis=1)
    hi = np.where(missing[..., None], -np.inf, a).max(axis=1)
    ext = np.where(np.isfinite(hi - lo), hi - lo, 0.0)
    return ext.max(axis=1)


def _check_ground(ground) -> np.ndarray:
    g = limits.real_array(ground, "ground").reshape(-1)
    if g.shape != (4,) or not np.isfinite(g).all():
        raise ValueError(f"ground must be 4 finite numbers (nx, ny, nz, d), got {ground!r}")
    n = np.linalg.norm(g[:3])
    if not (np.isfinite(n) and n >= 1e-9):
        raise ValueError(f"ground normal must be a non-zero, finite vector, got {ground!r}")
    g = g / n  # the plane n.p + d = 0 is the same after scaling
    if abs(g[3]) > limits.MAX_COORDINATE_M:
        raise ValueError(f"ground: the plane lies {abs(g[3]):g} m from the origin; expected within "
                         f"{limits.MAX_COORDINATE_M:g} m (nx, ny, nz, d in metres), got {ground!r}")
    return g


def _fill_gaps(a: np.ndarray) -> np.ndarray:
    """Missing joints filled by linear interpolation in time (for resampling only)."""
    out = a.copy()
    t = np.arange(len(a))
    for j in range(a.shape[1]):
        ok = ~np.isnan(a[:, j, 0])
        if ok.any() and not ok.all():
            for k in range(a.shape[2]):
                out[:, j, k] = np.interp(t, t[ok], a[ok, j, k])
    return out


def _resample_track(a: np.ndarray, fps: float) -> np.ndarray:
    """A T x 22 x k track (NaN where missing) at fps resampled to FIT_RATE."""
    T = len(a)
    missing = np.isnan(a).any(axis=2)
    filled = _fill_gaps(a)
    never = missing.all(axis=0)
    filled[:, never] = 0.0
    out = _native.resample_signal(filled.reshape(T, -1), fps, FIT_RATE).reshape(-1, *a.shape[1:])
    # A resampled frame is missing where its nearest input frame was.
    src = np.clip(np.round(np.arange(len(out)) * fps / FIT_RATE).astype(int), 0, T - 1)
    out[missing[src]] = np.nan
    return out


def estimate_ground(joints, fps: float = 30.0) -> np.ndarray:
    """A level floor (0, 0, 1, -h) under a track of 3D joints (z up): h is the height the lower toe
    keeps most of the time (its 20th percentile after 0.3 s of smoothing), less the toe joint's
    2 cm clearance. Meant for standing, walking and running; a clip that never touches the floor
    (swimming, lying down) needs the ground given."""
    a = check_joints(joints)
    toes = a[:, [_native.JOINT_NAMES.index("left_foot"), _native.JOINT_NAMES.index("right_foot")], 2]
    ok = ~np.isnan(toes)
    if not ok.any():
        raise ValueError("cannot estimate the ground: both toe joints are missing in every frame")
    width = max(1, int(round(0.3 * fps)))
    kernel = np.ones(width)
    smooth = np.full_like(toes, np.nan)
    for k in range(2):
        num = np.convolve(np.where(ok[:, k], toes[:, k], 0.0), kernel, mode="same")
        den = np.convolve(ok[:, k].astype(float), kernel, mode="same")
        smooth[:, k] = np.where(den > 0, num / np.maximum(den, 1e-12), np.nan)
    lower = np.nanmin(np.where(np.isnan(smooth), np.inf, smooth), axis=1)
    lower = lower[np.isfinite(lower)]
    height = float(np.percentile(lower, 20)) - 0.02
    return np.array([0.0, 0.0, 1.0, -height])


def fit_options(quality: str = "standard", options: dict | None = None) -> dict:
    """FitOptions for a quality preset (draft, standard, high) with `options` laid over it."""
    if not isinstance(quality, str) or quality not in QUALITY:
        raise ValueError(f"unknown quality {quality!r}; expected one of {', '.join(QUALITY)}")
    if options is not None and not isinstance(options, dict):
        raise ValueError(f"options must be a dict of FitOptions fields, got {type(options).__name__}")
    merged = {k: dict(v) if isinstance(v, dict) else v for k, v in QUALITY[quality].items()}
    for k, v in (options or {}).items():
        merged[k] = {**merged.get(k, {}), **v} if isinstance(v, dict) else v
    return merged


def describe_progress(report: dict) -> str:
    """A progress report of fit_joints3d in words, e.g. "initialiser, part 1 of 3"."""
    if report["stage"] == 0:
        part = f", part {report['batch'] + 1} of {report['batches']}" if report["batches"] > 1 else ""
        return f"initialiser{part}"
    what = "warm-up" if report["stage"] == 1 else "rollout"
    batch = f"windows batch {report['batch'] + 1}/{report['batches']}, " if report["batches"] > 1 else ""
    return f"{batch}{what}, iteration {report['iteration']}, cost {report['cost']:.4g}"


def progress_fraction(report: dict, options: dict | None = None) -> float:
    """About how much of a fit is done (0 to 1) at a progress report, for a progress bar: the
    initialiser counts as its first 30%, the rollout batches share the rest."""
    o = options or {}
    if report["stage"] == 0:
        return 0.3 * report["batch"] / max(1, report["batches"])
    iterations = max(1, o.get("iterations", 300))
    warmup = 0.25 if o.get("warmup_frames", 15) > 0 else 0.0
    if report["stage"] == 1:
        within = warmup * min(1.0, report["iteration"] / (3.0 * max(1, o.get("warmup_iterations", 30))))
    else:
        within = warmup + (1 - warmup) * min(1.0, report["iteration"] / iterations)
    return min(1.0, 0.3 + 0.7 * (report["batch"] + within) / max(1, report["batches"]))


def fit_joints3d(joints, fps: float = 30.0, ground=(0.0, 0.0, 1.0, 0.0), prior: str = "grammar",
                 seed: int = 0, options: dict | None = None,
                 progress: Callable[[dict], object] | None = None, cancel=None,
                 quality: str = "standard") -> FitResult:
    """Fits clean motion to a track of 3D joints (T x 22 x 3 in metres, z up, NaN where missing).

    ground: the known plane n.p + d = 0 (default z = 0), or "estimate" for a level floor found
    under the track (estimate_ground). prior: "grammar" (the ground-aware prior), "humor" (the
    baseline) or "none" (the initialiser alone). seed: the fit is deterministic; the seed is
    recorded for the command line's sake. quality: a preset of QUALITY; options: FitOptions fields
    laid over it (window, overlap, iterations, warmup_frames, warmup_iterations, batch_windows,
    weights={...}, init={...}). Raises ValueError with what is wrong for bad input."""
    del seed
    a = check_joints(joints)
    fps = limits.check_fps(fps)
    limits.check_frames(len(a), "joints")
    limits.check_resampled_frames(len(a), fps, FIT_RATE, "joints")
    g = estimate_ground(a, fps) if isinstance(ground, str) and ground == "estimate" else _check_ground(ground)
    options = fit_options(quality, options)
    model, pose = load_prior(prior)
    T_in = len(a)
    track = a if abs(fps - FIT_RATE) < 1e-9 or T_in < 2 else _resample_track(a, fps)

    r = _native.fit_joints3d(model, pose, track, g, options, _native_callback(progress, cancel))
    return _result(r, fps, T_in, resampled=track is not a, ground=g, prior=prior)


def _native_callback(progress, cancel):
    def callback(report: dict) -> bool:
        if cancel is not None and cancel.is_set():
            return False
        if progress is not None:
            return progress(report) is not False
        return True
    return callback


def _result(r: dict, fps: float, T_in: int, resampled: bool, ground: np.ndarray, prior: str, **camera) -> FitResult:
    """A FitResult at the input's rate and length from a native fit's dict (at 30 Hz)."""
    clip, init = r["clip"], r["init_clip"]
    contacts = np.asarray(r["contacts"], np.float64)
    if resampled:
        clip = _native.resample(clip, fps)
        init = _native.resample(init, fps)
        contacts = _native.resample_signal(contacts, FIT_RATE, fps)

    def fit_length(x):
        x = np.asarray(x)
        if len(x) >= T_in:
            return x[:T_in]
        return np.concatenate([x, np.repeat(x[-1:], T_in - len(x), axis=0)])

    rotations = fit_length(clip.rotations)
    offsets = np.asarray(clip.offsets)
    final = _native.MotionClip(fps, offsets, fit_length(clip.trans), rotations)
    return FitResult(
        trans=final.trans, root_orient=rotations[:, 0], pose_body=rotations[:, 1:].reshape(T_in, 63),
        joints=final.joints, contacts=np.clip(fit_length(contacts), 0.0, 1.0),
        interaction=_native.interaction_states(final, ground), ground=ground, offsets=offsets,
        bone_lengths=np.linalg.norm(offsets, axis=1), fps=float(fps), prior=prior,
        initial=fit_length(init.joints), timings=dict(r["timings"], windows=r["windows"], fallbacks=r["fallbacks"],
                                                   body_scale=r["body_scale"]),
        cancelled=bool(r["cancelled"]), window_kept=np.array(r["window_kept"], dtype=bool),
        window_reason=tuple(r["window_reason"]), **camera)


def check_keypoints2d(points, confidence=None, weights=None):
    """(points T x 22 x 2, confidence T x 22, weights 22) as float arrays, checked; points NaN and
    confidences 0 where a keypoint is missing. confidence defaults to 1 where points are finite,
    weights to 1 for every joint. Raises ValueError."""
    p = limits.real_array(points, "keypoints")
    if p.ndim != 3 or p.shape[1:] != (22, 2):
        raise ValueError(f"keypoints must be T x 22 x 2 (SMPL-22 joints, pixels), got shape {p.shape}")
    if len(p) == 0:
        raise ValueError("keypoints: the track has no frames")
    c = np.ones(p.shape[:2]) if confidence is None else limits.real_array(confidence, "confidence")
    if c.shape != p.shape[:2]:
        raise ValueError(f"confidence must be T x 22 ({len(p)} x 22), got shape {c.shape}")
    w = np.ones(22) if weights is None else limits.real_array(weights, "weights").reshape(-1)
    if w.shape != (22,) or not np.isfinite(w).all() or (w < 0).any():
        raise ValueError(f"weights must be 22 numbers >= 0, got shape {w.shape}")
    c = np.where(np.isfinite(c) & np.isfinite(p).all(axis=2), np.clip(np.nan_to_num(c), 0.0, 1.0), 0.0)
    p = np.where((c > 0)[..., None], p, np.nan)
    far = np.nanmax(np.abs(p), initial=0.0)
    if far > limits.MAX_PIXEL_COORDINATE:
        t, j = np.argwhere(np.abs(p) == far)[0][:2]
        raise ValueError(f"keypoints: frame {t}, joint {_native.JOINT_NAMES[j]} at {far:g} px; expected pixel "
                         f"coordinates within {limits.MAX_PIXEL_COORDINATE:g}")
    if not ((c > 0) & (w > 0)).any():
        raise ValueError("keypoints: no joint with a weight is seen in any frame (all confidences are 0)")
    return p, c, w


def _resample_keypoints(points: np.ndarray, confidence: np.ndarray, fps: float):
    """Points (NaN where the confidence is 0, check_keypoints2d) and confidences resampled."""
    out = _resample_track(points, fps)
    conf = np.clip(_native.resample_signal(confidence, fps, FIT_RATE), 0.0, 1.0)
    conf[np.isnan(out).any(axis=2)] = 0.0
    return out, conf


def intrinsics_matrix(intrinsics=None, image_size=None) -> np.ndarray:
    """K from (fx, fy, cx, cy), or the default for an image of (width, height) pixels
    (grammar._native.default_intrinsics: focal length the larger side, centred)."""
    if intrinsics is not None:
        f = limits.real_array(intrinsics, "intrinsics").reshape(-1)
        if f.shape == (9,):
            f = f.reshape(3, 3)[[0, 1, 0, 1], [0, 1, 2, 2]]
        if f.shape != (4,) or not np.isfinite(f).all():
            raise ValueError(f"intrinsics must be fx, fy, cx, cy (pixels), got {intrinsics!r}")
        for name, v in zip(("fx", "fy"), f[:2]):
            if not limits.MIN_FOCAL_PX <= v <= limits.MAX_FOCAL_PX:
                raise ValueError(f"intrinsics: focal length {name} = {v:g} px; expected {limits.MIN_FOCAL_PX:g} to "
                                 f"{limits.MAX_FOCAL_PX:g} px")
        for name, v in zip(("cx", "cy"), f[2:]):
            if abs(v) > limits.MAX_PIXEL_COORDINATE:
                raise ValueError(f"intrinsics: principal point {name} = {v:g} px; expected within "
                                 f"{limits.MAX_PIXEL_COORDINATE:g} px")
        return np.array([[f[0], 0, f[2]], [0, f[1], f[3]], [0, 0, 1.0]])
    if image_size is None:
        raise ValueError("the camera is unknown: give the intrinsics (fx, fy, cx, cy) or the image size (W, H)")
    from .keypoints import check_image_size
    width, height = check_image_size(image_size)
    return np.asarray(_native.default_intrinsics(width, height))


def fit_keypoints2d(keypoints, fps: float | None = None, intrinsics=None, image_size=None,
                    height: float | None = None, prior: str = "grammar", options: dict | None = None,
                    progress: Callable[[dict], object] | None = None, cancel=None, quality: str = "standard",
                    optimise_ground: bool = True, confidence=None, weights=None) -> FitResult:
    """Fits 3D motion, the ground plane and the camera's pose to a 2D keypoint track from a static
    camera (the ground unknown).

    keypoints: a Keypoints2D (read_keypoints), or T x 22 x 2 pixels with `confidence` (T x 22) and
    `weights` (22). fps: the track's rate (default the Keypoints2D's, else 30). The camera:
    `intrinsics` (fx, fy, cx, cy, or a 3 x 3 K), else the default for `image_size` (W, H; the
    Keypoints2D's if it knows it). height: the person's height in metres, which fixes the
    monocular scale (default: the training data's mean body, 1.48 m by skeleton_height). prior, quality, options, progress and cancel as fit_joints3d's
    (options' "init2d" holds the 2D initialiser's fields). optimise_ground False keeps the first
    estimate of the ground. The result is in a world with the ground at z = 0 and the camera
    looking along +y; camera_K, camera_R, camera_t place the camera. Raises ValueError."""
    from .keypoints import Keypoints2D
    if isinstance(keypoints, Keypoints2D):
        points, conf, w = check_keypoints2d(keypoints.points, keypoints.confidence, keypoints.weights)
        fps = keypoints.fps if fps is None else fps
        image_size = keypoints.image_size if image_size is None else image_size
    else:
        points, conf, w = check_keypoints2d(keypoints, confidence, weights)
    fps = FIT_RATE if fps is None else limits.check_fps(fps)
    limits.check_frames(len(points), "keypoints")
    limits.check_resampled_frames(len(points), fps, FIT_RATE, "keypoints")
    K = intrinsics_matrix(intrinsics, image_size)
    if height is not None and not (np.isfinite(limits.number(height, "height")) and 0.5 <= height <= 2.6):
        raise ValueError(f"height must be the person's height in metres (0.5 to 2.6), got {height!r}")
    opts = fit_options(quality, options)
    init2d = dict(opts.pop("init2d", {}))
    opts.pop("init", None)  # the 3D initialiser's; the 2D one keeps its iterations (fewer cost the ground)
    if height is not None:
        init2d["height"] = float(height)
    opts["init2d"] = init2d
    opts["optimise_ground"] = bool(optimise_ground)
    model, pose = load_prior(prior)
    T_in = len(points)
    resampled = abs(fps - FIT_RATE) > 1e-9 and T_in >= 2
    if resampled:
        points, conf = _resample_keypoints(points, conf, fps)
    r = _native.fit_keypoints2d(model, pose, points, conf, w, K, opts, _native_callback(progress, cancel))
    return _result(r, fps, T_in, resampled, ground=np.array([0.0, 0.0, 1.0, 0.0]), prior=prior,
                   camera_K=np.asarray(r["camera_K"]), camera_R=np.asarray(r["camera_R"]),
                   camera_t=np.asarray(r["camera_t"]).reshape(3))
