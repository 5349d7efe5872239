"""The benchmarks' partial results (grammar.eval.harness): a run stopped part-way keeps the clips
it finished, up to the line it was writing, for a run of the same settings, and none for others;
and the video benchmark's true height (--height) and seated bodies (--seated)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from grammar.eval import harness, metrics


def test_an_interrupted_run_keeps_its_finished_clips_for_the_same_settings(tmp_path):
    prefix = str(tmp_path / "eval")
    settings = dict(benchmark="noisy", every=4, seed=0, options={}, models="")
    clips = [dict(name="a", rows={"x": 1.5}), dict(name="b", rows={"x": 2.5})]
    with open(prefix + ".partial.jsonl", "w") as f:
        f.write("".join(json.dumps(x) + "\n" for x in [settings] + clips) + '{"name": "c", "ro')
    assert harness._finished(prefix, settings) == clips
    # The cut line is gone: the file holds the settings and the finished clips again.
    with open(prefix + ".partial.jsonl") as f:
        assert [json.loads(line) for line in f] == [settings] + clips
    assert harness._finished(prefix, dict(settings, seed=1)) == []
    assert harness._finished(prefix, settings) == []  # the other run started the file anew


def test_the_video_benchmarks_true_height_is_the_skeletons(repo_root):
    # A walk on the template skeleton made 10% larger: its joints give back that skeleton's height,
    # whatever the pose (bone lengths do not change with it).
    from grammar import _native
    from grammar.eval import video
    from grammar.mocap import convert_bvh
    walk = convert_bvh(str(repo_root / "examples" / "cmu_01_01_walk.bvh")).clip
    offsets = 1.1 * np.asarray(_native.template_offsets())
    clip = _native.MotionClip(30.0, offsets, np.asarray(walk.trans), np.asarray(walk.rotations))
    assert video.true_height(np.asarray(clip.joints)) == pytest.approx(_native.skeleton_height(offsets), abs=1e-9)
    # The capture's own skeleton: its bones point a little elsewhere than the template's in the rest
    # pose (measured 1.566 against 1.530 m; a 2.3% error in the scale the benchmark gives).
    assert video.true_height(np.asarray(walk.joints)) == pytest.approx(_native.skeleton_height(walk.offsets), rel=0.05)


def test_the_seated_video_benchmark_fits_a_seated_truth(repo_root):
    # --seated: the clip re-posed before the camera is drawn; the truth's feet are still and in
    # contact, so its toes do not skate, and the fits run on it (the walk's 90 frames, 3 fits).
    from grammar.eval import video
    from grammar.mocap import convert_bvh
    walk = convert_bvh(str(repo_root / "examples" / "cmu_01_01_walk.bvh"))
    piece = dict(name="walk", joints=np.asarray(walk.clip.joints).reshape(-1, 22, 3)[:90],
                 contacts=walk.contacts[:90].astype(float))
    out = video._fit_one((piece, 3, {"seated": True}))
    assert out["rows"]["truth"]["skating"] == pytest.approx(0.0, abs=1e-9)
    assert np.isfinite(out["rows"]["grammar"]["normal"]) and out["lifter"]
    walking = video.row_metrics(piece["joints"], piece["joints"], piece["contacts"])
    assert walking["skating"] > 1.0  # the walk itself: a contact label's toe moves a little


def _turned(joints, axis, angle, about):
    """joints turned by angle (radians) about a unit axis through `about` (Rodrigues)."""
    v = joints - about
    cross = np.cross(axis, v)
    return about + v * np.cos(angle) + cross * np.sin(angle) + axis * (v @ axis)[..., None] * (1 - np.cos(angle))


def test_the_torso_lean_is_what_a_side_view_shows(cmu_01_01_capture):
    joints = np.asarray(cmu_01_01_capture.clip.joints).reshape(-1, 22, 3)
    lean = metrics.torso_lean_deg(joints)
    # A walk leans a little forward: measured 5.4 degrees over the example's first 150 frames.
    assert 2.0 < lean[:150].mean() < 10.0
    # Turning the walk about the vertical changes nothing; pitching each frame forward about its
    # own hips' axis by 10 degrees leans it 10 more, and back 10 less (to 0.5 degrees: the hips are
    # not quite level, so the pitch turns the facing direction a little too).
    np.testing.assert_allclose(metrics.torso_lean_deg(_turned(joints, np.array([0.0, 0, 1]), 1.0, 0.0)), lean,
                               atol=1e-9)
    for angle in (10.0, -10.0):
        pitched = np.empty_like(joints)
        for t, frame in enumerate(joints):
            left = frame[1] - frame[2]
            left[2] = 0.0
            pitched[t] = _turned(frame, left / np.linalg.norm(left), np.radians(angle), frame[[1, 2]].mean(axis=0))
        np.testing.assert_allclose(metrics.torso_lean_deg(pitched), lean + angle, atol=0.5)


def test_the_caliscope_posture_says_when_the_legs_are_no_vertical(cmu_01_01_capture, repo_root):
    from grammar.eval import caliscope
    # CMU 01_01 walks and jumps upright: its knees bend 32 and 34 degrees (median), its legs are 4
    # degrees off its spine and 1.1 off the vertical (measured), so either proxy is near the vertical.
    walk = caliscope.posture(np.asarray(cmu_01_01_capture.clip.joints))
    assert max(walk["knee_bend"].values()) < caliscope.UPRIGHT_KNEE_DEG
    assert walk["legs_vs_spine"] < caliscope.UPRIGHT_LEGS_VS_SPINE_DEG
    assert metrics.angle_deg(walk["legs"], [0.0, 0.0, 1.0]) < caliscope.UPRIGHT_LEGS_VS_SPINE_DEG
    folder = repo_root.parent / "shared" / "data" / "caliscope-holistic"
    if not (folder / "config.toml").exists():
        pytest.skip("needs ../shared/data")
    # The caliscope person's knees bend 90 and 107 degrees and the legs are 39 degrees off the
    # spine (measured): the body is seated or crouched, and the legs' direction is not the vertical.
    _, _, tri = caliscope.read_views(str(folder))
    seated = caliscope.posture(caliscope.triangulated_smpl(tri))
    assert min(seated["knee_bend"].values()) > 60.0 and seated["legs_vs_spine"] > 25.0


def test_the_caliscope_table_says_what_the_posture_allows():
    from grammar.eval import caliscope
    view = dict(frames_seen=90, frames_with_feet=80, normal_vs_legs=3.0, normal_vs_spine=4.0, windows=5, fallbacks=1,
                to_triangulation=dict(raw=100.0, similarity=60.0, pa=40.0, scale=1.1))
    for bend, said in ((30.0, "as a person standing upright's"), (100.0, "neither proxy for the vertical")):
        results = {"grammar": dict(frames=90, per_view={1: view}, failed={0: "no hips"}, pair_normals={}, pair_motion={},
                                   posture=dict(knee_bend=dict(left=bend, right=20.0), legs_vs_spine=5.0))}
        md = caliscope.markdown(results)
        assert said in md
        rows = [line for line in md.splitlines() if line.startswith("| camera")]
        assert len(rows) == 2 and all(line.count("|") == 9 for line in rows)  # 8 cells each, as the header
        assert "| camera 1 | 90 | 80 | 3.0 | 4.0 | 100 / 60 / 40 | 1.10 | 4 of 5 |" in md
