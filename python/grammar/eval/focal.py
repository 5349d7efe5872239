"""The focal length chosen without intrinsics (grammar.lifter.choose_focal), against the truth, on
validation views: the first 90 frames of N validation clips spread over the split, each through a
random camera of the video benchmark's ranges (seeded) with detector-like keypoints. Prints how far
the pick is from the true focal length (|log ratio|) with the typical-lens prior, without it (the
best reprojection alone) and for the fixed typical lens.

    python -m grammar.eval.focal --views 40 --seed 777     # docs/RESULTS.md, "The focal length"
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from .. import api, dataset, lifter
from ..io.keypoints import mapping
from . import video


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m grammar.eval.focal", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", default="build/data/motion_v1.grmd")
    p.add_argument("--views", type=int, default=40)
    p.add_argument("--seed", type=int, default=777)
    a = p.parse_args(argv)
    data = dataset.read(a.data)
    clips = [i for i, c in enumerate(data.clips) if c.split == "val" and c.frames >= 90]
    clips = clips[::max(1, len(clips) // a.views)][:a.views]
    path = api.shipped_lifters()
    size = (video.WIDTH, video.HEIGHT)
    weights = np.array([w for _, w in mapping("openpose")])
    rng = np.random.default_rng(a.seed)
    errors = {"with the prior": [], "reprojection alone": [], f"fixed {lifter.FOCAL_TYPICAL}": []}
    for i in clips:
        joints = data.clip_arrays(i)["joints"][:90].astype(np.float64)
        camera = video.random_camera(rng, joints)
        points, confidence, _, _ = video.detector_track(rng, joints, camera)
        choice = lifter.choose_focal(points, confidence, size, path, weights)
        best = choice["candidates"][int(np.argmin(choice["scores"]))]
        for name, f in zip(errors, (choice["focal"], best, lifter.FOCAL_TYPICAL * max(size))):
            errors[name].append(abs(np.log(f / camera["K"][0, 0])))
    print(f"{len(clips)} validation views: |log(picked / true focal length)|")
    for name, e in errors.items():
        e = np.array(e)
        print(f"  {name:20s} median {np.median(e):.3f}  mean {e.mean():.3f}  within 20%: {np.mean(e < np.log(1.2)):.0%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
