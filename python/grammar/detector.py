"""2D keypoints from a video file, offline: MediaPipe Pose in a process of its own.

    >>> kp = grammar.detect("take.mp4", out="take_keypoints.json")   # a Keypoints2D
    >>> result = grammar.fit_keypoints2d(kp)

MediaPipe 0.10.21 is the last release whose wheel ships the legacy Pose solution with its models
(so nothing downloads at run time), and it needs numpy < 2, which this package's environment does
not have. So the detector runs in an interpreter of its own (`detect_worker.py`, which imports
nothing of grammar's), found in this order:
1. the environment variable GRAMMAR_DETECT_PYTHON;
2. this interpreter, when it can import mediapipe (inside Blender, whose numpy is 1.x, with the
   add-on's bundled wheels);
3. `$XDG_DATA_HOME/grammar/detect-venv` (default ~/.local/share/grammar/detect-venv), which
   `scripts/install_detector.sh` creates (the README's set-up commands run it).

The output is grammar's detection JSON: the video's size, frame rate and rotation flag (frames come
out upright), the frames read, and per frame MediaPipe's 33 landmarks in pixels, or none where
nobody was found (zero confidence after read_keypoints, not an error). How one person is followed
when several are in the video: detect_worker's text.
"""
from __future__ import annotations

import contextlib
import functools
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import threading
from typing import Callable

from .io.errors import KeypointFormatError
from .io.keypoints import Keypoints2D, read_keypoints

WORKER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "detect_worker.py")
VIDEO_EXTENSIONS = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v")  # what file choosers and folders offer
INSTALL_HINT = "scripts/install_detector.sh (mediapipe 0.10.21 with numpy < 2, offline afterwards)"


class DetectorUnavailable(OSError):
    """No interpreter with MediaPipe was found: the message says where it looked and what to install."""


class DetectionCancelled(Exception):
    """detect() was cancelled; nothing was written."""


def default_venv() -> str:
    base = os.environ.get("XDG_DATA_HOME") or os.path.join(os.path.expanduser("~"), ".local", "share")
    return os.path.join(base, "grammar", "detect-venv")


# Whether an interpreter has the detector's packages, from their metadata: importing mediapipe
# takes 2 to 3 s, and this runs when the Blender panel is given a video. A broken install that
# passes it fails in the worker, with the worker's error.
PROBE = ("import importlib.metadata as m, importlib.util as u; assert m.version('mediapipe') == '0.10.21'; "
         "assert int(m.version('numpy').split('.')[0]) < 2; assert u.find_spec('cv2')")


def _has_mediapipe(python: str, env: dict) -> bool:
    try:
        return subprocess.run([python, "-c", PROBE], capture_output=True, timeout=120, env=env).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def _child_env(python: str) -> dict:
    """The environment the detector runs in: quiet logs, and for this interpreter its own sys.path
    (Blender adds an extension's bundled wheels to sys.path, not to the interpreter's site)."""
    env = dict(os.environ, GLOG_minloglevel="2", TF_CPP_MIN_LOG_LEVEL="2")
    if python == sys.executable:
        env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    return env


def detector_python() -> str:
    """The interpreter the detector runs in (the module's text), or DetectorUnavailable. The
    answer is remembered for the process."""
    return _find_detector_python(os.environ.get("GRAMMAR_DETECT_PYTHON", ""), default_venv())


@functools.lru_cache(maxsize=8)
def _find_detector_python(env_python: str, venv: str) -> str:
    if env_python:
        if _has_mediapipe(env_python, _child_env(env_python)):
            return env_python
        raise DetectorUnavailable(f"GRAMMAR_DETECT_PYTHON={env_python} cannot import mediapipe 0.10.21 with numpy < 2")
    looked = []
    # This interpreter only when mediapipe is on its path (found without importing it).
    if importlib.util.find_spec("mediapipe") is not None:
        looked.append(sys.executable)
        if _has_mediapipe(sys.executable, _child_env(sys.executable)):
            return sys.executable
    python = os.path.join(venv, "bin", "python")
    looked.append(python)
    if os.path.exists(python) and _has_mediapipe(python, _child_env(python)):
        return python
    raise DetectorUnavailable("no interpreter with mediapipe was found (looked at GRAMMAR_DETECT_PYTHON, "
                              + ", ".join(looked) + f"); install it with {INSTALL_HINT}")


def video_info(video) -> dict:
    """The video's upright width and height, frame rate, frame count (the container's, often an
    estimate) and rotation flag, read by the detector's OpenCV. KeypointFormatError for a file it
    cannot read, naming it; DetectorUnavailable without the detector."""
    with _scratch(".json") as out:
        _run_quick(video, out, "--info")
        with open(out) as f:
            return json.load(f)


def video_frame(video, index: int, out: str) -> str:
    """Writes frame `index` (0 is the first) of the video, upright, to `out` (PNG); returns out."""
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise ValueError(f"index must be a whole number, 0 or more, got {index!r}")
    with _scratch(".png") as part:
        _run_quick(video, part, "--still", str(index))
        os.replace(part, out)
    return out


@contextlib.contextmanager
def _scratch(suffix: str):
    fd, path = tempfile.mkstemp(suffix=suffix, prefix="grammar_video_")
    os.close(fd)
    try:
        yield path
    finally:
        if os.path.exists(path):
            os.remove(path)


def _run_quick(video, out: str, *mode: str) -> None:
    video = os.fspath(video)
    if not os.path.isfile(video):
        raise KeypointFormatError(f"{video}: no such video file")
    python = detector_python()
    r = subprocess.run([python, WORKER, video, out, *mode], capture_output=True, text=True, env=_child_env(python),
                       timeout=600)
    _raise_for(r.returncode, r.stderr.splitlines(), video)


def default_threads() -> int:
    """The detector's threads when none are asked for: OMP_NUM_THREADS where it is set (the fits'
    knob too, which grammar batch and the test suite set to 1 per process), else the cores this
    process may use, at most 2: the count measured (bench/detect_speed.py, on 2 cores), and more
    threads than free cores slow it down many times over."""
    value = os.environ.get("OMP_NUM_THREADS", "")
    if value.isdigit() and int(value) > 0:
        return int(value)
    return max(1, min(2, len(os.sched_getaffinity(0))))


def detect(video, out: str | None = None, person="auto", every: int = 1, start: int = 0, end: int | None = None,
           progress: Callable[[dict], object] | None = None, cancel=None, threads: int | None = None) -> Keypoints2D:
    """MediaPipe's 33 landmarks for the frames [start, end) of `video`, every `every`-th, of one
    person ("auto": the largest first seen; K: the K-th from the left where K + 1 are seen), as a Keypoints2D (format "mediapipe",
    fps the video's / every, image_size the upright frame's, path the video). out: where the JSON
    goes (its folder made if need be; replaced only by a whole result; default: not kept). progress(dict(frame, frames)) after
    each frame (frames None when the video does not say); cancel (anything with is_set()) stops
    it: DetectionCancelled, and `out` is left as it was. A video that cannot be read:
    KeypointFormatError naming the file; no person in any frame: KeypointFormatError too; start
    past the video's end: ValueError. threads: the networks' threads (default: default_threads());
    more than the cores left free slows it down many times over."""
    video = os.fspath(video)
    person = _check_person(person)
    for name, value, low in (("every", every, 1), ("start", start, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be a whole number, {low} or more, got {value!r}")
    if end is not None and (isinstance(end, bool) or not isinstance(end, int) or end <= start):
        raise ValueError(f"end must be a whole number above start ({start}), got {end!r}")
    threads = default_threads() if threads is None else threads
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be a whole number, 1 or more, got {threads!r}")
    if not os.path.isfile(video):
        raise KeypointFormatError(f"{video}: no such video file")
    python = detector_python()
    folder = os.path.dirname(os.path.abspath(out)) if out is not None else None
    if folder:
        os.makedirs(folder, exist_ok=True)
    # The worker writes a temporary file of its own; only a whole result replaces `out`.
    fd, part = tempfile.mkstemp(suffix=".json.part", prefix="grammar_detect_", dir=folder)
    os.close(fd)
    try:
        _run_worker(python, video, part, person, every, start, end, threads, progress, cancel)
        kp = read_keypoints(part, "mediapipe")
        kp.path = video
        if out is not None:
            os.replace(part, out)
        return kp
    finally:
        if os.path.exists(part):
            os.remove(part)


def _check_person(person):
    if person == "auto":
        return "auto"
    if isinstance(person, bool) or not isinstance(person, int) or person < 0:
        raise ValueError(f"person must be 'auto' or a whole number, 0 or more, got {person!r}")
    return str(person)


def _run_worker(python, video, out, person, every, start, end, threads, progress, cancel):
    args = [python, WORKER, video, out, "--person", person, "--every", str(every), "--start", str(start),
            "--threads", str(threads)]
    if end is not None:
        args += ["--end", str(end)]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_child_env(python))
    errors = []
    reader = threading.Thread(target=lambda: errors.extend(proc.stderr), daemon=True)
    reader.start()
    cancelled, read_all = False, False
    try:
        for line in proc.stdout:
            if cancel is not None and cancel.is_set():
                cancelled = True
                break
            if progress is not None:
                try:
                    report = json.loads(line)
                except ValueError:
                    continue
                if progress(report) is False:
                    cancelled = True
                    break
        else:
            read_all = True
    finally:  # cancelled, or the callback raised (Ctrl-C included): the worker stops too
        if not read_all:
            proc.terminate()
        proc.wait()
    reader.join(timeout=5)
    if cancelled:
        raise DetectionCancelled(f"{video}: detection cancelled")
    _raise_for(proc.returncode, errors, video)


def _raise_for(returncode: int, errors, video: str) -> None:
    """The worker's exit code as an exception (the worker's text has the codes)."""
    if returncode == 0:
        return
    message = _worker_message(errors) or f"the detector exited with {returncode}"
    if returncode == 2:  # arguments the video cannot satisfy, e.g. start past its end
        raise ValueError(message)
    if returncode in (3, 4):
        raise KeypointFormatError(message)
    raise ChildProcessError(f"{video}: {message}")


def _worker_message(lines) -> str:
    """The worker's own last error line, without MediaPipe's and TensorFlow Lite's log lines."""
    noise = ("W0000", "I0000", "E0000", "INFO:", "WARNING: All log", "Traceback")
    keep = [l.strip() for l in lines if l.strip() and not l.startswith(noise)]
    return keep[-1] if keep else ""
