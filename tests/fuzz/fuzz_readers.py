"""atheris fuzz targets for the Python readers: `python fuzz_readers.py TARGET [libFuzzer flags] [CORPUS...]`.

Targets: track_npz, track_csv (grammar.read_track), openpose, coco, mediapipe (JSON) and caliscope
(MediaPipe's CSV) (grammar.read_keypoints). The property, for every input:
- the reader returns a well-formed result (the documented shapes and dtypes, at least one frame,
  a finite positive fps, values finite where the docs promise it), or
- it raises the documented error (TrackFormatError / KeypointFormatError, both ValueErrors) whose
  message names the file;
- anything else (another exception, a broken promise, MemoryError under the harness's address
  space limit, over 10 s on one input via libFuzzer's -timeout) is a crash.
Each input is tried twice: its bytes as the file itself, and as the choices of a generator of
valid-ish files (the format's own structure with any value swapped for an odd one: NaN, 1e308,
10^12, negative ids, wrong lengths, nulls, odd dtypes and shapes), which reaches far deeper than
raw bytes. scripts/fuzz.sh runs them; tests/fuzz/corpus/<target>/ holds the seeds.
"""
from __future__ import annotations

import csv
import io
import json
import glob
import os
import resource
import shutil
import sys
import tempfile
import warnings

import atheris
import numpy as np

with atheris.instrument_imports(include=["grammar"]):
    from grammar.io import keypoints as kp
    from grammar.io import results, tracks
    from grammar._native import JOINT_NAMES

MEMORY_LIMIT_BYTES = 6 << 30  # address space: numpy, atheris and the module reserve ~1.5 GiB
NUMBERS = [0, 1, -1, -5, 0.5, 1.5, 2, 3, 21, 22, 32, 33, 65, 66, 67, 1e30, -1e30, 1e308, -1e308, 10**12, -10**12,
           2**63, -0.0, 5e-324, 1e-300, float("nan"), float("inf"), float("-inf")]
KEYS = ["people", "pose_keypoints_2d", "person_id", "version", "image_id", "category_id", "keypoints", "score",
        "instances", "keypoint_scores", "frame_id", "instance_info", "landmarks", "pose_landmarks", "x", "y", "z",
        "visibility", "presence"]
DTYPES = ["<f8", "<f4", "<f2", ">f8", "<i8", "<i4", "u1", "?", "<c16", "<U3", "S2", "V4", "<M8[s]", "O"]
NUMBER_TEXT = ["0", "1.5", "-2", "nan", "NaN", "inf", "-inf", "1e308", "1e309", "", " ", "x", "1,5", "0x10",
               "1_000", "\u0661", "\x00"]


# ---- generators of valid-ish values, driven by the fuzzer's bytes -------------------------------

def number(fdp):
    k = fdp.ConsumeIntInRange(0, len(NUMBERS))
    return NUMBERS[k] if k < len(NUMBERS) else fdp.ConsumeRegularFloat()


def anything(fdp, depth=0):
    kind = fdp.ConsumeIntInRange(0, 6 if depth < 3 else 4)
    if kind == 0:
        return None
    if kind == 1:
        return fdp.ConsumeBool()
    if kind in (2, 3):
        return number(fdp)
    if kind == 4:
        return fdp.ConsumeUnicodeNoSurrogates(fdp.ConsumeIntInRange(0, 4))
    if kind == 5:
        return [anything(fdp, depth + 1) for _ in range(fdp.ConsumeIntInRange(0, 3))]
    return {fdp.PickValueInList(KEYS): anything(fdp, depth + 1) for _ in range(fdp.ConsumeIntInRange(0, 3))}


def odd(fdp, make):
    """Usually make(), sometimes any other value in its place (1 time in 8)."""
    return anything(fdp) if fdp.ConsumeIntInRange(0, 7) == 0 else make()


def count_near(fdp, n):
    """n, or a count near it, or 0."""
    return max(0, n + fdp.PickValueInList([0, 0, 0, 0, -1, 1, -n, 3 - n]))


def numbers(fdp, n):
    return [odd(fdp, lambda: number(fdp) if fdp.ConsumeIntInRange(0, 3) == 0 else fdp.ConsumeFloatInRange(0.0, 2000.0))
            for _ in range(count_near(fdp, n))]


def array(fdp, shape):
    """An array of about this shape (a dimension may be off, or added, or dropped) and some dtype."""
    shape = [count_near(fdp, d) if fdp.ConsumeIntInRange(0, 3) == 0 else d for d in shape]
    if fdp.ConsumeIntInRange(0, 7) == 0:
        shape = shape[:-1] if fdp.ConsumeBool() else shape + [fdp.ConsumeIntInRange(0, 3)]
    dtype = "<f8" if fdp.ConsumeBool() else fdp.PickValueInList(DTYPES)
    size = int(np.prod(shape))
    values = np.array([number(fdp) if fdp.ConsumeIntInRange(0, 7) == 0 else fdp.ConsumeFloatInRange(-2.0, 2.0)
                       for _ in range(min(size, 64))] + [0.0] * max(0, size - 64)).reshape(shape)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return values.astype(dtype)
    except (ValueError, TypeError, OverflowError):
        return values


# ---- files ------------------------------------------------------------------------------------

def npz_file(fdp) -> bytes:
    T = fdp.ConsumeIntInRange(0, 4)
    fields = {"joints": (T, 22, 3), "fps": (), "trans": (T, 3), "root_orient": (T, 3), "pose_body": (T, 63),
              "offsets": (22, 3), "ground": (4,), "contacts": (T, 9), "interaction": (T, 22, 2),
              "initial_joints": (T, 22, 3), "camera_K": (3, 3), "camera_R": (3, 3), "camera_t": (3,),
              "prior": (), "cancelled": ()}
    result = fdp.ConsumeBool()
    arrays = {}
    for name, shape in fields.items():
        wanted = name in ("joints", "fps") or (result and name in results.RESULT_FIELDS)
        if fdp.ConsumeIntInRange(0, 15) < (12 if wanted else 1):
            arrays[name] = array(fdp, list(shape))
    if fdp.ConsumeIntInRange(0, 7) == 0:
        arrays["joints"] = np.asarray(anything(fdp), dtype=object)  # pickled: must be refused, never run
    buf = io.BytesIO()
    (np.savez_compressed if fdp.ConsumeIntInRange(0, 7) == 0 else np.savez)(buf, **arrays)
    return buf.getvalue()


def csv_file(fdp) -> bytes:
    lines = []
    if fdp.ConsumeBool():
        lines.append("# fps: " + fdp.PickValueInList(NUMBER_TEXT))
    header = fdp.ConsumeBool()
    width = 66
    if header:
        names = ["frame"] + [f"{n}_{a}" for n in JOINT_NAMES for a in "xyz"]
        if fdp.ConsumeBool():
            names = [odd(fdp, lambda: n) for n in names]
        lines.append(",".join(str(n) for n in names))
        width = 67
    elif fdp.ConsumeBool():
        width = 67
    for _ in range(fdp.ConsumeIntInRange(0, 4)):
        cells = [fdp.PickValueInList(NUMBER_TEXT) if fdp.ConsumeIntInRange(0, 7) == 0
                 else f"{fdp.ConsumeFloatInRange(-2.0, 2.0):.3f}" for _ in range(count_near(fdp, width))]
        lines.append(",".join(cells))
    sep = fdp.PickValueInList(["\n", "\r\n", "\r"])
    return sep.join(lines).encode("utf-8")


def openpose_doc(fdp, K):
    person = lambda: {"person_id": [-1], "pose_keypoints_2d": odd(fdp, lambda: numbers(fdp, 3 * K))}
    people = lambda: [odd(fdp, person) for _ in range(fdp.ConsumeIntInRange(0, 3))]
    return odd(fdp, lambda: {"version": 1.3, "people": odd(fdp, people)})


def coco_doc(fdp):
    K = 17
    if fdp.ConsumeBool():  # COCO's results list
        detection = lambda: {"image_id": odd(fdp, lambda: fdp.ConsumeIntInRange(0, 5)), "category_id": 1,
                             "keypoints": odd(fdp, lambda: numbers(fdp, 3 * K)), "score": number(fdp)}
        return odd(fdp, lambda: [odd(fdp, detection) for _ in range(fdp.ConsumeIntInRange(0, 4))])
    instance = lambda: {"keypoints": odd(fdp, lambda: [odd(fdp, lambda: numbers(fdp, 2)) for _ in range(count_near(fdp, K))]),
                        "keypoint_scores": odd(fdp, lambda: numbers(fdp, K))}
    frame = lambda: {"frame_id": odd(fdp, lambda: fdp.ConsumeIntInRange(0, 5)),
                     "instances": odd(fdp, lambda: [odd(fdp, instance) for _ in range(fdp.ConsumeIntInRange(0, 2))])}
    frames = lambda: [odd(fdp, frame) for _ in range(fdp.ConsumeIntInRange(0, 3))]
    return odd(fdp, lambda: {"instance_info": odd(fdp, frames)} if fdp.ConsumeBool() else frames())


def mediapipe_doc(fdp):
    normalised = fdp.ConsumeBool()
    landmark = lambda: {"x": odd(fdp, lambda: fdp.ConsumeFloatInRange(0.0, 1.0 if normalised else 1920.0)),
                        "y": odd(fdp, lambda: fdp.ConsumeFloatInRange(0.0, 1.0 if normalised else 1080.0)),
                        fdp.PickValueInList(["visibility", "presence", "z"]): number(fdp)}
    landmarks = lambda: [odd(fdp, landmark) for _ in range(count_near(fdp, 33))]
    frame = lambda: (landmarks() if fdp.ConsumeBool()
                     else {fdp.PickValueInList(["landmarks", "pose_landmarks"]): odd(fdp, landmarks)})
    return odd(fdp, lambda: [odd(fdp, frame) for _ in range(fdp.ConsumeIntInRange(0, 3))])


def caliscope_file(fdp) -> bytes:
    columns = ["sync_index", "port", "frame_index", "frame_time", "point_id", "img_loc_x", "img_loc_y"]
    if fdp.ConsumeIntInRange(0, 7) == 0:
        del columns[fdp.ConsumeIntInRange(0, len(columns) - 1)]
    rows = [columns]
    for _ in range(fdp.ConsumeIntInRange(0, 40)):
        value = {"sync_index": 0, "port": fdp.ConsumeIntInRange(0, 1), "frame_index": fdp.ConsumeIntInRange(0, 3),
                 "frame_time": 100.0 + fdp.ConsumeFloatInRange(0.0, 1.0), "point_id": fdp.ConsumeIntInRange(0, 34),
                 "img_loc_x": fdp.ConsumeFloatInRange(0.0, 1920.0), "img_loc_y": fdp.ConsumeFloatInRange(0.0, 1080.0)}
        rows.append([str(odd(fdp, lambda: value[c])) if fdp.ConsumeIntInRange(0, 3) else fdp.PickValueInList(NUMBER_TEXT)
                     for c in columns])
    out = io.StringIO()
    csv.writer(out).writerows(rows)
    return out.getvalue().encode("utf-8")


def json_bytes(doc) -> bytes:
    return json.dumps(doc).encode("utf-8")  # NaN and Infinity as Python's json writes them


# ---- the properties ---------------------------------------------------------------------------

def check_track(track, path):
    j = track.joints
    assert isinstance(j, np.ndarray) and j.dtype == np.float64 and j.ndim == 3 and j.shape[1:] == (22, 3), j.shape
    assert len(j) >= 1 and not np.isinf(j).any() and not np.isnan(j).all(), "joints: no frames, inf or all NaN"
    assert np.isfinite(track.fps) and track.fps > 0, track.fps
    if track.result is not None:
        assert np.isfinite(track.result.joints).all(), "a result with non-finite joints"


def check_keypoints(k, K):
    T = len(k.points)
    assert T >= 1 and k.points.shape == (T, 22, 2) and k.points.dtype == np.float64, k.points.shape
    assert k.confidence.shape == (T, 22) and k.weights.shape == (22,) and k.raw.shape == (T, K, 3)
    assert np.isfinite(k.confidence).all() and (k.confidence >= 0).all() and (k.confidence <= 1).all()
    seen = k.confidence > 0
    assert seen.any() and np.isfinite(k.points[seen]).all(), "a point with confidence but not finite"
    assert np.isnan(k.points[~seen]).all(), "a point without confidence but not NaN"
    assert np.isfinite(k.fps) and k.fps > 0, k.fps


def expect(read, check, error_type, names):
    """Runs read(); its result must pass check, or its error be error_type naming `names`."""
    try:
        result = read()
    except error_type as e:
        assert names in str(e), f"the error does not name {names}: {e}"
        return
    check(result)


def read_track_file(path):
    expect(lambda: tracks.read_track(path), lambda t: check_track(t, path), tracks.TrackFormatError, path)


def keypoint_reader(fmt, **kwargs):
    K = len(kp.LAYOUTS[fmt])
    return lambda path: expect(lambda: kp.read_keypoints(path, fmt, **kwargs), lambda k: check_keypoints(k, K),
                               kp.KeypointFormatError, path)


TARGETS = {
    "track_npz": ("t.npz", npz_file, read_track_file),
    "track_csv": ("t.csv", csv_file, read_track_file),
    "openpose": ("f_000000000000_keypoints.json", lambda fdp: json_bytes(openpose_doc(fdp, 25)),
                 keypoint_reader("openpose")),
    "coco": ("c.json", lambda fdp: json_bytes(coco_doc(fdp)), keypoint_reader("coco17")),
    "mediapipe": ("m.json", lambda fdp: json_bytes(mediapipe_doc(fdp)), keypoint_reader("mediapipe", image_size=(640, 480))),
    "caliscope": ("xy.csv", caliscope_file, keypoint_reader("mediapipe")),
}


def openpose_folder(fdp, folder):
    """A folder of 1 to 3 OpenPose frames of any layout, numbered as the generator chooses."""
    fmt = fdp.PickValueInList(["openpose", "openpose25b", "openpose18"])
    os.mkdir(folder)
    for _ in range(fdp.ConsumeIntInRange(1, 3)):
        frame = fdp.PickValueInList([0, 1, 2, 7, 10**6, 10**12]) if fdp.ConsumeBool() else fdp.ConsumeIntInRange(0, 9)
        with open(os.path.join(folder, f"v_{frame:012d}_keypoints.json"), "wb") as f:
            f.write(json_bytes(openpose_doc(fdp, len(kp.LAYOUTS[fmt]))))
    return fmt


def scratch_folder(name: str) -> str:
    """A folder of this process's own for the files it writes: two runs of one target at once (CI's
    smoke pass beside a campaign) must not share one, or one run's clean-up deletes the other's file.
    Folders of runs that have ended are removed (libFuzzer exits without unwinding Python)."""
    root = "/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()
    for old in glob.glob(os.path.join(root, f"grammar-fuzz-{name}-*")):
        pid = old.rsplit("-", 1)[-1]
        if pid.isdigit() and not os.path.exists(f"/proc/{pid}"):
            shutil.rmtree(old, ignore_errors=True)
    work = os.path.join(root, f"grammar-fuzz-{name}-{os.getpid()}")
    os.makedirs(work, exist_ok=True)
    return work


def main():
    if len(sys.argv) < 2 or sys.argv[1] not in TARGETS:
        sys.exit(f"usage: {sys.argv[0]} {{{','.join(TARGETS)}}} [libFuzzer flags] [CORPUS...]")
    name = sys.argv.pop(1)
    filename, generate, read = TARGETS[name]
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT_BYTES, MEMORY_LIMIT_BYTES))
    warnings.simplefilter("ignore")  # numpy's RuntimeWarnings are not findings; the result's values are checked
    work = scratch_folder(name)
    path = os.path.join(work, filename)

    def one_input(data: bytes):
        with open(path, "wb") as f:  # the bytes as the file itself
            f.write(data)
        read(path)
        fdp = atheris.FuzzedDataProvider(data)  # the bytes as a generator's choices
        if name == "openpose" and fdp.ConsumeBool():
            folder = os.path.join(work, "frames")
            shutil.rmtree(folder, ignore_errors=True)
            fmt = openpose_folder(fdp, folder)
            K = len(kp.LAYOUTS[fmt])
            expect(lambda: kp.read_keypoints(folder, fmt), lambda k: check_keypoints(k, K), kp.KeypointFormatError, folder)
            return
        with open(path, "wb") as f:
            f.write(generate(fdp))
        read(path)

    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
