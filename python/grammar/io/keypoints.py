"""2D keypoint tracks from pose detectors, mapped onto the SMPL-22 joints.

    >>> kp = grammar.read_keypoints("video/json/", format="openpose")   # a folder of per-frame JSON
    >>> kp.points.shape, kp.confidence.shape, kp.weights.shape           # (T, 22, 2), (T, 22), (22,)

Layouts (`LAYOUTS`): OpenPose BODY_25, BODY_25B and COCO-18; COCO-17 (MMPose, ViTPose, Detectron2);
MediaPipe Pose's 33 landmarks. Files:
- `openpose`, `openpose25b`, `openpose18`: a folder of OpenPose's per-frame `*_keypoints.json`
  ({"people": [{"pose_keypoints_2d": [x, y, c, ...]}]}), frames in the order of the number in the
  file names; a missing frame number is a frame with nobody in it.
- `coco17`: one JSON file, either COCO's results list ([{"image_id", "keypoints": [51 numbers],
  "score"}], frames by image_id) or MMPose's predictions ([{"frame_id", "instances": [{"keypoints":
  [[x, y], ...], "keypoint_scores": [...]}]}], or a list of such frames).
- `mediapipe`: caliscope's CSV (sync_index, port, frame_index, frame_time, point_id, img_loc_x,
  img_loc_y; pick the camera with `camera=`), or a JSON list of frames, each a list of 33
  {"x", "y", "visibility"} landmarks (normalised to the image unless they exceed 1) or
  {"landmarks": [...]}, or `grammar detect`'s file ({"format": "grammar-detect", "version": 1,
  "fps", "image_size", "frames": [...]}, pixels; its fps and image size are used, whatever
  `fps` and `image_size` say, as a CSV's frame_time is).

Each SMPL joint takes the detector joint (or the mean of two) that sits where it does, with a
weight saying how well it corresponds (`weights`): 1 for shoulders, elbows, wrists, knees and
ankles; 0.5 for the hips (detectors place them higher and wider than SMPL's hip joints), the pelvis
(their midpoint), the neck (OpenPose's neck, or the mid-shoulders), the head (the mid-ears) and the
toes (big toe or foot index, where the layout has one); 0 for the spine and collars, which no
detector marks. Several people in a frame: `person=` picks one by its index, else one track is
followed, starting from the largest person and then the one nearest the last frame's. Missing
frames and joints have zero confidence (and NaN points). Bad files raise KeypointFormatError (a
grammar.FileFormatError, so a ValueError) naming the file, the frame or line, and the problem.
"""
from __future__ import annotations

import csv
import dataclasses
import glob
import json
import os
import re

import numpy as np

from .. import _native, limits
from .errors import KeypointFormatError

# Detector joint names, in each layout's order.
LAYOUTS = {
    "openpose": ("nose", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder", "left_elbow",
                 "left_wrist", "mid_hip", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee",
                 "left_ankle", "right_eye", "left_eye", "right_ear", "left_ear", "left_big_toe", "left_small_toe",
                 "left_heel", "right_big_toe", "right_small_toe", "right_heel"),
    "openpose25b": ("nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
                    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee",
                    "right_knee", "left_ankle", "right_ankle", "upper_neck", "head_top", "left_big_toe",
                    "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel"),
    "openpose18": ("nose", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder", "left_elbow",
                   "left_wrist", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle",
                   "right_eye", "left_eye", "right_ear", "left_ear"),
    "coco17": ("nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
               "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee",
               "right_knee", "left_ankle", "right_ankle"),
    "mediapipe": ("nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
                  "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
                  "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
                  "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip", "right_hip",
                  "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel", "right_heel",
                  "left_foot_index", "right_foot_index"),
}
FORMATS = tuple(LAYOUTS)

# SMPL joint: (detector joints averaged, weight). The first candidate a layout has is used.
_MAPPING = {
    "pelvis": [(("mid_hip",), 0.5), (("left_hip", "right_hip"), 0.5)],
    "left_hip": [(("left_hip",), 0.5)],
    "right_hip": [(("right_hip",), 0.5)],
    "left_knee": [(("left_knee",), 1.0)],
    "right_knee": [(("right_knee",), 1.0)],
    "left_ankle": [(("left_ankle",), 1.0)],
    "right_ankle": [(("right_ankle",), 1.0)],
    "left_foot": [(("left_big_toe",), 0.5), (("left_foot_index",), 0.5)],
    "right_foot": [(("right_big_toe",), 0.5), (("right_foot_index",), 0.5)],
    "neck": [(("neck",), 0.5), (("upper_neck",), 0.5), (("left_shoulder", "right_shoulder"), 0.5)],
    "head": [(("left_ear", "right_ear"), 0.5)],
    "left_shoulder": [(("left_shoulder",), 1.0)],
    "right_shoulder": [(("right_shoulder",), 1.0)],
    "left_elbow": [(("left_elbow",), 1.0)],
    "right_elbow": [(("right_elbow",), 1.0)],
    "left_wrist": [(("left_wrist",), 1.0)],
    "right_wrist": [(("right_wrist",), 1.0)],
}


@dataclasses.dataclass
class Keypoints2D:
    """A 2D track on the SMPL-22 joints: points T x 22 x 2 (pixels, NaN where none), confidence
    T x 22 (0 where missing), weights 22 (how well each SMPL joint has a counterpart), the raw
    detector track T x K x 3 (x, y, confidence) in `layout`'s order, fps, image_size (W, H) if known."""
    points: np.ndarray
    confidence: np.ndarray
    weights: np.ndarray
    raw: np.ndarray
    layout: str
    fps: float
    image_size: tuple | None
    path: str

    @property
    def num_frames(self) -> int:
        return len(self.points)


def mapping(layout: str):
    """For each SMPL joint: (indices of the detector joints averaged, weight), or ((), 0)."""
    names = LAYOUTS[layout]
    out = []
    for joint in _native.JOINT_NAMES:
        chosen = ((), 0.0)
        for sources, weight in _MAPPING.get(joint, []):
            if all(s in names for s in sources):
                chosen = (tuple(names.index(s) for s in sources), weight)
                break
        out.append(chosen)
    return out


def to_smpl(raw: np.ndarray, layout: str):
    """(points T x 22 x 2, confidence T x 22, weights 22) from a raw T x K x 3 detector track.
    A joint averaged from two takes the smaller confidence; zero confidence means missing."""
    T = len(raw)
    points = np.full((T, 22, 2), np.nan)
    confidence = np.zeros((T, 22))
    weights = np.zeros(22)
    for j, (sources, weight) in enumerate(mapping(layout)):
        if not sources:
            continue
        weights[j] = weight
        src = raw[:, list(sources)]
        conf = np.nan_to_num(src[..., 2], nan=0.0).min(axis=1)
        ok = conf > 0
        points[ok, j] = src[ok, :, :2].mean(axis=1)
        confidence[:, j] = np.clip(conf, 0.0, 1.0)
    return points, confidence, weights


def read_keypoints(path: str, format: str, fps: float = 30.0, person: int | None = None,
                   camera: int | None = None, image_size=None) -> Keypoints2D:
    """Reads a 2D keypoint track (see the module's text) and maps it onto SMPL-22."""
    path = os.fspath(path)
    if not isinstance(format, str) or format not in LAYOUTS:
        raise ValueError(f"unknown keypoint format {format!r}; expected one of {', '.join(FORMATS)}")
    for name, value in (("person", person), ("camera", camera)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0):
            raise ValueError(f"{name} must be a whole number, 0 or more, got {value!r}")
    fps = limits.check_fps(fps)
    size = check_image_size(image_size)
    if not os.path.exists(path):
        raise KeypointFormatError(f"{path}: no such file or folder")
    K = len(LAYOUTS[format])
    if format.startswith("openpose"):
        frames = _openpose_folder(path, K)
    elif format == "coco17":
        frames = _coco_json(path, K)
    elif path.lower().endswith(".csv"):
        frames, fps_file = _caliscope_csv(path, camera)
        if fps_file is not None:
            try:
                fps = limits.check_fps(fps_file, "the frame rate its frame_time column gives")
            except ValueError as e:
                raise KeypointFormatError(f"{path}: {e}") from None
    else:
        frames, detected = _mediapipe_json(path, K, size)
        if detected:  # grammar detect's file: its video's rate (over --every) and upright size win
            try:
                fps = limits.check_fps(detected["fps"], "its fps")
                size = check_image_size(detected["image_size"], "its image_size")
            except ValueError as e:
                raise KeypointFormatError(f"{path}: {e}") from None
    if not frames:
        raise KeypointFormatError(f"{path}: no frames")
    raw = _follow(frames, K, person, path)
    points, confidence, weights = to_smpl(raw, format)
    if not (confidence > 0).any():
        raise KeypointFormatError(f"{path}: no keypoint has a positive confidence in any frame")
    return Keypoints2D(points, confidence, weights, raw, format, float(fps), size, path)


def check_image_size(image_size, what: str = "image_size") -> tuple | None:
    """(W, H) as whole pixels, checked: two numbers from 1 to limits.MAX_IMAGE_SIDE (None stays None)."""
    if image_size is None:
        return None
    try:
        size = limits.real_array(image_size, what).reshape(-1)
    except ValueError:
        size = np.array([])
    if size.shape != (2,) or not (np.isfinite(size).all() and (size >= 1).all() and
                                  (size <= limits.MAX_IMAGE_SIDE).all()):
        raise ValueError(f"{what} must be two numbers W, H from 1 to {limits.MAX_IMAGE_SIDE} pixels, "
                         f"got {image_size!r}")
    return int(round(size[0])), int(round(size[1]))


def _person_array(path: str, frame: int, values, K: int) -> np.ndarray:
    """One person's K x 3 (x, y, confidence) from a list of 3K numbers, checked."""
    if not isinstance(values, (list, tuple, np.ndarray)):
        raise KeypointFormatError(f"{path}, frame {frame}: expected a list of {3 * K} numbers (x, y, confidence "
                                  f"per keypoint), got {type(values).__name__}")
    try:
        a = limits.real_array(values, "keypoints")
    except ValueError as e:
        raise KeypointFormatError(f"{path}, frame {frame}: {e}") from None
    if a.size != 3 * K:
        raise KeypointFormatError(f"{path}, frame {frame}: expected {K} keypoints (x, y, confidence: {3 * K} "
                                  f"numbers), got {a.size} numbers")
    a = a.reshape(K, 3)
    if not np.isfinite(a).all():
        raise KeypointFormatError(f"{path}, frame {frame}: NaN or infinite keypoint values")
    far = np.abs(a[:, :2]).max()
    if far > limits.MAX_PIXEL_COORDINATE:
        raise KeypointFormatError(f"{path}, frame {frame}: a keypoint at {far:g} px; expected pixel coordinates "
                                  f"within {limits.MAX_PIXEL_COORDINATE:g}")
    return a


def _load_json(path: str):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise KeypointFormatError(f"{path}: not readable JSON ({e})") from None


def _openpose_folder(path: str, K: int) -> list:
    files = [path]
    if os.path.isdir(path):  # OpenPose's own files when there are any (other JSON may sit beside them)
        files = sorted(glob.glob(os.path.join(path, "*_keypoints.json"))) or sorted(glob.glob(os.path.join(path, "*.json")))
    if not files:
        raise KeypointFormatError(f"{path}: no .json files (OpenPose writes one per frame)")
    numbered = []
    for f in files:
        digits = re.findall(r"\d+", os.path.basename(f))
        numbered.append((int(digits[-1]) if digits else len(numbered), f))
    numbered.sort()
    first = numbered[0][0]
    _check_span(path, "the frame numbers in its file names", first, numbered[-1][0])
    frames = [[] for _ in range(numbered[-1][0] - first + 1)]
    for number, f in numbered:
        data = _load_json(f)
        if not isinstance(data, dict) or not isinstance(data.get("people"), list):
            raise KeypointFormatError(f"{f}: no 'people' list (not an OpenPose keypoint file)")
        for k, p in enumerate(data["people"]):
            if not isinstance(p, dict) or "pose_keypoints_2d" not in p:
                raise KeypointFormatError(f"{f}: person {k} is {_shown(p)}, not an object with 'pose_keypoints_2d'")
            frames[number - first].append(_person_array(f, number, p["pose_keypoints_2d"], K))
    return frames


def _coco_json(path: str, K: int) -> list:
    data = _load_json(path)
    if isinstance(data, dict) and "instance_info" in data:  # MMPose's --save-predictions
        data = data["instance_info"]
    if not isinstance(data, list):
        raise KeypointFormatError(f"{path}: expected a list of detections or frames")
    if data and isinstance(data[0], dict) and "keypoints" in data[0] and "instances" not in data[0]:
        by_image: dict = {}
        for k, d in enumerate(data):
            if not isinstance(d, dict) or "keypoints" not in d:
                raise KeypointFormatError(f"{path}: detection {k} has no 'keypoints'")
            image_id = _image_id(path, k, d.get("image_id", k))
            by_image.setdefault(image_id, []).append(_person_array(path, image_id, d["keypoints"], K))
        kinds = {isinstance(i, str) for i in by_image}
        if len(kinds) > 1:
            raise KeypointFormatError(f"{path}: image_id mixes numbers and text; expected one or the other")
        ids = sorted(by_image)
        if kinds == {False}:  # numbers: frames by number, missing numbers are empty frames
            _check_span(path, "image_id", ids[0], ids[-1])
            frames = [[] for _ in range(ids[-1] - ids[0] + 1)]
            for i in ids:
                frames[i - ids[0]] = by_image[i]
            return frames
        return [by_image[i] for i in ids]
    frames = []
    for k, frame in enumerate(data):
        instances = frame.get("instances") if isinstance(frame, dict) else frame
        if not isinstance(instances, list):
            raise KeypointFormatError(f"{path}, frame {k}: no 'instances' list")
        people = []
        for inst in instances:
            if not isinstance(inst, dict):
                raise KeypointFormatError(f"{path}, frame {k}: an instance is {_shown(inst)}, not an object")
            try:
                xy = np.asarray(inst["keypoints"], dtype=np.float64).reshape(K, 2)
                scores = np.asarray(inst.get("keypoint_scores", np.ones(K)), dtype=np.float64).reshape(K)
            except (KeyError, ValueError, TypeError):
                raise KeypointFormatError(f"{path}, frame {k}: an instance without {K} 'keypoints' [x, y] "
                                          "and 'keypoint_scores'") from None
            people.append(_person_array(path, k, np.column_stack([xy, scores]), K))
        frames.append(people)
    return frames


def _mediapipe_json(path: str, K: int, image_size) -> tuple:
    """(frames, the detection file's header or None)."""
    data = _load_json(path)
    detected = None
    if isinstance(data, dict) and data.get("format") == "grammar-detect":
        if data.get("version") != 1 or not isinstance(data.get("frames"), list):
            raise KeypointFormatError(f"{path}: a grammar-detect file of version {data.get('version')!r}; "
                                      "this reader knows version 1 with a list of frames")
        detected = dict(fps=data.get("fps"), image_size=data.get("image_size"))
        data = data["frames"]
    if not isinstance(data, list):
        raise KeypointFormatError(f"{path}: expected a list of frames")
    frames = []
    for k, frame in enumerate(data):
        landmarks = frame.get("landmarks", frame.get("pose_landmarks")) if isinstance(frame, dict) else frame
        if landmarks is None or (isinstance(landmarks, list) and len(landmarks) == 0):
            frames.append([])
            continue
        if not isinstance(landmarks, list):
            raise KeypointFormatError(f"{path}, frame {k}: expected a list of {K} landmarks or "
                                      f"{{\"landmarks\": [...]}}, got {_shown(landmarks)}")
        try:
            a = np.array([[m["x"], m["y"], m.get("visibility", m.get("presence", 1.0))] for m in landmarks], float)
        except (KeyError, TypeError, AttributeError, ValueError):
            raise KeypointFormatError(f"{path}, frame {k}: landmarks need 'x' and 'y' numbers") from None
        if len(a) != K:
            raise KeypointFormatError(f"{path}, frame {k}: expected {K} landmarks, got {len(a)}")
        if detected is None and np.nanmax(np.abs(a[:, :2])) <= 1.5:  # normalised coordinates
            if image_size is None:
                raise KeypointFormatError(f"{path}: the landmarks are normalised to the image; give image_size (W, H)")
            a[:, 0] *= image_size[0]
            a[:, 1] *= image_size[1]
        frames.append([_person_array(path, k, a, K)])
    return frames, detected


def _caliscope_csv(path: str, camera: int | None):
    """caliscope's xy_*.csv: a row per landmark seen. Returns (frames, fps from frame_time)."""
    rows = []
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            need = {"port", "frame_index", "point_id", "img_loc_x", "img_loc_y"}
            if not reader.fieldnames or not need <= set(reader.fieldnames):
                raise KeypointFormatError(f"{path}: expected caliscope's columns {', '.join(sorted(need))}, "
                                          f"got {', '.join(reader.fieldnames or [])}")
            for number, r in enumerate(reader, 2):
                try:
                    rows.append((int(r["port"]), int(r["frame_index"]), int(r["point_id"]), float(r["img_loc_x"]),
                                 float(r["img_loc_y"]), float(r["frame_time"]) if r.get("frame_time") else np.nan))
                except (TypeError, ValueError):
                    raise KeypointFormatError(f"{path}, line {number}: not a number where one was expected") from None
                if max(abs(v) for v in rows[-1][:3]) > limits.MAX_FILE_INTEGER:
                    raise KeypointFormatError(f"{path}, line {number}: port, frame_index or point_id is beyond "
                                              f"{limits.MAX_FILE_INTEGER} (2^53)")
                if rows[-1][2] < 0:
                    raise KeypointFormatError(f"{path}, line {number}: point_id {rows[-1][2]}; expected a landmark "
                                              "number from 0 (MediaPipe's 0 to 32)")
                if not np.isfinite(rows[-1][3:5]).all() or np.abs(rows[-1][3:5]).max() > limits.MAX_PIXEL_COORDINATE:
                    raise KeypointFormatError(f"{path}, line {number}: img_loc ({rows[-1][3]:g}, {rows[-1][4]:g}) "
                                              f"is not a pixel position within {limits.MAX_PIXEL_COORDINATE:g}")
    except (OSError, UnicodeDecodeError) as e:
        raise KeypointFormatError(f"{path}: cannot read it ({e})") from None
    if not rows:
        raise KeypointFormatError(f"{path}: no rows")
    a = np.array(rows)
    ports = sorted(set(a[:, 0].astype(int)))
    if camera is None:
        if len(ports) > 1:
            raise KeypointFormatError(f"{path}: holds cameras {ports}; choose one with camera=")
        camera = ports[0]
    if camera not in ports:
        raise KeypointFormatError(f"{path}: no camera {camera}; it holds {ports}")
    a = a[(a[:, 0] == camera) & (a[:, 2] < 33)]  # higher point_ids: hand or face landmarks
    if not len(a):
        raise KeypointFormatError(f"{path}: camera {camera} has no pose landmarks (point_id 0 to 32)")
    first, last = int(a[:, 1].min()), int(a[:, 1].max())
    _check_span(path, "frame_index", first, last)
    frames = [[] for _ in range(last - first + 1)]
    raw = np.zeros((last - first + 1, 33, 3))
    seen = np.zeros(last - first + 1, bool)
    for _, frame, point, x, y, _ in a:
        raw[int(frame) - first, int(point)] = (x, y, 1.0)
        seen[int(frame) - first] = True
    for t in np.flatnonzero(seen):
        frames[t] = [raw[t]]
    times = {}
    for _, frame, _, _, _, time_s in a:
        times.setdefault(int(frame), time_s)
    ordered = np.array([times[k] for k in sorted(times)])
    steps = np.diff(ordered)
    steps = steps[np.isfinite(steps) & (steps > 0)]
    fps = float(1.0 / np.median(steps)) if len(steps) else None
    return frames, fps


def _check_span(path: str, what: str, first: int, last: int) -> None:
    """Frames numbered first to last are allocated as a list: at most limits.MAX_FRAMES of them."""
    if last - first + 1 > limits.MAX_FRAMES:
        raise KeypointFormatError(f"{path}: {what} run from {first} to {last}, over the limit of "
                                  f"{limits.MAX_FRAMES} frames")


def _image_id(path: str, k: int, image_id):
    """A COCO detection's image_id: a whole number or text."""
    if isinstance(image_id, float) and image_id.is_integer():
        image_id = int(image_id)
    if isinstance(image_id, bool) or not isinstance(image_id, (int, str)):
        raise KeypointFormatError(f"{path}: detection {k} has image_id {_shown(image_id)}; expected a whole "
                                  "number or text")
    return image_id


def _shown(value) -> str:
    text = json.dumps(value) if not isinstance(value, np.ndarray) else repr(value)
    return text if len(text) <= 40 else text[:40] + "..."


def _size(person: np.ndarray) -> float:
    ok = person[:, 2] > 0
    if ok.sum() < 2:
        return 0.0
    return float(np.ptp(person[ok, :2], axis=0).max())


def _centre(person: np.ndarray) -> np.ndarray:
    ok = person[:, 2] > 0
    return person[ok, :2].mean(axis=0) if ok.any() else np.full(2, np.nan)


def _follow(frames: list, K: int, person: int | None, path: str) -> np.ndarray:
    """One person's T x K x 3 track: by index, or following one person from frame to frame (the
    largest at first, then whoever is nearest where the person last was, within one body size;
    a frame with nobody that near counts as missing)."""
    T = len(frames)
    raw = np.zeros((T, K, 3))
    if person is not None:
        if person < 0:
            raise ValueError(f"person must be 0 or more, got {person}")
        for t, people in enumerate(frames):
            if person < len(people):
                raw[t] = people[person]
        return raw
    last = None
    for t, people in enumerate(frames):
        people = [p for p in people if np.isfinite(_centre(p)).all()]
        if not people:
            continue
        if last is None:
            chosen = max(people, key=_size)
        else:
            scale = max(_size(last), 1.0)
            distance = [np.linalg.norm(_centre(p) - _centre(last)) / scale for p in people]
            k = int(np.argmin(distance))
            if distance[k] > 1.0:
                continue
            chosen = people[k]
        raw[t] = chosen
        last = chosen
    return raw
