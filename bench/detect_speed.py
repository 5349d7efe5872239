"""Detection speed at 1280 x 720: `python bench/detect_speed.py [--frames 150]`.

The sports2d demo (scripts/fetch_videos.sh) resized to 1280 x 720 (mp4v), then, in the detector's
environment, alternating so that both see the same load: `grammar detect`'s worker (decoding,
following one person in its crop, the searches when the person is lost, writing the JSON), and
the baseline, MediaPipe Pose (model complexity 1, tracking) on every whole frame with nothing
else. Ours runs with one thread (MediaPipe's own count) and with grammar.detector.default_threads().
Prints frames per second of each, the ratios, and what else ran on the machine (the load).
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
        threads = detector.default_threads()
        runs = {t: ([], []) for t in sorted({1, threads})}  # threads: (whole process, frames loop)
        base = []
        for _ in range(a.repeats):
            for t, (whole, loop) in runs.items():
                out = os.path.join(tmp, "out.json")
                seconds = timed([python, detector.WORKER, video, out, "--threads", str(t)])
                with open(out) as f:
                    record = json.load(f)
                whole.append(len(record["frames"]) / seconds)
                loop.append(len(record["frames"]) / record["seconds"]["frames"])
            r = subprocess.run([python, "-c", BASELINE, video], check=True, capture_output=True, text=True)
            base.append(float(r.stdout.strip().splitlines()[-1]))
    best_base = max(base)
    for t, (whole, loop) in runs.items():
        what = "the default" if t == threads else "MediaPipe's own count"
        print(f"grammar detect, 1280 x 720, up to {a.frames} frames, {t} thread(s) ({what}): "
              f"{max(whole):.1f} frames/s for the whole process (start-up, models, decoding, JSON), "
              f"{max(loop):.1f} in its frames loop (decoding, following, searches; as the baseline is timed); "
              f"best of {a.repeats}; ratios to the baseline {max(whole) / best_base:.2f} and {max(loop) / best_base:.2f}")
    print(f"baseline, MediaPipe Pose (1 thread, as shipped) on whole frames: {best_base:.1f} frames/s (frames loop only)")
    print(f"load average while measured: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
