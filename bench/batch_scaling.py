"""Scaling of `grammar batch fit`: `python bench/batch_scaling.py [--clips 168] [--quality standard]`.

Prints, in one run on this machine:
  1. the noisy-joints test clips (`grammar eval noisy`'s: the test split's clips of 90 frames or
     more, their first 90 frames, sigma 0.04 m noise, seed 0), fitted by grammar batch with
     --workers 1 and with --workers 2 (one thread each), the wall time of each, the ratio, and
     whether the two gave the same results to the bit;
  2. the per-item cost (worker seconds per take, from summary.json);
  3. the scheduler's per-task overhead: 2,000 tasks that do nothing on a 2-worker local cluster;
  4. a projection for 100,000 takes on 100 nodes of this machine's kind (2 workers each) from
     those two numbers, the scheduler's share serial.
Say what else ran on the machine when you quote it. Needs build/data/motion_v1.grmd.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "python"))

import grammar  # noqa: E402
from grammar import batch, dataset  # noqa: E402


def write_clips(folder: str, count: int, data: str) -> int:
    d = dataset.read(data)
    rng = np.random.default_rng(0)
    n = 0
    for i, c in enumerate(d.clips):
        if n >= count:
            break
        if c.split != "test" or c.frames < 90:
            continue
        joints = d.clip_arrays(i)["joints"][:90].astype(np.float64)
        np.savez(os.path.join(folder, f"clip{n:03d}.npz"), joints=joints + rng.normal(0, 0.04, joints.shape), fps=30.0)
        n += 1
    return n


def timed_batch(folder: str, out: str, workers: int, quality: str) -> float:
    items = batch.collect([folder], out, quality=quality)
    t = time.perf_counter()
    records = batch.fit(items, workers=workers, threads_per_worker=1)
    wall = time.perf_counter() - t
    assert all(r["status"] == "done" for r in records), [r for r in records if r["status"] != "done"]
    return wall


def same(a: str, b: str) -> bool:
    for name in sorted(os.listdir(a)):
        if name.endswith(".npz"):
            x, y = grammar.FitResult.load(os.path.join(a, name)), grammar.FitResult.load(os.path.join(b, name))
            if not (np.array_equal(x.joints, y.joints) and np.array_equal(x.trans, y.trans)):
                return False
    return True


def nothing(k: int) -> int:
    return k


def task_overhead(tasks: int = 2000) -> float:
    client = batch.client_for("local", workers=2)
    try:
        client.gather(client.map(nothing, range(100)))  # warm
        t = time.perf_counter()
        client.gather(client.map(nothing, range(100, 100 + tasks)))
        return (time.perf_counter() - t) / tasks
    finally:
        client.close()
        client.cluster.close()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--clips", type=int, default=168)
    p.add_argument("--quality", default="standard")
    p.add_argument("--data", default="build/data/motion_v1.grmd")
    a = p.parse_args()
    tmp = tempfile.mkdtemp(prefix="grammar_batch_bench_")
    try:
        clips = os.path.join(tmp, "clips")
        os.makedirs(clips)
        n = write_clips(clips, a.clips, a.data)
        print(f"machine: {os.cpu_count()} cores; load before: {os.getloadavg()[0]:.2f}")
        walls = {w: timed_batch(clips, os.path.join(tmp, f"w{w}"), w, a.quality) for w in (1, 2)}
        summary = json.load(open(os.path.join(tmp, "w1", "summary.json")))
        per_item = float(np.mean([r["seconds"] for r in summary]))
        print(f"{n} clips of 90 frames, quality {a.quality}: --workers 1 {walls[1]:.1f} s, --workers 2 "
              f"{walls[2]:.1f} s, ratio {walls[1] / walls[2]:.2f}x (target 1.8x); identical results: "
              f"{same(os.path.join(tmp, 'w1'), os.path.join(tmp, 'w2'))}")
        overhead = task_overhead()
        print(f"per item: {per_item:.2f} worker-seconds; scheduler overhead {1e3 * overhead:.2f} ms a task")
        takes, nodes, per_node = 100_000, 100, 2
        projected = takes * per_item / (nodes * per_node) + takes * overhead
        print(f"projection, {takes} takes on {nodes} nodes x {per_node} workers: {projected / 3600:.2f} h "
              f"({takes * per_item / (nodes * per_node) / 3600:.2f} h of fitting, {takes * overhead / 60:.1f} min "
              "of scheduling, serial)")
        print(f"load after: {os.getloadavg()[0]:.2f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
