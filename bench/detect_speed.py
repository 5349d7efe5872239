"""Detection speed at 1280 x 720: `python bench/detect_speed.py [--frames 150]`.

The sports2d demo (scripts/fetch_videos.sh) resized to 1280 x 720 (mp4v), then, in the detector's
environment, alternating so that both see the same load: `grammar detect`'s worker (decoding,
following one person in its crop, the searches when the person is lost, writing the JSON), and
the baseline, MediaPipe Pose (model complexity 1, tracking) on every whole frame with nothing
else. Prints frames per second of each, the ratio, and what else ran on the machine (the load).
The issue asks for at least 20 frames/s on this 2-core machine.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "python"))
from grammar import detector  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
DEMO = os.path.join(ROOT, "build", "videos", "sports2d_demo.mp4")

RESIZE = """
import cv2, sys
src, out, n = cv2.VideoCapture(sys.argv[1]), None, int(sys.argv[3])
for i in range(n):
    ok, f = src.read()
    if not ok:
        break
    f = cv2.resize(f, (1280, 720))
    out = out or cv2.VideoWriter(sys.argv[2], cv2.VideoWriter_fourcc(*"mp4v"), 30, (1280, 720))
    out.write(f)
out.release()
"""

BASELINE = """
import cv2, sys, time
from mediapipe.python.solutions import pose
p = pose.Pose(static_image_mode=False, model_complexity=1)
c = cv2.VideoCapture(sys.argv[1])
n, t0 = 0, time.time()
while True:
    ok, f = c.read()
    if not ok:
        break
    p.process(cv2.cvtColor(f, cv2.COLOR_BGR2RGB))
    n += 1
print(n / (time.time() - t0))
"""


def timed(args) -> float:
    t0 = time.time()
    subprocess.run(args, check=True, capture_output=True)
    return time.time() - t0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--repeats", type=int, default=2)
    a = p.parse_args()
    python = detector.detector_python()
    with tempfile.TemporaryDirectory() as tmp:
        video = os.path.join(tmp, "demo_720p.mp4")
        subprocess.run([python, "-c", RESIZE, DEMO, video, str(a.frames)], check=True, capture_output=True)
        ours, loops, base = [], [], []
        for _ in range(a.repeats):
            seconds = timed([python, detector.WORKER, video, os.path.join(tmp, "out.json")])
            with open(os.path.join(tmp, "out.json")) as f:
                record = json.load(f)
            ours.append(len(record["frames"]) / seconds)
            loops.append(len(record["frames"]) / record["seconds"]["frames"])
            r = subprocess.run([python, "-c", BASELINE, video], check=True, capture_output=True, text=True)
            base.append(float(r.stdout.strip().splitlines()[-1]))
    best_ours, best_base = max(ours), max(base)
    print(f"grammar detect, 1280 x 720, up to {a.frames} frames: {best_ours:.1f} frames/s (best of {a.repeats}, "
          f"the process's whole wall time: start-up, models, decoding, JSON)")
    print(f"grammar detect, its frames loop alone (decoding, following, searches; as the baseline is timed): "
          f"{max(loops):.1f} frames/s")
    print(f"baseline, MediaPipe Pose on whole frames: {best_base:.1f} frames/s (frames loop only)")
    print(f"ratios to the baseline: whole process {best_ours / best_base:.2f}, frames loop {max(loops) / best_base:.2f}; "
          f"load average while measured: {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
