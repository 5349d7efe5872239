"""The lifter's training data and trainer (grammar.lifter) on the shipped CMU walk: sequences seen
by the evaluation's cameras as detectors see them, reproducible from their seeds, and a run that
learns and resumes to the same numbers."""
# Tolerances: targets' up vectors are unit to float32 rounding (1e-6); a resumed run repeats the
# uninterrupted one to float32 rounding of the same operations in the same order (exact here).
from __future__ import annotations

import csv
import pathlib

import numpy as np
import pytest

import grammar
from grammar import _native, dataset, lifter as grammar_lifter, lifter_train as lifter
from grammar.eval import video
from grammar.io.keypoints import mapping
from grammar.mocap import convert_bvh

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
# The shipped lifter on the CMU walk through four cameras (measured means: 144 mm, 3.6 degrees,
# 7.4%; per view 130 to 169 mm, 2.6 to 4.0 degrees, 3 to 11%). The joints are far from the
# validation split's 63 mm: the walk's MotionBuilder rig has a pelvis-to-neck 36% shorter than the
# template skeleton's, which the root-relative error counts in full. An untrained network (He initialisation)
# on the same views: 522 to 554 mm, 51 to 66 degrees, 69 to 81%.
LIFTED_JOINTS_M, LIFTED_UP_DEG, LIFTED_DEPTH = 0.2, 5.0, 0.15


@pytest.fixture(scope="module")
def walk(repo_root):
    return convert_bvh(str(repo_root / "examples" / "cmu_01_01_walk.bvh"))


@pytest.fixture(scope="module")
def walk_data(tmp_path_factory, walk):
    """The walk (150 frames) for training, and again for validation: these tests check the
    mechanics, not how the lifter generalises."""
    c = walk.clip
    clips = [dataset.ClipInfo(f"walk-{s}", s, "cmu_motionbuilder", len(c), 0, 0.0, 0.056, 120.0, c.offsets)
             for s in ("train", "val")]
    path = str(tmp_path_factory.mktemp("data") / "motion_v1.grmd")
    dataset.write(path, 30.0, clips, trans=c.trans, rotations=c.rotations, joints=c.joints,
                  contacts=walk.contacts.astype(np.uint8))
    return path


def test_epoch_data_is_reproducible_and_every_epoch_new(walk_data):
    data = dataset.read(walk_data)
    x, y = lifter.epoch_data(data, "train", 1, 0)
    assert x.shape[1:] == (lifter.WINDOW, _native.LIFTER_INPUT_SIZE) and y.shape[1:] == (lifter.WINDOW, 76)
    assert np.isfinite(x).all() and np.isfinite(y).all()
    again = lifter.epoch_data(data, "train", 1, 0)
    assert np.array_equal(x, again[0]) and np.array_equal(y, again[1])
    other = lifter.epoch_data(data, "train", 1, 1)[1]
    assert not np.array_equal(y[0, :, :63], other[0, :, :63])  # another body, camera and detector
    assert np.allclose(np.linalg.norm(y[..., 64:67], axis=-1), 1.0, atol=1e-6)
    assert set(np.unique(y[..., 67:])) <= {0.0, 1.0}
    # The camera looks at the person from the evaluation's distances, 2 to 8 m (a little more at the
    # clip's far end).
    assert np.all((np.exp(y[..., 63]) > 1.0) & (np.exp(y[..., 63]) < 12.0))


def test_keypoints_follow_the_format_and_its_joint_placement(walk):
    joints = np.asarray(walk.clip.joints)[:90]
    rng = np.random.default_rng(3)
    moved = lifter.detector_joints(rng, joints)
    J = lifter.J
    width = np.linalg.norm(joints[:, J["left_hip"]] - joints[:, J["right_hip"]], axis=-1)
    moved_width = np.linalg.norm(moved[:, J["left_hip"]] - moved[:, J["right_hip"]], axis=-1)
    assert np.all(moved_width >= width - 1e-9) and np.all(moved[:, J["left_hip"], 2] >= joints[:, J["left_hip"], 2])
    assert np.allclose(moved[:, J["pelvis"]], 0.5 * (moved[:, J["left_hip"]] + moved[:, J["right_hip"]]))
    camera = video.random_camera(rng, joints)
    points, confidence = lifter.keypoints(rng, joints, camera, "coco17")
    absent = [k for k, (src, _) in enumerate(mapping("coco17")) if not src]
    assert absent and np.all(confidence[:, absent] == 0) and np.isnan(points[:, absent]).all()
    seen = confidence > 0
    assert seen.mean() > 0.5 and np.isfinite(points[seen]).all()


def test_a_seated_body_keeps_its_bones_and_sits_on_its_feet(walk):
    joints = np.asarray(walk.clip.joints).reshape(-1, 22, 3)
    contacts = walk.contacts.astype(float)
    J, up = lifter.J, np.array([0.0, 0.0, 1.0])
    bone = lambda x, k: np.linalg.norm(x[:, k] - x[:, _native.PARENTS[k]], axis=-1)  # noqa: E731
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)  # noqa: E731
    legs = [J[f"{s}_{n}"] for s in ("left", "right") for n in ("knee", "ankle", "foot")]
    for seed in range(5):
        sat, feet = lifter.seated(np.random.default_rng(seed), joints, contacts)
        for k in range(1, 22):  # every bone its length in every frame (the legs' the clip's median)
            want = np.median(bone(joints, k)) if k in legs else bone(joints, k)
            assert np.allclose(bone(sat, k), want, atol=1e-9), _native.JOINT_NAMES[k]
        for hip, knee, ankle in ((1, 4, 7), (2, 5, 8)):
            thigh, shin = unit(sat[:, knee] - sat[:, hip]), unit(sat[:, ankle] - sat[:, knee])
            # near the horizontal and the vertical (SEATED's ranges, and the hips' sway: 3 degrees)
            assert np.all(np.abs(np.degrees(np.arcsin(thigh @ up))) <= 23.0)
            assert np.all(np.degrees(np.arccos(-shin @ up)) <= 28.0)
        assert np.ptp(sat[:, J["pelvis"]], axis=0).max() < 1e-9  # held in its place: walking, it sits
        # the shin's length and the ankle's over the floor: a chair's height, well under standing
        assert 0.3 < sat[0, J["pelvis"], 2] < np.median(joints[:, J["pelvis"], 2]) - 0.2
        still = sat[:, [J["left_ankle"], J["right_ankle"], J["left_foot"], J["right_foot"]]]
        assert np.ptp(still, axis=0).max() < 1e-9  # the feet do not slide
        assert np.allclose(still[0, :2, 2].mean(), np.percentile(joints[:, [J["left_ankle"], J["right_ankle"]], 2], 5))
        assert still[0, 2:, 2].min() > -0.02  # the toes on the floor, not in it
        assert np.array_equal(feet.sum(axis=0) > 0, np.isin(lifter.CONTACT_JOINTS, [7, 8, 10, 11]))


def test_a_seated_body_is_told_from_a_standing_one(walk):
    joints = np.asarray(walk.clip.joints).reshape(-1, 22, 3)
    # the walk's jumps crouch, under the share that warns
    assert 0.2 < grammar_lifter.seated_share(joints) < grammar_lifter.SEATED_WARN_SHARE
    for seed in range(5):
        sat, _ = lifter.seated(np.random.default_rng(seed), joints, walk.contacts.astype(float))
        assert grammar_lifter.seated_share(sat - sat[:, :1]) == 1.0  # any frame: it turns with the body
    standing = joints[:30] - joints[:30, :1]  # the walk's first second stands
    assert grammar_lifter.seated_share(standing) == 0.0
    half = np.concatenate([standing, lifter.seated(np.random.default_rng(0), joints, walk.contacts.astype(float))[0][:30]])
    assert grammar_lifter.seated_share(half) == 0.5
    assert grammar_lifter.seated_share(np.zeros((0, 22, 3))) == 0.0


def test_seated_bodies_and_near_cameras_are_drawn_at_their_shares_and_recorded(walk_data, tmp_path):
    data = dataset.read(walk_data)
    standing = lifter.epoch_data(data, "train", 1, 0)[1]
    sat = lifter.epoch_data(data, "train", 1, 0, seated_share=1.0)[1]
    feet = [lifter.CONTACT_JOINTS.index(k) for k in (7, 8, 10, 11)]
    assert np.all(sat[..., 67:][..., feet] == 1) and not np.delete(sat[..., 67:], feet, axis=-1).any()
    assert not np.all(standing[..., 67:][..., feet] == 1)  # the walk lifts its feet
    # near cameras: the pelvis within their 0.7 to 2.2 m (a little more at the sequence's ends),
    # where the benchmark's stand 2 to 8 m away
    near = np.exp(lifter.epoch_data(data, "train", 1, 0, seated_share=1.0, near_share=1.0)[1][..., 63])
    assert np.median(near) < 2.2 < np.median(np.exp(sat[..., 63]))
    walk = np.asarray(data.clip_arrays(0)["joints"]).reshape(-1, 22, 3)[:90]
    camera = lifter.training_camera(np.random.default_rng(0), walk, 1.0)
    assert camera["size"] == lifter.NEAR_CAMERAS["size"] and camera["K"][0, 2] == 540.0  # in portrait
    out = str(tmp_path / "s.grmw")
    lifter.train_lifter(walk_data, out, epochs=1, channels=16, blocks=1, seated_share=0.5, near_share=0.25, quiet=True)
    meta = _native.read_weight_file(out)["metadata"]
    assert (meta["seated_share"], meta["near_share"]) == ("0.5", "0.25")
    assert "seated 0.5 of the clips" in meta["recipe"] and "near cameras 0.25 of the time" in meta["recipe"]
    with pytest.raises(ValueError, match="seated_share 0.5, this one has 0.0"):
        lifter.train_lifter(walk_data, out, epochs=1, channels=16, blocks=1, near_share=0.25, quiet=True)
    with pytest.raises(ValueError, match="near_share must be within 0 and 1, got -0.1"):
        lifter.train_lifter(walk_data, out, epochs=1, near_share=-0.1, quiet=True)


def test_training_learns_and_a_resumed_run_repeats_it(walk_data, tmp_path):
    straight, split = str(tmp_path / "a.grmw"), str(tmp_path / "b.grmw")
    common = dict(channels=16, blocks=1, quiet=True)
    a = lifter.train_lifter(walk_data, straight, epochs=3, **common)
    assert lifter.train_lifter(walk_data, split, epochs=3, **common, max_epochs=2)["trained"] == [1, 2]
    b = lifter.train_lifter(walk_data, split, epochs=3, **common)
    assert b["trained"] == [3]  # the first two came from the checkpoint
    assert [r["val_total"] for r in a["log"]] == [float(r["val_total"]) for r in b["log"]]
    assert a["log"][-1]["val_total"] < a["log"][0]["val_total"]
    with open(str(tmp_path / "b.csv")) as f:
        assert [int(r["epoch"]) for r in csv.DictReader(f)] == [1, 2, 3]
    with pytest.raises(ValueError, match="with epochs 3, this one has 4"):
        lifter.train_lifter(walk_data, split, epochs=4, **common)
    loaded = _native.Lifter.load(straight)
    assert loaded.architecture == "lifter 16 channels, 1 blocks"
    with pytest.raises(ValueError, match="not a GraMMaR weight file|lifter"):
        _native.Lifter.load(str(tmp_path / "a.csv"))


def test_a_second_stage_starts_from_the_first_and_records_its_recipe(walk_data, tmp_path):
    first, second = str(tmp_path / "a.grmw"), str(tmp_path / "b.grmw")
    lifter.train_lifter(walk_data, first, epochs=2, channels=16, blocks=1, quiet=True)
    start = _native.Lifter.load(first)
    b = lifter.train_lifter(walk_data, second, epochs=1, init_from=first, learning_rate=1e-4,
                            loss_weights={"up": 1000.0}, quiet=True)
    meta = _native.read_weight_file(second)["metadata"]
    assert meta["init_from"].startswith("a.grmw sha256:") and meta["learning_rate"] == "0.0001"
    assert meta["loss_weights"] == "{'up': 1000.0}"
    # one choice reads one way: sorted, as floats, the defaults (100) left out
    assert lifter._loss_weights_text({"up": 1000, "depth": 100, "contacts": 5}) == "{'contacts': 5.0, 'up': 1000.0}"
    assert _native.Lifter.load(second).architecture == start.architecture  # the first stage's, not the defaults
    assert b["log"][0]["val_up"] > 0
    card = open(str(tmp_path / "b.md")).read()
    assert "started from the weights of `a.grmw` (sha256:" in card and "{'up': 1000.0}, any other 100" in card
    old = str(tmp_path / "old.grmw")  # a checkpoint from before these options: it was of the defaults
    trainer = _native.LifterTrainer(_native.Lifter.load(first))
    trainer.save_checkpoint(str(tmp_path / "old.ckpt"), dict(seed="1", epochs="1", epoch="1", best="1.0", elapsed="1.0"))
    with pytest.raises(ValueError, match="learning_rate 0.001, this one has 0.0003"):
        lifter.train_lifter(walk_data, old, epochs=1, channels=16, blocks=1, learning_rate=3e-4, quiet=True)
    with pytest.raises(ValueError, match="loss_weights"):  # a resumed run keeps its loss
        lifter.train_lifter(walk_data, second, epochs=1, init_from=first, learning_rate=1e-4,
                            loss_weights={"up": 10.0}, quiet=True)
    with pytest.raises(ValueError, match="lifter loss weight: unknown key 'arms'"):
        lifter.train_lifter(walk_data, str(tmp_path / "c.grmw"), epochs=1, channels=16, blocks=1,
                            loss_weights={"arms": 1.0}, quiet=True)


def test_a_bad_lifted_track_is_refused_with_a_clear_error(walk):
    clip = walk.clip
    T = len(clip)
    good = dict(joints=np.zeros((T, 22, 3)), depth=np.full(T, 3.0), up=np.tile([0.0, -1.0, 0.0], (T, 1)),
                contacts=np.zeros((T, 9)))
    assert np.isfinite(_native.estimate_ground_2d(clip, lifted=good)).all()
    for change, message in ((dict(up=None), "missing 'up'"), (dict(depth="deep"), "cannot be read as an array"),
                            (dict(contacts=np.zeros((T, 8))), "T x 9"), (dict(joints=np.zeros((T - 1, 22, 3))), "T x 22 x 3"),
                            (dict(depth=np.zeros(T)), "depth must hold positive numbers")):
        bad = {k: v for k, v in dict(good, **change).items() if v is not None}
        with pytest.raises(ValueError, match=message):
            _native.estimate_ground_2d(clip, lifted=bad)


@pytest.fixture(scope="module")
def shipped_lifter():
    path = REPO_ROOT / "models" / "lifter.grmw"
    assert path.exists(), f"{path}: the shipped lifter is missing (scripts/train_lifter.sh)"
    return str(path)


def test_the_shipped_lifter_lifts_a_walk_seen_by_a_camera_it_never_saw(walk, shipped_lifter):
    # The CMU walk (a test-split subject) through cameras of the evaluation's ranges, from seeds that
    # neither the training (SeedSequences) nor `grammar eval video` (seeds 0 to 335) draws.
    joints = np.asarray(walk.clip.joints)
    errors, ups, depths = [], [], []
    for seed in range(5000, 5004):
        rng = np.random.default_rng(seed)
        camera = video.random_camera(rng, joints)
        points, confidence, weights, _ = video.detector_track(rng, joints, camera)
        out = grammar_lifter.lift(points, confidence, camera["K"], shipped_lifter, weights)
        seen = joints @ camera["R"].T + camera["t"]
        errors.append(np.linalg.norm(out["joints"] - (seen - seen[:, :1]), axis=2).mean())
        true_up = camera["R"] @ [0.0, 0.0, 1.0]
        ups.append(np.degrees(np.arccos(np.clip(out["up"] @ true_up, -1.0, 1.0))).mean())
        depths.append(np.median(np.abs(out["depth"] / seen[:, 0, 2] - 1.0)))
    assert np.mean(errors) < LIFTED_JOINTS_M and np.mean(ups) < LIFTED_UP_DEG and np.mean(depths) < LIFTED_DEPTH


def test_a_camera_on_a_slant_is_lifted_as_one_turned_back(walk, tmp_path):
    # The walk seen by one camera, then by the same camera turned 40 and 60 degrees about its
    # optical axis: beyond the trained roll both are turned back to it before lifting, so their
    # lifted joints and up directions are the same ones turned by the 20 degrees between them.
    net = _native.Lifter(16, 1)
    net.init(5)
    path = str(tmp_path / "small.grmw")
    net.save(path)
    joints = np.asarray(walk.clip.joints)[:60]
    rng = np.random.default_rng(11)
    camera = video.random_camera(rng, joints)
    points, confidence, weights, _ = video.detector_track(rng, joints, camera)
    K = camera["K"]
    out = {}
    for degrees in (40.0, 60.0):
        turned = grammar_lifter._turn(points, K, np.radians(degrees))
        out[degrees] = grammar_lifter.lift(turned, confidence, K, path, weights)
    assert out[60.0]["roll"] - out[40.0]["roll"] == pytest.approx(20.0, abs=1e-6)
    a = np.radians(20.0)
    Q = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    # float32 network outputs: equal to 1e-5 m (the inputs differ by rounding only)
    np.testing.assert_allclose(out[60.0]["joints"], out[40.0]["joints"] @ Q.T, atol=1e-5)
    np.testing.assert_allclose(out[60.0]["up"], out[40.0]["up"] @ Q.T, atol=1e-5)
    np.testing.assert_allclose(out[60.0]["depth"], out[40.0]["depth"], rtol=1e-5)
    # Within the trained roll the keypoints are lifted as they are.
    plain = grammar_lifter.lift(points, confidence, K, path, weights)
    assert abs(np.degrees(grammar_lifter.body_roll(points, confidence, K))) < grammar_lifter.TRAINED_ROLL_DEG
    assert plain["roll"] == 0.0


def test_a_camera_turned_about_its_centre_lifts_the_same_world(walk):
    # The same walk through a camera and through that camera pitched by 8 degrees about its centre:
    # the centred lift turns both toward the body first, so both give the same world up (measured
    # 0.01 to 0.26 degrees apart; lifted as they are, 0.25 to 1.8), joints and depths.
    joints = np.asarray(walk.clip.joints)
    paths = grammar.shipped_lifters()
    unit = lambda v: v / np.linalg.norm(v)  # noqa: E731
    for seed, degrees in ((5000, 8.0), (5001, -8.0), (5002, 8.0)):
        camera = video.random_camera(np.random.default_rng(seed), joints)
        a = np.radians(degrees)
        pitch = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
        lifts = []
        for R, t in ((camera["R"], camera["t"]), (pitch @ camera["R"], pitch @ camera["t"])):
            uv, depth = video.project(joints, camera["K"], R, t)
            out = grammar_lifter.lift(uv, np.ones(uv.shape[:2]), camera["K"], paths, centred=True)
            lifts.append((R.T @ unit(out["up"].mean(axis=0)), out["joints"] @ R, out["depth"] / depth[:, 0]))
        (up_a, joints_a, depth_a), (up_b, joints_b, depth_b) = lifts
        assert np.degrees(np.arccos(np.clip(up_a @ up_b, -1, 1))) < 0.5
        # measured at most 0.7 mm and 0.4% (the depths' log ratio)
        assert np.abs(joints_a - joints_b).mean() < 0.01  # m, in the world's axes
        assert np.abs(np.log(depth_a / depth_b)).mean() < 0.02  # each depth against its camera's truth


def test_the_mirrored_picture_is_the_picture_of_the_mirrored_world():
    K = np.array([[1000.0, 30.0, 640.0], [0.0, 900.0, 360.0], [0.0, 0.0, 1.0]])  # skewed, off-centre
    X = np.random.default_rng(2).uniform([-1, -1, 2], [1, 1, 6], (50, 3))
    project = lambda P: (P @ K.T)[:, :2] / (P @ K.T)[:, 2:]  # noqa: E731
    np.testing.assert_allclose(grammar_lifter._mirror_points(project(X), K), project(X * [-1.0, 1.0, 1.0]),
                               atol=1e-9)


def test_the_mirrored_average_lifts_a_mirrored_track_as_the_mirror_of_its_lift(walk, shipped_lifter):
    joints = np.asarray(walk.clip.joints)[:60]
    rng = np.random.default_rng(5)
    camera = video.random_camera(rng, joints)
    points, confidence, weights, _ = video.detector_track(rng, joints, camera)
    K = camera["K"]
    M = grammar_lifter.MIRROR
    flipped = grammar_lifter._mirror_points(points, K)[:, M]
    a = grammar_lifter.lift(points, confidence, K, shipped_lifter, weights, mirrored=True)
    b = grammar_lifter.lift(flipped, confidence[:, M], K, shipped_lifter, weights[M], mirrored=True)
    back = grammar_lifter._mirror(b)
    # Equal to the bit here (mirroring the pixels twice is exact in doubles); 2e-5 leaves room for a
    # pixel that rounds otherwise, whose float32 network output moves by about 1e-6.
    for key in ("joints", "up", "depth", "contacts"):
        np.testing.assert_allclose(back[key], a[key], atol=2e-5, err_msg=key)
    plain = grammar_lifter.lift(points, confidence, K, shipped_lifter, weights, mirrored=False)
    assert np.abs(plain["joints"] - a["joints"]).max() > 1e-3  # the lifter alone is not symmetric
    # The mirrored track's lift, brought back, is the same body (measured: 0.036 m and 1.9 degrees
    # off the plain lift; without the left-right swap, or not brought back, 0.16 m and 12 degrees).
    c = np.where(weights[None, :] > 0, confidence, 0.0)
    alone = grammar_lifter._mirror(grammar_lifter._lift_once(_native.lifter_input(flipped, c[:, M], K), shipped_lifter))
    assert np.linalg.norm(alone["joints"] - plain["joints"], axis=-1).mean() < 0.08
    up = (alone["up"] * plain["up"]).sum(-1)
    assert np.degrees(np.arccos(np.clip(up, -1, 1))).mean() < 5.0
    two = grammar_lifter.lift(points, confidence, K, [shipped_lifter, shipped_lifter], weights, mirrored=False)
    # One lifter twice is itself: the mean of equal joints is exact (the depth's exp-log moves 1e-15).
    np.testing.assert_allclose(two["joints"], plain["joints"], atol=1e-6)


def test_the_camera_roll_is_read_off_the_body_axis_nearest_the_vertical():
    # A body seated side-on in the picture: the spine upright, the legs 40 degrees off it (shins
    # and thighs folded forward). Its camera is not rolled; turned 30 degrees, it is, by 30.
    K = np.array([[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]])
    J = lifter.J
    frame = np.full((22, 2), np.nan)
    frame[[J["left_hip"], J["right_hip"]]] = [[630.0, 400.0], [650.0, 400.0]]
    frame[[J["left_shoulder"], J["right_shoulder"]]] = [[625.0, 200.0], [655.0, 200.0]]
    lean = np.radians(40.0)
    frame[[J["left_ankle"], J["right_ankle"]]] = frame[[J["left_hip"], J["right_hip"]]] + 250 * np.array(
        [-np.sin(lean), np.cos(lean)])
    points = np.repeat(frame[None], 12, axis=0)
    confidence = np.where(np.isfinite(points[..., 0]), 1.0, 0.0)
    assert np.degrees(grammar_lifter.body_roll(points, confidence, K)) == pytest.approx(0.0, abs=1e-9)
    turned = grammar_lifter._turn(points, K, np.radians(30.0))
    assert np.degrees(grammar_lifter.body_roll(turned, confidence, K)) == pytest.approx(30.0, abs=1e-6)
    legs_only = confidence.copy()
    legs_only[:, [J["left_shoulder"], J["right_shoulder"]]] = 0.0  # no spine: the legs' lean is all there is
    assert abs(np.degrees(grammar_lifter.body_roll(points, legs_only, K))) == pytest.approx(40.0, abs=1e-6)


def test_a_track_too_sparse_to_score_keeps_the_default_focal_length(shipped_lifter):
    points, confidence = np.full((3, 22, 2), np.nan), np.zeros((3, 22))
    points[:, :5], confidence[:, :5] = 500.0, 1.0  # five joints a frame: no frame can be scored
    choice = grammar_lifter.choose_focal(points, confidence, (1920, 1080), shipped_lifter)
    assert not choice["chosen"] and choice["focal"] == 1920.0 and np.isinf(choice["scores"]).all()
