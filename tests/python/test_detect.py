"""grammar detect on real video (scripts/fetch_videos.sh's sports2d demo), offline: the output
format, following one person, its thread count, a phone-style rotation flag, a video without anyone, a corrupt file
and cancel. The detector's environment comes from scripts/install_detector.sh; without it these
tests skip, except in CI, where they fail."""
from __future__ import annotations

import json
import os
import pathlib
import struct
import subprocess
import threading

import numpy as np
import pytest

import grammar
from grammar import detector as detect_module

ROOT = pathlib.Path(__file__).resolve().parents[2]
DEMO = ROOT / "build" / "videos" / "sports2d_demo.mp4"


@pytest.fixture(scope="module")
def detector():
    try:
        python = detect_module.detector_python()
    except grammar.DetectorUnavailable as e:
        if os.environ.get("CI"):
            raise
        pytest.skip(str(e))
    if not DEMO.exists():
        if os.environ.get("CI"):
            raise FileNotFoundError(f"{DEMO}: run scripts/fetch_videos.sh")
        pytest.skip(f"{DEMO} missing (scripts/fetch_videos.sh)")
    return python


def write_video(python: str, path: pathlib.Path, frames_from: pathlib.Path | None, count: int, size=(480, 270),
                turn: bool = False) -> None:
    """A small mp4 (OpenCV's mp4v) of the demo's first frames, resized, or of plain grey frames;
    turn=True stores each frame turned 90 degrees clockwise (as a phone held sideways does)."""
    script = f"""
import cv2, numpy as np
src = cv2.VideoCapture({str(frames_from)!r}) if {frames_from is not None} else None
frames = []
for i in range({count}):
    if src is not None:
        ok, f = src.read()
        f = cv2.resize(f, {size})
    else:
        f = np.full(({size[1]}, {size[0]}, 3), 100 + i, np.uint8)
    frames.append(cv2.rotate(f, cv2.ROTATE_90_CLOCKWISE) if {turn} else f)
h, w = frames[0].shape[:2]
out = cv2.VideoWriter({str(path)!r}, cv2.VideoWriter_fourcc(*"mp4v"), 30, (w, h))
for f in frames:
    out.write(f)
out.release()
"""
    subprocess.run([python, "-c", script], check=True, capture_output=True)


def flag_rotation(path: pathlib.Path, degrees: int) -> None:
    """Sets the video track's display matrix (tkhd) as phones flag a sideways recording, so that
    players, and the detector, turn the stored frames upright: 270 (FFmpeg's rotation) for frames
    stored turned 90 degrees clockwise (measured: those decode within codec noise of the upright
    ones, 3.8 grey levels against 65 for the other flag)."""
    data = bytearray(path.read_bytes())
    at = data.find(b"tkhd")
    assert at > 0, "no tkhd box"
    version = data[at + 4]
    matrix = at + 4 + 4 + (32 if version == 1 else 20) + 8 + 2 + 2 + 2 + 2
    one, minus = 0x00010000, 0xFFFF0000
    a, b, c, d = {90: (0, one, minus, 0), 270: (0, minus, one, 0)}[degrees]
    struct.pack_into(">9I", data, matrix, a, b, 0, c, d, 0, 0, 0, 0x40000000)
    path.write_bytes(bytes(data))


def centres(kp: grammar.Keypoints2D) -> np.ndarray:
    """Per frame the mean of the confident points (NaN where nobody)."""
    out = np.full((kp.num_frames, 2), np.nan)
    for t in range(kp.num_frames):
        ok = kp.confidence[t] > 0.5
        if ok.sum() >= 4:
            out[t] = kp.points[t, ok].mean(axis=0)
    return out


def test_demo_follows_the_man_through_his_jump(detector, tmp_path):
    out = tmp_path / "demo.json"
    kp = grammar.detect(DEMO, out=str(out), every=2)
    assert kp.layout == "mediapipe" and kp.image_size == (1768, 994) and kp.fps == 15.0
    assert kp.num_frames == 115 and kp.points.shape == (115, 22, 2)
    record = json.loads(out.read_text())
    assert record["format"] == "grammar-detect" and record["frame_indices"][:3] == [0, 2, 4]
    assert all(len(f["landmarks"]) in (0, 33) for f in record["frames"])
    # He is in view from the first frame to the last: on the box, in the air, on the grass.
    c = centres(kp)
    tracked = ~np.isnan(c[:, 0])
    assert tracked.mean() >= 0.9
    # One person throughout: never a jump across the picture from one tracked frame to the next
    # (the woman walks the other way, in the lower half, while he is still on the box).
    steps = np.linalg.norm(np.diff(c[tracked], axis=0), axis=1)
    assert steps.max() < 0.25 * 1768
    assert c[tracked][0, 0] < c[tracked][-1, 0]  # from the box (left) to where he lands (right)
    # The file reads back as any MediaPipe JSON would.
    again = grammar.read_keypoints(out, "mediapipe")
    np.testing.assert_array_equal(again.confidence, kp.confidence)


def test_threads_change_the_speed_not_the_keypoints(detector, tmp_path):
    # XNNPACK splits each layer's outputs among the threads; every output is summed as before.
    one, two = (grammar.detect(DEMO, end=40, threads=t, out=str(tmp_path / f"{t}.json")) for t in (1, 2))
    assert json.loads((tmp_path / "2.json").read_text())["threads"] == 2
    assert (one.confidence > 0).any(axis=1).sum() > 30  # frames with the person
    np.testing.assert_array_equal(one.confidence > 0, two.confidence > 0)
    # Identical here (the JSON rounds to 0.01 px); half a pixel leaves room for another CPU's
    # XNNPACK kernels, and is far below a joint's size in these 1768 x 994 frames.
    np.testing.assert_allclose(one.points, two.points, atol=0.5)
    with pytest.raises(ValueError, match="threads"):
        grammar.detect(DEMO, threads=0)


def test_crops_stay_inside_the_frame_when_the_prediction_runs_past_it():
    # A lost runner's expected place moves on at the last speed, past the frame's edges.
    from grammar import detect_worker
    for centre in [(5000, 300), (-5000, 300), (600, 9000), (600, -9000), (-1e6, 1e6), (640, 360)]:
        x0, y0, x1, y1 = detect_worker.crop_box(centre, 200, 1280, 720)
        assert 0 <= x0 < x1 <= 1280 and 0 <= y0 < y1 <= 720, centre
        assert x1 - x0 >= 200 and y1 - y0 >= 200, centre  # a body height each way, where the frame allows
    x0, y0, x1, y1 = detect_worker.crop_box((640, 360), 0.0, 1280, 720)  # a body of no size
    assert x1 > x0 and y1 > y0


def test_a_loop_stopped_early_stops_the_decoding_thread():
    # --end stops the frame loop before the video ends; a decoder thread left inside OpenCV when the
    # worker's interpreter exits aborts the process after its work is done (seen in CI).
    import time
    from grammar import detect_worker

    class EndlessVideo:
        reads = 0

        def read(self):
            time.sleep(0.002)
            self.reads += 1
            return True, self.reads

    video, before = EndlessVideo(), set(threading.enumerate())
    frames = detect_worker.read_ahead(video, 0, depth=2)
    assert [next(frames) for _ in range(3)] == [0, 1, 2]
    frames.close()
    assert set(threading.enumerate()) <= before
    reads = video.reads
    time.sleep(0.05)
    assert video.reads == reads  # nothing decodes after the close


def test_person_one_is_the_woman_walking_by(detector):
    # --person 1: the second from the left where two people are first seen (the man on the box is
    # the first); she walks right to left along the grass until she leaves the picture.
    kp = grammar.detect(DEMO, person=1, every=2, start=60, end=210)  # her walk, at half the cost
    c = centres(kp)
    tracked = np.flatnonzero(~np.isnan(c[:, 0]))
    assert len(tracked) >= 55
    x, y = c[tracked, 0], c[tracked, 1]
    assert (np.diff(x) < 5).mean() > 0.95 and x[0] - x[-1] > 0.6 * 1768  # leftwards, most of the way
    assert y.min() > 0.6 * 994  # on the grass, not on the box


def test_rotation_flag_gives_upright_frames(detector, tmp_path):
    upright, turned = tmp_path / "upright.mp4", tmp_path / "turned.mp4"
    write_video(detector, upright, DEMO, 12)
    write_video(detector, turned, DEMO, 12, turn=True)
    flag_rotation(turned, 270)
    a = grammar.detect(upright)
    out = tmp_path / "turned.json"
    b = grammar.detect(turned, out=str(out))
    assert json.loads(out.read_text())["rotation"] == 270
    assert b.image_size == a.image_size == (480, 270)  # upright: wider than tall, as recorded
    both = (a.confidence[:, :] > 0.5) & (b.confidence[:, :] > 0.5)
    assert both.sum() > 50
    # The same person at the same place (within a few pixels: the codec saw other pixels).
    assert np.nanmedian(np.linalg.norm(a.points[both] - b.points[both], axis=-1)) < 6.0


def test_no_person_is_a_clear_error(detector, tmp_path):
    empty = tmp_path / "empty.mp4"
    write_video(detector, empty, None, 10)
    with pytest.raises(grammar.KeypointFormatError, match="empty.mp4: no person found in 10 frames"):
        grammar.detect(empty)


def test_corrupt_and_missing_files_name_the_file(detector, tmp_path):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(DEMO.read_bytes()[:50000])  # the index (moov) is at the end: nothing decodes
    with pytest.raises(grammar.KeypointFormatError, match="broken.mp4"):
        grammar.detect(bad)
    with pytest.raises(grammar.KeypointFormatError, match="nothing.mp4: no such video file"):
        grammar.detect(tmp_path / "nothing.mp4")
    with pytest.raises(ValueError, match="every"):
        grammar.detect(DEMO, every=0)
    with pytest.raises(ValueError, match=r"no frames in \[500, the end\) \(the video has 230\)"):
        grammar.detect(DEMO, start=500)


def test_cancel_stops_and_leaves_the_old_file(detector, tmp_path):
    out = tmp_path / "cancelled.json"
    out.write_text("an earlier result")
    stop = threading.Event()
    seen = []

    def progress(r):
        seen.append(r["frame"])
        if r["frame"] >= 5:
            stop.set()

    with pytest.raises(grammar.DetectionCancelled):
        grammar.detect(DEMO, out=str(out), progress=progress, cancel=stop)
    assert 5 <= max(seen) < 230 and seen[0] == 1
    assert out.read_text() == "an earlier result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cancelled.json"]  # no temporary file left


def test_cli_detect_and_exit_codes(detector, tmp_path):
    out = tmp_path / "cli.json"
    out = tmp_path / "made" / "cli.json"  # a folder that does not exist yet
    r = subprocess.run(["python3", "-m", "grammar.cli", "detect", str(DEMO), "--out", str(out), "--start", "100",
                        "--end", "110", "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "10 frames at 30 fps, 1768 x 994" in r.stdout
    assert json.loads(out.read_text())["frame_indices"] == list(range(100, 110))
    r = subprocess.run(["python3", "-m", "grammar.cli", "detect", str(tmp_path / "none.mp4"), "--out",
                        str(tmp_path / "x.json")], capture_output=True, text=True)
    assert r.returncode == 1 and "none.mp4: no such video file" in r.stderr


def offline(args: list) -> list:
    """args run with the network namespace cut (unshare -n), where this machine allows it."""
    probe = subprocess.run(["unshare", "-n", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("unshare -n is not allowed here: " + probe.stderr.decode().strip())
    return ["unshare", "-n"] + args


def test_fit_video_offline_writes_a_result(detector, tmp_path):
    clip = tmp_path / "clip.mp4"
    write_video(detector, clip, DEMO, 30, size=(884, 497))
    out = tmp_path / "fit.npz"
    r = subprocess.run(offline(["python3", "-m", "grammar.cli", "fit", "--video", str(clip), "--quality", "draft",
                                "--out", str(out), "--quiet"]), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    result = grammar.FitResult.load(str(out))
    assert result.joints.shape == (30, 22, 3) and np.isfinite(result.joints).all()
    assert "prior kept on" in r.stderr or "prior not used" in r.stderr
