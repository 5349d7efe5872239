"""Fit settings tried side by side on the validation split, never on the test split the benchmarks
report: each 90-frame validation piece is fitted by GraMMaR under every setting, as `grammar eval
noisy` (4 cm of noise on the 3D joints) or `grammar eval video` (a random camera and detector-like
keypoints, the intrinsics given) would fit it, and the means are printed beside the initialiser's,
with each setting's mean seconds per fit (one thread per worker: the schedule's cost, not a
benchmark).

    python -m grammar.eval.sweep video '{"data16": {"weights": {"data": 0.016}}}' --every 17 --offset 8

A setting is fit_joints3d's or fit_keypoints2d's `options` (FitOptions fields; "optimise_ground"
and "lifter", a weight file, for video: a setting with its own lifter gets its own initialiser
row, NAME:initialiser). The weights of docs/RESULTS.md ("The fit's weights") were chosen this way."""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from .. import _native, api
from . import metrics, noisy, video
from .harness import test_clips

METRICS = {"noisy": ("mpjpe_g", "pa_mpjpe", "accel", "contact_acc", "skating"),
           "video": ("w_mpjpe", "pa_mpjpe", "normal", "accel", "skating")}


def _fit_noisy(piece, seed, options):
    if "lifter" in options:
        raise ValueError("a noisy 3D sweep has no lifter: 'lifter' is a video setting")
    truth, labels = piece["joints"], piece["contacts"]
    x = truth + np.random.default_rng(seed).normal(0.0, noisy.SIGMA, truth.shape)
    r = api.fit_joints3d(x, 30.0, prior="grammar", options=options)
    init = noisy.row_metrics(r.initial, metrics.contact_labels(r.initial), truth, labels)
    return noisy.row_metrics(r.joints, r.contacts, truth, labels), init, r.timings["fallbacks"]


def _fit_video(piece, seed, options):
    options = dict(options)
    optimise_ground = options.pop("optimise_ground", True)
    lifter = options.pop("lifter", "auto")
    rng = np.random.default_rng(seed)
    truth, labels = piece["joints"], piece["contacts"]
    camera = video.random_camera(rng, truth)
    points, confidence, weights, _ = video.detector_track(rng, truth, camera)
    up = camera["R"] @ np.array([0.0, 0.0, 1.0])
    r = api.fit_keypoints2d(points, intrinsics=camera["K"], prior="grammar", options=options, confidence=confidence,
                            weights=weights, optimise_ground=optimise_ground, lifter=lifter)
    fitted = video.row_metrics(r.joints, truth, labels, r.camera_R @ [0.0, 0.0, 1.0], up)
    init = video.row_metrics(r.initial, truth, labels, r.initial_ground_camera[:3], up)
    return fitted, init, r.timings["fallbacks"]


def _fit_piece(args) -> dict:
    setting, piece, seed, settings = args
    _native.set_num_threads(1)
    fit = _fit_noisy if setting == "noisy" else _fit_video
    out = {}
    for name, options in settings.items():
        start = time.perf_counter()
        out[name], initialiser, fallbacks = fit(piece, seed, options)
        if "lifter" in options:  # another lifter starts another initialiser
            out[name + ":initialiser"] = initialiser
        else:
            out.setdefault("initialiser", initialiser)  # the shipped lifters' (the same for every setting)
        out[name]["fallbacks"] = fallbacks
        out[name]["seconds"] = time.perf_counter() - start
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m grammar.eval.sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("setting", choices=sorted(METRICS))
    p.add_argument("settings", help='JSON: {"name": options, ...}')
    p.add_argument("--data", default="build/data/motion_v1.grmd")
    p.add_argument("--every", type=int, default=17, help="every N-th validation piece")
    p.add_argument("--offset", type=int, default=0, help="the first piece taken")
    p.add_argument("--seed", type=int, default=1000, help="piece k gets seed + k")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", help="also write every piece's rows (JSON: a list of {setting: metrics}) here, "
                                 "for paired comparisons")
    a = p.parse_args(argv)
    settings = json.loads(a.settings)
    pieces = test_clips(a.data, split="val")[a.offset::a.every]
    jobs = [(a.setting, piece, a.seed + k, settings) for k, piece in enumerate(pieces)]
    with ProcessPoolExecutor(a.workers) as pool:
        rows = list(pool.map(_fit_piece, jobs))
    if a.out:
        with open(a.out, "w") as f:
            json.dump(rows, f, default=float)
    keys = METRICS[a.setting]
    print(f"{len(pieces)} validation pieces ({a.setting}); means:")
    print(f"{'':24s}" + "".join(f"{k:>12s}" for k in keys) + f"{'fallbacks':>12s}{'seconds':>10s}")
    names = [n for n in ["initialiser"] + [m for s in settings for m in (s, s + ":initialiser")] if n in rows[0]]
    for name in names:
        means = [np.mean([r[name][k] for r in rows]) for k in keys]
        fitted = not name.endswith("initialiser")
        falls = sum(r[name]["fallbacks"] for r in rows) if fitted else "-"
        seconds = f"{np.mean([r[name]['seconds'] for r in rows]):10.2f}" if fitted else f"{'-':>10s}"
        print(f"{name:24s}" + "".join(f"{m:12.2f}" for m in means) + f"{falls:>12}" + seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
