"""Many takes fitted at once on a Dask cluster: `grammar batch fit`, and for notebooks and pipelines

    >>> items = grammar.batch.collect(["takes/"], "fits/", prior="grammar", quality="draft")
    >>> summary = grammar.batch.fit(items, workers=2)          # a list of per-item records

One task per take. A task fits its take as `grammar fit` would (the same functions, options and
seed, so the same result to the bit, whatever the worker count or order) and writes
`OUT/<name>.npz` atomically, with a content key in the file (FitResult.batch_key): a hash of the
input's bytes, the item's options, the package's version and code and the weight files used. A rerun
skips an item whose file carries the key it would get, so an interrupted batch picks up where it
stopped. A failing item is recorded with its error and the others go on; a worker that dies
mid-task has its task rerun elsewhere by Dask. At the end OUT/summary.csv and OUT/summary.json
hold per item: input, output, status (done, skipped or failed), seconds, frames, windows, windows
kept and the error.

Schedulers: "local" (a LocalCluster of `workers` processes with `threads_per_worker` threads each,
OpenMP sized to match) or a scheduler's address (tcp://HOST:PORT: `dask scheduler`, dask-jobqueue,
dask-kubernetes; docs/SCALING.md).
"""
from __future__ import annotations

import contextlib
import csv
import dataclasses
import functools
import glob
import hashlib
import io
import json
import os
import time
from typing import Callable

from . import __version__, api
from .detector import VIDEO_EXTENSIONS
from .atomic import atomic_write

TRACK_EXTENSIONS = (".npz", ".csv")
OPTION_NAMES = ("fps", "intrinsics", "image_size", "height", "ground", "prior", "quality", "seed", "person", "camera")
# Dask's Nanny starts each worker with MALLOC_TRIM_THRESHOLD_=65536, and setting it also pins
# glibc's mmap threshold at 128 kB: every larger temporary of a fit is then mapped, faulted in and
# unmapped again, and a 90-frame fit took 2.2x as long (11.5 s against 5.3 s). These restore the
# speed for the local cluster's workers; workers started elsewhere want them in their environment
# (docs/SCALING.md).
MALLOC_ENV = {"MALLOC_TRIM_THRESHOLD_": "134217728", "MALLOC_MMAP_THRESHOLD_": "33554432"}
SUMMARY_FIELDS = ("input", "output", "status", "seconds", "frames", "windows", "windows_kept", "error")


@dataclasses.dataclass
class Item:
    """One take: its input (a 3D track file, a 2D keypoint file or OpenPose folder, or a video),
    its format ("joints3d", a keypoint layout of grammar.read_keypoints, or "video"), where its
    result goes, and `grammar fit`'s options for it (OPTION_NAMES)."""
    input: str
    output: str
    format: str = "joints3d"
    options: dict = dataclasses.field(default_factory=dict)


def _format_of(path: str, format: str | None) -> str:
    if format:
        return format
    if path.lower().endswith(VIDEO_EXTENSIONS):
        return "video"
    if os.path.isdir(path) or path.lower().endswith(".json"):
        raise ValueError(f"{path}: 2D keypoints need a format (openpose, openpose25b, openpose18, coco17, "
                         "mediapipe): give --format or a manifest's format column")
    return "joints3d"


def _expand(path: str, format: str | None) -> list[str]:
    """The takes a command-line input names: a file; a glob; a folder of takes (its track, keypoint
    and video files), or with an OpenPose format a folder of per-frame JSON files, one take."""
    if any(c in path for c in "*?["):
        found = sorted(glob.glob(path))
        if not found:
            raise ValueError(f"{path}: matches no file")
        return [p for g in found for p in _expand(g, format)]
    if os.path.isdir(path):
        if format and format.startswith("openpose"):
            return [path]
        wanted = TRACK_EXTENSIONS + VIDEO_EXTENSIONS + ((".json",) if format else ())
        return sorted(os.path.join(path, n) for n in os.listdir(path)
                      if n.lower().endswith(wanted) and not n.startswith(("summary.", ".")))
    if not os.path.exists(path):
        raise ValueError(f"{path}: no such file or folder")
    return [path]


def collect(inputs, out_dir: str, format: str | None = None, manifest: str | None = None, **options) -> list[Item]:
    """The items of files, folders and globs (`inputs`) and of a manifest (CSV or JSON: a column
    or key `input`, and any of `format`, `output` and OPTION_NAMES; paths relative to the
    manifest's folder), results in out_dir as <input's name>.npz. options (OPTION_NAMES) apply to
    every item; a manifest's values win. Raises ValueError for an unknown option, a missing input
    or two inputs that would write the same result."""
    unknown = set(options) - set(OPTION_NAMES)
    if unknown:
        raise ValueError(f"unknown batch option(s) {', '.join(sorted(unknown))}; expected {', '.join(OPTION_NAMES)}")
    rows = [dict(input=p) for path in inputs for p in _expand(os.fspath(path), format)]
    rows += read_manifest(manifest) if manifest else []
    items, taken = [], {}
    for row in rows:
        path = row.pop("input")
        name = os.path.splitext(os.path.basename(os.path.normpath(path)))[0]
        output = row.pop("output", "") or os.path.join(out_dir, name + ".npz")
        if output in taken:
            raise ValueError(f"{path} and {taken[output]} would both write {output}: give one an output in a manifest")
        taken[output] = path
        fmt = _format_of(path, row.pop("format", "") or format)
        item_options = {**options, **{k: v for k, v in row.items() if v not in ("", None)}}
        items.append(Item(input=path, output=output, format=fmt, options=item_options))
    return items


def read_manifest(path: str) -> list[dict]:
    """A manifest's rows (collect's text), paths made relative to its folder, numbers parsed."""
    with open(path, newline="") as f:
        rows = json.load(f) if path.lower().endswith(".json") else list(csv.DictReader(f))
    if not isinstance(rows, list) or not all(isinstance(r, dict) and r.get("input") for r in rows):
        raise ValueError(f"{path}: a manifest is a list of rows, each with an 'input'")
    here = os.path.dirname(os.path.abspath(path))
    out = []
    for k, row in enumerate(rows):
        bad = set(row) - {"input", "output", "format", *OPTION_NAMES}
        if bad:
            raise ValueError(f"{path}, row {k + 1}: unknown column(s) {', '.join(sorted(bad))}")
        row = {key: _manifest_value(key, value, path, k) for key, value in row.items()}
        for key in ("input", "output"):
            if row.get(key):
                row[key] = os.path.join(here, row[key])
        out.append(row)
    return out


def _manifest_value(key: str, value, path: str, row: int):
    """CSV cells are text: numbers and comma lists become what `grammar fit` takes."""
    if not isinstance(value, str) or key in ("input", "output", "format", "prior", "quality") or value == "":
        return value
    if key == "ground" and value == "estimate":
        return value
    try:
        numbers = [float(v) for v in value.split(",")]
    except ValueError:
        raise ValueError(f"{path}, row {row + 1}: {key} must be numbers, got {value!r}") from None
    if key in ("intrinsics", "image_size", "ground"):
        return numbers
    return int(numbers[0]) if key in ("seed", "person", "camera") else numbers[0]


def _digest_input(h, path: str) -> None:
    if os.path.isdir(path):
        for name in sorted(os.listdir(path)):
            if os.path.isfile(os.path.join(path, name)):
                h.update(name.encode())
                _digest_input(h, os.path.join(path, name))
        return
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """A hash of the code that fits: the grammar package's Python files and its native library, so
    that a new build (another schedule or other defaults under the same version) refits."""
    h = hashlib.sha256()
    root = os.path.dirname(os.path.abspath(api.__file__))
    for path in sorted(glob.glob(os.path.join(root, "**", "*.py"), recursive=True) +
                       glob.glob(os.path.join(root, "_native*.so"))):
        h.update(os.path.relpath(path, root).encode())
        _digest_input(h, path)
    return h.hexdigest()


def item_key(item: Item) -> str:
    """The content key of an item's result: the input's bytes, format and options, the package's
    version and code (code_digest) and the weight files its prior reads."""
    h = hashlib.sha256()
    _digest_input(h, item.input)
    h.update(json.dumps([item.format, item.options, __version__, code_digest()], sort_keys=True,
                        default=str).encode())
    prior = item.options.get("prior", "grammar")
    weights = ["pose_prior.grmw"] + ([f"{prior}.grmw"] if prior != "none" else [])
    if item.format != "joints3d":
        from . import lifter
        weights += list(lifter.SHIPPED)  # the 2D fit's initialiser and first ground read them
    for name in weights:
        path = os.path.join(api.models_dir(), name)
        if os.path.exists(path):
            _digest_input(h, path)
    return h.hexdigest()


def fit_item(item: Item, progress: Callable[[dict], object] | None = None,
             say: Callable[[str], object] | None = None):
    """The item's FitResult. This is what `grammar fit` runs too, so a batch gives its results.
    progress as the fits'; say(line) gets what is about to be fitted."""
    o = dict(item.options)
    common = dict(prior=o.get("prior", "grammar"), quality=o.get("quality", "standard"), seed=o.get("seed", 0),
                  progress=progress)
    say = say or (lambda line: None)
    what = f"prior {common['prior']}, quality {common['quality']}"
    if item.format == "joints3d":
        from .io.tracks import read_track
        track = read_track(item.input)
        say(f"fit: {track.num_frames} frames at {track.fps:g} fps, {what}")
        fps = o["fps"] if o.get("fps") is not None else track.fps
        return api.fit_joints3d(track.joints, fps, ground=o.get("ground", (0.0, 0.0, 1.0, 0.0)), **common)
    if item.format == "video":
        say(f"fit: {item.input}, detecting the person first, {what}")
        person = o.get("person")
        return api.fit_video(item.input, person="auto" if person is None else person, fps=o.get("fps"),
                             intrinsics=o.get("intrinsics"), height=o.get("height"), **common)
    from .io.keypoints import read_keypoints
    fps = o.get("fps")
    kp = read_keypoints(item.input, item.format, fps=fps if fps is not None else 30.0, person=o.get("person"),
                        camera=o.get("camera"), image_size=o.get("image_size"))
    if fps is not None:  # over the file's own rate
        kp.fps = fps
    say(f"fit: {kp.num_frames} frames of {kp.layout} keypoints at {kp.fps:g} fps, {what}")
    return api.fit_keypoints2d(kp, intrinsics=o.get("intrinsics"), height=o.get("height"), **common)


def _stored_key(path: str) -> str | None:
    from .io.results import FitResult
    try:
        return FitResult.load(path).batch_key
    except (ValueError, OSError):  # a damaged file is fitted again
        return None


def run_item(item: Item) -> dict:
    """A worker's task: the item's summary record. Skips an item whose result carries its key;
    raises the fit's exception for a failure (Dask retries it, then fit() records it)."""
    start = time.perf_counter()
    key = item_key(item)
    record = dict(input=item.input, output=item.output, status="skipped", seconds=0.0, frames="", windows="",
                  windows_kept="", error="")
    if os.path.exists(item.output) and _stored_key(item.output) == key:
        return record
    result = fit_item(item)
    result.batch_key = key
    result.save(item.output)
    kept = result.window_kept
    record.update(status="done", seconds=round(time.perf_counter() - start, 3), frames=result.num_frames,
                  windows=len(kept) if kept is not None else "",
                  windows_kept=int(sum(kept)) if kept is not None else "")
    return record


def _distributed(*names):
    """Names from Dask's distributed, or an OSError saying how to install it."""
    try:
        import distributed
    except ImportError:
        raise OSError("grammar batch needs Dask: pip install dask==2026.8.0 distributed==2026.8.0 "
                      "(requirements.txt)") from None
    return tuple(getattr(distributed, n) for n in names)


def client_for(scheduler: str = "local", workers: int | None = None, threads_per_worker: int = 1):
    """A distributed.Client: a new LocalCluster (scheduler "local"), or one connected to a
    scheduler's address. OpenMP in each local worker gets threads_per_worker threads, and glibc
    its usual allocation thresholds (MALLOC_ENV)."""
    Client, LocalCluster = _distributed("Client", "LocalCluster")
    if scheduler != "local":
        return Client(scheduler)
    import dask
    dask.config.set({f"distributed.nanny.pre-spawn-environ.{k}": v for k, v in MALLOC_ENV.items()})
    threads = max(1, int(threads_per_worker))
    env = {"OMP_NUM_THREADS": str(threads), "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    cluster = LocalCluster(n_workers=workers or max(1, (os.cpu_count() or 2) // threads), threads_per_worker=threads,
                           processes=True, dashboard_address=":0", env=env, silence_logs=50)
    return Client(cluster)


@contextlib.contextmanager
def session(scheduler: str = "local", workers: int | None = None, threads_per_worker: int = 1, client=None):
    """A distributed.Client for the block (client_for's, or `client` as given), closed afterwards
    with its local cluster when it was made here."""
    own = client is None
    client = client or client_for(scheduler, workers, threads_per_worker)
    try:
        yield client
    finally:
        if own:
            cluster = getattr(client, "cluster", None)
            client.close()
            if cluster is not None:
                cluster.close()


def map_in_order(function, jobs, scheduler: str = "local", workers: int | None = None, threads_per_worker: int = 1,
                 retries: int = 0, client=None):
    """function(job) for every job as Dask tasks, the results yielded in the jobs' order (a job's
    exception is raised when its turn comes). The evaluations run their clips through this."""
    with session(scheduler, workers, threads_per_worker, client) as c:
        futures = [c.submit(function, job, retries=retries, pure=False) for job in jobs]
        for future in futures:
            yield future.result()


def fit(items: list[Item], scheduler: str = "local", workers: int | None = None, threads_per_worker: int = 1,
        retries: int = 1, progress: Callable[[dict], object] | None = None, summary_dir: str | None = None,
        client=None) -> list[dict]:
    """Fits the items on Dask (the module's text) and returns their records in the items' order.
    progress(dict(done, running, failed, total, dashboard)) after each item; summary_dir (default
    the first item's output folder) gets summary.csv and summary.json. client: an existing
    distributed.Client to use instead of making one."""
    (as_completed,) = _distributed("as_completed")
    for item in items:  # what a killed run left half-written (atomic_write's temporary files)
        folder, name = os.path.split(os.path.abspath(item.output))
        for stale in glob.glob(os.path.join(glob.escape(folder), glob.escape(f".{name}.") + "*.tmp")):
            os.remove(stale)
    records: list = [None] * len(items)
    with session(scheduler, workers, threads_per_worker, client) as c:
        futures = {c.submit(run_item, item, retries=retries, pure=False): k for k, item in enumerate(items)}
        failed = 0
        for future in as_completed(futures):
            k = futures[future]
            try:
                records[k] = future.result()
            except Exception as e:  # the item's own error, after its retries
                failed += 1
                records[k] = dict(input=items[k].input, output=items[k].output, status="failed", seconds="",
                                  frames="", windows="", windows_kept="", error=f"{type(e).__name__}: {e}")
            if progress is not None:
                done = sum(r is not None for r in records)
                progress(dict(done=done, failed=failed, running=len(items) - done, total=len(items),
                              dashboard=c.dashboard_link))
    if items:
        write_summary(records, summary_dir or os.path.dirname(os.path.abspath(items[0].output)))
    return records


def write_summary(records: list[dict], folder: str) -> None:
    """summary.csv and summary.json in folder, each written atomically."""
    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=SUMMARY_FIELDS, lineterminator="\n")
    w.writeheader()
    w.writerows(records)
    atomic_write(os.path.join(folder, "summary.csv"), lambda f: f.write(text.getvalue()), mode="w")
    atomic_write(os.path.join(folder, "summary.json"), lambda f: json.dump(records, f, indent=1), mode="w")
