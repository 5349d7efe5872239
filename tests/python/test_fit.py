"""grammar.fit_joints3d and `grammar fit` on real capture (CMU 01_01, resampled to 30 Hz) with
noise: it cleans the noise, keeps long tracks seamless across windows, reports progress, can be
cancelled, and turns bad input into clear errors."""
# Tolerances: 1e-9 for results that must be the same computation (double rounding). The rest are
# physical, against the noise the tests add: a fit removes at least 25% (the rollout, 40% for the
# initialiser at 60 Hz) of the joints' noise error; across window seams the acceleration stays
# within 1.5x of the 99th percentile elsewhere (a seam jumps by several times); one frame fits to
# 5 cm; a tilted ground gives the same fit within 5 mm and heights within 1 cm (the solver's
# convergence tolerance at metre scale, not rounding).
from __future__ import annotations

import threading

import numpy as np
import pytest

import grammar
from grammar import cli


@pytest.fixture(scope="module")
def walk(cmu_01_01_path):
    clip = grammar.resample(grammar.retarget_bvh(grammar.read_bvh(str(cmu_01_01_path))).clip, 30.0)
    grammar.shift_vertically(clip, -grammar.estimate_floor(clip))
    return np.asarray(clip.joints)


def noisy(joints, seed=0, sigma=0.04):
    return joints + np.random.default_rng(seed).normal(0.0, sigma, joints.shape)


def error(a, b):
    return float(np.linalg.norm(a - b, axis=2).mean())


def test_fit_removes_most_of_the_noise(walk):
    # CMU's rig places joints unlike the training data (mostly Bandai Namco): the initialiser
    # follows it, the learned priors less well (docs/RESULTS.md has the test split's numbers).
    truth = walk[100:190]
    obs = noisy(truth)
    for prior, most in (("none", 0.5), ("grammar", 0.75), ("humor", 0.75)):
        r = grammar.fit_joints3d(obs, 30.0, prior=prior)
        assert r.joints.shape == (90, 22, 3) and r.contacts.shape == (90, 9) and r.interaction.shape == (90, 22, 2)
        assert np.isfinite(r.joints).all()
        assert error(r.joints, truth) < most * error(obs, truth), (prior, error(r.joints, truth))
        # The result is FK of its own parameters.
        clip = grammar.MotionClip(30.0, r.offsets, r.trans, np.concatenate(
            [r.root_orient[:, None], r.pose_body.reshape(-1, 21, 3)], axis=1))
        np.testing.assert_allclose(clip.joints, r.joints, atol=1e-9)


def test_long_tracks_are_stitched_without_a_seam(walk):
    truth = walk[:250]
    r = grammar.fit_joints3d(noisy(truth, 1), 30.0, prior="grammar")
    window, overlap = grammar._native.FIT_WINDOW, grammar._native.FIT_OVERLAP
    starts = grammar._native.window_starts(250, window, overlap)
    assert len(starts) == r.windows > 2 and starts[1] == window - overlap
    acc = np.linalg.norm(r.joints[2:] - 2 * r.joints[1:-1] + r.joints[:-2], axis=2).max(axis=1)  # per frame
    seam = np.zeros(len(acc), bool)
    for s in starts[1:]:
        seam[s - 2:s + overlap + 2] = True  # the overlaps, a frame either side
    assert acc[seam].max() < 1.5 * np.percentile(acc[~seam], 99), (acc[seam].max(), np.percentile(acc[~seam], 99))
    assert error(r.joints, truth) < 0.75 * error(noisy(truth, 1), truth)


def test_other_frame_rates_come_back_at_their_rate(walk):
    truth = walk[100:160]
    t = np.arange(119) / 2.0  # 60 Hz, odd length, linearly interpolated between the 30 Hz frames
    lo = np.floor(t).astype(int)
    hi = np.minimum(lo + 1, len(truth) - 1)
    fast_truth = truth[lo] + (t - lo)[:, None, None] * (truth[hi] - truth[lo])
    r = grammar.fit_joints3d(noisy(fast_truth), 60.0, prior="none")
    assert r.joints.shape == (119, 22, 3) and r.fps == 60.0
    assert error(r.joints, fast_truth) < 0.6 * error(noisy(fast_truth), fast_truth)


def test_missing_joints_are_masked(walk):
    obs = noisy(walk[100:160])
    obs[:, grammar.JOINT_NAMES.index("left_wrist")] = np.nan
    obs[10:20, 5] = np.nan
    r = grammar.fit_joints3d(obs, 30.0, prior="grammar")
    assert np.isfinite(r.joints).all()


def test_one_frame_gives_one_frame(walk):
    r = grammar.fit_joints3d(noisy(walk[:1], sigma=0.01), 30.0)
    assert r.joints.shape == (1, 22, 3) and np.isfinite(r.joints).all()
    assert error(r.joints, walk[:1]) < 0.05


def test_a_long_track_runs_in_bounded_windows_and_chunks(walk):
    # 6,000 frames (3 min 20 s at 30 Hz: 20 initialiser and clean-up chunks, 300 rollout windows),
    # one optimiser iteration each, to check the shapes, the windows and the chunks. It was 20,000
    # frames, 5.5 min of CI's 30 (3.7 min with the clean-up at one iteration); bench/fit_speed.py
    # measures time and memory at 20,000 frames, with the full schedule.
    reps = 6000 // len(walk) + 1
    track = np.concatenate([walk] * reps)[:6000]
    r = grammar.fit_joints3d(noisy(track), 30.0, prior="grammar", options=dict(
        iterations=1, warmup_iterations=0, init=dict(max_iterations=1), cleanup=dict(max_iterations=1)))
    assert r.joints.shape == (6000, 22, 3) and np.isfinite(r.joints).all()
    assert r.windows >= 6000 // 90 and len(r.window_kept) == r.windows


def test_progress_and_cancel(walk):
    obs = noisy(walk[:90])
    seen = []
    r = grammar.fit_joints3d(obs, 30.0, progress=lambda d: seen.append(d) or True)
    assert seen and {"batch", "batches", "stage", "iteration", "iterations", "cost"} <= set(seen[0]) and not r.cancelled
    # The reports carry their stage's budget, so the progress bar ends near its end whatever the
    # schedule (the 2D fit runs more iterations than the 3D one).
    seen.clear()
    grammar.fit_joints3d(obs, 30.0, options={"iterations": 40}, progress=lambda d: seen.append(d) or True)
    rollout = [d for d in seen if d["stage"] == 2]
    assert rollout and {d["iterations"] for d in rollout} == {40}
    assert 0.9 < grammar.api.progress_fraction(rollout[-1]) <= 1.0
    # ...and which of the batch's solves they come from, warm-ups first, so the bar never runs back.
    solves = [d for d in seen if d["stage"] > 0]
    assert {(d["stage_index"], d["stages"]) for d in rollout} == {(1, 2)}
    assert {(d["stage_index"], d["stages"]) for d in solves if d["stage"] == 1} == {(0, 2)}
    fractions = [grammar.api.progress_fraction(d) for d in solves]
    assert all(b >= a for a, b in zip(fractions, fractions[1:]))
    cancel = threading.Event()
    cancel.set()
    r = grammar.fit_joints3d(obs, 30.0, cancel=cancel)
    assert r.cancelled and np.isfinite(r.joints).all()
    np.testing.assert_allclose(r.joints, r.initial)


@pytest.mark.parametrize("bad, message", [
    (np.zeros((10, 21, 3)), "T x 22 x 3"),
    (np.zeros((0, 22, 3)), "no frames"),
    (np.full((5, 22, 3), np.nan), "missing"),
    (np.full((5, 22, 3), np.inf), "infinite"),
    (np.random.default_rng(0).normal(0, 100.0, (5, 22, 3)), "metres"),
])
def test_bad_joints_are_refused_clearly(bad, message):
    with pytest.raises(ValueError, match=message):
        grammar.fit_joints3d(bad, 30.0)


def test_bad_ground_fps_and_prior_are_refused(walk):
    obs = walk[:10]
    with pytest.raises(ValueError, match="ground"):
        grammar.fit_joints3d(obs, 30.0, ground=(0, 0, 0, 0))
    with pytest.raises(ValueError, match="fps"):
        grammar.fit_joints3d(obs, -1.0)
    with pytest.raises(ValueError, match="prior"):
        grammar.fit_joints3d(obs, 30.0, prior="vposer")


def test_a_tilted_ground_is_respected(walk):
    # The same motion on a tilted floor: the fit in the tilted world, moved back, matches the fit on z = 0.
    truth = walk[100:160]
    obs = noisy(truth)
    n = np.array([0.1, -0.2, 1.0])
    n /= np.linalg.norm(n)
    axis = np.cross([0, 0, 1.0], n)
    angle = np.arcsin(np.linalg.norm(axis))
    R = grammar.exp_so3(axis / np.linalg.norm(axis) * angle)
    tilted = obs @ R.T + np.array([0.0, 0.0, 0.5])
    d = -n @ np.array([0.0, 0.0, 0.5])
    for quality in ("standard", "high"):  # high: the mirrored average, put back in the ground's frame
        r = grammar.fit_joints3d(tilted, 30.0, ground=(*n, d), prior="none", quality=quality)
        back = (r.joints - np.array([0.0, 0.0, 0.5])) @ R
        flat = grammar.fit_joints3d(obs, 30.0, prior="none", quality=quality)
        assert error(back, flat.joints) < 0.005, quality
        np.testing.assert_allclose(r.interaction[..., 0], flat.interaction[..., 0], atol=0.01)


def test_high_quality_averages_the_fits_of_the_track_and_its_mirror_image(walk):
    # quality "high" on 3D joints: the track and its mirror image fitted, the mirrored fit mirrored
    # back, the joints averaged and put back on a skeleton (api.MIRRORED_IK, within 1 to 2 mm of
    # its target on real capture), then cleaned at the contacts (feet held still).
    truth = walk[100:160]
    obs = noisy(truth, seed=3)
    mirrored = grammar.api._mirror_joints(obs)
    np.testing.assert_array_equal(grammar.api._mirror_joints(mirrored), obs)
    plain = grammar.fit_joints3d(obs, 30.0)
    other = grammar.fit_joints3d(mirrored, 30.0)
    reports = []
    high = grammar.fit_joints3d(obs, 30.0, quality="high", progress=reports.append)
    target = 0.5 * (plain.joints + grammar.api._mirror_joints(other.joints))
    # Measured: 3.2 mm from the average, which is 5.7 mm from each fit: not just one of the two.
    assert error(high.joints, target) < 0.006, error(high.joints, target)
    assert error(high.joints, target) < 0.75 * error(plain.joints, target)
    # Progress runs through both passes, each its half of the bar, and never goes back.
    assert {r["pass"] for r in reports} == {0, 1} and all(r["passes"] == 2 for r in reports)
    fractions = [grammar.api.progress_fraction(r) for r in reports]
    assert all(b >= a - 1e-12 for a, b in zip(fractions, fractions[1:]))
    assert max(f for f, r in zip(fractions, reports) if r["pass"] == 0) <= 0.5
    assert min(f for f, r in zip(fractions, reports) if r["pass"] == 1) >= 0.5
    assert 0 < high.timings["mirrored_average"] < high.timings["total"]


def test_a_window_that_falls_back_in_the_mirrored_fit_is_reported(walk):
    truth = walk[100:160]
    obs = noisy(truth, seed=4)
    model, pose = grammar.api.load_prior("grammar")
    options = grammar.api.fit_options("standard")
    ground = np.array([0.0, 0.0, 1.0, 0.0])
    r = grammar._native.fit_joints3d(model, pose, obs, ground, options, lambda report: True)
    other = grammar._native.fit_joints3d(model, pose, grammar.api._mirror_joints(obs), ground, options,
                                         lambda report: True)
    assert all(r["window_kept"]) and all(other["window_kept"])
    other = dict(other, window_kept=[False] + list(other["window_kept"][1:]),
                 window_reason=["ran away (a test)"] + list(other["window_reason"][1:]))
    averaged = grammar.api._mirrored_average(r, other, pose, ground, options)
    assert averaged["window_kept"][0] is False and all(averaged["window_kept"][1:])
    assert averaged["window_reason"][0] == "mirrored image: ran away (a test)"
    assert averaged["fallbacks"] == 1


def test_the_plane_frame_puts_a_tilted_ground_at_zero_and_moves_clips_rigidly(walk):
    points = np.random.default_rng(0).normal(size=(5, 3))
    for n in (np.array([0.1, -0.2, 0.97]), np.array([0.0, 0.0, 1.0]), np.array([1e-8, 0.0, -1.0]),
              np.array([0.3, 0.1, -0.9])):
        unit = n / np.linalg.norm(n)
        A = grammar._native.plane_frame(np.array([*unit, 0.3 / np.linalg.norm(n)]))
        R, t = A[:3, :3], A[:3, 3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
        # Eigen's FromTwoVectors, near opposite vectors: 1e-8 off for the normal 1e-8 from straight down.
        np.testing.assert_allclose(R @ unit, [0.0, 0.0, 1.0], atol=1e-7)
        np.testing.assert_allclose((points @ R.T + t)[:, 2], (points @ n + 0.3) / np.linalg.norm(n), atol=1e-12)
    flat = grammar.fit_joints3d(noisy(walk[100:130]), 30.0, prior="none")
    c = grammar.MotionClip(30.0, flat.offsets, flat.trans, np.concatenate(
        [flat.root_orient[:, None], flat.pose_body.reshape(-1, 21, 3)], axis=1))
    moved = grammar.api._moved(c, R, np.array([0.3, 0.1, -0.2]))
    np.testing.assert_allclose(moved.joints, np.asarray(c.joints) @ R.T + [0.3, 0.1, -0.2], atol=1e-12)


def test_cli_fit_writes_the_result_fields(walk, tmp_path, capsys):
    src = tmp_path / "in.npz"
    np.savez(src, joints=noisy(walk[:60]), fps=30.0)
    out = tmp_path / "out.npz"
    assert cli.main(["fit", "--joints3d", str(src), "--prior", "none", "--out", str(out), "--quiet"]) == 0
    with np.load(out) as f:
        for key in ("trans", "root_orient", "pose_body", "joints", "contacts", "interaction", "ground",
                    "bone_lengths", "fps", "joint_names"):
            assert key in f, key
        assert f["joints"].shape == (60, 22, 3) and f["pose_body"].shape == (60, 63)


def test_cli_fit_bad_input_exits_with_a_message(tmp_path, capsys):
    src = tmp_path / "bad.npz"
    np.savez(src, points=np.zeros((4, 22, 3)))
    assert cli.main(["fit", "--joints3d", str(src), "--out", str(tmp_path / "o.npz")]) == 1
    assert "joints" in capsys.readouterr().err
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    assert cli.main(["fit", "--joints3d", str(tmp_path / "junk.npz"), "--out", str(tmp_path / "o.npz")]) == 1
    assert cli.main(["fit", "--joints3d", str(src), "--ground", "0,0,1", "--out", str(tmp_path / "o.npz")]) == 1
