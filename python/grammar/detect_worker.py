"""The 2D detector's process: MediaPipe Pose (the legacy solution, model complexity 1, whose models
ship inside the mediapipe 0.10.21 wheel) over a video's frames, following one person.

It runs in an interpreter that has mediapipe, OpenCV and numpy < 2 (grammar.detect finds one, see
its text), so it imports nothing of grammar's: `python detect_worker.py VIDEO OUT [options]`;
`--info` writes the video's size, frame rate, frame count and rotation flag to OUT (JSON) instead,
and `--still K` its frame K, upright, as a PNG (neither needs mediapipe).
Progress goes to stdout as JSON lines ({"frame": i, "frames": n}); the result is written to OUT
(grammar's detection JSON, which grammar.read_keypoints reads as format "mediapipe"), a temporary
file that grammar.detect moves into place. Frames are read to the end of the stream (the
container's frame count is often an estimate and serves only the progress). Exit codes:
0 done, 2 bad arguments, 3 an unreadable video (the message names the file), 4 no person found.

Following one person. MediaPipe's legacy Pose sees one person per image, so the worker finds
people by detecting repeatedly with those already found painted out, and follows its person in a
square crop around the last frame's body (twice its height), re-centred when the body drifts
from the crop's middle. When the person is lost, it looks first in a crop around where the person
should be by now (the last place moved on at the last speed), then in the whole frame, taking the
candidate nearest to there, within one body height, a reach that grows by one height a second (30
frames) while the person stays lost: it would rather report nobody than jump to someone else
nearby. The networks run on `--threads` threads (XNNPACK's; MediaPipe's own default is one). `--person auto` starts with the
largest person of the first frame with anyone in it; `--person K`, with the K-th from the left
(0 the leftmost) in the first frame where K + 1 people are found.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import queue
import sys
import threading
import time

LANDMARKS = 33
FORMAT_VERSION = 1
LOST_BEFORE_SEARCH = 1   # frames without the person before the whole frame is searched again
CROP_PIXELS = 384        # the tracker's crop is shrunk to this (its longer side) before detection
SEARCH_PIXELS = 0        # a whole-frame search sees the whole frame (shrinking it lost the demo's man)
LOST_REACH_FRAMES = 30   # the search's reach grows by a body height every this many frames lost
SEARCH_PEOPLE = 3        # people a whole-frame search looks for
WHOLE_FRAME_EVERY = 4    # after this many frames lost, the whole frame is searched every this many
NEAR_PEOPLE = 2          # people a search of the crop around where the person is expected looks for
VISIBLE = 0.5            # a landmark counts towards the body's box when its visibility is above this


def parse(argv):
    p = argparse.ArgumentParser(prog="detect_worker", description=__doc__.split("\n\n")[0])
    p.add_argument("video")
    p.add_argument("out")
    p.add_argument("--person", default="auto")
    p.add_argument("--every", type=int, default=1)
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--end", type=int, default=None)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--info", action="store_true")
    p.add_argument("--still", type=int, default=None)
    a = p.parse_args(argv)
    if a.person != "auto" and not (a.person.isdigit()):
        p.error(f"--person must be auto or a whole number, got {a.person!r}")
    if a.every < 1 or a.start < 0 or (a.end is not None and a.end <= a.start):
        p.error("--every must be >= 1, --start >= 0 and --end > --start")
    if a.threads < 1:
        p.error("--threads must be >= 1")
    if a.still is not None and a.still < 0:
        p.error("--still must be >= 0")
    return a


def fail(code: int, message: str):
    print(message, file=sys.stderr)
    sys.exit(code)


def open_video(path: str):
    import cv2
    if not os.path.isfile(path):
        fail(3, f"{path}: no such video file")
    capture = cv2.VideoCapture(path)
    if not capture.isOpened():
        fail(3, f"{path}: not a video OpenCV can read")
    capture.set(cv2.CAP_PROP_ORIENTATION_AUTO, 1)  # phone videos: upright frames
    ok, frame = capture.read()
    if not ok or frame is None:
        fail(3, f"{path}: no frame could be decoded (a corrupt or empty video)")
    fps = capture.get(cv2.CAP_PROP_FPS)
    info = dict(fps=fps if fps and math.isfinite(fps) and fps > 0 else 30.0,
                frames=int(capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0),
                rotation=int(capture.get(cv2.CAP_PROP_ORIENTATION_META) or 0) % 360,
                width=int(frame.shape[1]), height=int(frame.shape[0]))
    return capture, frame, info


def pose_solution(threads: int, **options):
    """MediaPipe's legacy Pose with its two networks (person detection, landmarks) on `threads`
    threads each. MediaPipe gives XNNPACK one thread on desktop Linux and has no option for more,
    so the subclass sets the inference nodes' thread count in the expanded graph it is built from.
    Two threads on two idle cores ran the landmark network 1.6 to 1.9x faster here; more threads
    than free cores make XNNPACK's spinning workers wait on each other (3 on 2 cores ran at a
    twentieth of the speed)."""
    from mediapipe.calculators.tensor import inference_calculator_pb2
    from mediapipe.python.solutions import pose

    set_on = []

    class ThreadedPose(pose.Pose):
        def _modify_calculator_options(self, config, params):
            super()._modify_calculator_options(config, params)
            for node in config.node:
                if node.calculator.startswith("InferenceCalculator") and not node.node_options:
                    ext = node.options.Extensions[inference_calculator_pb2.InferenceCalculatorOptions.ext]
                    ext.delegate.xnnpack.num_threads = threads
                    set_on.append(node.name)

    solution = ThreadedPose(**options)
    if len(set_on) != 2:  # another mediapipe than requirements-detect.txt's: say so, do not run slowly
        fail(1, f"mediapipe's Pose graph has {len(set_on)} inference nodes to set threads on, not 2 "
                f"(install requirements-detect.txt's mediapipe)")
    return solution


class Detector:
    """MediaPipe Pose on a region of a frame: landmarks in the frame's pixels, or None."""

    def __init__(self, tracking: bool, threads: int = 1):
        self.pose = pose_solution(threads, static_image_mode=not tracking, model_complexity=1,
                                  smooth_landmarks=tracking, min_detection_confidence=0.5, min_tracking_confidence=0.5)

    def run(self, bgr, box=None, longest: int = 0):
        """Landmarks of the person in bgr[box] (the whole frame when box is None), the region
        shrunk first to at most `longest` pixels on its longer side (0: as it is): the models see
        256 x 256 and 224 x 224 anyway, and a smaller image is quicker to hand over."""
        import cv2
        import numpy as np
        x0, y0 = 0, 0
        image = bgr
        if box is not None:
            x0, y0, x1, y1 = box
            image = bgr[y0:y1, x0:x1]
        h, w = image.shape[:2]
        if longest and max(h, w) > longest:
            scale = longest / max(h, w)
            image = cv2.resize(image, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
        result = self.pose.process(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
        if result.pose_landmarks is None:
            return None
        return np.array([[x0 + m.x * w, y0 + m.y * h, m.visibility] for m in result.pose_landmarks.landmark])

    def close(self):
        self.pose.close()


def body(landmarks):
    """(centre x, centre y, height) of the visible landmarks' box, or None."""
    seen = landmarks[landmarks[:, 2] > VISIBLE]
    if len(seen) < 4:
        return None
    lo, hi = seen[:, :2].min(axis=0), seen[:, :2].max(axis=0)
    return (0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), max(hi[0] - lo[0], hi[1] - lo[1], 1.0))


def find_people(finder: Detector, bgr, count: int, box=None, longest: int = SEARCH_PIXELS) -> list:
    """Up to `count` people in bgr[box] (the whole frame when box is None), each found with those
    before it painted out, largest first; landmarks and boxes in the frame's pixels."""
    x0, y0 = (0, 0) if box is None else box[:2]
    image = (bgr if box is None else bgr[box[1]:box[3], box[0]:box[2]]).copy()
    found = []
    for _ in range(count):
        landmarks = finder.run(image, longest=longest)
        b = body(landmarks) if landmarks is not None else None
        if b is None:
            break
        cx, cy, size = b
        image[int(max(0, cy - 0.6 * size)):int(cy + 0.6 * size), int(max(0, cx - 0.6 * size)):int(cx + 0.6 * size)] = 127
        found.append((landmarks + [x0, y0, 0.0], (cx + x0, cy + y0, size)))
    return sorted(found, key=lambda f: -f[1][2])


def nearest(people, x, y, reach):
    """The (landmarks, box) of `people` nearest to (x, y) within `reach` pixels, or None."""
    best = None
    for landmarks, b in people:
        d = math.hypot(b[0] - x, b[1] - y)
        if d <= reach and (best is None or d < best[0]):
            best = (d, landmarks, b)
    return None if best is None else best[1:]


def crop_box(centre, size, width, height):
    """The square of side 2 x size around centre, cut to the frame; its centre is first moved into
    the frame, so that the box is never empty (a prediction can run past the edge)."""
    cx, cy = min(max(centre[0], 0.0), width - 1.0), min(max(centre[1], 0.0), height - 1.0)
    half = max(1.0, size)
    x0, y0 = int(max(0, cx - half)), int(max(0, cy - half))
    return (x0, y0, max(x0 + 1, int(min(width, cx + half))), max(y0 + 1, int(min(height, cy + half))))


class Follower:
    """One person through the frames (the module's text)."""

    def __init__(self, person, width, height, threads: int = 1):
        self.person, self.width, self.height, self.threads = person, width, height, threads
        self.finder = Detector(False, threads)
        self.tracker = None   # made on first use, and made anew when it holds on to someone else
        self.last = None      # (cx, cy, size) where the person was last seen
        self.velocity = (0.0, 0.0)  # pixels per frame, smoothed
        self.crop = None      # the tracker's crop
        self.lost = 0

    def _start(self, bgr):
        if self.person == "auto":  # the largest of those found
            people = find_people(self.finder, bgr, SEARCH_PEOPLE)
            return people[0] if people else None
        k = int(self.person)
        people = find_people(self.finder, bgr, k + 1)
        if len(people) < k + 1:
            return None
        return sorted(people, key=lambda f: f[1][0])[k]  # the K-th from the left

    def _expected(self):
        """Where the person should be now: the last place moved on at the last speed."""
        cx, cy, _ = self.last
        n = self.lost + 1
        return cx + n * self.velocity[0], cy + n * self.velocity[1]

    def _search(self, bgr):
        """The person found again: the candidate nearest to where they are expected (the last
        place moved on at the last speed), within one body height, a reach that grows by a height
        for every LOST_REACH_FRAMES frames lost. First among up to NEAR_PEOPLE in a crop around
        there (they look larger there than in the whole frame, and a run that finds nobody is
        cheap), then among the whole frame's SEARCH_PEOPLE, which while the person stays lost is
        searched only every WHOLE_FRAME_EVERY frames."""
        ex, ey = self._expected()
        reach = self.last[2] * (1.0 + self.lost / LOST_REACH_FRAMES)
        near = crop_box((ex, ey), reach, self.width, self.height)
        found = nearest(find_people(self.finder, bgr, NEAR_PEOPLE, near, CROP_PIXELS), ex, ey, reach)
        if found is not None or (self.lost >= WHOLE_FRAME_EVERY and self.lost % WHOLE_FRAME_EVERY):
            return found
        return nearest(find_people(self.finder, bgr, SEARCH_PEOPLE), ex, ey, reach)

    def step(self, bgr):
        """This frame's 33 x 3 landmarks of the person, or None."""
        found = None
        if self.crop is not None:
            self.tracker = self.tracker or Detector(True, self.threads)
            landmarks = self.tracker.run(bgr, self.crop, CROP_PIXELS)
            b = body(landmarks) if landmarks is not None else None
            ex, ey = self._expected()
            if b is not None and math.hypot(b[0] - ex, b[1] - ey) < self.last[2]:
                found = (landmarks, b)
            elif b is not None:  # it follows someone else: the next one starts afresh, where found
                self.tracker.close()
                self.tracker, self.crop = None, None
        if found is None and (self.last is None or self.lost + 1 >= LOST_BEFORE_SEARCH):
            found = self._start(bgr) if self.last is None else self._search(bgr)
            if found is not None:  # the tracker goes on in a crop around the person
                self.crop = None
        if found is None:
            self.lost += 1
            return None
        landmarks, b = found
        if self.last is not None:
            n = self.lost + 1
            step = ((b[0] - self.last[0]) / n, (b[1] - self.last[1]) / n)
            self.velocity = tuple(0.5 * v + 0.5 * d for v, d in zip(self.velocity, step))
        self.lost = 0
        # A crouch or a flip shrinks the box for a moment, not the person: the size decays slowly.
        size = b[2] if self.last is None else max(b[2], 0.9 * self.last[2])
        self.last = (b[0], b[1], size)
        if self.crop is None or self._drifted(self.last):
            self.crop = crop_box(self.last[:2], self.last[2], self.width, self.height)
        return landmarks

    def _drifted(self, b):
        x0, y0, x1, y1 = self.crop
        side = max(x1 - x0, y1 - y0)
        return math.hypot(b[0] - 0.5 * (x0 + x1), b[1] - 0.5 * (y0 + y1)) > 0.15 * side or b[2] > 0.6 * side

    def close(self):
        self.finder.close()
        if self.tracker is not None:
            self.tracker.close()


def read_ahead(capture, first, depth: int = 4):
    """The video's frames from `first` on, decoded a few frames ahead by a thread of their own
    while the networks run (OpenCV lets go of the GIL as it decodes, MediaPipe as it waits).
    Closing the generator (the loop stopping early) stops the thread and waits for it: a thread
    still inside OpenCV when the interpreter exits is killed by an unwind that OpenCV's C++
    swallows, and the process aborts ("FATAL: exception not rethrown") after its work is done."""
    ahead, failed, stop = queue.Queue(maxsize=depth), [], threading.Event()

    def decode():
        frame = first
        try:
            while frame is not None and not stop.is_set():
                ahead.put(frame)
                ok, frame = capture.read()
                frame = frame if ok else None
        except Exception as e:  # noqa: BLE001 (handed to the main thread)
            failed.append(e)
        finally:
            ahead.put(None)

    thread = threading.Thread(target=decode, daemon=True)
    thread.start()
    try:
        while (frame := ahead.get()) is not None:
            yield frame
    finally:
        stop.set()
        while thread.is_alive():  # empties the queue so that a put waiting for room returns
            try:
                ahead.get(timeout=0.05)
            except queue.Empty:
                pass
        thread.join()
    if failed:
        raise failed[0]


def frame_record(landmarks):
    if landmarks is None:
        return {"landmarks": []}
    return {"landmarks": [{"x": round(float(x), 2), "y": round(float(y), 2), "visibility": round(float(v), 4)}
                          for x, y, v in landmarks]}


def write_info(info: dict, out: str) -> int:
    with open(out, "w") as f:
        json.dump(info, f)
    return 0


def write_still(capture, frame, index: int, path: str, out: str) -> int:
    import cv2
    for i in range(index):
        ok, frame = capture.read()
        if not ok:
            fail(2, f"{path}: no frame {index} (the video has {i + 1})")
    if not cv2.imwrite(out, frame, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        fail(1, f"{out}: could not write the frame")
    return 0


def main(argv=None) -> int:
    started = time.perf_counter()
    a = parse(argv)
    capture, frame, info = open_video(a.video)
    if a.info:
        return write_info(info, a.out)
    if a.still is not None:
        return write_still(capture, frame, a.still, a.video, a.out)
    total = info["frames"]  # the container's count: often an estimate, so only for progress
    end = a.end
    follower = Follower(a.person, info["width"], info["height"], a.threads)
    frames, indices, index = [], [], 0
    stop = end if end is not None else (total if total > 0 else None)
    wanted = len(range(a.start, stop, a.every)) if stop is not None else None
    looping = time.perf_counter()
    frames_in = read_ahead(capture, frame)
    for frame in frames_in:
        if end is not None and index >= end:
            break
        if index >= a.start and (index - a.start) % a.every == 0:
            frames.append(frame_record(follower.step(frame)))
            indices.append(index)
            print(json.dumps({"frame": len(frames), "frames": wanted}), flush=True)
        index += 1
    frames_in.close()  # the decoding thread ends before the interpreter does
    looped = time.perf_counter() - looping
    follower.close()
    if not indices:
        fail(2, f"{a.video}: no frames in [{a.start}, {end if end is not None else 'the end'}) "
                f"(the video has {index})")
    if not any(f["landmarks"] for f in frames):
        fail(4, f"{a.video}: no person found in {len(frames)} frames")
    record = {"format": "grammar-detect", "version": FORMAT_VERSION, "layout": "mediapipe", "units": "pixels",
              "video": os.path.abspath(a.video), "image_size": [info["width"], info["height"]],
              "fps": info["fps"] / a.every, "video_fps": info["fps"], "rotation": info["rotation"],
              "person": a.person, "every": a.every, "threads": a.threads, "frame_indices": indices, "frames": frames,
              # seconds: before the first frame (imports, the video opened, the models loaded), and
              # the frames' loop (decoding, detection, the searches)
              "seconds": {"start": round(looping - started, 3), "frames": round(looped, 3)}}
    with open(a.out, "w") as f:  # a temporary file of grammar.detect's, moved into place by it
        json.dump(record, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
