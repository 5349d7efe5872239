"""The fitting API: noisy 3D joint tracks in, clean ground-aware motion out.

    >>> import grammar
    >>> result = grammar.fit_joints3d(joints, fps=30.0)            # joints: T x 22 x 3, metres, z up
    >>> result.joints, result.contacts, result.ground               # T x 22 x 3, T x 9, (n, d)
    >>> result.save("fit.npz")

The fit runs natively at 30 Hz with the GIL released; other rates are resampled to 30 Hz and the
result is returned at the input's rate. `progress` is called with a dict after every optimiser
iteration, and `cancel` (a threading.Event or anything with is_set()) stops the fit between
iterations: the result is then the initialiser's motion with `cancelled` set.
FitResult and its file are grammar.io.results'; the readers of tracks and keypoints are grammar.io's.
"""
from __future__ import annotations

import os
import time
import warnings
from typing import Callable

import numpy as np

from . import _native, limits
from .io.keypoints import Keypoints2D, check_image_size
from .io.results import FitResult

FIT_RATE = 30.0
PRIORS = ("grammar", "humor", "none")
# FitOptions per quality preset, for 3D joints: "draft" is faster than "standard"
# (bench/quality_speed.py on the example walk, docs/RESULTS.md) and rougher; "high" runs
# standard's schedule (FitOptions' 150 L-BFGS iterations; more drift off the truth) twice, on the
# track and on its mirror image, and averages the two fits (MIRRORED_AVERAGE): about 2.5x the
# time, 0.52 mm nearer on validation pieces with 29% less skating, 0.29 mm on held-out CMU takes
# (docs/RESULTS.md "The mirrored average").
MIRRORED_AVERAGE = "mirrored_average"  # the options key (not a FitOptions field) that asks for it
QUALITY = {
    "draft": {"iterations": 60, "warmup_iterations": 10, "init": {"max_iterations": 5}},
    "standard": {},
    "high": {MIRRORED_AVERAGE: True},
}
# The same for 2D keypoints, whose fit runs 300 iterations at standard (Fit2DOptions): draft 5x
# fewer, high twice as many. Its initialiser keeps its iterations in every preset.
QUALITY_2D = {
    "draft": {"iterations": 60, "warmup_iterations": 10},
    "standard": {},
    "high": {"iterations": 600, "warmup_iterations": 60},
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
    a = limits.check_joints(joints)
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


def fit_options(quality: str = "standard", options: dict | None = None, keypoints: bool = False) -> dict:
    """FitOptions for a quality preset (draft, standard, high) with `options` laid over it: the
    preset of QUALITY for 3D joints, of QUALITY_2D when keypoints (2D keypoints and video)."""
    presets = QUALITY_2D if keypoints else QUALITY
    if not isinstance(quality, str) or quality not in presets:
        raise ValueError(f"unknown quality {quality!r}; expected one of {', '.join(presets)}")
    if options is not None and not isinstance(options, dict):
        raise ValueError(f"options must be a dict of FitOptions fields, got {type(options).__name__}")
    merged = {k: dict(v) if isinstance(v, dict) else v for k, v in presets[quality].items()}
    for k, v in (options or {}).items():
        merged[k] = {**merged.get(k, {}), **v} if isinstance(v, dict) else v
    return merged


DETECT_SHARE = 0.4  # of a fit_video's progress bar: detection runs at about the 2D fit's pace per frame


def describe_progress(report: dict) -> str:
    """A progress report of fit_joints3d (or fit_video) in words, e.g. "initialiser, part 1 of 3"."""
    if report["stage"] == "detect":
        of = f" of {report['frames']}" if report.get("frames") else ""
        return f"detecting the person, frame {report['frame']}{of}"
    mirror = "mirror image, " if report.get("pass") == 1 else ""  # the second fit of quality high
    if report["stage"] == 0:
        part = f", part {report['batch'] + 1} of {report['batches']}" if report["batches"] > 1 else ""
        return f"{mirror}initialiser{part}"
    what = "warm-up" if report["stage"] == 1 else "rollout"
    batch = f"windows batch {report['batch'] + 1}/{report['batches']}, " if report["batches"] > 1 else ""
    return f"{mirror}{batch}{what}, iteration {report['iteration']}, cost {report['cost']:.4g}"


def progress_fraction(report: dict, options: dict | None = None) -> float:
    """About how much of a fit is done (0 to 1) at a progress report, for a progress bar: the
    initialiser counts as its first 30%, the rollout batches share the rest; in a fit_video,
    detection comes first, with DETECT_SHARE of the bar."""
    if report["stage"] == "detect":
        return DETECT_SHARE * min(1.0, report["frame"] / report["frames"]) if report.get("frames") else 0.0
    fraction = (report.get("pass", 0) + _fit_fraction(report, options or {})) / report.get("passes", 1)
    return DETECT_SHARE + (1 - DETECT_SHARE) * fraction if report.get("video") else fraction


def _fit_fraction(report: dict, o: dict) -> float:
    if report["stage"] == 0:
        return 0.3 * report["batch"] / max(1, report["batches"])
    # The solve's iterations: FitReport's budget, else the options'.
    budget = max(1, report.get("iterations") or o.get("iterations" if report["stage"] == 2 else "warmup_iterations", 1))
    # The warm-up solves (all but a batch's last, FitReport's stage_index of stages) share a quarter.
    warmups = report.get("stages", 1) - 1
    warmup = 0.25 if warmups > 0 else 0.0
    if report["stage"] == 1:
        within = warmup * min(1.0, (report.get("stage_index", 0) + min(1.0, report["iteration"] / budget)) / max(1, warmups))
    else:
        within = warmup + (1 - warmup) * min(1.0, report["iteration"] / budget)
    return min(1.0, 0.3 + 0.7 * (report["batch"] + within) / max(1, report["batches"]))


def fit_joints3d(joints, fps: float = 30.0, ground=(0.0, 0.0, 1.0, 0.0), prior: str = "grammar",
                 seed: int = 0, options: dict | None = None,
                 progress: Callable[[dict], object] | None = None, cancel=None,
                 quality: str = "standard") -> FitResult:
    """Fits clean motion to a track of 3D joints (T x 22 x 3 in metres, z up, NaN where missing).

    ground: the known plane n.p + d = 0 (default z = 0), or "estimate" for a level floor found
    under the track (estimate_ground). prior: "grammar" (the ground-aware prior), "humor" (the
    baseline) or "none" (the initialiser alone). seed: the fit is deterministic; the seed (a whole
    number, or None) is recorded in the result (FitResult.seed, the file's `seed`). quality: a
    preset of QUALITY ("high" fits the track and its mirror image and averages the two,
    _mirrored_average); options: FitOptions fields laid over it (window, overlap, iterations,
    lbfgs_rank, warmup_frames, warmup_iterations, batch_windows, weights={...}, init={...}), and
    mirrored_average=True/False. Raises ValueError with what is wrong for bad input."""
    seed = _check_seed(seed)
    a = limits.check_joints(joints)
    fps = limits.check_fps(fps)
    limits.check_frames(len(a), "joints")
    limits.check_resampled_frames(len(a), fps, FIT_RATE, "joints")
    g = estimate_ground(a, fps) if isinstance(ground, str) and ground == "estimate" else limits.check_ground(ground)
    options = fit_options(quality, options)
    model, pose = load_prior(prior)
    T_in = len(a)
    track = a if abs(fps - FIT_RATE) < 1e-9 or T_in < 2 else _resample_track(a, fps)

    mirrored = bool(options.pop(MIRRORED_AVERAGE, False))
    passes = 2 if mirrored else 1
    r = _native.fit_joints3d(model, pose, track, g, options, _native_callback(progress, cancel, 0, passes))
    if mirrored and not r["cancelled"]:
        other = _native.fit_joints3d(model, pose, _mirror_joints(track), g * [-1.0, 1.0, 1.0, 1.0], options,
                                     _native_callback(progress, cancel, 1, passes))
        # Cancelled during the mirror image's fit: the result is the first fit's, marked cancelled.
        r = dict(r, cancelled=True) if other["cancelled"] else _mirrored_average(r, other, pose, g, options)
    return _result(r, fps, T_in, resampled=track is not a, ground=g, prior=prior, seed=seed)


def _mirror_joints(joints: np.ndarray) -> np.ndarray:
    """Joints (T x 22 x 3) mirrored as _native.mirror mirrors a clip: x negated, left and right swapped."""
    from .lifter import MIRROR
    out = np.array(joints, np.float64)[:, MIRROR]
    out[..., 0] *= -1.0
    return out


# The mirrored average's joints are put back on a skeleton by the initialiser run as inverse
# kinematics: it then trusts the joints to 5 mm (against the 4 cm of noisy capture) and comes
# within 1 mm of them. The two fits' rotations cannot be averaged themselves: fitted on slightly
# different skeletons, they differ by 5 to 18 degrees per joint where the joints agree to 1 cm.
MIRRORED_IK = {"joint_sigma": 0.005, "max_iterations": 20}


def _mirrored_average(r: dict, other: dict, pose, ground: np.ndarray, options: dict) -> dict:
    """A native fit's dict r averaged with `other`, the fit of r's track mirrored (_mirror_joints):
    other's joints are mirrored back and averaged with r's, and the motion is the initialiser's fit
    to that average (MIRRORED_IK), then cleaned where it touches the ground as the fit cleans its
    own (FitOptions::clean_contacts); the contact probabilities are the means. A window counts as
    kept only where both fits kept it, with the mirrored fit's reason where r kept its own; the
    costs and iterations are r's, the timings the sums (timings["mirrored_average"] the averaging's
    own, in the total)."""
    start = time.perf_counter()
    joints = 0.5 * (np.asarray(r["clip"].joints) + _mirror_joints(np.asarray(other["clip"].joints)))
    contacts = 0.5 * (np.asarray(r["contacts"]) + _native.mirror_contacts(np.asarray(other["contacts"], np.float64)))
    # In the ground's frame and at the size the fit cleans at (FitOptions::normalise_size).
    to_plane = _native.plane_frame(ground)
    R, t = to_plane[:3, :3], to_plane[:3, 3]
    s = float(r["body_scale"])
    clip = _native.fit_initial((joints @ R.T + t) / s, r["clip"].fps, pose, MIRRORED_IK)["clip"]
    if options.get("clean_contacts", True):
        clip = _native.clean_contacts(clip, contacts, options.get("cleanup", {}))
    clip = _moved(_native.MotionClip(clip.fps, np.asarray(clip.offsets) * s, np.asarray(clip.trans) * s,
                                     np.asarray(clip.rotations)), R.T, -R.T @ t)
    kept = [x and y for x, y in zip(r["window_kept"], other["window_kept"])]
    reasons = [ra if not ka else ("mirrored image: " + rb if not kb else ra)
               for ra, rb, ka, kb in zip(r["window_reason"], other["window_reason"], r["window_kept"], other["window_kept"])]
    timings = {k: r["timings"][k] + other["timings"].get(k, 0.0) for k in r["timings"]}
    timings["mirrored_average"] = time.perf_counter() - start  # the average's inverse kinematics and clean-up
    timings["total"] += timings["mirrored_average"]
    return dict(r, clip=clip, contacts=contacts, window_kept=kept, window_reason=reasons, timings=timings,
                fallbacks=sum(not k for k in kept))


def _moved(clip, R: np.ndarray, t: np.ndarray):
    """The clip moved rigidly, p -> R p + t: its root position and rotation (fit.cpp's `moved`)."""
    rotations = np.array(clip.rotations, np.float64)
    rotations[:, 0] = [_native.log_so3(R @ _native.exp_so3(w)) for w in rotations[:, 0]]
    return _native.MotionClip(clip.fps, np.asarray(clip.offsets), np.asarray(clip.trans) @ R.T + t, rotations)


def _check_seed(seed) -> int | None:
    """The seed to record: None or a whole number (ValueError otherwise)."""
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be a whole number, got {seed!r}")
    return int(seed)


def _native_callback(progress, cancel, fit_pass: int = 0, passes: int = 1):
    """The native fits' callback: cancel's flag stops it, progress sees each report (with the
    fit's pass and passes where it fits twice, MIRRORED_AVERAGE)."""
    def callback(report: dict) -> bool:
        if cancel is not None and cancel.is_set():
            return False
        if progress is not None:
            return progress(dict(report, **{"pass": fit_pass, "passes": passes}) if passes > 1 else report) is not False
        return True
    return callback


def _result(r: dict, fps: float, T_in: int, resampled: bool, ground: np.ndarray, prior: str, seed: int | None,
            **camera) -> FitResult:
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
        window_reason=tuple(r["window_reason"]), window_termination=tuple(r["window_termination"]),
        window_iterations=np.array(r["window_iterations"], dtype=np.int64),
        window_initial_cost=np.array(r["window_initial_cost"], dtype=np.float64),
        window_final_cost=np.array(r["window_final_cost"], dtype=np.float64), seed=seed, **camera)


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
    width, height = check_image_size(image_size)
    return np.asarray(_native.default_intrinsics(width, height))


def fit_keypoints2d(keypoints, fps: float | None = None, intrinsics=None, image_size=None,
                    height: float | None = None, prior: str = "grammar", options: dict | None = None,
                    progress: Callable[[dict], object] | None = None, cancel=None, quality: str = "standard",
                    optimise_ground: bool = True, confidence=None, weights=None, seed: int | None = 0,
                    lifter="auto") -> FitResult:
    """Fits 3D motion, the ground plane and the camera's pose to a 2D keypoint track from a static
    camera (the ground unknown).

    keypoints: a Keypoints2D (read_keypoints), or T x 22 x 2 pixels with `confidence` (T x 22) and
    `weights` (22). fps: the track's rate (default the Keypoints2D's, else 30). The camera:
    `intrinsics` (fx, fy, cx, cy, or a 3 x 3 K), else the default for `image_size` (W, H; the
    Keypoints2D's if it knows it). height: the person's height in metres, which fixes the
    monocular scale (default: the training data's mean body, 1.48 m by skeleton_height). prior, quality, options, progress and cancel as fit_joints3d's
    (options' "init2d" holds the 2D initialiser's fields; "lifted_weight", default 3, weighs the
    lifted pose in the rollout fit against the keypoints, 0 drops it). optimise_ground False keeps the first
    estimate of the ground. The result is in a world with the ground at z = 0 and the camera
    looking along +y; camera_K, camera_R, camera_t place the camera, ground_camera and
    initial_ground_camera are the fitted and the first ground in the camera's frame. seed as
    fit_joints3d's (recorded). lifter: the 2D-to-3D lifter whose pose and up direction guide the
    initialiser and the first ground estimate: "auto" (the shipped ones, shipped_lifters(), or none
    with a warning where they are missing), a weight file's path or a list of them (their lifts
    averaged), or None / "none" (off); the result's `lifter` records which (paths joined by grammar.lifter.SEPARATOR). Without intrinsics and with a lifter, the focal length is the one of
    grammar.lifter.FOCAL_FACTORS (times the image's larger side) under which the lifted track
    reprojects best, weighed against a typical lens (grammar.lifter.choose_focal); the result's
    `focal` says where camera_K's came from ("given", "lifter" or "image size"). Where the lifted
    person sits or crouches in more than half of the frames (the result's `seated_share`), a
    RuntimeWarning says that the ground is less sure (grammar.lifter.seated_note). Raises ValueError."""
    seed = _check_seed(seed)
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
    opts = fit_options(quality, options, keypoints=True)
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
    lifter_path = _lifter_paths(lifter)
    focal = "given" if intrinsics is not None else "image size"
    if intrinsics is None and lifter_path:
        from . import lifter as lifter_module
        choice = lifter_module.choose_focal(points, conf, check_image_size(image_size), lifter_path, w)
        if choice["chosen"]:
            K, focal = choice["K"], "lifter"
    lifted = _lift(lifter_path, points, conf, K, w) if lifter_path else None
    seated = _lifter_module().seated_share(lifted["joints"]) if lifted is not None else None
    note = _lifter_module().seated_note(seated)
    if note:
        warnings.warn(note, RuntimeWarning, stacklevel=2)
    r = _native.fit_keypoints2d(model, pose, points, conf, w, K, opts, _native_callback(progress, cancel), lifted)
    return _result(r, fps, T_in, resampled, ground=np.array([0.0, 0.0, 1.0, 0.0]), prior=prior, seed=seed,
                   lifter=_lifter_module().SEPARATOR.join(lifter_path) if lifter_path else "none", focal=focal,
                   seated_share=seated,
                   camera_K=np.asarray(r["camera_K"]), camera_R=np.asarray(r["camera_R"]),
                   camera_t=np.asarray(r["camera_t"]).reshape(3), ground_camera=np.asarray(r["ground_camera"]),
                   initial_ground_camera=np.asarray(r["initial_ground_camera"]))


def _lifter_module():
    from . import lifter  # imported on use: it loads the native lifter bindings' helpers
    return lifter


def shipped_lifters() -> list[str]:
    """The shipped lifter weight files (grammar.lifter.SHIPPED in models_dir()) that are there."""
    return [p for p in (os.path.join(models_dir(), n) for n in _lifter_module().SHIPPED) if os.path.exists(p)]


def _lifter_paths(lifter) -> list[str] | None:
    """The lifter weight files a 2D fit uses (fit_keypoints2d's `lifter`), or None."""
    if lifter is None or (isinstance(lifter, str) and lifter == "none"):
        return None
    if isinstance(lifter, str) and lifter == "auto":
        paths = shipped_lifters()
        missing = [n for n in _lifter_module().SHIPPED if os.path.join(models_dir(), n) not in paths]
        if paths and missing:
            warnings.warn(f"{', '.join(missing)} missing from {models_dir()}: the 2D fit lifts with "
                          f"{', '.join(os.path.basename(p) for p in paths)} alone", RuntimeWarning, stacklevel=3)
        if paths:
            return paths
        warnings.warn(f"no lifter in {models_dir()}: the 2D initialiser runs without its 3D pose and the first "
                      "ground comes from the legs' direction", RuntimeWarning, stacklevel=3)
        return None
    paths = [lifter] if isinstance(lifter, (str, os.PathLike)) else list(lifter)
    for p in paths:
        if not isinstance(p, (str, os.PathLike)):
            raise ValueError(f"lifter {p!r}: expected a .grmw path (or 'auto', 'none', or a list of paths)")
        if not os.path.exists(p):
            raise ValueError(f"lifter {os.fspath(p)!r}: no such weight file (expected 'auto', 'none', a .grmw path "
                             "or a list of them)")
    if not paths:
        raise ValueError("lifter: an empty list (expected 'auto', 'none', a .grmw path or a list of them)")
    return [os.fspath(p) for p in paths]


def _lift(path: list, points: np.ndarray, confidence: np.ndarray, K: np.ndarray, weights: np.ndarray) -> dict:
    from . import lifter
    return lifter.lift(points, confidence, K, path, weights=weights)


def fit_video(video, person="auto", start: int = 0, end: int | None = None, every: int = 1,
              keypoints_out: str | None = None, fps: float | None = None, intrinsics=None,
              height: float | None = None, prior: str = "grammar", options: dict | None = None,
              progress: Callable[[dict], object] | None = None, cancel=None, quality: str = "standard",
              seed: int | None = 0) -> FitResult:
    """Detects one person in a video from a static camera (grammar.detect: person, start, end,
    every; the keypoints also written to keypoints_out when given) and fits them
    (fit_keypoints2d: fps, default the video's / every; intrinsics, default from the frame size;
    height, prior, options, quality, seed). progress gets detect's reports as {"stage": "detect",
    "frame", "frames"}, then the fit's with "video": True (progress_fraction puts both on one
    bar). cancel stops either: during detection DetectionCancelled is raised (nothing written),
    during the fit the result comes back with cancelled set, as fit_keypoints2d's."""
    from .detector import detect

    def detected(report: dict):
        return progress(dict(report, stage="detect")) if progress is not None else True

    def fitting(report: dict):
        return progress(dict(report, video=True)) if progress is not None else True

    kp = detect(video, out=keypoints_out, person=person, every=every, start=start, end=end, progress=detected,
                cancel=cancel)
    return fit_keypoints2d(kp, fps=fps, intrinsics=intrinsics, height=height, prior=prior, options=options,
                           progress=fitting, cancel=cancel, quality=quality, seed=seed)
