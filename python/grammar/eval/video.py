"""`grammar eval video`: the paper's RGB setting (Table 3) on our test split, with the ground unknown.

Each 90-frame test clip (30 Hz) is seen by a random static camera: height 0.5 to 2.5 m, pitch -30
to +20 degrees, roll up to 10 degrees, 2 to 8 m from the person, focal length 800 to 2000 px at
1920 x 1080, placed so that the person stays in the picture. The SMPL joints are projected with
detector-like noise: Gaussian 3 to 8 px (per clip), 5% outliers (20 to 150 px off), 3% of the
keypoints and 2% of the frames dropped, confidences 0.6 to 1 (outliers 0.3 to 0.9), and the
OpenPose BODY_25 joint weights (keypoints.mapping: no spine or collars, hips and toes at half
weight). Rows: the 2D initialiser (on its first ground estimate) without the lifter and with it
(the shipped lifters, grammar.shipped_lifters()), the HuMoR baseline and GraMMaR, all through
grammar.fit_keypoints2d with the same seed. Metrics, per clip then averaged:

  normal     angle between the fitted ground normal and the true one, in the camera (degrees);
             mean, median and worst 1% over the clips
  height     camera height error (m)
  W-MPJPE    world joint error after a rigid alignment of the first frame's joints (mm)
  PA-MPJPE   joint error after a per-frame similarity (Procrustes) alignment (mm)
  accel      mean |a| of joint accelerations (mm / frame^2; the truth's row for reference)
  skating    mean horizontal toe speed where the labels say the toe touches the floor (cm/s)
  lean       mean over frames of |the torso's forward lean - the truth's| (metrics.torso_lean_deg),
             each above its own ground: what a side view shows (degrees)

The hardest 20% of clips are those where the initialiser's ground normal is furthest off. Each
prior's "kept" is the share of clips where no rollout window fell back to the initialiser.
--height gives every fit the person's true height (the truth's skeleton), which fixes the monocular
scale; without it each fit has the default body's size. --seated re-poses every clip as a person
seated on a chair (grammar.seated: the upper body moving as it did, the feet on the floor): the
training data holds hardly any seated bodies.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from .. import _native, api
from ..io.keypoints import mapping
from ..seated import seated
from . import metrics
from .harness import benchmark

WIDTH, HEIGHT = 1920, 1080
SEATED_STREAM = 7  # the first word of --seated's SeedSequences (seated, clip seed)
ROWS = ("truth", "initialiser_no_lifter", "initialiser", "humor", "grammar")
NAMES = dict(truth="ground truth", initialiser_no_lifter="initialiser without the lifter",
             initialiser="initialiser (2D fit + first ground estimate)", humor="HuMoR baseline", grammar="GraMMaR")


def look_rotation(forward: np.ndarray, pitch: float, roll: float) -> np.ndarray:
    """World-to-camera rotation (OpenCV axes) of a camera whose optical axis has the horizontal
    direction `forward`, tilted up by `pitch` and rolled by `roll` (radians); world z is up."""
    f = np.array([forward[0], forward[1], 0.0])
    f /= np.linalg.norm(f)
    z = np.cos(pitch) * f + np.sin(pitch) * np.array([0.0, 0.0, 1.0])
    x = np.cross(f, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    return np.stack([x, y, z])


def project(joints: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray):
    """(pixels T x J x 2, depths T x J) of world joints."""
    c = joints @ R.T + t
    uv = c @ K.T
    return uv[..., :2] / uv[..., 2:3], c[..., 2]


# The benchmark's cameras (module text): each a uniform range, metres, degrees and pixels, and the
# picture's size (width, height), its principal point at the centre.
CAMERA_RANGES = dict(height=(0.5, 2.5), distance=(2.0, 8.0), pitch=(-30.0, 20.0), roll=(-10.0, 10.0),
                     focal=(800.0, 2000.0), size=(WIDTH, HEIGHT))


def random_camera(rng: np.random.Generator, joints: np.ndarray, attempts: int = 200,
                  ranges: dict = CAMERA_RANGES) -> dict:
    """A camera from `ranges` (the benchmark's by default) that sees the whole clip: every joint at
    least 0.5 m in front and at least 97% of the joint projections inside the image."""
    centre = joints[:, 0, :2].mean(axis=0)
    r = ranges
    W, H = r["size"]
    for _ in range(attempts):
        h, dist = rng.uniform(*r["height"]), rng.uniform(*r["distance"])
        pitch, roll = np.radians(rng.uniform(*r["pitch"])), np.radians(rng.uniform(*r["roll"]))
        focal, azimuth = rng.uniform(*r["focal"]), rng.uniform(0.0, 2 * np.pi)
        C = np.array([*(centre + dist * np.array([np.cos(azimuth), np.sin(azimuth)])), h])
        R = look_rotation(centre - C[:2], pitch, roll)
        t = -R @ C
        K = np.array([[focal, 0.0, W / 2], [0.0, focal, H / 2], [0.0, 0.0, 1.0]])
        uv, depth = project(joints, K, R, t)
        inside = (uv[..., 0] >= 0) & (uv[..., 0] < W) & (uv[..., 1] >= 0) & (uv[..., 1] < H)
        if depth.min() > 0.5 and inside.mean() >= 0.97:
            return dict(K=K, R=R, t=t, height=h, pitch=np.degrees(pitch), roll=np.degrees(roll), distance=dist,
                        size=(W, H))
    raise RuntimeError("no camera of the given ranges sees this clip")


def detector_track(rng: np.random.Generator, joints: np.ndarray, camera: dict):
    """(points T x 22 x 2, confidence T x 22, weights 22): the clip as a detector would see it."""
    uv, _ = project(joints, camera["K"], camera["R"], camera["t"])
    T = len(uv)
    sigma = rng.uniform(3.0, 8.0)
    points = uv + rng.normal(0.0, sigma, uv.shape)
    confidence = rng.uniform(0.6, 1.0, (T, 22))
    outlier = rng.random((T, 22)) < 0.05
    angle = rng.uniform(0.0, 2 * np.pi, (T, 22))
    size = rng.uniform(20.0, 150.0, (T, 22))
    points[outlier] += (size[..., None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1))[outlier]
    confidence[outlier] = rng.uniform(0.3, 0.9, outlier.sum())
    confidence[rng.random((T, 22)) < 0.03] = 0.0
    confidence[rng.random(T) < 0.02] = 0.0
    inside = (points[..., 0] >= 0) & (points[..., 0] < WIDTH) & (points[..., 1] >= 0) & (points[..., 1] < HEIGHT)
    confidence[~inside] = 0.0
    points[confidence <= 0] = np.nan
    weights = np.array([w for _, w in mapping("openpose")])
    return points, confidence, weights, sigma


def row_metrics(joints, truth, labels, normal=None, true_normal=None, height=None, true_height=None) -> dict:
    """The table's metrics of one row on one clip (the module's text)."""
    m = dict(w_mpjpe=metrics.joint_error_mm(metrics.rigid_first_frame(joints, truth), truth),
             pa_mpjpe=metrics.joint_error_mm(metrics.procrustes(joints, truth), truth))
    m["accel"] = metrics.accel_mm(joints)
    m["skating"] = metrics.skating_cm_s(joints, labels)
    m["lean"] = float(np.abs(metrics.torso_lean_deg(joints) - metrics.torso_lean_deg(truth)).mean())
    m["normal"] = metrics.angle_deg(normal, true_normal) if normal is not None else None
    m["height"] = abs(height - true_height) if height is not None else None
    return m


def true_height(joints: np.ndarray) -> float:
    """The person's height (skeleton_height) of a clip's SMPL-22 joints: the template skeleton with
    each bone at its median length over the frames."""
    parents = np.asarray(_native.PARENTS)[1:]
    template = np.asarray(_native.template_offsets(), float)
    lengths = np.median(np.linalg.norm(joints[:, 1:] - joints[:, parents], axis=2), axis=0)
    offsets = np.zeros_like(template)
    offsets[1:] = template[1:] / np.linalg.norm(template[1:], axis=1, keepdims=True) * lengths[:, None]
    return float(_native.skeleton_height(offsets))


def _fit_one(args) -> dict:
    piece, seed, options = args
    options = dict(options)
    height_given = options.pop("height", False)
    _native.set_num_threads(1)
    rng = np.random.default_rng(seed)
    truth, labels = piece["joints"], piece["contacts"]
    if options.pop("seated", False):  # drawn from its own stream of the clip's seed
        truth, labels = seated(np.random.default_rng([SEATED_STREAM, seed]), truth, labels)
    camera = random_camera(rng, truth)
    points, confidence, weights, sigma = detector_track(rng, truth, camera)
    true_normal = camera["R"] @ np.array([0.0, 0.0, 1.0])
    height = true_height(truth) if height_given else None
    out = dict(name=piece["name"], seed=seed, height=height, pixel_sigma=sigma, rows={}, seconds={}, fallbacks={},
               camera={k: (float(v) if np.isscalar(v) else np.asarray(v).tolist()) for k, v in camera.items()})
    out["rows"]["truth"] = row_metrics(truth, truth, labels)
    for prior in ("humor", "grammar"):
        api.load_prior(prior)  # loaded (and checked) once per process, outside the fit's time
        t0 = time.time()
        r = api.fit_keypoints2d(points, intrinsics=camera["K"], prior=prior, options=options, confidence=confidence,
                                weights=weights, height=height)
        out["seconds"][prior] = time.time() - t0
        out["fallbacks"][prior] = r.timings["fallbacks"]
        out["rows"][prior] = row_metrics(r.joints, truth, labels, r.camera_R @ [0.0, 0.0, 1.0], true_normal,
                                         float(-(r.camera_R.T @ r.camera_t)[2]), camera["height"])
        if prior == "grammar":
            g0 = r.initial_ground_camera
            # The initialiser's camera height: the first ground estimate's distance from the lens.
            out["rows"]["initialiser"] = row_metrics(r.initial, truth, labels, g0[:3], true_normal, float(g0[3]),
                                                     camera["height"])
            out["seconds"]["initialiser"] = r.timings["initialiser"]
            out["lifter"] = r.lifter
    # The ablation: the initialiser as it was before the lifter (prior "none" runs it alone).
    r = api.fit_keypoints2d(points, intrinsics=camera["K"], prior="none", options=options, confidence=confidence,
                            weights=weights, lifter=None, height=height)
    g0 = r.initial_ground_camera
    out["rows"]["initialiser_no_lifter"] = row_metrics(r.initial, truth, labels, g0[:3], true_normal, float(g0[3]),
                                                       camera["height"])
    return out


def summarise(per_clip: list[dict]) -> dict:
    def rows_of(clips):
        res = {}
        for row in ROWS:
            vals = [c["rows"][row] for c in clips]
            res[row] = {k: (float(np.mean([v[k] for v in vals if v[k] is not None]))
                            if any(v[k] is not None for v in vals) else None) for k in vals[0]}
            normals = [v["normal"] for v in vals if v["normal"] is not None]
            res[row]["normal_median"] = float(np.median(normals)) if normals else None
            res[row]["normal_worst1"] = float(np.percentile(normals, 99)) if normals else None
        return res
    order = sorted(per_clip, key=lambda c: -c["rows"]["initialiser"]["normal"])
    hardest = order[:max(1, len(order) // 5)]
    out = dict(clips=len(per_clip), overall=rows_of(per_clip), hardest=dict(clips=len(hardest), **rows_of(hardest)))
    out["seconds_per_clip"] = {k: float(np.mean([c["seconds"][k] for c in per_clip])) for k in per_clip[0]["seconds"]}
    out["fallbacks"] = {k: int(sum(c["fallbacks"][k] for c in per_clip)) for k in per_clip[0]["fallbacks"]}
    out["kept"] = {k: float(np.mean([c["fallbacks"][k] == 0 for c in per_clip])) for k in per_clip[0]["fallbacks"]}
    out["lifter"] = sorted({str(c.get("lifter")) for c in per_clip})
    return out


def markdown(s: dict) -> str:
    f = lambda v, d=1: "-" if v is None else f"{v:.{d}f}"  # noqa: E731

    def table(rows: dict) -> list[str]:
        lines = ["| method | normal ° mean | median | worst 1% | camera height m | W-MPJPE mm | PA-MPJPE mm | "
                 "accel mm/f² | skating cm/s | torso lean error ° |", "|---|---|---|---|---|---|---|---|---|---|"]
        for row in ROWS:
            m = rows[row]
            lines.append(f"| {NAMES[row]} | {f(m['normal'], 2)} | {f(m['normal_median'], 2)} | "
                         f"{f(m['normal_worst1'], 2)} | {f(m['height'], 3)} | {f(m['w_mpjpe'])} | "
                         f"{f(m['pa_mpjpe'])} | {f(m['accel'])} | {f(m['skating'])} | {f(m.get('lean'))} |")
        return lines

    lines = [f"{s['clips']} clips of 90 frames, each through its own random camera.", ""] + table(s["overall"])
    lines += ["", f"The hardest 20% ({s['hardest']['clips']} clips, where the initialiser's ground is furthest off):",
              ""] + table(s["hardest"])
    sec = s["seconds_per_clip"]
    lines += ["", "Seconds per clip: " + ", ".join(f"{k} {v:.1f}" for k, v in sec.items()) +
              " (each fit includes its own initialiser).",
              "Windows that kept the initialiser's motion: " +
              ", ".join(f"{k} {v}" for k, v in s["fallbacks"].items()) + "; clips with every rollout kept: " +
              ", ".join(f"{k} {100 * v:.0f}%" for k, v in s.get("kept", {}).items()) + ".",
              "Lifter: " + ", ".join(s.get("lifter", ["not recorded"])) + "."]
    return "\n".join(lines) + "\n"


def _describe(r: dict) -> str:
    n = {row: r["rows"][row]["normal"] for row in ("initialiser", "humor", "grammar")}
    return f"{r['name']}: normal init {n['initialiser']:.2f} humor {n['humor']:.2f} grammar {n['grammar']:.2f}"


def main(argv=None) -> int:
    return benchmark(argv, "video", __doc__, _fit_one, summarise, markdown, describe=_describe,
                     flags=dict(height="give each fit the person's true height (the truth's skeleton)",
                                seated="re-pose every clip as a person seated on a chair (grammar.seated)"))


if __name__ == "__main__":
    sys.exit(main())
