"""Motion capture to training data (grammar.convert_bvh) on real files, and the states computed
from a converted clip (interaction states, motion states)."""
# Tolerances: 1e-12 for double rounding of metre-sized values; 1e-9 for values through FK, a
# velocity (a difference times the frame rate) or a solve; relative 1e-5 and 1e-4 for a frame
# time and unit printed to 7 digits in the file. Physical bounds on CMU 01_01 and the Bandai
# fixture: the retargeted rig within 1 cm of the source's joints on average and 10 cm at worst
# (a wrong bone mapping is off by a bone length); resting toes 0 to 4 cm above the floor, 2 +-
# 0.7 cm in the median (the toe clearance of 2 cm); toes at rest 30% of a walk or more; contact
# shares 0.2 to 0.98; frame counts within one frame of the resampling's rounding.
from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import grammar

CMU_UNIT = 2.54 / 45.0  # metres per CMU length unit: (1 / 0.45) x 2.54 / 100 (shared/DATA.md)


def contact_column(name):
    return grammar.CONTACT_JOINT_NAMES.index(name)


# --- CMU 01_01 (MotionBuilder rig, 120 Hz, an added T-pose first frame) ----------------------------

def test_convert_01_01_rig_rate_and_length(cmu_01_01_capture, cmu_01_01_motion):
    cap, m = cmu_01_01_capture, cmu_01_01_motion
    assert isinstance(cap, grammar.CaptureClip)
    assert cap.rig == "cmu_motionbuilder"
    assert cap.clip.fps == 30.0
    # The header says 0.0083333 s (120.0005 Hz); a rate that close to an integer is rounded to it.
    assert 1.0 / m.frame_time == pytest.approx(120.0, rel=1e-5)
    assert cap.source_fps == 120.0
    assert cap.unit == pytest.approx(CMU_UNIT, rel=1e-4)
    assert cap.trimmed_frames >= 1
    assert cap.trimmed_frames <= 10  # only added T-pose frames at the start, not motion
    # [0, duration] of the trimmed 120 Hz motion at 30 Hz: about (T - 1 - trimmed) / 4 + 1 frames.
    native = m.num_frames - cap.trimmed_frames
    expected = math.floor((native - 1) * 30.0 / cap.source_fps + 1e-9) + 1
    assert abs(len(cap.clip) - expected) <= 1, (len(cap.clip), expected)
    assert abs(len(cap.clip) - ((m.num_frames - 1 - cap.trimmed_frames) / 4 + 1)) <= 1
    T = len(cap.clip)
    assert cap.clip.num_frames == T
    assert cap.clip.trans.shape == (T, 3)
    assert cap.clip.rotations.shape == (T, 22, 3)
    assert cap.clip.joints.shape == (T, 22, 3)
    assert cap.clip.offsets.shape == (22, 3)
    assert cap.contacts.shape == (T, 9)
    for a in (cap.clip.trans, cap.clip.rotations, cap.clip.joints):
        assert np.all(np.isfinite(a))


def test_convert_01_01_joints_are_fk_of_the_clip(cmu_01_01_capture):
    c = cmu_01_01_capture.clip
    joints, _ = grammar.forward_kinematics(c.trans, c.rotations, c.offsets)
    np.testing.assert_allclose(c.joints, joints, atol=1e-12)
    np.testing.assert_allclose(c.joints[:, 0], c.trans, atol=1e-12)


def test_convert_01_01_retarget_error(cmu_01_01_capture, cmu_01_01_motion):
    cap = cmu_01_01_capture
    assert cap.fk_error.shape == (cmu_01_01_motion.num_frames - cap.trimmed_frames, 22)
    assert cap.fk_error.min() >= 0
    assert cap.fk_error.mean() < 0.01  # metres: under 1 cm on average
    assert cap.fk_error.max() < 0.10
    assert cap.fk_error_30hz.shape == (sum(b - a for a, b in cap.segments), 22)
    assert cap.fk_error_30hz.mean() < 0.01


def test_convert_01_01_floor(cmu_01_01_capture, joint):
    """The floor is at z = 0: resting toes sit at the toe joint's clearance (0.02 m) above it."""
    cap = cmu_01_01_capture
    c = cap.clip
    v = grammar.joint_velocities(c)
    resting_all = []
    for name in ("left_foot", "right_foot"):
        j = joint(name)
        resting = np.linalg.norm(v[:, j], axis=-1) < 0.15
        assert resting.mean() > 0.3, name
        z = c.joints[resting, j, 2]
        assert 0.0 < np.median(z) < 0.04, (name, np.median(z))
        resting_all.append(z)
    assert np.median(np.concatenate(resting_all)) == pytest.approx(0.02, abs=0.007)
    toes = c.joints[:, [joint("left_foot"), joint("right_foot")], 2]
    assert toes.min() > -0.03  # no foot deep in the floor
    assert np.percentile(toes, 5) > 0.0


def test_convert_01_01_pipeline_reproduces_clip(cmu_01_01_capture, cmu_01_01_path):
    """floor_offset is how far the motion was moved up: the native steps reproduce the clip."""
    cap = cmu_01_01_capture
    rt = grammar.retarget_bvh(grammar.read_bvh(str(cmu_01_01_path)))
    assert rt.rig == cap.rig and rt.trimmed_frames == cap.trimmed_frames and rt.unit == cap.unit
    floor = grammar.estimate_floor(rt.clip)
    assert cap.floor_offset == pytest.approx(-floor, abs=1e-12)
    moved = grammar.shift_vertically(rt.clip, cap.floor_offset)
    np.testing.assert_allclose(moved.joints[..., 2], rt.clip.joints[..., 2] + cap.floor_offset, atol=1e-12)
    np.testing.assert_allclose(moved.joints[..., :2], rt.clip.joints[..., :2], atol=1e-12)
    out = grammar.resample(moved, 30.0)
    np.testing.assert_allclose(out.joints, cap.clip.joints, atol=1e-9)
    np.testing.assert_allclose(out.trans, cap.clip.trans, atol=1e-9)


def test_convert_01_01_contacts(cmu_01_01_capture, joint):
    cap = cmu_01_01_capture
    assert cap.contacts.dtype == np.uint8
    assert set(np.unique(cap.contacts).tolist()) <= {0, 1}
    share = cap.contacts.mean(0)
    for name in ("left_foot", "right_foot"):
        assert 0.3 < share[contact_column(name)] < 0.98, (name, share)
    # Nobody sits or puts a hand down in this take.
    for name in ("pelvis", "left_wrist", "right_wrist", "left_knee", "right_knee"):
        assert share[contact_column(name)] == 0.0, (name, share)
    # A toe labelled in contact is near the floor, and one high above it is not in contact.
    for name in ("left_foot", "right_foot"):
        z = cap.clip.joints[:, joint(name), 2]
        labelled = cap.contacts[:, contact_column(name)] == 1
        assert np.median(z[labelled]) < 0.05
        assert not np.any(labelled & (z > 0.15))


def test_convert_01_01_upright(cmu_01_01_capture, joint):
    z = cmu_01_01_capture.clip.joints[..., 2]
    assert np.all(z[:, joint("head")] > z[:, joint("pelvis")])
    for ankle in ("left_ankle", "right_ankle"):
        assert np.all(z[:, joint("pelvis")] > z[:, joint(ankle)])
    assert np.all(z[:, joint("neck")] > z[:, joint("spine3")])


def test_convert_01_01_left_is_on_the_left(cmu_01_01_capture, canonical, joint):
    """In the canonical frame (facing +y, z up) the person's left is -x, in every frame."""
    cj, _ = canonical(cmu_01_01_capture.clip)
    for left in ("left_hip", "left_shoulder", "left_knee", "left_ankle"):
        right = "right_" + left[5:]
        assert np.all(cj[:, joint(left), 0] < cj[:, joint(right), 0]), left
    # Toes point forward (+y of the canonical frame) from the ankles in most frames.
    ahead = cj[:, joint("left_foot"), 1] - cj[:, joint("left_ankle"), 1]
    assert np.mean(ahead > 0) > 0.9


def test_convert_01_01_single_clean_segment(cmu_01_01_capture):
    cap = cmu_01_01_capture
    assert cap.glitches == 0
    assert cap.segments == [(0, len(cap.clip))]


def test_convert_fps_override(cmu_01_01_path, cmu_01_01_capture):
    """fps overrides the header: at 60 Hz the same frames last twice as long."""
    cap = grammar.convert_bvh(str(cmu_01_01_path), fps=60.0)
    assert cap.source_fps == 60.0
    assert cap.clip.fps == 30.0
    assert abs(len(cap.clip) - (2 * len(cmu_01_01_capture.clip) - 1)) <= 1


# --- Bandai Namco ------------------------------------------------------------------------------------

def test_convert_bandai_fixture(bandai_fixture_path):
    cap = grammar.convert_bvh(str(bandai_fixture_path))
    assert cap.rig == "bandai_namco"
    assert cap.unit == pytest.approx(0.01)  # centimetres
    assert cap.source_fps == pytest.approx(30.0, abs=1e-3)
    assert cap.trimmed_frames == 0
    assert len(cap.clip) == 5
    assert cap.fk_error.shape == (5, 22)
    assert cap.fk_error.max() < 1e-6  # the rig's joints are SMPL's joints: no retarget error
    assert cap.segments == []  # 5 frames are shorter than a training segment
    assert cap.fk_error_30hz.shape == (0, 22)
    assert cap.glitches == 0


def test_convert_bandai_full_take(bandai1_walk_path, bandai_fixture_path, canonical, joint):
    """The take the fixture was cut from (shared/data): the fixture's frames are its first 5."""
    full = grammar.read_bvh(str(bandai1_walk_path))
    fixture = grammar.read_bvh(str(bandai_fixture_path))
    assert full.joint_names == fixture.joint_names
    np.testing.assert_array_equal(full.frames[:5], fixture.frames)
    cap = grammar.convert_bvh(str(bandai1_walk_path))
    assert cap.rig == "bandai_namco"
    assert cap.fk_error.max() < 1e-6
    assert len(cap.clip) == full.num_frames  # 30 Hz in, 30 Hz out
    assert cap.segments == [(0, len(cap.clip))]
    share = cap.contacts.mean(0)
    assert share[contact_column("left_foot")] > 0.2 and share[contact_column("right_foot")] > 0.2
    cj, _ = canonical(cap.clip)
    assert np.all(cj[:, joint("left_hip"), 0] < cj[:, joint("right_hip"), 0])


# --- states of a converted clip ------------------------------------------------------------------------

def test_joint_velocities_are_central_differences(cmu_01_01_capture):
    c = cmu_01_01_capture.clip
    v = grammar.joint_velocities(c)
    assert v.shape == c.joints.shape
    np.testing.assert_allclose(v, np.gradient(c.joints, 1.0 / c.fps, axis=0), atol=1e-9)


def test_interaction_states_of_converted_clip(cmu_01_01_capture):
    c = cmu_01_01_capture.clip
    g = grammar.interaction_states(c)
    assert g.shape == (len(c), 22, 2)
    np.testing.assert_allclose(g[..., 0], c.joints[..., 2], atol=1e-12)
    np.testing.assert_allclose(g[..., 1], grammar.joint_velocities(c)[..., 2], atol=1e-12)
    # Another plane: z = 0.5 facing down gives distance 0.5 - z and velocity -v_z.
    h = grammar.interaction_states(c, np.array([0.0, 0.0, -1.0, 0.5]))
    np.testing.assert_allclose(h[..., 0], 0.5 - c.joints[..., 2], atol=1e-12)
    np.testing.assert_allclose(h[..., 1], -g[..., 1], atol=1e-12)
    # A tilted plane through the origin: n = (1, 0, 1) / sqrt 2.
    n = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    k = grammar.interaction_states(c, np.append(n, 0.0))
    np.testing.assert_allclose(k[..., 0], c.joints @ n, atol=1e-12)


def test_interaction_states_rejects_non_unit_normal(cmu_01_01_capture):
    with pytest.raises(ValueError, match="unit length"):
        grammar.interaction_states(cmu_01_01_capture.clip, np.array([0.0, 0.0, 2.0, 0.0]))


def test_motion_clip_constructor(cmu_01_01_capture):
    c = cmu_01_01_capture.clip
    d = grammar.MotionClip(c.fps, c.offsets, c.trans, c.rotations)
    np.testing.assert_allclose(d.joints, c.joints, atol=1e-12)
    with pytest.raises(ValueError, match="fps must be positive"):
        grammar.MotionClip(0.0, c.offsets, c.trans, c.rotations)
    with pytest.raises(ValueError, match=r"rotations: expected .*, got 3 x 22 x 3"):
        grammar.MotionClip(30.0, c.offsets, c.trans[:4], c.rotations[:3])
    bad = c.trans[:4].copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="trans holds NaN"):
        grammar.MotionClip(30.0, c.offsets, bad, c.rotations[:4])


_STATES_SCRIPT = textwrap.dedent("""
    import sys
    import numpy as np
    import grammar
    z = np.load(sys.argv[1])
    clip = grammar.MotionClip(float(z["fps"]), z["offsets"], z["trans"], z["rotations"])
    x = grammar.motion_states(clip)
    x_prev_frame = grammar.motion_states(clip, shift=-1)
    prev, nxt = grammar.transition_states(clip)
    np.savez(sys.argv[2], x=x, x_prev_frame=x_prev_frame, prev=prev, next=nxt)
""")


def test_motion_states_of_converted_clip(cmu_01_01_capture, canonical, joint, tmp_path):
    """Run in a child process, so that a crash in the native state code fails this test alone."""
    c = grammar.slice(cmu_01_01_capture.clip, 0, 120)
    src, dst = tmp_path / "clip.npz", tmp_path / "states.npz"
    np.savez(src, fps=c.fps, offsets=c.offsets, trans=c.trans, rotations=c.rotations)
    run = subprocess.run([sys.executable, "-c", _STATES_SCRIPT, str(src), str(dst)],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    s = np.load(dst)
    T = len(c)
    x = s["x"]
    assert x.shape == (T, grammar.MOTION_STATE_SIZE)
    cj, to_canon = canonical(c)
    # Layout: trans 3, trans velocity 3, root matrix 9, root angular velocity 3, 21 x 9 local
    # rotations, 22 x 3 joints (from 207), 22 x 3 joint velocities (from 273).
    np.testing.assert_allclose(x[:, 0:2], 0.0, atol=1e-9)  # pelvis above the origin
    np.testing.assert_allclose(x[:, 2], c.trans[:, 2], atol=1e-12)  # height kept
    tvel = np.gradient(c.trans, 1.0 / c.fps, axis=0)
    np.testing.assert_allclose(x[:, 3:6], np.einsum("tab,tb->ta", to_canon, tvel), atol=1e-9)
    root = x[:, 6:15].reshape(T, 3, 3)
    np.testing.assert_allclose(root[:, 0, 1], 0.0, atol=1e-9)  # forward (root y axis) has no x
    assert np.all(root[:, 1, 1] > 0)
    local = x[:, 18:207].reshape(T, 21, 3, 3)
    np.testing.assert_allclose(local[:, 3], np.stack([grammar.exp_so3(w) for w in c.rotations[:, 4]]), atol=1e-12)
    joints = x[:, 207:273].reshape(T, 22, 3)
    np.testing.assert_allclose(joints, cj, atol=1e-9)
    assert np.all(joints[:, joint("left_hip"), 0] < joints[:, joint("right_hip"), 0])
    vel = x[:, 273:339].reshape(T, 22, 3)
    np.testing.assert_allclose(vel, np.einsum("tab,tjb->tja", to_canon, grammar.joint_velocities(c)), atol=1e-9)
    # Transition pairs: x_t and x_{t+1}, both in the canonical frame of step t.
    assert s["prev"].shape == s["next"].shape == (T - 1, grammar.MOTION_STATE_SIZE)
    np.testing.assert_allclose(s["prev"], x[:-1], atol=1e-12)
    np.testing.assert_allclose(s["next"], s["x_prev_frame"][1:], atol=1e-12)
