"""grammar.fit_keypoints2d and `grammar fit --keypoints2d` on the shipped 2D example: a synthetic
OpenPose track of the CMU walk seen by a known camera (examples/cmu_01_01_openpose/camera.json)."""
# Tolerances: 1e-9 for orthonormality and round trips (double rounding); 1e-6 for a fit that must
# scale exactly with the skeleton (the same solve, up to the solver's relative tolerance). Physical
# bounds for the shipped 2D example (1920 x 1080, f = 1400 px): the camera's up axis within 4
# degrees, the body 1.0 to 1.8 m tall, the lower toe 2 +- 1 cm above the fitted floor (the toe
# clearance), reprojections within 15 px in the median (the track's detector-like noise and the
# monocular depth ambiguity).
from __future__ import annotations

import json
import os
import threading

import numpy as np
import pytest

import grammar
from grammar import cli, lifter as grammar_lifter
from grammar.eval import metrics

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")
EXAMPLE = os.path.join(ROOT, "examples", "cmu_01_01_openpose")
INTRINSICS = (1400.0, 1400.0, 960.0, 540.0)
# Without the intrinsics the lifters pick the focal length (1536 px for the true 1400) and the
# ground comes within 1.33 degrees here at draft quality, 1.23 at standard; issue 15 asks for 2.
GROUND_WITHOUT_INTRINSICS_DEG = 2.0
# The truth's torso leans 5.4 degrees forward on average over these 150 frames (CMU 01_01 as
# `grammar data convert examples/cmu_01_01_walk.bvh` gives it; it swings from -14 to +27 degrees);
# issue 15 asks the fit's side view for the same within 3.
TRUE_LEAN_DEG = 5.4


@pytest.fixture(scope="module")
def example():
    kp = grammar.read_keypoints(EXAMPLE, "openpose")
    with open(os.path.join(EXAMPLE, "camera.json")) as f:
        camera = {k: np.asarray(v) for k, v in json.load(f).items() if k != "note"}
    return kp, camera


def first(kp, frames):
    return grammar.Keypoints2D(**{**kp.__dict__, "points": kp.points[:frames], "confidence": kp.confidence[:frames],
                                  "raw": kp.raw[:frames]})


def angle(a, b):
    return np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


@pytest.fixture(scope="module")
def fitted(example):
    """The whole 5 s track, with the shipped lifter: its first ground estimate is 1.2 degrees off."""
    kp, _ = example
    return grammar.fit_keypoints2d(kp, intrinsics=INTRINSICS, prior="grammar", quality="draft")


def test_a_clip_gives_motion_on_the_ground_seen_by_a_camera(fitted, example):
    kp, camera = example
    r = fitted
    assert r.joints.shape == (150, 22, 3) and r.joints_camera.shape == (150, 22, 3)
    np.testing.assert_allclose(r.camera_R @ r.camera_R.T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(r.camera_K, [[1400, 0, 960], [0, 1400, 540], [0, 0, 1]])
    # The ground the camera sees is the one the track was made with (measured: 1.36 degrees).
    assert angle(r.camera_R @ [0, 0, 1], camera["R"] @ [0, 0, 1]) < 4.0
    # The camera is above the ground, at the true height scaled by the default body (1.48 m for a
    # 1.75 m subject: measured 1.46 m against 1.6 m).
    height = -(r.camera_R.T @ r.camera_t)[2]
    assert 1.0 < height < 1.8
    # A foot is on the ground (the truth's lower toe is at 1 to 2 cm throughout) in most frames:
    # measured 90% within -5..+10 cm, every window keeping the prior's motion (without the lifter
    # 6 of 7 windows fall back to the initialiser's, whose feet sink and float: 65%).
    lower_toe = r.joints[:, [10, 11], 2].min(axis=1)
    assert np.median(lower_toe) == pytest.approx(0.02, abs=0.01)
    assert ((lower_toe > -0.05) & (lower_toe < 0.1)).mean() > 0.8
    # The motion lies on the keypoints: measured 14.6 px in the median (the initialiser's 9.6; 6.4
    # and 5.7 without the lifter). The lifted pose and the kept rollouts pull away from the noisy
    # pixels toward the truth: the joints' error after alignment is 62 mm, 102 without the lifter.
    c = r.joints_camera
    uv = c[..., :2] / c[..., 2:] * 1400 + [960, 540]
    seen = (kp.confidence > 0) & (kp.weights > 0)
    assert np.median(np.linalg.norm(uv - kp.points, axis=2)[seen]) < 20.0
    assert r.ground.tolist() == [0.0, 0.0, 1.0, 0.0]


def test_the_windows_say_what_became_of_the_prior(fitted, check_window_records):
    n = grammar._native
    check_window_records(fitted, windows=len(n.window_starts(150, n.FIT_WINDOW, n.FIT_OVERLAP)))


def test_the_camera_survives_save_and_load(fitted, tmp_path):
    path = str(tmp_path / "fit.npz")
    fitted.save(path)
    back = grammar.FitResult.load(path)
    np.testing.assert_allclose(back.camera_R, fitted.camera_R)
    np.testing.assert_allclose(back.camera_t, fitted.camera_t)
    np.testing.assert_allclose(back.joints_camera, fitted.joints_camera, atol=1e-9)
    with np.load(path) as f:
        assert f["joints_camera"].shape == (150, 22, 3) and f["camera_K"].shape == (3, 3)


def test_the_persons_height_scales_the_scene(example):
    kp, _ = example
    short = first(kp, 20)
    mean = grammar.fit_keypoints2d(short, intrinsics=INTRINSICS, prior="none")
    tall = grammar.fit_keypoints2d(short, intrinsics=INTRINSICS, prior="none", height=2.2)
    s = 2.2 / grammar.skeleton_height(grammar.mean_skeleton(grammar.load_prior("none")[1]))
    np.testing.assert_allclose(tall.joints, s * mean.joints, atol=1e-6)
    np.testing.assert_allclose(tall.camera_t, s * mean.camera_t, atol=1e-6)
    np.testing.assert_allclose(tall.joints_camera, s * mean.joints_camera, atol=1e-6)


def test_the_tilt_prior_holds_the_camera_near_the_first_ground(example):
    kp, _ = example
    short = first(kp, 30)  # one window: still feet hold the plane weakly

    def moved(tilt):
        r = grammar.fit_keypoints2d(short, intrinsics=INTRINSICS, prior="grammar", quality="draft",
                                    options={"weights": {"camera_tilt": tilt}, "lifted_weight": 0.0})
        return angle(r.camera_R @ [0, 0, 1], r.initial_ground_camera[:3])

    # Without the lifted pose (which holds the torso in the first camera's frame, and so the tilt
    # as well: 0.28 degrees with it) and free (the default), the rollout fit turns the camera 0.56
    # degrees from the first ground here (1.32 before the lifter's mirrored average); at 1e6 it
    # stays within 0.04.
    assert moved(0.0) > 0.3
    assert moved(1e6) < 0.1


def test_other_frame_rates_come_back_at_their_own(example):
    kp, _ = example
    r = grammar.fit_keypoints2d(first(kp, 24), fps=24.0, intrinsics=INTRINSICS, prior="none")
    assert r.num_frames == 24 and r.fps == 24.0


def test_cancel_stops_the_fit(example):
    kp, _ = example
    stop = threading.Event()
    stop.set()
    r = grammar.fit_keypoints2d(first(kp, 30), intrinsics=INTRINSICS, cancel=stop)
    assert r.cancelled


def test_bad_input_says_what_is_wrong(example):
    kp, _ = example
    with pytest.raises(ValueError, match="width and height|image size|intrinsics"):
        grammar.fit_keypoints2d(kp.points)
    with pytest.raises(ValueError, match="T x 22 x 2"):
        grammar.fit_keypoints2d(np.zeros((10, 17, 2)), image_size=(640, 480))
    with pytest.raises(ValueError, match="no joint with a weight is seen"):
        grammar.fit_keypoints2d(kp.points[:5], confidence=np.zeros((5, 22)), image_size=(1920, 1080))
    with pytest.raises(ValueError, match="height"):
        grammar.fit_keypoints2d(kp, intrinsics=INTRINSICS, height=170.0)
    with pytest.raises(ValueError, match="fx, fy, cx, cy"):
        grammar.fit_keypoints2d(kp, intrinsics=(1, 2, 3))
    with pytest.raises(ValueError, match="lifted_weight"):
        grammar.fit_keypoints2d(first(kp, 5), intrinsics=INTRINSICS, options={"lifted_weight": -1.0})
    one = first(kp, 1)  # one frame: the initialiser's pose, on its ground
    r = grammar.fit_keypoints2d(one, intrinsics=INTRINSICS, prior="grammar", quality="draft")
    assert r.num_frames == 1 and np.isfinite(r.joints).all()


def test_the_command_line_writes_the_camera(tmp_path, capsys):
    out = str(tmp_path / "fit.npz")
    assert cli.main(["fit", "--keypoints2d", EXAMPLE, "--format", "openpose", "--intrinsics", "1400,1400,960,540",
                     "--prior", "none", "--quiet", "--out", out]) == 0
    assert "fit: prior not used (prior 'none')" in capsys.readouterr().err
    with np.load(out) as f:
        assert f["joints_camera"].shape == (150, 22, 3)
        np.testing.assert_allclose(f["camera_R"] @ f["camera_R"].T, np.eye(3), atol=1e-9)
    assert cli.main(["fit", "--keypoints2d", EXAMPLE, "--out", out]) == 1
    assert "--format" in capsys.readouterr().err
    assert cli.main(["fit", "--keypoints2d", EXAMPLE, "--format", "openpose", "--out", out]) == 1
    assert "image size" in capsys.readouterr().err
    assert cli.main(["fit", "--keypoints2d", EXAMPLE, "--format", "openpose", "--intrinsics", "1,2", "--out",
                     out]) == 1


@pytest.fixture(scope="module")
def fitted_without_intrinsics(example):
    kp, _ = example
    return grammar.fit_keypoints2d(kp, image_size=(1920, 1080), prior="grammar", quality="draft")


def test_without_intrinsics_the_lifter_picks_the_lens_and_finds_the_ground(fitted_without_intrinsics, example):
    _, camera = example
    r = fitted_without_intrinsics
    assert [os.path.basename(p) for p in r.lifter.split(grammar_lifter.SEPARATOR)] == list(grammar_lifter.SHIPPED)
    assert r.focal == "lifter"
    assert r.camera_K[0, 0] in [f * 1920 for f in grammar_lifter.FOCAL_FACTORS]
    assert angle(r.camera_R @ [0, 0, 1], camera["R"] @ [0, 0, 1]) < GROUND_WITHOUT_INTRINSICS_DEG
    # The rollout windows keep the prior's motion: the lifter's start is one the prior can follow
    # (measured: 7 of 7 at draft quality and at standard).
    assert r.prior_kept >= len(r.window_kept) - 1 > 0


def test_a_fit_takes_several_lifters_and_refuses_a_missing_one(example, tmp_path, monkeypatch):
    kp, _ = example
    short = first(kp, 20)
    shipped = grammar.shipped_lifters()
    two = grammar.fit_keypoints2d(short, intrinsics=INTRINSICS, prior="none", lifter=[shipped[0], shipped[0]])
    one = grammar.fit_keypoints2d(short, intrinsics=INTRINSICS, prior="none", lifter=shipped[0])
    assert two.lifter == grammar_lifter.SEPARATOR.join([shipped[0]] * 2) and one.lifter == shipped[0]
    # One lifter twice lifts as itself: equal to the bit here; 1e-5 m allows the depth's exp-log
    # rounding (1e-15) to move the initialiser's solve.
    np.testing.assert_allclose(two.joints, one.joints, atol=1e-5)
    alone = tmp_path / "models"
    alone.mkdir()
    for name in ("grammar.grmw", "pose_prior.grmw", grammar_lifter.SHIPPED[0]):  # a partial install
        os.symlink(os.path.abspath(os.path.join(grammar.models_dir(), name)), alone / name)
    monkeypatch.setenv("GRAMMAR_MODELS", str(alone))
    with pytest.warns(RuntimeWarning, match=f"{grammar_lifter.SHIPPED[1]} missing from .* alone"):
        partial = grammar.fit_keypoints2d(short, intrinsics=INTRINSICS, prior="none")
    assert partial.lifter == str(alone / grammar_lifter.SHIPPED[0])
    for bad, message in ((str(tmp_path / "none.grmw"), "no such weight file"), ([], "an empty list"),
                         ([shipped[0], 3], "lifter 3: expected a .grmw path")):
        with pytest.raises(ValueError, match=message):
            grammar.fit_keypoints2d(short, intrinsics=INTRINSICS, prior="none", lifter=bad)


def test_the_command_line_says_which_focal_length_it_chose(tmp_path, capsys):
    out = str(tmp_path / "fit.npz")
    assert cli.main(["fit", "--keypoints2d", EXAMPLE, "--format", "openpose", "--image-size", "1920,1080",
                     "--prior", "none", "--out", out]) == 0
    assert "chosen by the lifter's reprojection; give --intrinsics if you know it" in capsys.readouterr().err
    back = grammar.FitResult.load(out)
    assert back.focal == "lifter" and back.camera_K[0, 0] in [f * 1920 for f in grammar_lifter.FOCAL_FACTORS]


def test_the_lifted_pose_keeps_the_torso_leaning_as_the_truth_does(example):
    kp, _ = example

    def lean(options):
        r = grammar.fit_keypoints2d(kp, image_size=(1920, 1080), prior="grammar", options=options)
        return metrics.torso_lean_deg(r.joints).mean()

    # As the README runs it (standard quality, no intrinsics): measured 5.1 degrees. Without the
    # lifted pose in the rollout the prior and the camera's tilt lean it 12.4.
    assert abs(lean(None) - TRUE_LEAN_DEG) < 3.0
    assert lean({"lifted_weight": 0.0}) - TRUE_LEAN_DEG > 3.0


def _mediapipe_csv(path, points):
    """A caliscope-style CSV of camera 0 whose MediaPipe landmarks reproduce `points` (T x 22 x 2
    SMPL-22 pixels) through the reader's mapping (the ears both at the head)."""
    from grammar.io.keypoints import mapping
    rows = ["sync_index,port,frame_index,frame_time,point_id,img_loc_x,img_loc_y"]
    for t, frame in enumerate(points):
        for j, (sources, _) in enumerate(mapping("mediapipe")):
            if len(sources) == 1 or j == grammar.JOINT_NAMES.index("head"):
                rows += [f"{t},0,{t},{t / 30:.6f},{s},{frame[j, 0]:.2f},{frame[j, 1]:.2f}" for s in sources]
    path.write_text("\n".join(rows) + "\n")
    return str(path)


def test_a_seated_person_is_told_that_the_ground_is_less_sure(fitted_without_intrinsics, tmp_path, capsys):
    from grammar.eval import video
    from grammar.seated import seated
    assert fitted_without_intrinsics.seated_share == 0.0  # the walk stands
    walk = grammar.convert_bvh(os.path.join(ROOT, "examples", "cmu_01_01_walk.bvh"))
    sat, _ = seated(np.random.default_rng(0), np.asarray(walk.clip.joints)[:60], walk.contacts[:60].astype(float))
    camera = video.random_camera(np.random.default_rng(1), sat)
    points, _ = video.project(sat, camera["K"], camera["R"], camera["t"])
    K = camera["K"]
    intrinsics = (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    csv = _mediapipe_csv(tmp_path / "xy.csv", points)
    track = grammar.read_keypoints(csv, "mediapipe")
    with pytest.warns(RuntimeWarning, match=grammar_lifter.SEATED_NOTE_START):
        r = grammar.fit_keypoints2d(track, intrinsics=intrinsics, prior="none")
    assert r.seated_share > grammar_lifter.SEATED_WARN_SHARE
    out = str(tmp_path / "fit.npz")
    r.save(out)
    assert grammar.FitResult.load(out).seated_share == r.seated_share
    assert cli.main(["fit", "--keypoints2d", csv, "--format", "mediapipe", "--intrinsics",
                     ",".join(f"{v:.6f}" for v in intrinsics), "--prior", "none", "--quiet", "--out", out]) == 0
    err = capsys.readouterr().err
    assert err.count(grammar_lifter.SEATED_NOTE_START) == 1 and "fit: warning: the person sits" in err
    assert grammar_lifter.seated_note(None) is None and grammar_lifter.seated_note(0.5) is None
