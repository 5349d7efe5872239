"""`grammar eval caliscope`: real detector output. The caliscope recording in ../shared/data has
MediaPipe pose landmarks of one person from 4 calibrated webcams (1280 x 720, 24 fps). Each view is
fitted on its own with grammar.fit_keypoints2d, knowing only its intrinsics (its lens distortion is
removed from the landmarks first, and cameras mounted on their side are turned upright). Each
result is then mapped through the calibration into caliscope's world, where we report:

  normals    the angle between the ground normals the views found, pair by pair, and against two
             proxies for the vertical (the recording has no measured floor): the triangulated
             body's mean leg direction (mid-ankles to the pelvis) and its spine (pelvis to neck).
             Each holds for a person standing upright only; `posture` says how far this one
             bends (knees, and legs against spine), so how far the proxies can be trusted
  motion     joint distance between the views' motions, and to caliscope's triangulation
             (xyz_HOLISTIC.csv, on the SMPL joints the landmarks map to): as fitted (metres in
             the default body size), after one similarity for the whole clip (the monocular scale
             and the unknown ground), and per frame (PA)

Views that never see the feet (cameras 0 and 3 see the person from the waist up) have little to
find the ground with; the table says which views see them.
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
import tomllib

import numpy as np

from .. import _native, api
from ..io.keypoints import mapping, to_smpl
from . import metrics
from .harness import write_results

DEFAULT_DIR = os.path.join("..", "shared", "data", "caliscope-holistic")
FPS = 24.0


def undistort(points: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Pixels (N x 2) through OpenCV's inverse lens model (k1, k2, p1, p2, k3), by fixed point."""
    k1, k2, p1, p2, k3 = dist
    xd = (points - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
    x = xd.copy()
    for _ in range(20):
        r2 = (x ** 2).sum(axis=1)
        radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
        dx = 2 * p1 * x[:, 0] * x[:, 1] + p2 * (r2 + 2 * x[:, 0] ** 2)
        dy = p1 * (r2 + 2 * x[:, 1] ** 2) + 2 * p2 * x[:, 0] * x[:, 1]
        x = (xd - np.stack([dx, dy], axis=1)) / radial[:, None]
    return x * np.array([K[0, 0], K[1, 1]]) + K[:2, 2]


def upright(points: np.ndarray, K: np.ndarray, size, turns: int):
    """A camera turned by `turns` quarter-turns (caliscope's rotation_count) made upright:
    (points, K, M) with M taking the upright camera's frame to the original one's."""
    W, H = size
    x, y = points[..., 0], points[..., 1]
    if turns % 4 == 0:
        return points, K, np.eye(3)
    if turns % 4 == 3:  # rotation_count -1: the head points along +x
        p = np.stack([y, W - x], axis=-1)
        Kn = np.array([[K[1, 1], 0, K[1, 2]], [0, K[0, 0], W - K[0, 2]], [0, 0, 1]])
        M = np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]])  # p' = M p
    elif turns % 4 == 1:  # the head points along -x
        p = np.stack([H - y, x], axis=-1)
        Kn = np.array([[K[1, 1], 0, H - K[1, 2]], [0, K[0, 0], K[0, 2]], [0, 0, 1]])
        M = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    else:
        p = np.stack([W - x, H - y], axis=-1)
        Kn = np.array([[K[0, 0], 0, W - K[0, 2]], [0, K[1, 1], H - K[1, 2]], [0, 0, 1]])
        M = np.diag([-1.0, -1, 1])
    return p, Kn, M.T


def read_views(folder: str):
    """(cameras {port: config}, raw {port: S x 33 x 3 by sync index}, triangulated S x 33 x 3)."""
    with open(os.path.join(folder, "config.toml"), "rb") as f:
        config = tomllib.load(f)
    cameras = {v["port"]: v for k, v in config.items() if k.startswith("cam_")}
    rows = list(csv.DictReader(open(os.path.join(folder, "xy_HOLISTIC.csv"), newline="")))
    S = max(int(r["sync_index"]) for r in rows) + 1
    raw = {p: np.zeros((S, 33, 3)) for p in cameras}
    for r in rows:
        j = int(r["point_id"])
        if j < 33 and int(r["port"]) in raw:
            raw[int(r["port"])][int(r["sync_index"]), j] = (float(r["img_loc_x"]), float(r["img_loc_y"]), 1.0)
    tri = np.full((S, 33, 3), np.nan)
    for r in csv.DictReader(open(os.path.join(folder, "xyz_HOLISTIC.csv"), newline="")):
        j = int(r["point_id"])
        if j < 33:
            tri[int(r["sync_index"]), j] = (float(r["x_coord"]), float(r["y_coord"]), float(r["z_coord"]))
    return cameras, raw, tri


def triangulated_smpl(tri: np.ndarray):
    """The triangulated landmarks on the SMPL joints with a counterpart: (S x 22 x 3, NaN where none)."""
    out = np.full((len(tri), 22, 3), np.nan)
    for j, (sources, _) in enumerate(mapping("mediapipe")):
        if sources:
            out[:, j] = tri[:, list(sources)].mean(axis=1)
    return out


def unit_mean(v: np.ndarray) -> np.ndarray:
    """The mean direction of the rows of v (N x 3) that are finite and not zero."""
    v = v[np.isfinite(v).all(axis=1)]
    v = v[np.linalg.norm(v, axis=1) > 0]
    m = (v / np.linalg.norm(v, axis=1, keepdims=True)).mean(axis=0)
    return m / np.linalg.norm(m)


# Past these a body does not stand upright, and neither of its directions is a proxy for the
# vertical (CMU 01_01, walking and jumping: knees 32 and 34 degrees, legs 4 off the spine).
UPRIGHT_KNEE_DEG, UPRIGHT_LEGS_VS_SPINE_DEG = 45.0, 15.0


def posture(truth: np.ndarray) -> dict:
    """The triangulated body's vertical proxies and how far it bends (S x 22 x 3, NaN where
    unseen): legs and spine (unit mean directions, mid-ankles to pelvis and pelvis to neck, each
    over the frames that see it), the angle between them, and each knee's median bend (0 for a
    straight leg), degrees."""
    J = {n: k for k, n in enumerate(_native.JOINT_NAMES)}
    legs = unit_mean(truth[:, J["pelvis"]] - 0.5 * (truth[:, J["left_ankle"]] + truth[:, J["right_ankle"]]))
    spine = unit_mean(truth[:, J["neck"]] - truth[:, J["pelvis"]])
    bend = {}
    for side in ("left", "right"):
        thigh = truth[:, J[f"{side}_knee"]] - truth[:, J[f"{side}_hip"]]
        shin = truth[:, J[f"{side}_ankle"]] - truth[:, J[f"{side}_knee"]]
        ok = np.isfinite(thigh).all(axis=1) & np.isfinite(shin).all(axis=1)
        angles = [metrics.angle_deg(a, b) for a, b in zip(thigh[ok], shin[ok])]
        bend[side] = float(np.median(angles)) if angles else float("nan")
    return dict(legs=legs, spine=spine, legs_vs_spine=metrics.angle_deg(legs, spine), knee_bend=bend)


def fit_view(port: int, camera: dict, raw: np.ndarray, prior: str, quality: str) -> dict:
    K = np.array(camera["matrix"], dtype=np.float64)
    seen = raw[..., 2] > 0
    pts = raw[..., :2].copy()
    pts[seen] = undistort(pts[seen], K, np.array(camera["distortions"], dtype=np.float64))
    pts, K_up, M = upright(pts, K, camera["size"], int(camera.get("rotation_count", 0)))
    points, confidence, weights = to_smpl(np.concatenate([pts, raw[..., 2:]], axis=-1), "mediapipe")
    r = api.fit_keypoints2d(points, fps=FPS, intrinsics=K_up[[0, 1, 0, 1], [0, 1, 2, 2]], prior=prior,
                            quality=quality, confidence=confidence, weights=weights)
    # fit world -> upright camera -> caliscope camera -> caliscope world
    R_c, t_c = np.array(camera["rotation"]), np.array(camera["translation"])
    A = R_c.T @ M @ r.camera_R
    b = R_c.T @ (M @ r.camera_t - t_c)
    feet = [i for i in (27, 28, 29, 30, 31, 32)]
    return dict(port=port, joints=r.joints @ A.T + b, normal=A @ np.array([0.0, 0.0, 1.0]),
                camera_height=float(-(r.camera_R.T @ r.camera_t)[2]), fallbacks=r.timings.get("fallbacks"),
                windows=r.timings.get("windows"), seconds=r.timings.get("total"),
                frames_with_feet=int(seen[:, feet].any(axis=1).sum()), frames_seen=int(seen.any(axis=1).sum()))


def joint_distances(a: np.ndarray, b: np.ndarray) -> dict:
    """Mean joint distance (mm) of a to b over joints both have: raw, after one similarity for the
    whole clip, and after one per frame."""
    ok = ~np.isnan(a).any(axis=2) & ~np.isnan(b).any(axis=2)
    cols = ok.all(axis=0)
    A, B = a[:, cols], b[:, cols]
    frames = ok[:, cols].all(axis=1)
    A, B = A[frames], B[frames]
    raw = metrics.joint_error_mm(A, B)
    x, y = A.reshape(-1, 3), B.reshape(-1, 3)
    s = metrics.similarity(x, y)[0]
    sim = float(np.linalg.norm(metrics.similarity_align(x, y) - y, axis=1).mean() * 1000)
    pa = metrics.joint_error_mm(metrics.procrustes(A, B), B)
    return dict(raw=raw, similarity=sim, pa=pa, scale=float(s))


def fit_view_or_error(job) -> tuple[int, dict | None, str]:
    """(port, fit_view's result or None, the error): a view that cannot be fitted (say, it never
    shows the hips) is recorded, not raised, so the other views' tasks go on."""
    port = job[0]
    try:
        return port, fit_view(*job), ""
    except ValueError as e:
        return port, None, str(e)


def evaluate(folder: str, prior: str = "grammar", quality: str = "standard", scheduler: str = "local",
             workers: int = 2) -> dict:
    """The views fitted one by one, each a task on the batch engine (grammar.batch.map_in_order)."""
    from .. import batch
    cameras, raw, tri = read_views(folder)
    truth = triangulated_smpl(tri)
    body = posture(truth)
    views, failed = [], {}
    jobs = [(p, cameras[p], raw[p], prior, quality) for p in sorted(cameras)]
    for port, view, error in batch.map_in_order(fit_view_or_error, jobs, scheduler=scheduler, workers=max(1, workers)):
        if view is None:
            failed[port] = error
        else:
            views.append(view)
    ports = [v["port"] for v in views]
    pair_normals = {f"{a['port']}-{b['port']}": metrics.angle_deg(a["normal"], b["normal"])
                    for i, a in enumerate(views) for b in views[i + 1:]}
    pair_motion = {f"{a['port']}-{b['port']}": joint_distances(a["joints"], b["joints"])
                   for i, a in enumerate(views) for b in views[i + 1:]}
    per_view = {v["port"]: dict(normal_vs_legs=metrics.angle_deg(v["normal"], body["legs"]),
                                 normal_vs_spine=metrics.angle_deg(v["normal"], body["spine"]),
                                 camera_height=v["camera_height"],
                                 to_triangulation=joint_distances(v["joints"], truth), fallbacks=v["fallbacks"],
                                 windows=v["windows"], seconds=v["seconds"], frames_seen=v["frames_seen"],
                                 frames_with_feet=v["frames_with_feet"], normal=v["normal"].tolist())
                for v in views}
    return dict(prior=prior, ports=ports, failed=failed, frames=len(tri), per_view=per_view, pair_normals=pair_normals,
                pair_motion=pair_motion, vertical=body["legs"].tolist(),
                posture=dict(body, legs=body["legs"].tolist(), spine=body["spine"].tolist()))


def markdown(results: dict) -> str:
    lines = []
    for prior, r in results.items():
        b = r["posture"]
        bent = max(b["knee_bend"].values()) > UPRIGHT_KNEE_DEG or b["legs_vs_spine"] > UPRIGHT_LEGS_VS_SPINE_DEG
        lines += [f"**{prior}** ({r['frames']} frames at 24 fps, 4 views fitted one by one). The triangulated "
                  f"body's knees bend {b['knee_bend']['left']:.0f} and {b['knee_bend']['right']:.0f} degrees "
                  f"(median) and its legs are {b['legs_vs_spine']:.0f} degrees off its spine" +
                  (": neither proxy for the vertical is one of a person standing upright." if bent else
                   ", as a person standing upright's."), "",
                  "| view | frames seen | with feet | normal vs legs ° | normal vs spine ° | to triangulation mm "
                  "(as fitted / similarity / PA) | scale | windows kept |", "|---|---|---|---|---|---|---|---|"]
        for p, v in r["per_view"].items():
            t = v["to_triangulation"]
            lines.append(f"| camera {p} | {v['frames_seen']} | {v['frames_with_feet']} | {v['normal_vs_legs']:.1f} | "
                         f"{v['normal_vs_spine']:.1f} | "
                         f"{t['raw']:.0f} / {t['similarity']:.0f} / {t['pa']:.0f} | {t['scale']:.2f} | "
                         f"{v['windows'] - v['fallbacks']} of {v['windows']} |")
        for p, why in r["failed"].items():
            lines.append(f"| camera {p} | not fitted: {why} | | | | | | |")
        lines += ["", "| views | normals apart ° | motions apart mm (as fitted / similarity / PA) |", "|---|---|---|"]
        for k in r["pair_normals"]:
            m = r["pair_motion"][k]
            lines.append(f"| {k} | {r['pair_normals'][k]:.1f} | {m['raw']:.0f} / {m['similarity']:.0f} / {m['pa']:.0f} |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="grammar eval caliscope", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default=DEFAULT_DIR, help="the caliscope-holistic folder")
    p.add_argument("--out", default="build/eval_caliscope", help="output prefix: PREFIX.json and PREFIX.md")
    p.add_argument("--priors", default="humor,grammar", help="comma-separated priors to fit with")
    p.add_argument("--quality", default="standard", choices=("draft", "standard", "high"))
    p.add_argument("--workers", "--jobs", dest="workers", type=int, default=2,
                   help="local Dask workers fitting views in parallel, one thread each")
    p.add_argument("--scheduler", default="local", help="'local', or a Dask scheduler's address (tcp://HOST:PORT)")
    a = p.parse_args(argv)
    if not os.path.exists(os.path.join(a.data, "config.toml")):
        print(f"grammar eval caliscope: {a.data} has no config.toml", file=sys.stderr)
        return 2
    results = {prior: evaluate(a.data, prior, a.quality, a.scheduler, a.workers) for prior in a.priors.split(",")}
    command = "grammar eval caliscope " + " ".join(sys.argv[1:] if argv is None else argv)
    write_results(a.out, dict(command=command, results=results), markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
