"""grammar batch fit on Dask: the same results as one-by-one fits to the bit with one and two
workers, reruns that skip unchanged takes, a failing take recorded while the others finish, a
separately started scheduler, a worker killed mid-batch and a whole batch killed and rerun.
The takes are six 30-frame pieces of the example walk with 4 cm of noise, fitted at draft quality."""
from __future__ import annotations

import glob
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import grammar
from grammar import batch

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
FIELDS = ("trans", "root_orient", "pose_body", "joints", "contacts", "offsets", "ground")
ENV = dict(os.environ, OMP_NUM_THREADS="1")


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    folder = tmp_path_factory.mktemp("takes")
    walk = grammar.convert_bvh(os.path.join(ROOT, "examples", "cmu_01_01_walk.bvh")).clip.joints
    for k in range(6):
        noisy = walk[15 * k:15 * k + 30] + np.random.default_rng(k).normal(0.0, 0.04, (30, 22, 3))
        np.savez(folder / f"take{k}.npz", joints=noisy, fps=30.0)
    return folder


@pytest.fixture(scope="module")
def one_by_one(takes):
    """Each take fitted directly, as `grammar fit --quality draft` does."""
    out = {}
    for path in sorted(glob.glob(str(takes / "*.npz"))):
        track = grammar.read_track(path)
        out[os.path.basename(path)] = grammar.fit_joints3d(track.joints, track.fps, quality="draft", seed=0)
    return out


def same_result(path, expected) -> bool:
    got = grammar.FitResult.load(path)
    return all(np.array_equal(getattr(got, f), getattr(expected, f)) for f in FIELDS)


@pytest.mark.parametrize("workers", [1, 2])
def test_results_match_one_by_one_fits_to_the_bit(takes, one_by_one, tmp_path, workers):
    items = batch.collect([str(takes)], str(tmp_path), quality="draft")
    records = batch.fit(items, workers=workers)
    assert [r["status"] for r in records] == ["done"] * 6
    for name, expected in one_by_one.items():
        assert same_result(tmp_path / name, expected), name
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [s["input"] for s in summary] == [i.input for i in items] and summary[0]["windows"] >= 1
    assert (tmp_path / "summary.csv").read_text().splitlines()[0].startswith("input,output,status,seconds")


def test_the_command_line_gives_what_grammar_fit_gives(takes, tmp_path):
    one = takes / "take0.npz"
    subprocess.run([sys.executable, "-m", "grammar.cli", "fit", "--joints3d", str(one), "--quality", "draft",
                    "--out", str(tmp_path / "fit.npz"), "--quiet"], check=True, env=ENV)
    subprocess.run([sys.executable, "-m", "grammar.cli", "batch", "fit", str(one), "--out", str(tmp_path / "b"),
                    "--quality", "draft", "--workers", "1", "--quiet"], check=True, env=ENV)
    assert same_result(tmp_path / "b" / "take0.npz", grammar.FitResult.load(str(tmp_path / "fit.npz")))


def test_a_rerun_skips_unchanged_takes_and_refits_changed_ones(takes, tmp_path):
    copy = tmp_path / "in"
    copy.mkdir()
    for k in range(3):
        (copy / f"take{k}.npz").write_bytes((takes / f"take{k}.npz").read_bytes())
    out = tmp_path / "out"
    items = batch.collect([str(copy)], str(out), quality="draft")
    batch.fit(items, workers=1)
    before = {p: os.stat(p).st_mtime_ns for p in glob.glob(str(out / "take*.npz"))}
    (copy / "take1.npz").write_bytes((takes / "take4.npz").read_bytes())  # new content, same name
    records = batch.fit(batch.collect([str(copy)], str(out), quality="draft"), workers=1)
    assert [r["status"] for r in records] == ["skipped", "done", "skipped"]
    assert os.stat(out / "take0.npz").st_mtime_ns == before[str(out / "take0.npz")]
    records = batch.fit(batch.collect([str(copy)], str(out), quality="draft", seed=3), workers=1)
    assert {r["status"] for r in records} == {"done"}  # other options, other keys


def test_the_key_follows_the_code_that_fits(takes, tmp_path, monkeypatch):
    # A new build under the same version (another schedule, other defaults) must refit: the key
    # takes the package's Python files and its native library.
    item = batch.collect([str(takes / "take0.npz")], str(tmp_path), quality="draft")[0]
    key = batch.item_key(item)
    assert batch.item_key(item) == key
    seen = []
    real = batch._digest_input
    monkeypatch.setattr(batch, "_digest_input", lambda h, path: (seen.append(path), real(h, path))[1])
    batch.code_digest.cache_clear()
    try:
        assert batch.code_digest() == batch.code_digest.__wrapped__()
    finally:
        batch.code_digest.cache_clear()
    names = {os.path.basename(p) for p in seen}
    assert any(n.startswith("_native") for n in names) and {"api.py", "batch.py"} <= names, names
    monkeypatch.setattr(batch, "code_digest", lambda: "another build")
    assert batch.item_key(item) != key


def test_a_failing_take_is_recorded_and_the_others_finish(takes, tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    (folder / "take0.npz").write_bytes((takes / "take0.npz").read_bytes())
    (folder / "broken.npz").write_bytes(b"not a zip file")
    r = subprocess.run([sys.executable, "-m", "grammar.cli", "batch", "fit", str(folder), "--out",
                        str(tmp_path / "out"), "--quality", "draft", "--workers", "1", "--quiet"],
                       env=ENV, capture_output=True, text=True)
    assert r.returncode == 1, r.stderr
    assert "broken.npz: TrackFormatError" in r.stderr and "1 fitted, 0 unchanged, 1 failed" in r.stdout
    summary = {os.path.basename(s["input"]): s for s in json.loads((tmp_path / "out" / "summary.json").read_text())}
    assert summary["take0.npz"]["status"] == "done"
    assert summary["broken.npz"]["status"] == "failed" and "not a readable .npz" in summary["broken.npz"]["error"]
    assert not (tmp_path / "out" / "broken.npz").exists()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_separately_started_scheduler_runs_the_same_batch(takes, one_by_one, tmp_path):
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    # `dask scheduler` and `dask worker`, through this interpreter (its scripts may not be on PATH)
    scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                  "--port", str(port), "--no-dashboard"],
                                 env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                               "--nworkers", "1", "--no-dashboard"],
                              env=dict(ENV, **batch.MALLOC_ENV), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        r = subprocess.run([sys.executable, "-m", "grammar.cli", "batch", "fit", str(takes / "take2.npz"),
                            str(takes / "take3.npz"), "--out", str(tmp_path), "--quality", "draft",
                            "--scheduler", address, "--quiet"], env=ENV, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
    finally:
        for p in (worker, scheduler):
            p.terminate()
            p.wait(timeout=60)
    for name in ("take2.npz", "take3.npz"):
        assert same_result(tmp_path / name, one_by_one[name])


def test_a_worker_killed_mid_batch_has_its_take_rerun(takes, one_by_one, tmp_path):
    client = batch.client_for("local", workers=2)
    try:
        pids = list(client.run(os.getpid).values())
        # glibc's thresholds as batch sets them, not the Nanny's (which made fits 2.2x slower)
        assert set(client.run(lambda: os.environ.get("MALLOC_MMAP_THRESHOLD_")).values()) == {"33554432"}
        items = batch.collect([str(takes)], str(tmp_path), quality="draft")
        killed, stop = [], threading.Event()

        def kill_one_when_busy():
            while not stop.is_set() and not killed:
                busy = [w for w, tasks in client.processing().items() if tasks]
                if busy:
                    pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                time.sleep(0.05)

        threading.Thread(target=kill_one_when_busy, daemon=True).start()
        records = batch.fit(items, client=client)
        stop.set()
    finally:
        client.close()
        client.cluster.close()
    assert len(pids) == 2 and len(killed) == 1 and killed[0] in pids
    assert [r["status"] for r in records] == ["done"] * 6
    for name, expected in one_by_one.items():
        assert same_result(tmp_path / name, expected), name


def test_a_whole_batch_killed_and_rerun_redoes_nothing_done_and_leaves_no_partial_file(takes, tmp_path):
    out = tmp_path / "out"
    command = [sys.executable, "-m", "grammar.cli", "batch", "fit", str(takes), "--out", str(out), "--quality",
               "draft", "--workers", "1", "--quiet"]
    run = subprocess.Popen(command, env=ENV, start_new_session=True, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while not glob.glob(str(out / "take*.npz")) and time.time() < deadline and run.poll() is None:
        time.sleep(0.05)
    os.killpg(run.pid, signal.SIGKILL)  # the client, its scheduler and its worker at once
    run.wait()
    finished = {p: os.stat(p).st_mtime_ns for p in glob.glob(str(out / "take*.npz"))}
    assert 1 <= len(finished) < 6
    r = subprocess.run(command, env=ENV, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    summary = {os.path.join(str(out), os.path.basename(s["output"])): s["status"]
               for s in json.loads((out / "summary.json").read_text())}
    for path, mtime in finished.items():
        assert summary[path] == "skipped" and os.stat(path).st_mtime_ns == mtime
    assert sorted(os.listdir(out)) == ["summary.csv", "summary.json"] + [f"take{k}.npz" for k in range(6)]


def test_a_manifest_gives_each_take_its_options_and_bad_ones_are_refused(takes, tmp_path):
    manifest = tmp_path / "takes.csv"
    manifest.write_text("input,format,fps,intrinsics,ground,seed,prior,output\n"
                        f"{takes / 'take0.npz'},,60,,estimate,5,none,\n"
                        "clip.json,mediapipe,,\"1400,1400,960,540\",,,,fits/clip_fit.npz\n")
    items = batch.collect([], str(tmp_path / "out"), manifest=str(manifest), quality="draft")
    first, second = items
    assert first.format == "joints3d" and first.output == str(tmp_path / "out" / "take0.npz")
    assert first.options == dict(quality="draft", fps=60.0, ground="estimate", seed=5, prior="none")
    assert second.format == "mediapipe" and second.input == str(tmp_path / "clip.json")  # relative to the manifest
    assert second.output == str(tmp_path / "fits" / "clip_fit.npz")
    assert second.options == dict(quality="draft", intrinsics=[1400.0, 1400.0, 960.0, 540.0])
    bad = tmp_path / "bad.csv"
    bad.write_text("input,speed\ntake.npz,2\n")
    with pytest.raises(ValueError, match="row 1: unknown column"):
        batch.collect([], str(tmp_path), manifest=str(bad))
    with pytest.raises(ValueError, match="would both write"):
        batch.collect([str(takes / "take0.npz"), str(takes / "take0.npz")], str(tmp_path))
    keypoints = tmp_path / "x.json"
    keypoints.write_text("{}")
    with pytest.raises(ValueError, match="need a format"):  # 2D keypoints: the layout cannot be guessed
        batch.collect([str(keypoints)], str(tmp_path))
    with pytest.raises(ValueError, match="unknown batch option"):
        batch.collect([str(takes)], str(tmp_path), iterations=3)
