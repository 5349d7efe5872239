"""The motion model from Python: bindings (shapes, refusals), the weight file, `grammar train`
(a short real run, then a resume), `grammar sample`, and the world tracking of rollouts, on the
shipped CMU walk (examples/cmu_01_01_walk.bvh)."""
# Tolerances: the networks run in float: 1e-5 for rotation matrices' orthonormality (float ulps,
# 1.2e-7, after a few products), 1e-4 m for joints tracked through a rollout (float rounding of
# metre-sized values over a few steps), 1e-6 m for heights copied through float. Physical bounds
# on the shipped walk: penetration under 0.5 cm, bone drift under 0.01 cm (joints are FK of fixed
# bones: only rounding), foot skating 0 to 20 cm/s (a walk's toes slide a little while planted).
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

import grammar
from grammar import _native, cli, dataset, model_report, rollout, train
from grammar.eval import evaluate
from grammar.mocap import convert_bvh

SMALL = dict(train.SIZES["small"], interaction=True)


@pytest.fixture(scope="module")
def walk(repo_root):
    return convert_bvh(str(repo_root / "examples" / "cmu_01_01_walk.bvh"))


@pytest.fixture(scope="module")
def walk_set(walk):
    s = _native.TransitionSet()
    s.add_clip(walk.clip, walk.contacts.astype(np.float64))
    return s


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory, walk):
    """A two-clip data set file: the walk's first 60 frames (2 s) for training, the rest for validation."""
    c = walk.clip
    n = len(c)
    cut = 60
    clips = [dataset.ClipInfo("walk-a", "train", "cmu_motionbuilder", cut, 0, 0.0, 0.056, 120.0, c.offsets),
             dataset.ClipInfo("walk-b", "val", "cmu_motionbuilder", n - cut, cut, 0.0, 0.056, 120.0, c.offsets)]
    path = str(tmp_path_factory.mktemp("data") / "motion_v1.grmd")
    dataset.write(path, 30.0, clips, trans=c.trans, rotations=c.rotations, joints=c.joints,
                  contacts=walk.contacts.astype(np.uint8))
    return path


def test_model_outputs_have_the_documented_shapes(walk_set):
    m = _native.MotionModel.create(SMALL, walk_set, 3)
    t = walk_set.gather([0, 10, 20])
    mean, log_var = m.prior_motion(t["x_prev"])
    assert mean.shape == log_var.shape == (3, 32)
    assert m.encode_interaction(t["g_prev"], t["g_next"])[0].shape == (3, 8)
    out = m.decode(np.zeros((3, m.latent_size), np.float32), t["x_prev"], t["g_prev"])
    assert out["x"].shape == (3, 339) and out["g"].shape == (3, 44) and out["contact_logits"].shape == (3, 9)
    # Rotations stay rotations: the decoder's residuals left-multiply the previous ones.
    R = out["x"][:, 6:15].reshape(3, 3, 3)
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-5)


def test_model_refuses_bad_inputs_with_clear_messages(walk_set):
    m = _native.MotionModel.create(SMALL, walk_set, 3)
    with pytest.raises(ValueError, match=r"x_prev: expected B x 339, got 2 x 338"):
        m.prior_motion(np.zeros((2, 338)))
    bad = walk_set.gather([0])["x_prev"].copy()
    bad[0, 5] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        m.prior_motion(bad)
    with pytest.raises(ValueError, match="needs g_prev"):
        m.decode(np.zeros((1, m.latent_size), np.float32), walk_set.gather([0])["x_prev"])
    with pytest.raises(ValueError, match="unknown model option 'width'"):
        _native.MotionModel.create(dict(width=3), walk_set, 1)


def test_weight_file_round_trip_and_corruption(tmp_path, walk_set):
    m = _native.MotionModel.create(dict(SMALL, interaction=False), walk_set, 5)
    path = str(tmp_path / "humor.grmw")
    m.save(path, [("note", "hello")])
    loaded = _native.MotionModel.load(path)
    assert loaded.config == m.config and not loaded.config["interaction"]
    x = walk_set.gather([4])["x_prev"]
    assert np.array_equal(loaded.prior_motion(x)[0], m.prior_motion(x)[0])
    assert _native.read_weight_file(path)["metadata"]["note"] == "hello"
    data = bytearray(open(path, "rb").read())
    data[len(data) // 2] ^= 0x40
    open(path, "wb").write(bytes(data))
    with pytest.raises(grammar.FileFormatError, match="humor.grmw"):
        _native.MotionModel.load(path)


def test_rollout_world_tracking_reproduces_the_true_motion(walk, walk_set):
    # Chaining the true next states through their canonical frames gives back the clip's joints,
    # seen from the canonical frame of the first state.
    start, steps = 30, 40
    truth_next = np.stack([walk_set.gather([start + k])["x_next"][0] for k in range(steps)])[None]
    joints = evaluate._chain_truth(truth_next)[0]
    clip_joints = walk.clip.joints[start + 1:start + 1 + steps]
    x0 = np.asarray(_native.motion_states(walk.clip))[start]
    # The canonical frame of frame `start`: yaw of its root, origin under its pelvis.
    R0 = x0[6:15].reshape(3, 3)
    world_R0 = _native.exp_so3(walk.clip.rotations[start, 0])
    yaw = world_R0 @ R0.T
    origin = np.array([*walk.clip.trans[start, :2], 0.0])
    expected = (clip_joints - origin) @ yaw  # yaw^T (p - origin), row vectors
    assert np.abs(joints - expected).max() < 1e-4


@pytest.mark.parametrize("interaction", [True, False])
def test_rollout_shapes_and_the_baselines_interaction_state(walk_set, interaction):
    m = _native.MotionModel.create(dict(SMALL, interaction=interaction), walk_set, 2)
    t = walk_set.gather([5, 50])
    r = rollout.rollout(m, t["x_prev"], t["g_prev"] if interaction else None, steps=4, seed=1)
    assert r.joints.shape == (2, 5, 22, 3) and r.interaction.shape == (2, 5, 44)
    assert np.isnan(r.contacts[:, 0]).all() and ((r.contacts[:, 1:] >= 0) & (r.contacts[:, 1:] <= 1)).all()
    if not interaction:  # the baseline's g is each joint's height and vertical speed
        heights = r.states[:, :, 207:273].reshape(2, 5, 22, 3)[..., 2]
        assert np.allclose(r.interaction.reshape(2, 5, 22, 2)[..., 0], heights, atol=1e-6)


def test_plausibility_of_real_motion(walk, walk_set):
    starts = np.array(walk_set.window_starts(30))[::20]
    seq = [walk_set.gather(list(starts + k)) for k in range(30)]
    truth = evaluate._chain_truth(np.stack([q["x_next"] for q in seq], axis=1))
    m = evaluate.plausibility(truth, seq[0]["offsets"])
    assert m["penetration_cm"] < 0.5          # the floor is under the toes
    assert m["bone_drift_cm"] < 0.01          # the joints are FK of fixed bones
    assert 0.0 < m["foot_skating_cm_s"] < 20  # toes near the floor barely slide in a walk


def test_train_cli_short_run_resume_and_sample(tmp_path, tiny_data, repo_root):
    out = str(tmp_path / "m.grmw")
    args = ["train", "--data", tiny_data, "--out", out, "--size", "small", "--augment", "none", "--epochs", "2",
            "--windows-per-epoch", "40", "--seed", "3"]
    assert cli.main(args) == 0
    for suffix in (".grmw", ".ckpt", ".csv", ".png"):
        assert (tmp_path / f"m{suffix}").stat().st_size > 0
    rows = list(csv.DictReader(open(tmp_path / "m.csv")))
    assert [int(r["epoch"]) for r in rows] == [1, 2]
    assert all(np.isfinite(float(r["val_rollout_total"])) for r in rows)
    meta = _native.read_weight_file(out)["metadata"]
    summary = json.loads(meta["summary"])
    assert summary["seed"] == 3 and summary["variant"] == "grammar" and "train" in summary["command"]
    assert summary["epochs"] == 2 and summary["train_transitions"] == 59

    # Resume: one more epoch on top of the checkpoint, the log keeps the first two.
    assert cli.main(args[:-4] + ["--epochs", "3", "--resume", "--windows-per-epoch", "40", "--seed", "3"]) == 0
    rows = list(csv.DictReader(open(tmp_path / "m.csv")))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]

    # Sampling from the trained weights, from a converted clip's first frames.
    start = str(tmp_path / "walk.npz")
    assert cli.main(["data", "convert", str(repo_root / "examples" / "cmu_01_01_walk.bvh"), "--out", start]) == 0
    npz = str(tmp_path / "sample.npz")
    assert cli.main(["sample", out, "--out", npz, "--seconds", "1", "--start", start, "--seed", "2"]) == 0
    with np.load(npz) as f:
        assert f["joints"].shape == (31, 22, 3) and np.isfinite(f["joints"]).all()
        assert f["pose_body"].shape == (31, 63) and float(f["fps"]) == 30.0
    assert cli.main(["sample", out, "--out", npz, "--seconds", "0", "--start", start]) == 1

    # The evaluation and the model card run on the trained weights.
    val = train.load_split(dataset.read(tiny_data), "val")
    result = evaluate.evaluate(out, val)
    assert 0.0 <= result["rollout"]["posterior"]["contact_accuracy_feet"] <= 1.0
    assert result["rollout"]["truth"]["bone_drift_cm"] < 0.01
    card = model_report.model_card(out, result)
    assert "non-commercial" in card and "--seed 3" in card and "joint_error_cm" in card


def test_train_cli_reports_a_missing_data_set(tmp_path, capsys):
    assert cli.main(["train", "--data", str(tmp_path / "none.grmd"), "--out", str(tmp_path / "m.grmw")]) == 1
    assert "grammar data build" in capsys.readouterr().err


def test_matmul_seconds_times_eigen_products_and_refuses_bad_sizes():
    # bench/fit_speed.py's machine limits: a product of 512 columns takes longer than one of 1.
    one = _native.matmul_seconds(64, 64, 1, 5)
    many = _native.matmul_seconds(64, 64, 512, 5)
    assert 0 < one < many < 1
    with pytest.raises(ValueError, match="at least 1"):
        _native.matmul_seconds(0, 4, 4)
