"""2D keypoint importers: every layout and file kind, several people, gaps, malformed files."""
# Tolerances: 1e-6 px for coordinates copied from float32 files (float32 keeps 7 digits of
# values up to ~2000 px); frame counts and rates of the shipped video track within their known
# ranges (260 to 267 frames, 20 to 35 fps: its frame times jitter).
import json
import os
import pathlib

import numpy as np
import pytest

import grammar
from grammar.io import keypoints as kp

ROOT = pathlib.Path(__file__).resolve().parents[2]
CALISCOPE = ROOT.parent / "shared" / "data" / "caliscope-holistic" / "xy_HOLISTIC.csv"


def detector_track(layout, T=12, seed=0, offset=(0.0, 0.0), scale=1.0):
    """A raw T x K x 3 track for a layout: joints where the walk's projected joints are, the
    detector-only ones (eyes, toes...) near the head or feet; confidence 0.9."""
    rng = np.random.default_rng(seed)
    names = kp.LAYOUTS[layout]
    joints = grammar.convert_bvh(str(ROOT / "examples" / "cmu_01_01_walk.bvh")).clip.joints[:T]
    # a camera 4 m in front (along -y), looking at +y: x to the right, z up becomes -v
    uv = np.stack([960 + 400 * joints[..., 0], 900 - 400 * joints[..., 2]], axis=-1) * scale + offset
    where = {n: i for i, n in enumerate(grammar.JOINT_NAMES)}
    raw = np.zeros((T, len(names), 3))
    for k, n in enumerate(names):
        base = n.replace("mid_hip", "pelvis").replace("upper_neck", "neck")
        if base in where:
            raw[:, k, :2] = uv[:, where[base]]
        elif "toe" in base or "foot_index" in base or "heel" in base:
            raw[:, k, :2] = uv[:, where["left_foot" if base.startswith("left") else "right_foot"]]
        else:
            raw[:, k, :2] = uv[:, where["head"]] + rng.normal(0, 5, 2)
        raw[:, k, 2] = 0.9
    return raw


def write_openpose(folder, people_per_frame, skip=()):
    folder.mkdir(exist_ok=True)
    for t, people in enumerate(people_per_frame):
        if t in skip:
            continue
        doc = {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": p.reshape(-1).tolist()}
                                           for p in people]}
        (folder / f"video_{t:012d}_keypoints.json").write_text(json.dumps(doc))
    return folder


@pytest.mark.parametrize("layout", ["openpose", "openpose25b", "openpose18"])
def test_openpose_folders_map_onto_smpl(tmp_path, layout):
    raw = detector_track(layout)
    track = kp.read_keypoints(write_openpose(tmp_path / "json", [[p] for p in raw]), layout, fps=25.0)
    assert track.points.shape == (12, 22, 2) and track.fps == 25.0 and track.layout == layout
    names = kp.LAYOUTS[layout]
    j = grammar.JOINT_NAMES.index
    assert np.allclose(track.points[:, j("left_knee")], raw[:, names.index("left_knee"), :2])
    assert np.allclose(track.points[:, j("left_hip")], raw[:, names.index("left_hip"), :2])
    assert track.weights[j("left_knee")] == 1.0 and track.weights[j("left_hip")] == 0.5
    assert track.weights[j("spine2")] == 0.0 and np.isnan(track.points[:, j("spine2")]).all()
    assert (track.confidence[:, j("spine2")] == 0).all()
    has_toes = "left_big_toe" in names
    assert (track.weights[j("left_foot")] > 0) == has_toes
    # the pelvis is the mid-hip where the layout has one, else the hips' midpoint
    pelvis = raw[:, names.index("mid_hip"), :2] if "mid_hip" in names else \
        raw[:, [names.index("left_hip"), names.index("right_hip")], :2].mean(axis=1)
    assert np.allclose(track.points[:, j("pelvis")], pelvis)


def test_coco17_in_both_json_kinds(tmp_path):
    raw = detector_track("coco17")
    results = [{"image_id": t, "category_id": 1, "keypoints": raw[t].reshape(-1).tolist(), "score": 0.9}
               for t in range(len(raw)) if t != 4]
    (tmp_path / "results.json").write_text(json.dumps(results))
    a = kp.read_keypoints(tmp_path / "results.json", "coco17")
    frames = [{"frame_id": t, "instances": [{"keypoints": raw[t, :, :2].tolist(), "keypoint_scores": raw[t, :, 2].tolist()}]}
              for t in range(len(raw))]
    (tmp_path / "mmpose.json").write_text(json.dumps(frames))
    b = kp.read_keypoints(tmp_path / "mmpose.json", "coco17")
    assert a.num_frames == b.num_frames == 12
    assert (a.confidence[4] == 0).all()  # image 4 had nobody: a frame of zero confidence
    ok = np.arange(12) != 4
    assert np.allclose(a.points[ok], b.points[ok], equal_nan=True)


def test_mediapipe_json_in_image_normalised_coordinates(tmp_path):
    raw = detector_track("mediapipe")
    frames = [[{"x": x / 1920, "y": y / 1080, "visibility": c} for x, y, c in f] for f in raw]
    (tmp_path / "mp.json").write_text(json.dumps(frames))
    with pytest.raises(kp.KeypointFormatError, match="image_size"):
        kp.read_keypoints(tmp_path / "mp.json", "mediapipe")
    track = kp.read_keypoints(tmp_path / "mp.json", "mediapipe", image_size=(1920, 1080))
    j = grammar.JOINT_NAMES.index("right_wrist")
    assert np.allclose(track.points[:, j], raw[:, kp.LAYOUTS["mediapipe"].index("right_wrist"), :2], atol=1e-6)


@pytest.mark.skipif(not CALISCOPE.exists(), reason="needs ../shared/data")
def test_the_real_caliscope_recording():
    with pytest.raises(kp.KeypointFormatError, match="choose one with camera="):
        kp.read_keypoints(CALISCOPE, "mediapipe")
    track = kp.read_keypoints(CALISCOPE, "mediapipe", camera=2)
    assert 260 <= track.num_frames <= 267
    j = grammar.JOINT_NAMES.index
    seen = track.confidence > 0
    assert seen[:, j("left_shoulder")].mean() > 0.9 and seen[:, j("spine1")].sum() == 0
    inside = track.points[seen[:, j("left_shoulder")], j("left_shoulder")]
    assert ((inside >= 0) & (inside <= [1280, 720])).all()
    assert 20 < track.fps < 35  # from the frame times


def test_several_people_follow_one_track_or_the_one_asked_for(tmp_path):
    big = detector_track("openpose")
    small = detector_track("openpose", offset=(-700.0, 0.0), scale=0.5)
    # the small person comes first in every file; in frame 6 the big one is missing
    frames = [[small[t], big[t]] if t != 6 else [small[t]] for t in range(12)]
    folder = write_openpose(tmp_path / "two", frames, skip=(9,))
    followed = kp.read_keypoints(folder, "openpose")
    j = grammar.JOINT_NAMES.index("left_ankle")
    k = kp.LAYOUTS["openpose"].index("left_ankle")
    for t in (0, 5, 7, 11):
        assert np.allclose(followed.points[t, j], big[t, k, :2])
    assert (followed.confidence[9] == 0).all()  # no file for frame 9
    chosen = kp.read_keypoints(folder, "openpose", person=0)
    assert np.allclose(chosen.points[3, j], small[3, k, :2])


def test_malformed_files_name_the_file_and_frame(tmp_path):
    with pytest.raises(kp.KeypointFormatError, match="no such file"):
        kp.read_keypoints(tmp_path / "nothing", "openpose")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(kp.KeypointFormatError, match="no .json files"):
        kp.read_keypoints(empty, "openpose")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x_000000000000_keypoints.json").write_text("{not json")
    with pytest.raises(kp.KeypointFormatError, match="x_000000000000_keypoints.json: not readable JSON"):
        kp.read_keypoints(bad, "openpose")
    short = write_openpose(tmp_path / "short", [[np.zeros((18, 3))]])
    with pytest.raises(kp.KeypointFormatError, match="frame 0: expected 25 keypoints"):
        kp.read_keypoints(short, "openpose")
    with pytest.raises(ValueError, match="unknown keypoint format"):
        kp.read_keypoints(short, "body_135")
    csv = tmp_path / "xy.csv"
    csv.write_text("a,b\n1,2\n")
    with pytest.raises(kp.KeypointFormatError, match="caliscope's columns"):
        kp.read_keypoints(csv, "mediapipe")
    blank = write_openpose(tmp_path / "blank", [[np.zeros((25, 3))]])
    with pytest.raises(kp.KeypointFormatError, match="no keypoint has a positive confidence"):
        kp.read_keypoints(blank, "openpose")


def test_malformed_coco_and_mediapipe_json_name_the_file_and_frame(tmp_path):
    coco = tmp_path / "coco.json"
    coco.write_text(json.dumps([{"image_id": 0, "keypoints": [1.0] * 30, "score": 1.0}]))
    with pytest.raises(kp.KeypointFormatError, match=r"coco.json, frame 0: expected 17 keypoints"):
        kp.read_keypoints(coco, "coco17")
    coco.write_text(json.dumps({"a": 1}))
    with pytest.raises(kp.KeypointFormatError, match="expected a list of detections or frames"):
        kp.read_keypoints(coco, "coco17")
    mp = tmp_path / "mp.json"
    mp.write_text(json.dumps([[{"x": 0.5, "y": 0.5, "visibility": 1.0}] * 33]))
    with pytest.raises(kp.KeypointFormatError, match="normalised to the image; give image_size"):
        kp.read_keypoints(mp, "mediapipe")
    mp.write_text(json.dumps([[{"x": 0.5}] * 12]))
    with pytest.raises(kp.KeypointFormatError, match=r"mp.json, frame 0: landmarks need 'x' and 'y'"):
        kp.read_keypoints(mp, "mediapipe", image_size=(640, 480))
