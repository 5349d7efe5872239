"""Honest results: every fit says per rollout window whether the prior's rollout was kept, and why
not (FitResult.window_kept / window_reason, the result file, `grammar fit`'s line); a model whose
rollouts are garbage is refused before the fit; results are written atomically."""
from __future__ import annotations

import os
import shutil
import threading
import time

import numpy as np
import pytest

import grammar
from grammar import api, cli


@pytest.fixture(scope="module")
def walk(cmu_01_01_path):
    clip = grammar.resample(grammar.retarget_bvh(grammar.read_bvh(str(cmu_01_01_path))).clip, 30.0)
    grammar.shift_vertically(clip, -grammar.estimate_floor(clip))
    return np.asarray(clip.joints) + np.random.default_rng(0).normal(0.0, 0.04, np.shape(clip.joints))


# Few iterations: these tests are about the records, not the fit's accuracy. 90-frame windows
# overlapping by 10, whatever the default, so that the window counts below stay put.
QUICK = dict(iterations=20, warmup_iterations=5, init=dict(max_iterations=5), window=90, overlap=10)


def broken_models(folder, tensor="decoder.out.weight", scale=1e30):
    """A models folder whose grammar.grmw has one tensor scaled: a valid file (the writer computes
    its checksum) holding a model that is not."""
    d = api.models_dir()
    for name in ("pose_prior.grmw", "humor.grmw"):
        shutil.copy(os.path.join(d, name), folder / name)
    f = grammar._native.read_weight_file(os.path.join(d, "grammar.grmw"))
    tensors = dict(f["tensors"])
    tensors[tensor] = np.asarray(tensors[tensor], np.float32) * np.float32(scale)
    grammar._native.write_weight_file(str(folder / "grammar.grmw"), f["kind"], f["metadata"], tensors)
    return folder


def test_the_shipped_models_pass_the_rollout_check_cheaply_and_with_a_wide_margin():
    for name in ("grammar", "humor"):
        model, pose = api.load_prior(name)
        check = api.check_model(model, pose, name)
        assert check["ok"] and check["problem"] == ""
        # Measured: grammar 0.085 m and 0.36 m/s, humor 0.072 m and 0.58 m/s, against limits of
        # 0.5 m and 3 m/s: both stay under a quarter of them.
        assert check["max_distance"] < 0.25 * check["distance_limit"], check
        assert check["max_speed"] < 0.25 * check["speed_limit"], check
        start = time.process_time()
        for _ in range(5):
            grammar._native.check_rollout(model, pose)
        seconds = (time.process_time() - start) / 5
        # Measured 20 ms of CPU time per check on a 2-core machine shared by five builds (less
        # when idle); 0.1 s allows for a slower CPU and still fails a check grown 5x dearer.
        assert seconds < 0.1, seconds


# Each broken as measured by the check: non-finite or 1e28 m away; 137 m; 0.98 m and 13.7 m/s
# (a layer scaled before its norm: the norm's float overflows); 0.9 m and 9.3 m/s.
@pytest.mark.parametrize("tensor, scale", [("decoder.out.weight", 1e30), ("decoder.out.weight", 1e3),
                                           ("decoder.layer0.weight", 1e30), ("motion_encoder.out.weight", -1.0)])
def test_a_model_with_garbage_weights_is_refused_with_the_file_named(walk, tmp_path, monkeypatch, capsys, tensor,
                                                                     scale):
    folder = broken_models(tmp_path, tensor, scale)
    monkeypatch.setenv("GRAMMAR_MODELS", str(folder))
    model = grammar._native.MotionModel.load(str(folder / "grammar.grmw"))  # the file itself is valid
    check = grammar._native.check_rollout(model, api.load_prior("none")[1])
    assert not check["ok"] and "the weights are broken" in check["problem"]
    with pytest.raises(ValueError, match=r"grammar\.grmw: motion model refused: its rollout from a body standing still"):
        grammar.fit_joints3d(walk[:30], 30.0, options=QUICK)
    # The native fit refuses it too, for callers that skip load_prior.
    with pytest.raises(ValueError, match="motion model refused"):
        grammar._native.fit_joints3d(model, api.load_prior("none")[1], walk[:30], np.array([0, 0, 1.0, 0]), QUICK)
    src = tmp_path / "in.npz"
    np.savez(src, joints=walk[:30], fps=30.0)
    out = tmp_path / "out.npz"
    assert cli.main(["fit", "--joints3d", str(src), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "grammar.grmw: motion model refused" in err[0], err
    assert not out.exists()
    assert grammar.fit_joints3d(walk[:30], 30.0, prior="humor", options=QUICK).windows == 1  # the others still fit


def test_a_normal_fit_reports_kept_windows_consistent_with_its_fallbacks(walk, check_window_records, tmp_path):
    r = grammar.fit_joints3d(walk[100:350], 30.0, options=QUICK)  # windows start at 0, 80 and 160
    check_window_records(r, windows=3)
    # The solver's summary per window: one batch of 3, so they share termination and iterations;
    # L-BFGS lowers the batch's loss, the sum of the windows' (one window alone may rise a little).
    assert len(set(r.window_termination)) == 1 and ":" in r.window_termination[0], r.window_termination
    assert r.window_iterations.tolist() == [r.window_iterations[0]] * 3 and r.window_iterations[0] > 0
    assert r.window_final_cost.sum() < r.window_initial_cost.sum(), (r.window_initial_cost, r.window_final_cost)
    r.save(str(tmp_path / "fit.npz"))
    back = grammar.FitResult.load(str(tmp_path / "fit.npz"))
    assert back.window_termination == r.window_termination
    np.testing.assert_array_equal(back.window_final_cost, r.window_final_cost)


def test_a_forced_fallback_is_reported_in_the_result_the_file_and_the_command_line(walk, tmp_path, monkeypatch,
                                                                                   capsys):
    # A fitted rollout never matches noisy joints exactly: with fallback_ratio 1e-9 every window falls back.
    r = grammar.fit_joints3d(walk[100:270], 30.0, options=dict(QUICK, fallback_ratio=1e-9, clean_contacts=False))
    assert r.windows == 2 and r.prior_kept == 0 and r.timings["fallbacks"] == 2
    assert all(reason.startswith("ran away: data error ") for reason in r.window_reason), r.window_reason
    assert r.prior_summary().startswith("prior kept on 0 of 2 windows; the initialiser's motion stands in for the "
                                        "others (window 1: ran away: data error ")
    # The initialiser's motion (not cleaned up here): the cross-fade of two copies of it is rounding.
    np.testing.assert_allclose(r.joints, r.initial, atol=1e-9)
    r.save(str(tmp_path / "forced.npz"))
    with np.load(tmp_path / "forced.npz") as f:
        assert f["window_kept"].tolist() == [False, False]
        assert all(s.startswith("ran away") for s in f["window_reason"].tolist())

    monkeypatch.setitem(api.QUALITY, "draft", dict(QUICK, fallback_ratio=1e-9))
    src = tmp_path / "in.npz"
    np.savez(src, joints=walk[100:190], fps=30.0)
    out = tmp_path / "out.npz"
    assert cli.main(["fit", "--joints3d", str(src), "--quality", "draft", "--out", str(out), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.out.startswith(f"wrote {out}")
    line = captured.err.strip().splitlines()[-1]
    assert line.startswith("fit: prior kept on 0 of 1 windows; the initialiser's motion stands in for the others "
                           "(window 1: ran away: data error "), line
    assert grammar.FitResult.load(str(out)).window_kept.tolist() == [False]


def test_without_a_prior_the_command_line_says_it_was_not_used(walk, tmp_path, capsys):
    src = tmp_path / "in.npz"
    np.savez(src, joints=walk[:40], fps=30.0)
    out = tmp_path / "out.npz"
    assert cli.main(["fit", "--joints3d", str(src), "--prior", "none", "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().err.strip() == "fit: prior not used (prior 'none'): the motion is the initialiser's"
    back = grammar.FitResult.load(str(out))
    assert back.windows == 0 and back.window_reason == ()


def test_the_seed_is_recorded_in_the_result_and_its_file(walk, tmp_path):
    """`grammar fit --seed` is recorded, as the README says: FitResult.seed and the file's `seed`
    (the fit itself is deterministic); a seed that is not a whole number is refused, in a call
    and in a file."""
    src = tmp_path / "in.npz"
    np.savez(src, joints=walk[:40], fps=30.0)
    out = tmp_path / "out.npz"
    assert cli.main(["fit", "--joints3d", str(src), "--prior", "none", "--seed", "7", "--out", str(out), "--quiet"]) == 0
    with np.load(out) as f:
        assert int(f["seed"]) == 7
        fields = {k: f[k] for k in f.files}
    assert grammar.FitResult.load(str(out)).seed == 7
    assert grammar.fit_joints3d(walk[:40], 30.0, prior="none").seed == 0
    with pytest.raises(ValueError, match="seed must be a whole number, got 1.5"):
        grammar.fit_joints3d(walk[:40], 30.0, prior="none", seed=1.5)
    np.savez(tmp_path / "bad.npz", **dict(fields, seed=np.float64(0.5)))
    with pytest.raises(grammar.TrackFormatError, match=r"bad.npz: 'seed' must be a whole number, got 0.5"):
        grammar.FitResult.load(str(tmp_path / "bad.npz"))


def test_cancelled_and_unfitted_windows_say_so(walk):
    stop = threading.Event()
    stop.set()
    r = grammar.fit_joints3d(walk[:100], 30.0, cancel=stop, options=dict(window=90, overlap=10))
    assert r.cancelled and r.window_reason == ("cancelled", "cancelled") and r.prior_kept == 0
    assert r.prior_summary().endswith("(windows 1, 2: cancelled)")
    r = grammar.fit_joints3d(walk[:40], 30.0, options=dict(QUICK, iterations=0))
    assert r.window_reason == ("not fitted",)


def test_older_result_files_without_window_records_still_load(walk, tmp_path):
    r = grammar.fit_joints3d(walk[:40], 30.0, prior="none")
    r.save(str(tmp_path / "new.npz"))
    with np.load(tmp_path / "new.npz") as f:
        old = {k: f[k] for k in f.files if not k.startswith("window_")}
    np.savez(tmp_path / "old.npz", **old)
    back = grammar.FitResult.load(str(tmp_path / "old.npz"))
    assert back.window_kept is None and back.prior_kept is None
    assert back.prior_summary() == "prior kept: not recorded (a result file without window records)"
    np.savez(tmp_path / "half.npz", **old, window_kept=np.array([True]))
    with pytest.raises(ValueError, match="both 'window_kept' and 'window_reason'"):
        grammar.FitResult.load(str(tmp_path / "half.npz"))
    np.savez(tmp_path / "odd.npz", **old, window_kept=np.array([True]), window_reason=np.array(["kept", "kept"]))
    with pytest.raises(ValueError, match="one string per window"):
        grammar.FitResult.load(str(tmp_path / "odd.npz"))


def test_saves_are_atomic_with_unique_temporary_files(walk, tmp_path):
    r = grammar.fit_joints3d(walk[:40], 30.0, prior="none")
    path = str(tmp_path / "out.npz")
    errors = []

    def writer():
        try:
            for _ in range(10):
                r.save(path)
        except Exception as e:  # noqa: BLE001 - the test reports what any writer hit
            errors.append(e)

    threads = [threading.Thread(target=writer) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert os.listdir(tmp_path) == ["out.npz"]
    np.testing.assert_array_equal(grammar.FitResult.load(path).joints, r.joints)
    assert (os.stat(path).st_mode & 0o777) == 0o666 & ~_umask()
    # A write that fails (the target is a folder) raises and leaves no temporary file.
    (tmp_path / "folder.npz").mkdir()
    with pytest.raises(OSError):
        r.save(str(tmp_path / "folder.npz"))
    assert sorted(os.listdir(tmp_path)) == ["folder.npz", "out.npz"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
