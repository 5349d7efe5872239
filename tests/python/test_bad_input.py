"""Bad input found by probing the command line and the API as a user would (issue 13): every case
is refused with one clear line naming the file, frame or field and the value, before any long
work, and nothing half-written is left behind. One test (or parameter) per case of the issue.

Command-line cases run `grammar.cli.main` in this process (exit code 1, one line on stderr, no
traceback); one runs it as a child process to show the same holds there.
"""
from __future__ import annotations

import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import grammar
from grammar import api, atomic, cli, limits, rollout

REPO = pathlib.Path(__file__).resolve().parents[2]
MODEL = REPO / "models" / "grammar.grmw"
BANDAI = REPO / "native" / "tests" / "data" / "bandai_walk_normal_001_5frames.bvh"


def cli_error(capsys, *args, parts=()):
    """Runs the CLI in-process; asserts exit 1 and one stderr line holding every part."""
    code = cli.main([str(a) for a in args])
    err = capsys.readouterr().err
    assert code == 1, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("grammar: error: "), err
    for part in parts:
        assert part in lines[0], (part, lines[0])
    return lines[0]


def standing(frames: int = 30) -> np.ndarray:
    """A T x 22 x 3 track of the template skeleton standing still (a valid body, in metres)."""
    offsets = grammar.template_offsets()
    trans = np.tile([0.0, 0.0, 0.95], (frames, 1))
    joints, _ = grammar.forward_kinematics(trans, np.zeros((frames, 22, 3)), offsets)
    return np.asarray(joints)


@pytest.fixture
def track_npz(tmp_path):
    path = tmp_path / "track.npz"
    np.savez(path, joints=standing(), fps=30.0)
    return path


def write_openpose(folder: pathlib.Path, frames: dict) -> pathlib.Path:
    """OpenPose's per-frame files: {frame number: the file's JSON}."""
    folder.mkdir(exist_ok=True)
    for number, data in frames.items():
        (folder / f"x_{number:012d}_keypoints.json").write_text(json.dumps(data))
    return folder


def person(scale: float = 1.0) -> dict:
    rng = np.random.default_rng(0)
    kp = np.column_stack([rng.uniform(100, 900, 25) * scale, rng.uniform(100, 900, 25) * scale, np.ones(25)])
    return {"pose_keypoints_2d": kp.ravel().tolist()}


def coco(ids) -> list:
    return [{"image_id": i, "keypoints": [100.0, 200.0, 1.0] * 17, "score": 1.0} for i in ids]


# ---- Tracebacks where one clear line was due ----

@pytest.mark.parametrize("people, parts", [
    ([None], ["person 0 is null", "pose_keypoints_2d"]),
    ([{"pose_keypoints_2d": {"x": 1}}], ["frame 0", "expected a list of 75 numbers", "got dict"]),
], ids=["people-null", "keypoints-dict"])
def test_openpose_malformed_person(tmp_path, capsys, people, parts):
    folder = write_openpose(tmp_path / "op", {0: {"people": people}})
    cli_error(capsys, "fit", "--keypoints2d", folder, "--format", "openpose", "--image-size", "1920,1080",
              "--out", tmp_path / "fit.npz", "--quiet", parts=[str(folder / "x_000000000000_keypoints.json"), *parts])


@pytest.mark.parametrize("ids, part", [
    ([0, "frame1"], "image_id mixes numbers and text"),
    ([[1, 2]], "image_id [1, 2]"),
], ids=["mixed", "list"])
def test_coco_bad_image_id(tmp_path, ids, part):
    path = tmp_path / "coco.json"
    path.write_text(json.dumps(coco(ids)))
    with pytest.raises(grammar.KeypointFormatError, match=re.escape(part)) as e:
        grammar.read_keypoints(path, format="coco17")
    assert str(path) in str(e.value)


def test_mediapipe_frames_as_ints(tmp_path):
    path = tmp_path / "mp.json"
    path.write_text(json.dumps([1, 2, 3]))
    with pytest.raises(grammar.KeypointFormatError, match=r"mp.json, frame 0: expected a list of 33 landmarks"):
        grammar.read_keypoints(path, format="mediapipe", image_size=(640, 480))


@pytest.mark.parametrize("layout", ["openpose", "coco17", "caliscope"])
def test_frame_numbers_of_10_to_the_12_are_refused_before_allocating(tmp_path, layout):
    big = 10 ** 12
    if layout == "openpose":
        path = write_openpose(tmp_path / "op", {0: {"people": [person()]}, big: {"people": [person()]}})
        fmt, what = "openpose", "frame numbers in its file names"
    elif layout == "coco17":
        path, fmt, what = tmp_path / "coco.json", "coco17", "image_id"
        path.write_text(json.dumps(coco([0, big])))
    else:
        path, fmt, what = tmp_path / "xy.csv", "mediapipe", "frame_index"
        path.write_text("sync_index,port,frame_index,frame_time,point_id,img_loc_x,img_loc_y\n"
                        f"0,0,0,0.0,0,10,10\n1,0,{big},1.0,0,10,10\n")
    with pytest.raises(grammar.KeypointFormatError, match=f"{what} run from 0 to {big}, over the limit of "
                                                          f"{limits.MAX_FRAMES} frames"):
        grammar.read_keypoints(path, format=fmt)


@pytest.fixture(scope="module")
def huge_model(tmp_path_factory):
    """The shipped model's file with hidden 8192 and depth 64 declared, its checksum valid."""
    w = grammar.read_weight_file(str(MODEL))
    meta = dict(w["metadata"], hidden="8192", depth="64")
    path = tmp_path_factory.mktemp("weights") / "huge.grmw"
    grammar.write_weight_file(str(path), w["kind"], meta, w["tensors"])
    return path


def test_weight_file_asking_for_17_gb_is_refused_naming_file_and_keys(huge_model, tmp_path, capsys):
    with pytest.raises(grammar.FileFormatError) as e:
        grammar.MotionModel.load(str(huge_model))
    for part in (str(huge_model), "hidden 8192", "depth 64", "do not match the tensors"):
        assert part in str(e.value)
    cli_error(capsys, "sample", huge_model, "--out", tmp_path / "s.npz", parts=[str(huge_model), "hidden 8192"])


@pytest.mark.parametrize("size", ["inf,inf", "1e12,1e12", "0,480", "nan,480"])
def test_image_size_out_of_range(tmp_path, capsys, size):
    folder = write_openpose(tmp_path / "op", {0: {"people": [person()]}})
    cli_error(capsys, "fit", "--keypoints2d", folder, "--format", "openpose", "--image-size", size,
              "--out", tmp_path / "fit.npz", "--quiet", parts=["--image-size", "W, H from 1 to 100000"])


def test_sample_start_without_root_orient(track_npz, tmp_path, capsys):
    cli_error(capsys, "sample", MODEL, "--start", track_npz, "--out", tmp_path / "s.npz",
              parts=[str(track_npz), "joints only", "root_orient"])


# ---- A hang: a small file asking for unbounded work ----

@pytest.mark.parametrize("fps", [0.01, 1e9])
def test_track_frame_rate_outside_limits(tmp_path, capsys, fps):
    path = tmp_path / "slow.npz"
    np.savez(path, joints=standing(30), fps=fps)
    start = time.time()
    cli_error(capsys, "fit", "--joints3d", path, "--out", tmp_path / "fit.npz", "--quiet",
              parts=[str(path), f"'fps' must be a frame rate from 1 to 1000 Hz, got {fps:g}"])
    assert time.time() - start < 5.0  # refused on reading, not after resampling (it used to hang)


def test_resampled_frame_count_is_bounded():
    frames = limits.MAX_FRAMES // 30 + 100  # at 1 Hz: more than MAX_FRAMES frames at 30 Hz
    with pytest.raises(ValueError, match=f"joints: {frames} frames at 1 Hz become {frames * 30} frames at 30 Hz"):
        grammar.fit_joints3d(np.repeat(standing(1), frames, axis=0), fps=1.0)
    with pytest.raises(ValueError, match=f"over the limit of {limits.MAX_FRAMES}"):
        grammar.fit_joints3d(np.repeat(standing(1), limits.MAX_FRAMES + 1, axis=0), fps=30.0)


# ---- Wrong successes ----

def test_bvh_frame_line_with_extra_values(tmp_path, capsys):
    lines = BANDAI.read_text().splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 1
    channels = len(lines[first].split())
    lines[first + 1] += " 1 2 3"
    path = tmp_path / "shifted.bvh"
    path.write_text("\n".join(lines) + "\n")
    cli_error(capsys, "data", "convert", path, "--out", tmp_path / "out.npz",
              parts=[f"{path}:{first + 2}:", "frame 1", f"expected {channels} values on its line, got {channels + 3}"])
    assert not (tmp_path / "out.npz").exists()


@pytest.mark.parametrize("fps", ["-1", "nan", "0", "inf"])
def test_data_convert_bad_fps(tmp_path, capsys, fps):
    cli_error(capsys, "data", "convert", BANDAI, "--out", tmp_path / "out.npz", "--fps", fps,
              parts=["--fps must be a frame rate from 1 to 1000 Hz", fps])


def test_native_frame_rates_must_be_finite():
    """`--fps inf` reached the native retargeting, whose resampling then crashed (a segfault)."""
    motion = grammar.read_bvh(str(BANDAI))
    with pytest.raises(ValueError, match="retarget: fps must be 0 .* or a positive frame rate, got inf"):
        grammar.retarget_bvh(motion, fps=float("inf"))
    clip = grammar.retarget_bvh(motion).clip
    with pytest.raises(ValueError, match="frame rates must be positive and finite"):
        grammar.resample(clip, float("inf"))


@pytest.mark.parametrize("fps", ["0", "-30", "nan"])
def test_fit_bad_fps(track_npz, tmp_path, capsys, fps):
    cli_error(capsys, "fit", "--joints3d", track_npz, "--fps", fps, "--out", tmp_path / "fit.npz", "--quiet",
              parts=["--fps must be a frame rate", fps])


def test_mediapipe_negative_point_id(tmp_path):
    path = tmp_path / "xy.csv"
    path.write_text("sync_index,port,frame_index,frame_time,point_id,img_loc_x,img_loc_y\n"
                    "0,0,0,0.0,0,10,10\n0,0,0,0.0,-5,10,10\n")
    with pytest.raises(grammar.KeypointFormatError, match=r"xy.csv, line 3: point_id -5"):
        grammar.read_keypoints(path, format="mediapipe")


def test_caliscope_port_beyond_2_to_the_53(tmp_path):
    # Found by the caliscope fuzz target: a port of 10^80 overflowed numpy's int64 (OverflowError).
    path = tmp_path / "xy.csv"
    path.write_text("sync_index,port,frame_index,frame_time,point_id,img_loc_x,img_loc_y\n"
                    f"0,0,0,0.0,0,10,10\n0,{10 ** 80},0,0.0,1,10,10\n")
    with pytest.raises(grammar.KeypointFormatError, match=r"xy.csv, line 3: port, frame_index or point_id is beyond"):
        grammar.read_keypoints(path, format="mediapipe")


def test_keypoints_of_1e30_px(tmp_path):
    folder = write_openpose(tmp_path / "op", {0: {"people": [person(1e27)]}})
    with pytest.raises(grammar.KeypointFormatError, match=r"frame 0: a keypoint at .*e\+29 px"):
        grammar.read_keypoints(folder, format="openpose")
    with pytest.raises(ValueError, match=r"keypoints: frame 0, joint \w+ at 1e\+30 px"):
        grammar.fit_keypoints2d(np.full((2, 22, 2), 1e30), image_size=(640, 480))


@pytest.mark.parametrize("joints, part", [
    (np.full((30, 22, 3), 1e30), "frame 0 has a joint 1e+30 m from the origin"),
    (np.zeros((30, 22, 3)), "no frame spans more than 0 m"),
    (standing() + 1e5, "m from the origin; expected metres within 10000 m"),
], ids=["1e30", "zeros", "far-away"])
def test_absurd_3d_tracks(joints, part):
    with pytest.raises(ValueError, match=re.escape(part)):
        grammar.fit_joints3d(joints, 30.0)


def test_bad_tracks_and_keypoint_files_are_file_format_errors_naming_file_and_place(tmp_path):
    """The README's promise: every bad file is a grammar.FileFormatError naming the file and the
    line, frame or array at fault; tracks and keypoints raise its subclasses."""
    csv_path = tmp_path / "bad.csv"
    csv_path.write_text("\n".join([",".join(["0"] * 66), ",".join(["0"] * 65 + ["x"])]) + "\n")
    with pytest.raises(grammar.FileFormatError, match=re.escape(f"{csv_path}, line 2, column 66: 'x' is not a number")) as e:
        grammar.read_track(csv_path)
    assert isinstance(e.value, grammar.TrackFormatError)
    kp_path = tmp_path / "bad.json"
    kp_path.write_text(json.dumps([{"image_id": 0, "keypoints": [1.0] * 50}]))
    with pytest.raises(grammar.FileFormatError, match=re.escape(f"{kp_path}, frame 0: expected 17 keypoints")) as e:
        grammar.read_keypoints(kp_path, "coco17")
    assert isinstance(e.value, grammar.KeypointFormatError)


def test_complex_dtype_is_refused_not_cast(tmp_path, recwarn):
    with pytest.raises(ValueError, match=r"joints must hold real numbers, got complex values"):
        grammar.fit_joints3d(standing().astype(np.complex128), 30.0)
    path = tmp_path / "complex.npz"
    np.savez(path, joints=standing().astype(np.complex64))
    with pytest.raises(grammar.TrackFormatError, match=r"complex.npz: 'joints' must hold real numbers"):
        grammar.read_track(path)
    assert not [w for w in recwarn if "complex" in str(w.message).lower()]


@pytest.mark.parametrize("args, parts", [
    (["--ground", "0,0,1,1e30"], ["ground: the plane lies 1e+30 m from the origin"]),
    (["--ground", "1e300,1e300,1e300,0"], ["ground normal must be a non-zero, finite vector"]),
], ids=["far-plane", "overflowing-normal"])
def test_fit_ground_out_of_range(track_npz, tmp_path, capsys, args, parts):
    cli_error(capsys, "fit", "--joints3d", track_npz, *args, "--out", tmp_path / "fit.npz", "--quiet", parts=parts)


@pytest.mark.parametrize("intrinsics, part", [
    ("1e-9,1e-9,960,540", "focal length fx = 1e-09 px; expected 10 to 1e+06 px"),
    ("1400,1400,1e30,540", "principal point cx = 1e+30 px"),
])
def test_fit_intrinsics_out_of_range(tmp_path, capsys, intrinsics, part):
    folder = write_openpose(tmp_path / "op", {0: {"people": [person()]}})
    cli_error(capsys, "fit", "--keypoints2d", folder, "--format", "openpose", "--intrinsics", intrinsics,
              "--out", tmp_path / "fit.npz", "--quiet", parts=[part])


@pytest.mark.parametrize("options, part", [
    ({"init": {"max_iterations": -1}}, "initialiser option 'max_iterations': expected an integer in [0, 100000], got -1"),
    ({"init": {"max_iterations": "ten"}}, "initialiser option 'max_iterations': expected an integer"),
    ({"iterations": 1.5}, "fit option 'iterations': expected an integer in [0, 100000], got 1.5"),
    ({"lbfgs_rank": 0}, "fit option 'lbfgs_rank': expected an integer in [1, 1000], got 0"),
    ({"weights": {"data": float("nan")}}, "fit weight 'data': expected a number in [0, 1e+06], got nan"),
    ({"init": {"joint_sigma": 0}}, "initialiser option 'joint_sigma': expected a number in (0, 1e+06], got 0"),
    ({"cleanup": {"threshold": 2}}, "contact clean-up option 'threshold': expected a number in [0, 1], got 2"),
    ({"weights": 5}, "fit option 'weights': expected a dict of options, got 5"),
    ({"clean_contacts": "yes"}, "fit option 'clean_contacts': expected True or False"),
], ids=["negative-iterations", "text", "fraction", "zero-rank", "nan-weight", "zero-sigma", "threshold", "not-a-dict", "not-bool"])
def test_fit_options_out_of_range_are_value_errors(options, part):
    with pytest.raises(ValueError, match=re.escape(part)):
        grammar.fit_joints3d(standing(), 30.0, options=options, quality="draft")


@pytest.mark.parametrize("field", ["max_iterations", "lifted_iterations"])
def test_2d_options_out_of_range_are_value_errors(field):
    with pytest.raises(ValueError, match=re.escape(f"2D initialiser option '{field}': expected an integer")):
        grammar.fit_keypoints2d(np.full((2, 22, 2), 100.0), image_size=(640, 480),
                                options={"init2d": {field: -1}})


# ---- Data loss ----

@pytest.mark.parametrize("out, part", [("DIR", "is a folder"), ("", "expected a file name, got an empty one"),
                                       ("fit.txt", "expected a .npz file name"),
                                       ("missing/../file.npz/x.npz", "is a file, not a folder")],
                         ids=["folder", "empty", "not-npz", "under-a-file"])
def test_fit_output_path_is_checked_before_fitting(track_npz, tmp_path, capsys, out, part):
    (tmp_path / "DIR").mkdir()
    (tmp_path / "file.npz").write_bytes(b"")
    target = "" if out == "" else tmp_path / out
    start = time.time()
    cli_error(capsys, "fit", "--joints3d", track_npz, "--out", target, "--quiet", parts=["--out", part])
    assert time.time() - start < 5.0  # before the fit (a full fit takes far longer)
    assert not list(tmp_path.rglob("*.tmp*"))


def test_atomic_write_keeps_the_old_file_when_the_writer_fails(tmp_path):
    path = tmp_path / "out.npz"
    path.write_bytes(b"old")

    def half(f):
        f.write(b"x" * 1000)
        raise RuntimeError("killed half-way")
    with pytest.raises(RuntimeError):
        atomic.atomic_write(path, half)
    assert path.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["out.npz"]


def test_a_killed_writer_leaves_the_old_file_whole(tmp_path):
    path = tmp_path / "out.npz"
    path.write_bytes(b"old")
    code = ("import sys, time; from grammar.atomic import atomic_write\n"
            "def slow(f):\n    f.write(b'x' * 100000); f.flush(); print('writing', flush=True); time.sleep(60)\n"
            f"atomic_write({str(path)!r}, slow)\n")
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        assert child.stdout.readline().strip() == "writing"
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    assert path.read_bytes() == b"old"


def test_concurrent_writers_each_leave_a_whole_file(tmp_path):
    path = tmp_path / "out.npz"
    errors = []

    def writer(k):
        try:
            for _ in range(20):
                atomic.atomic_write(path, lambda f: np.savez(f, value=np.full(1000, k)))
        except Exception as e:  # noqa: BLE001 - any failure is the test's finding
            errors.append(e)
    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    with np.load(path) as z:
        assert len(set(z["value"].tolist())) == 1
    assert os.listdir(tmp_path) == ["out.npz"]


def test_data_convert_writes_atomically(tmp_path, capsys):
    out = tmp_path / "walk.npz"
    out.write_bytes(b"old")
    assert cli.main(["data", "convert", str(BANDAI), "--out", str(out)]) == 0
    capsys.readouterr()
    with np.load(out) as z:
        assert z["joints"].shape[1:] == (22, 3)
    assert sorted(os.listdir(tmp_path)) == ["walk.npz"]
    (tmp_path / "DIR.npz").mkdir()
    cli_error(capsys, "data", "convert", BANDAI, "--out", tmp_path / "DIR.npz", parts=["is a folder"])


# ---- Vague messages ----

@pytest.mark.parametrize("dtype, kind", [("<U3", "text"), ("S3", "bytes")])
def test_text_and_bytes_arrays_are_named(tmp_path, capsys, dtype, kind):
    path = tmp_path / "text.npz"
    np.savez(path, joints=np.full((3, 22, 3), "abc", dtype=dtype))
    cli_error(capsys, "fit", "--joints3d", path, "--out", tmp_path / "fit.npz", "--quiet",
              parts=[str(path), f"'joints' must hold numbers, got dtype {np.dtype(dtype)} ({kind})"])


@pytest.mark.parametrize("args, part", [
    (["--count", "0"], "count: expected a whole number of motions, 1 or more, got 0"),
    (["--seconds", "nan"], "seconds: expected a duration in (0, 3600], got nan"),
    (["--seconds", "0"], "seconds: expected a duration in (0, 3600], got 0.0"),
    (["--temperature", "-1"], "temperature: expected a scale from 0 to 10, got -1.0"),
    (["--count", "100000"], "over the limit of"),
], ids=["count-0", "seconds-nan", "seconds-0", "temperature", "count-huge"])
def test_sample_bad_numbers(tmp_path, capsys, args, part):
    cli_error(capsys, "sample", MODEL, *args, "--out", tmp_path / "s.npz", parts=[part])


def test_sample_start_given_a_bvh(tmp_path, capsys):
    cli_error(capsys, "sample", MODEL, "--start", BANDAI, "--out", tmp_path / "s.npz",
              parts=[str(BANDAI), "a BVH file; convert it first", "grammar data convert"])


@pytest.mark.parametrize("call, part", [
    (lambda: grammar.fit_joints3d(standing(), fps="30"), "fps must be a number, got '30'"),
    (lambda: grammar.fit_joints3d(standing(), 30.0, quality=["draft"]), "unknown quality"),
    (lambda: grammar.fit_joints3d(standing(), 30.0, options=[1]), "options must be a dict"),
    (lambda: grammar.fit_joints3d([[1, 2], [3]], 30.0), "joints must be an array of numbers"),
    (lambda: grammar.read_keypoints(REPO, format=["openpose"]), "unknown keypoint format"),
    (lambda: grammar.read_keypoints(REPO, format="openpose", person="a"), "person must be a whole number"),
    (lambda: grammar.read_keypoints(REPO, format="openpose", fps=None), "fps must be a number, got None"),
    (lambda: grammar.convert_bvh(str(BANDAI), fps=-5), "fps must be a frame rate from 1 to 1000 Hz, got -5"),
    (lambda: api.intrinsics_matrix(image_size=("a", "b")), "image_size must be two numbers"),
    (lambda: grammar.fit_keypoints2d(np.full((2, 22, 2), 100.0), image_size=(640, 480), height="tall"),
     "height must be a number"),
], ids=["fps-text", "quality-list", "options-list", "ragged", "format-list", "person-text", "fps-none",
        "convert-fps", "image-size-text", "height-text"])
def test_api_raises_value_error_not_type_or_runtime_error(call, part):
    with pytest.raises(ValueError, match=re.escape(part)):
        call()


def test_cli_error_is_one_line_in_a_child_process(tmp_path):
    """The same through `python -m grammar.cli`: exit 1, one line, no traceback."""
    folder = write_openpose(tmp_path / "op", {0: {"people": [person()]}})
    run = subprocess.run([sys.executable, "-m", "grammar.cli", "fit", "--keypoints2d", str(folder), "--format",
                          "openpose", "--image-size", "inf,inf", "--out", str(tmp_path / "x.npz")],
                         capture_output=True, text=True, env=dict(os.environ), timeout=120)
    assert run.returncode == 1 and "Traceback" not in run.stderr
    assert run.stderr.strip().splitlines() == [
        "grammar: error: --image-size must be two numbers W, H from 1 to 100000 pixels, got [inf, inf]"], run.stderr


# ---- Fine today, keep it so ----

@pytest.mark.parametrize("damage, part", [
    (lambda b: b[:-9] + bytes([b[-9] ^ 1]) + b[-8:], "checksum mismatch"),
    (lambda b: b[: len(b) // 2], "before the checksum"),
    (lambda b: b"NOTAGRMW" + b[8:], "not a GraMMaR weight file"),
], ids=["flipped-byte", "truncated", "magic"])
def test_corrupt_weight_files_are_refused_precisely(tmp_path, damage, part):
    path = tmp_path / "bad.grmw"
    path.write_bytes(damage(MODEL.read_bytes()))
    with pytest.raises(grammar.FileFormatError, match=re.escape(str(path))) as e:
        grammar.MotionModel.load(str(path))
    assert part in str(e.value), str(e.value)


class _Payload:
    """Unpickling this creates `marker`: proof that pickled code ran."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_no_npz_loader_runs_pickled_code(tmp_path, capsys):
    marker = tmp_path / "pickle_ran"
    path = tmp_path / "evil.npz"
    np.savez(path, joints=np.array([_Payload(str(marker))], dtype=object), fps=30.0)
    with pytest.raises(grammar.TrackFormatError, match="pickled Python objects, which are never loaded"):
        grammar.read_track(path)
    cli_error(capsys, "sample", MODEL, "--start", path, "--out", tmp_path / "s.npz", parts=["pickled"])
    assert not marker.exists()


def test_every_np_load_in_the_package_refuses_pickles():
    sources = list((REPO / "python" / "grammar").rglob("*.py")) + list((REPO / "addon").rglob("*.py"))
    calls = [(p.name, line) for p in sources for line in p.read_text().splitlines() if "np.load(" in line]
    assert calls, "no np.load found: the check would be vacuous"
    assert all("allow_pickle=False" in line for _, line in calls), calls


def test_each_fit_has_its_own_quality_presets():
    # 3D joints: high is standard's schedule (FitOptions' 150 iterations; more drift off the
    # truth, docs/RESULTS.md) on the track and its mirror image; 2D keypoints, whose standard runs
    # 300: draft fewer, high more. Unknown names are errors.
    assert api.fit_options("standard") == {}  # 3D: FitOptions' own schedule
    assert api.fit_options("high") == {api.MIRRORED_AVERAGE: True}
    assert api.fit_options("high", keypoints=True)["iterations"] == 600
    assert api.fit_options("draft", keypoints=True)["iterations"] < 300 < api.fit_options("high", keypoints=True)[
        "iterations"]
    assert "init" not in api.fit_options("draft", keypoints=True)
    assert api.fit_options("standard", {"iterations": 7}, keypoints=True) == {"iterations": 7}
    assert set(api.QUALITY) == set(api.QUALITY_2D)
    with pytest.raises(ValueError, match="unknown quality 'best'"):
        api.fit_options("best", keypoints=True)
