"""Lifter inference speed on one core: `python bench/lifter_speed.py [--weights models/lifter.grmw]`.

Lifts tracks of 90, 1,000 and 20,000 frames (random inputs of the right layout: the network's cost
does not depend on the values) with one thread, best of 5 runs, and prints frames per second beside
the network's multiply-adds per frame and the GFLOP/s they reach. The baseline, timed in the same
run: the 2D initialiser alone on a 90-frame synthetic view, per frame, which is what the lifter's
time is added to. Then the whole of `grammar.lifter.lift`, what a fit calls: the input built from
pixels, the roll checked and, with MIRRORED_AVERAGE, the mirrored track lifted too, on that view
repeated to 1,000 and 20,000 frames, with every lifter the fit would use. The issue asks for at
least 1,000 frames/s on one core. Prints the machine's load (what else ran) with the figures.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from grammar import _native, api


def best_of(fn, runs: int = 5) -> float:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def multiply_adds(channels: int, blocks: int) -> int:
    """Per frame: the input convolution, each block's convolution and 1x1 layer, the heads."""
    return 3 * _native.LIFTER_INPUT_SIZE * channels + blocks * 4 * channels * channels + channels * 76


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--weights", default=None, help="a lifter weight file (default: a fresh 256 x 3 network)")
    a = p.parse_args()
    _native.set_num_threads(1)
    if a.weights:
        net = _native.Lifter.load(a.weights)
    else:
        net = _native.Lifter(256, 3)
        net.init(1)
    channels, blocks = (int(x) for x in net.architecture.replace(",", "").split()[1::2][:2])
    macs = multiply_adds(channels, blocks)
    print(f"{net.architecture}: {net.parameter_count:,} weights, {macs / 1e6:.2f} M multiply-adds a frame; "
          f"load before: {os.getloadavg()[0]:.2f}")
    rng = np.random.default_rng(0)
    for T in (90, 1000, 20000):
        x = rng.normal(size=(T, _native.LIFTER_INPUT_SIZE)).astype(np.float32)
        s = best_of(lambda: net.lift(x))
        print(f"lift {T:6d} frames: {s * 1e3:8.1f} ms, {T / s:8.0f} frames/s, {2 * macs * T / s / 1e9:5.1f} GFLOP/s")
    # Baseline: the 2D initialiser's time per frame on a 90-frame view (prior "none": the initialiser alone).
    from grammar.eval import video
    from grammar.mocap import convert_bvh
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    walk = np.asarray(convert_bvh(os.path.join(root, "examples", "cmu_01_01_walk.bvh")).clip.joints)[:90]
    camera = video.random_camera(np.random.default_rng(0), walk)
    points, confidence, weights, _ = video.detector_track(np.random.default_rng(1), walk, camera)
    t0 = time.perf_counter()
    api.fit_keypoints2d(points, intrinsics=camera["K"], prior="none", confidence=confidence, weights=weights,
                        lifter=None)
    init = time.perf_counter() - t0
    x = _native.lifter_input(points, confidence, camera["K"])
    lift = best_of(lambda: net.lift(x))
    print(f"baseline: the 2D initialiser on 90 frames {init:.2f} s ({90 / init:.0f} frames/s); the lifter adds "
          f"{lift * 1e3:.1f} ms, {lift / init * 100:.2f}% of it")
    from grammar import lifter as lifter_module
    paths = [a.weights] if a.weights else api.shipped_lifters()
    for T in (1000, 20000):
        reps = -(-T // 90)
        p_, c_ = np.tile(points, (reps, 1, 1))[:T], np.tile(confidence, (reps, 1))[:T]
        s = best_of(lambda: lifter_module.lift(p_, c_, camera["K"], paths, weights), runs=3)
        print(f"grammar.lifter.lift {T:6d} frames ({len(paths)} lifter(s), mirrored average "
              f"{'on' if lifter_module.MIRRORED_AVERAGE else 'off'}): {s * 1e3:8.1f} ms, {T / s:8.0f} frames/s")
    print(f"load after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
