"""Speed of the quality presets: `python bench/quality_speed.py [--repeats 2]`.

Fits the example walk (examples/cmu_01_01_walk.bvh, all 150 frames at 30 Hz) with 4 cm of
Gaussian noise (seed 0) at "standard", "draft" and "high" (grammar.api.QUALITY), grammar prior,
one thread, alternating the three so that all see the same load; prints each fit's seconds and
MPJPE and the ratios of the mean times to standard's: the "draft is about Nx faster" and "high in
2.5x the time" of `grammar fit --help`.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "python"))
import grammar  # noqa: E402

EXAMPLE = os.path.join(os.path.dirname(__file__), "..", "examples", "cmu_01_01_walk.bvh")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=2, help="fits per preset")
    a = p.parse_args()
    grammar.set_num_threads(1)
    truth = np.asarray(grammar.convert_bvh(EXAMPLE).clip.joints)
    noisy = truth + np.random.default_rng(0).normal(0.0, 0.04, truth.shape)
    grammar.load_prior("grammar")  # loaded once, outside the timings
    times: dict[str, list[float]] = {"standard": [], "draft": [], "high": []}
    for k in range(a.repeats):
        for quality in times:
            t0 = time.perf_counter()
            r = grammar.fit_joints3d(noisy, 30.0, quality=quality)
            times[quality].append(time.perf_counter() - t0)
            error = np.linalg.norm(r.joints - truth, axis=2).mean() * 1000
            print(f"{quality:9s} fit {k + 1}: {times[quality][-1]:6.1f} s (initialiser {r.timings['initialiser']:.1f} s), "
                  f"MPJPE {error:.1f} mm", flush=True)
    mean = {q: np.mean(t) for q, t in times.items()}
    print(f"{len(truth)} frames, 1 thread: standard {mean['standard']:.1f} s, draft {mean['draft']:.1f} s, high "
          f"{mean['high']:.1f} s; draft {mean['standard'] / mean['draft']:.1f}x faster, high "
          f"{mean['high'] / mean['standard']:.1f}x the time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
