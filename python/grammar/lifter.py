"""The 2D-to-3D lifter (native/include/grammar/lifter.h) at inference: loading a weight file and
lifting a keypoint track. Its training is grammar.lifter_train.

    >>> from grammar import lifter
    >>> lifted = lifter.lift(points, confidence, K, "models/lifter.grmw")   # joints, depth, up, contacts
"""
from __future__ import annotations

import os

import numpy as np

from . import _native

_LOADED: dict = {}


def load(path: str):
    """The lifter of a weight file, loaded once per process and file version (grammar.api finds
    the shipped one)."""
    path = os.fspath(path)
    key = (os.path.abspath(path), os.stat(path).st_mtime_ns)
    if key not in _LOADED:
        _LOADED[key] = _native.Lifter.load(path)
    return _LOADED[key]


def lift(points: np.ndarray, confidence: np.ndarray, K: np.ndarray, path,
         weights: np.ndarray | None = None, upright: bool = True, mirrored: bool | None = None,
         centred: bool | None = None) -> dict:
    """A keypoint track (T x 22 x 2 pixels, T x 22 confidences) lifted by the lifter at `path` (a
    weight file, or several whose lifts are averaged as _average does):
    dict of joints T x 22 x 3 (root-relative, camera frame, m), depth T (m), up T x 3, contacts
    T x 9, and roll (degrees: how far the keypoints were turned, see upright). weights (22, as
    grammar.read_keypoints gives them): joints of weight 0 have no detector counterpart and are
    shown to the lifter as missing, as in its training. upright: where the body's axis leans in
    the picture by more than TRAINED_ROLL_DEG, the keypoints are first turned about the principal
    point by the excess, and the lifted joints and up direction turned back (a turn of the camera
    about its optical axis, exact for square pixels): the lifter was trained on cameras rolled by
    at most that much, and a camera mounted on a slant is rolled by far more. Within the range the
    keypoints are left as they are: there the lean tells the lifter about the camera (turning every
    track upright made the up direction 0.4 degrees worse on validation views). mirrored: also lift
    the track mirrored about the principal point's column (left and right swapped, as the training's
    mirroring shows it), mirror that result back and average the two; None: MIRRORED_AVERAGE.
    centred: lift the track as a camera turned about its centre to look at the body would see it
    (_centring; exact for a pinhole), and turn the result back; None: CENTRED."""
    confidence = np.asarray(confidence, float)
    if weights is not None:
        confidence = np.where(np.asarray(weights, float)[None, :] > 0, confidence, 0.0)
    lean = body_roll(points, confidence, K) if upright else 0.0
    roll = np.sign(lean) * max(0.0, abs(lean) - np.radians(TRAINED_ROLL_DEG))
    turned = _turn(points, K, -roll)
    paths = [path] if isinstance(path, (str, os.PathLike)) else list(path)
    if not paths:
        raise ValueError("lift: no lifter weight file given (grammar.shipped_lifters() lists the shipped ones)")
    K = np.asarray(K, float)
    R = _centring(turned, confidence, K) if (CENTRED if centred is None else centred) else np.eye(3)
    view = _view_through(turned, K, R)
    x = _native.lifter_input(view, confidence, K)
    lifts = [_lift_once(x, p) for p in paths]
    if MIRRORED_AVERAGE if mirrored is None else mirrored:
        x = _native.lifter_input(_mirror_points(view, K)[:, MIRROR], confidence[:, MIRROR], K)
        lifts += [_mirror(_lift_once(x, p)) for p in paths]
    out = _average(lifts) if len(lifts) > 1 else lifts[0]
    if not np.array_equal(R, np.eye(3)):  # back from the camera turned toward the body
        out["depth"] = out["depth"] * _depth_factor(view, confidence, K, R)
        out["joints"] = out["joints"] @ R
        out["up"] = out["up"] @ R
    if roll:
        c, s = np.cos(roll), np.sin(roll)
        Q = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # the turn back, about the optical axis
        out["joints"] = out["joints"] @ Q.T
        out["up"] = out["up"] @ Q.T
    out["roll"] = float(np.degrees(roll))
    return out


def _centring(points: np.ndarray, confidence: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The rotation (camera frame to a virtual camera's) that turns the camera about its centre,
    the shortest way, to look along the ray of the body's centre (the median over frames of each
    frame's confidence-weighted keypoint mean). The lifter's cameras looked at the person, so in
    its training where the body sits in the picture told the camera's pitch; a webcam above a
    seated person sees them low in the picture without looking down (docs/MODEL.md "Centred lift")."""
    centres, seen = _keypoint_centres(points, confidence, K)
    if not seen.any():
        return np.eye(3)
    d = np.array([*np.median(centres[seen], axis=0), 1.0])
    d /= np.linalg.norm(d)
    axis = np.cross(d, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), d[2]
    if s < 1e-12:
        return np.eye(3)
    X = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]) / s
    return np.eye(3) + s * X + (1.0 - c) * X @ X  # Rodrigues: d to the optical axis


def _view_through(points: np.ndarray, K: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Pixels as the camera turned by R (camera frame to the turned one's) sees them."""
    if np.array_equal(R, np.eye(3)):
        return np.asarray(points, float)
    p = _normalised(points, K)
    h = np.concatenate([p, np.ones(p.shape[:-1] + (1,))], axis=-1) @ R.T
    return h[..., :2] / h[..., 2:3] * K[[0, 1], [0, 1]] + K[:2, 2]


def _depth_factor(view: np.ndarray, confidence: np.ndarray, K: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Per frame, the real camera's depth of a point over the turned camera's, along the ray of
    the frame's keypoint centre in the turned view (the pelvis, which the depth is of, is near it;
    the optical axis where a frame shows nothing)."""
    centres, _ = _keypoint_centres(view, confidence, K)
    return (np.concatenate([centres, np.ones((len(centres), 1))], axis=1) @ R)[:, 2]


def _keypoint_centres(points: np.ndarray, confidence: np.ndarray, K: np.ndarray):
    """(T x 2, T): each frame's confidence-weighted keypoint mean in normalised camera coordinates
    (0 where the frame shows nothing), and which frames show something."""
    p = _normalised(points, K)
    w = np.where(np.isfinite(p).all(axis=-1), np.asarray(confidence, float), 0.0)
    total = w.sum(axis=1)
    seen = total > 0
    centres = (np.nan_to_num(p) * w[..., None]).sum(axis=1) / np.where(seen, total, 1.0)[:, None]
    return centres, seen


def _lift_once(x: np.ndarray, path: str) -> dict:
    """One lifter's lift of a track's lifter_input x."""
    return {k: np.asarray(v) for k, v in load(path).lift(x).items()}


# Each joint's mirror partner: left and right swapped.
MIRROR = np.array([_native.JOINT_NAMES.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_"))
                   for n in _native.JOINT_NAMES])


def _mirror_points(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels mirrored about the principal point's column: the picture a mirrored world gives."""
    out = np.array(points, float)
    out[..., 0] = 2 * K[0, 2] - out[..., 0] + 2 * K[0, 1] / K[1, 1] * (out[..., 1] - K[1, 2])  # skew kept
    return out


def _mirror(lifted: dict) -> dict:
    """A lift of the mirrored track brought back: the camera's x negated, left and right swapped."""
    flip = np.array([-1.0, 1.0, 1.0])
    return dict(lifted, joints=lifted["joints"][:, MIRROR] * flip, up=lifted["up"] * flip,
                contacts=np.asarray(_native.mirror_contacts(lifted["contacts"])))


def _average(lifts: list) -> dict:
    """Lifts of one track averaged: joints and contact probabilities by their means, the depth by
    its geometric mean, the up direction by its normalised mean."""
    up = np.mean([a["up"] for a in lifts], axis=0)
    return dict(joints=np.mean([a["joints"] for a in lifts], axis=0),
                depth=np.exp(np.mean([np.log(a["depth"]) for a in lifts], axis=0)),
                up=up / np.maximum(np.linalg.norm(up, axis=-1, keepdims=True), 1e-12),
                contacts=np.mean([a["contacts"] for a in lifts], axis=0))


# The shipped lifters (grammar.api.shipped_lifters finds them in models/): one recipe, seeds 1 and 2
# (scripts/train_lifter.sh); a fit averages their lifts (docs/MODEL.md "Lifter").
SHIPPED = ("lifter.grmw", "lifter_2.grmw")
SEPARATOR = " + "  # between the weight files a FitResult's `lifter` names
MIRRORED_AVERAGE = True  # lift() averages each track's lift with its mirrored one's (docs/MODEL.md "Lifter")
CENTRED = True  # lift() lifts through a camera turned to look at the body (docs/MODEL.md "Centred lift")
TRAINED_ROLL_DEG = 10.0  # the training cameras' largest roll (eval/video.random_camera)
_HIPS, _ANKLES, _SHOULDERS = (1, 2), (7, 8), (16, 17)
_NECK, _LEG_CHAINS = 12, ((1, 4, 7), (2, 5, 8))  # hip, knee, ankle


# A lifted body sits or crouches where both thighs are this far off the trunk's downward direction
# (hip flexion) and both knees bent this far. On 38 test clips through the benchmark's cameras, no
# frame of the clips standing, walking or dancing is so, and 83% of the frames of the same clips
# re-posed seated (grammar.seated; 32 of the 38 clips past SEATED_WARN_SHARE); caliscope's seated
# person 100% and 70% in its two views. A jump's crouches count too: CMU 01_01's true joints 32%.
SEATED_HIP_DEG, SEATED_KNEE_DEG = 40.0, 45.0
SEATED_WARN_SHARE = 0.5  # of the frames: past it, a fit says that its ground is less sure (seated_note)
SEATED_NOTE_START = "the person sits or crouches"


def seated_share(joints: np.ndarray) -> float:
    """The share of frames (lifted joints T x 22 x 3, root-relative, any frame) whose body sits or
    crouches (SEATED_HIP_DEG, SEATED_KNEE_DEG): a posture the lifters hardly saw in training."""
    j = np.asarray(joints, float)
    if len(j) == 0:
        return 0.0
    unit = lambda v: v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)  # noqa: E731
    down = unit(j[:, 0] - j[:, _NECK])
    bent = np.ones(len(j), bool)
    for hip, knee, ankle in _LEG_CHAINS:
        thigh, shin = unit(j[:, knee] - j[:, hip]), unit(j[:, ankle] - j[:, knee])
        bent &= np.degrees(np.arccos(np.clip((thigh * down).sum(-1), -1.0, 1.0))) > SEATED_HIP_DEG
        bent &= np.degrees(np.arccos(np.clip((thigh * shin).sum(-1), -1.0, 1.0))) > SEATED_KNEE_DEG
    return float(bent.mean())


def seated_note(share: float | None) -> str | None:
    """What a fit says when its person sits or crouches in more than SEATED_WARN_SHARE of the
    frames (share: FitResult.seated_share), else None."""
    if share is None or share <= SEATED_WARN_SHARE:
        return None
    return (f"{SEATED_NOTE_START} in {100 * share:.0f}% of the frames, which the lifters hardly saw in "
            "training: the ground may be far off (16.7 degrees on average on seated test clips, 2.1 standing; "
            "docs/RESULTS.md \"Seated bodies\"), so check it from the side")


def body_roll(points: np.ndarray, confidence: np.ndarray, K: np.ndarray) -> float:
    """The angle (radians, clockwise in the picture) by which the camera looks rolled: of the
    body's two axes, the legs (the ankles' midpoint to the hips') and the spine (the hips' midpoint
    to the shoulders'), the one nearer the image's vertical, each the median over the frames that
    show it, in normalised camera coordinates; 0 where fewer than 10 frames show either. A rolled
    camera leans both; a seated or crouching body leans its legs only (caliscope's seated person:
    legs 38 and 34 degrees, spine 7 and 10, where the triangulated spine is rolled by 3 and 9 in
    those cameras), and a body bending over its spine only. Where the body leans against a
    camera's roll the nearer axis can undo it (legs seated at +38 degrees in a camera rolled by -30
    read 8 degrees, the spine -23): such a view is not turned and is lifted at a roll the lifter
    was not trained on."""
    p = _normalised(points, K)
    seen = np.asarray(confidence) > 0
    rolls = []
    for low, high in ((_ANKLES, _HIPS), (_HIPS, _SHOULDERS)):
        ok = seen[:, low].all(axis=1) & seen[:, high].all(axis=1)
        if ok.sum() >= 10:
            axis = p[ok][:, high].mean(axis=1) - p[ok][:, low].mean(axis=1)
            rolls.append(float(np.median(np.arctan2(axis[:, 0], -axis[:, 1]))))
    return min(rolls, key=abs) if rolls else 0.0


def _normalised(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    return (np.asarray(points, float) - K[:2, 2]) / K[[0, 1], [0, 1]]


def _turn(points: np.ndarray, K: np.ndarray, angle: float) -> np.ndarray:
    """Pixels turned by `angle` (radians, clockwise in the picture) about the principal point."""
    if not angle:
        return np.asarray(points, float)
    c, s = np.cos(angle), np.sin(angle)
    n = _normalised(points, K) @ np.array([[c, s], [-s, c]])
    return n * K[[0, 1], [0, 1]] + K[:2, 2]


# Candidate focal lengths where none is given, times the image's larger side: from a wide phone
# lens (0.45: 96 degrees across) to a short telephoto (1.4: 39 degrees), each a third longer
# than the one before. The default without a lifter is 1.0 (grammar._native.default_intrinsics).
FOCAL_FACTORS = (0.45, 0.6, 0.8, 1.05, 1.4)
# The reprojection tells focal lengths apart only weakly, so the choice also leans toward the
# lens most footage is shot with: a phone's main camera or a webcam, about 26 mm equivalent, or
# 0.73 times the larger side (69 degrees across). choose_focal minimises
# log(score) + FOCAL_PRIOR_WEIGHT * log(f / (FOCAL_TYPICAL * side))^2. On 40 validation views
# (true lenses 0.42 to 1.04 times the side) the pick is off by e^0.20 on average with the prior
# and e^0.23 without; always taking 0.73 is off by e^0.24 (python -m grammar.eval.focal).
FOCAL_TYPICAL = 0.73
FOCAL_PRIOR_WEIGHT = 0.5
FOCAL_SCORED_FRAMES = 600  # the focal length is scored on at most this many frames, the middle ones


def reprojection_score(points: np.ndarray, confidence: np.ndarray, K: np.ndarray, lifted: dict,
                       weights: np.ndarray | None = None) -> float:
    """How well a lifted track, each frame moved by its best translation, reprojects onto its
    keypoints through K: the median over frames of the median joint's reprojection error, as a
    share of the person's height in the picture. The lifter's pose depends on the focal length it
    is told; under the wrong one its perspective does not match the picture's."""
    X = np.asarray(lifted["joints"], float)
    seen = np.asarray(confidence) > 0
    if weights is not None:
        seen &= np.asarray(weights)[None, :] > 0
    x, y = np.moveaxis(_normalised(points, K), -1, 0)
    errors = []
    for t in np.flatnonzero(seen.sum(axis=1) >= 6):
        m = seen[t]
        n = int(m.sum())
        # x (Z + tz) = X + tx and y (Z + tz) = Y + ty: linear in the translation (tx, ty, tz)
        A = np.zeros((2 * n, 3))
        A[0::2, 0], A[0::2, 2] = -1.0, x[t, m]
        A[1::2, 1], A[1::2, 2] = -1.0, y[t, m]
        b = np.empty(2 * n)
        b[0::2] = X[t, m, 0] - x[t, m] * X[t, m, 2]
        b[1::2] = X[t, m, 1] - y[t, m] * X[t, m, 2]
        P = X[t, m] + np.linalg.lstsq(A, b, rcond=None)[0]
        if (P[:, 2] <= 0).any():
            errors.append(np.inf)
            continue
        uv = P[:, :2] / P[:, 2:] * K[[0, 1], [0, 1]] + K[:2, 2]
        size = max(np.ptp(points[t, m, 1]), np.ptp(points[t, m, 0]), 1.0)
        errors.append(np.median(np.linalg.norm(uv - points[t, m], axis=1)) / size)
    return float(np.median(errors)) if errors else np.inf


def choose_focal(points: np.ndarray, confidence: np.ndarray, image_size, path,
                 weights: np.ndarray | None = None, factors=FOCAL_FACTORS) -> dict:
    """The focal length, among `factors` times the image's larger side, under which the lifter's
    track reprojects best onto the keypoints (reprojection_score), weighed against the typical lens
    (FOCAL_TYPICAL, FOCAL_PRIOR_WEIGHT), for a camera whose intrinsics are unknown (the principal
    point at the image's centre). Scored on the middle FOCAL_SCORED_FRAMES frames. Returns
    dict(focal px, K, candidates px, scores, chosen); path as lift's. Where no frame shows six joints, no candidate
    scores and the focal length is the larger side (chosen False)."""
    width, height = (float(v) for v in image_size)
    T = len(points)
    first = max(0, (T - FOCAL_SCORED_FRAMES) // 2)
    span = slice(first, first + FOCAL_SCORED_FRAMES)
    p, c = np.asarray(points, float)[span], np.asarray(confidence, float)[span]
    centred = lambda f: np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])  # noqa: E731
    candidates = [f * max(width, height) for f in factors]
    scores = [reprojection_score(p, c, centred(f), lift(p, c, centred(f), path, weights), weights) for f in candidates]
    chosen = bool(np.isfinite(scores).any())
    typical = FOCAL_TYPICAL * max(width, height)
    costs = np.log(np.maximum(scores, 1e-12)) + FOCAL_PRIOR_WEIGHT * np.log(np.asarray(candidates) / typical) ** 2
    costs = np.where(np.isfinite(costs), costs, np.inf)
    f = candidates[int(np.argmin(costs))] if chosen else max(width, height)
    return dict(focal=f, K=centred(f), candidates=candidates, scores=scores, chosen=chosen)
