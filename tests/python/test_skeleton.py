"""The SMPL-22 skeleton through the Python bindings: names, topology, template body, batched
forward kinematics, its analytic backward pass, and argument checking."""
# Tolerances: 1e-15 .. 1e-13 for double rounding (2.2e-16) of metre-sized positions through a
# chain of up to 8 rotations; 1e-7 and 1e-6 (relative 1e-5) for central differences of step
# h = 1e-6: truncation h^2 ~ 1e-12, rounding 1e-16 / h = 1e-10 on O(10) losses. Physical bounds:
# the template is 1.4 to 1.7 m tall and its bones longer than 1 cm.
from __future__ import annotations

import re

import numpy as np
import pytest

import grammar

SMPL22_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)
SMPL22_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
CONTACT_NAMES = ("pelvis", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_foot", "right_foot",
                 "left_wrist", "right_wrist")
LEFT_RIGHT = [(SMPL22_NAMES.index(n), SMPL22_NAMES.index("right_" + n[5:])) for n in SMPL22_NAMES
              if n.startswith("left_")]
CENTRE = [SMPL22_NAMES.index(n) for n in ("pelvis", "spine1", "spine2", "spine3", "neck", "head")]


def random_pose(rng, T=None, scale=1.2):
    shape = (22, 3) if T is None else (T, 22, 3)
    trans = rng.uniform(-1, 1, 3 if T is None else (T, 3))
    return trans, rng.uniform(-scale, scale, shape)


# --- names and topology ---------------------------------------------------------------------

def test_joint_names_are_smpl22():
    assert tuple(grammar.JOINT_NAMES) == SMPL22_NAMES
    assert len(set(grammar.JOINT_NAMES)) == 22


def test_parents_are_smpl22_topology():
    assert tuple(grammar.PARENTS) == SMPL22_PARENTS
    assert grammar.PARENTS[0] == -1
    for j in range(1, 22):
        assert 0 <= grammar.PARENTS[j] < j, grammar.JOINT_NAMES[j]
    # Spot checks by name, so a reordering of both tables together is still caught.
    parent = {grammar.JOINT_NAMES[j]: grammar.JOINT_NAMES[p] for j, p in enumerate(grammar.PARENTS) if p >= 0}
    assert parent["left_wrist"] == "left_elbow"
    assert parent["right_foot"] == "right_ankle"
    assert parent["head"] == "neck"
    assert parent["left_collar"] == parent["right_collar"] == parent["neck"] == "spine3"
    assert parent["left_hip"] == parent["right_hip"] == parent["spine1"] == "pelvis"


def test_contact_joints():
    assert tuple(grammar.JOINT_NAMES[j] for j in grammar.CONTACT_JOINTS) == CONTACT_NAMES
    assert tuple(grammar.CONTACT_JOINT_NAMES) == CONTACT_NAMES


def test_state_sizes():
    assert grammar.MOTION_STATE_SIZE == 3 + 3 + 9 + 3 + 21 * 9 + 22 * 3 + 22 * 3 == 339
    assert grammar.INTERACTION_STATE_SIZE == 44


# --- template body --------------------------------------------------------------------------

def test_template_offsets_shape_and_symmetry():
    o = grammar.template_offsets()
    assert o.shape == (22, 3)
    assert np.all(np.isfinite(o))
    np.testing.assert_array_equal(o[0], 0.0)  # row 0 unused: the pelvis sits at trans
    for l, r in LEFT_RIGHT:
        np.testing.assert_array_equal(o[l], o[r] * [-1, 1, 1], err_msg=grammar.JOINT_NAMES[l])
    for j in range(1, 22):
        assert np.linalg.norm(o[j]) > 0.01, grammar.JOINT_NAMES[j]  # no zero-length bones


def test_template_rest_pose_is_upright_facing_plus_y_with_left_at_minus_x():
    o = grammar.template_offsets()
    p, g = grammar.forward_kinematics(np.array([0.0, 0.0, 0.95]), np.zeros((22, 3)), o)
    name = grammar.JOINT_NAMES.index
    for l, r in LEFT_RIGHT:
        assert p[l, 0] < 0 < p[r, 0], grammar.JOINT_NAMES[l]
        np.testing.assert_allclose(p[l], p[r] * [-1, 1, 1], atol=1e-15)
    np.testing.assert_array_equal(p[CENTRE, 0], 0.0)
    z = p[:, 2]
    assert z[name("head")] > z[name("neck")] > z[name("spine3")] > z[name("pelvis")] > z[name("left_knee")] > z[name("left_ankle")]
    assert p[name("left_foot"), 1] > p[name("left_ankle"), 1] + 0.05  # toes point forward (+y)
    height = z[name("head")] - z[name("left_ankle")]
    assert 1.4 < height < 1.7
    np.testing.assert_array_equal(g, np.broadcast_to(np.eye(3), (22, 3, 3)))


def test_rest_pose_is_sum_of_offsets():
    o = grammar.template_offsets()
    trans = np.array([0.3, -1.0, 0.9])
    p, _ = grammar.forward_kinematics(trans, np.zeros((22, 3)), o)
    for j in range(22):
        expected, k = trans.copy(), j
        while k > 0:
            expected += o[k]
            k = grammar.PARENTS[k]
        np.testing.assert_allclose(p[j], expected, atol=1e-14, err_msg=grammar.JOINT_NAMES[j])


# --- forward kinematics -----------------------------------------------------------------------

def test_forward_kinematics_single_frame_matches_batch():
    rng = np.random.default_rng(1)
    o = grammar.template_offsets() + rng.uniform(-0.02, 0.02, (22, 3))
    trans, rot = random_pose(rng, T=5)
    joints, globals_ = grammar.forward_kinematics(trans, rot, o)
    assert joints.shape == (5, 22, 3)
    assert globals_.shape == (5, 22, 3, 3)
    for t in range(5):
        p, g = grammar.forward_kinematics(trans[t], rot[t], o)
        assert p.shape == (22, 3) and g.shape == (22, 3, 3)
        np.testing.assert_array_equal(p, joints[t])
        np.testing.assert_array_equal(g, globals_[t])
    # Frames are independent: a different pose in frame 0 leaves the others alone.
    rot2 = rot.copy()
    rot2[0] += 0.3
    joints2, _ = grammar.forward_kinematics(trans, rot2, o)
    np.testing.assert_array_equal(joints2[1:], joints[1:])
    assert np.abs(joints2[0, 1:] - joints[0, 1:]).max() > 1e-3


def test_forward_kinematics_is_rigid_chain():
    """p_0 = trans, G_0 = exp(w_0), G_j = G_parent R_j and p_j = p_parent + G_parent offset_j."""
    rng = np.random.default_rng(2)
    o = grammar.template_offsets()
    trans, rot = random_pose(rng)
    p, g = grammar.forward_kinematics(trans, rot, o)
    np.testing.assert_allclose(p[0], trans, atol=1e-15)
    np.testing.assert_allclose(g[0], grammar.exp_so3(rot[0]), atol=1e-14)
    for j in range(1, 22):
        q = grammar.PARENTS[j]
        np.testing.assert_allclose(g[j], g[q] @ grammar.exp_so3(rot[j]), atol=1e-13)
        np.testing.assert_allclose(p[j], p[q] + g[q] @ o[j], atol=1e-13)
        np.testing.assert_allclose(np.linalg.norm(p[j] - p[q]), np.linalg.norm(o[j]), atol=1e-13)
    np.testing.assert_allclose(np.einsum("jab,jac->jbc", g, g), np.broadcast_to(np.eye(3), (22, 3, 3)), atol=1e-13)


def test_forward_kinematics_accepts_empty_batch_and_lists():
    o = grammar.template_offsets()
    joints, globals_ = grammar.forward_kinematics(np.zeros((0, 3)), np.zeros((0, 22, 3)), o)
    assert joints.shape == (0, 22, 3) and globals_.shape == (0, 22, 3, 3)
    p, _ = grammar.forward_kinematics([0.0, 0.0, 1.0], [[0.0, 0.0, 0.0]] * 22, o.tolist())
    assert p.shape == (22, 3)


# --- backward pass ----------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [23, 24])
def test_forward_kinematics_backward_matches_central_differences(seed):
    """L = sum(A * joints); the analytic gradients against central differences in every
    coordinate of trans (3), rotations (22 x 3) and offsets (22 x 3), as the C++ test does."""
    rng = np.random.default_rng(seed)
    A = rng.uniform(-1, 1, (22, 3))
    trans, rot = random_pose(rng)
    o = grammar.template_offsets() + rng.uniform(-0.02, 0.02, (22, 3))
    o[0] = 0.0
    g_trans, g_rot, g_off = grammar.forward_kinematics_backward(trans, rot, o, A)
    assert g_trans.shape == (3,) and g_rot.shape == (22, 3) and g_off.shape == (22, 3)

    def loss(joints):
        return np.sum(A * joints, axis=(-2, -1))

    h = 1e-6
    eye = np.eye(3)
    # trans: the batch API does both sides of all 3 coordinates in one call.
    tp = np.concatenate([trans + h * eye, trans - h * eye])
    jp, _ = grammar.forward_kinematics(tp, np.broadcast_to(rot, (6, 22, 3)), o)
    fd_trans = (loss(jp[:3]) - loss(jp[3:])) / (2 * h)
    # rotations: 66 coordinates, both sides, one batched call.
    d = h * np.eye(66).reshape(66, 22, 3)
    rp = np.concatenate([rot + d, rot - d])
    jr, _ = grammar.forward_kinematics(np.broadcast_to(trans, (132, 3)), rp, o)
    fd_rot = ((loss(jr[:66]) - loss(jr[66:])) / (2 * h)).reshape(22, 3)
    # offsets: one call per side and coordinate.
    fd_off = np.zeros(66)
    for k in range(66):
        step = np.zeros(66)
        step[k] = h
        lp = loss(grammar.forward_kinematics(trans, rot, o + step.reshape(22, 3))[0])
        lm = loss(grammar.forward_kinematics(trans, rot, o - step.reshape(22, 3))[0])
        fd_off[k] = (lp - lm) / (2 * h)
    fd_off = fd_off.reshape(22, 3)

    np.testing.assert_allclose(g_trans, fd_trans, atol=1e-7)
    np.testing.assert_allclose(g_trans, A.sum(0), atol=1e-12)  # every joint moves with trans
    np.testing.assert_allclose(g_rot, fd_rot, atol=1e-6, rtol=1e-5)
    np.testing.assert_allclose(g_off, fd_off, atol=1e-6, rtol=1e-5)
    np.testing.assert_array_equal(g_off[0], 0.0)  # row 0 is unused
    # Positions do not depend on the leaves' own rotations.
    for name in ("left_wrist", "right_wrist", "left_foot", "right_foot", "head"):
        np.testing.assert_array_equal(g_rot[grammar.JOINT_NAMES.index(name)], 0.0)
    assert np.abs(g_rot).max() > 0.1  # not trivially zero


# --- argument checking ------------------------------------------------------------------------

O = grammar.template_offsets()
BAD_SHAPES = [
    # (trans, rotations, offsets, what, expected part, actual part)
    (np.zeros((5, 3)), np.zeros((5, 24, 3)), O, "rotations", "T x 22 x 3 with T = 5", "5 x 24 x 3"),
    (np.zeros((5, 3)), np.zeros((4, 22, 3)), O, "rotations", "T x 22 x 3 with T = 5", "4 x 22 x 3"),
    (np.zeros((5, 3)), np.zeros((5, 66)), O, "rotations", "T x 22 x 3", "5 x 66"),
    (np.zeros(3), np.zeros((24, 3)), O, "rotations", "22 x 3", "24 x 3"),
    (np.zeros((5, 4)), np.zeros((5, 22, 3)), O, "trans", "T x 3", "5 x 4"),
    (np.zeros(4), np.zeros((22, 3)), O, "trans", "3", "4"),
    (np.array(0.0), np.zeros((22, 3)), O, "trans", "T x 3", "a scalar"),
    (np.zeros(3), np.zeros((22, 3)), O[:21], "offsets", "22 x 3", "21 x 3"),
    (np.zeros((2, 3)), np.zeros((2, 22, 3)), O.T, "offsets", "22 x 3", "3 x 22"),
]


@pytest.mark.parametrize("trans, rot, off, what, expected, actual", BAD_SHAPES)
def test_forward_kinematics_bad_shape_raises_value_error(trans, rot, off, what, expected, actual):
    with pytest.raises(ValueError) as info:
        grammar.forward_kinematics(trans, rot, off)
    msg = str(info.value)
    assert msg.startswith(what + ":"), msg
    assert "expected " + expected in msg, msg
    assert msg.endswith("got " + actual), msg


@pytest.mark.parametrize("which", ["trans", "rotations", "offsets"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_forward_kinematics_non_finite_raises_value_error(which, bad):
    args = {"trans": np.zeros((3, 3)), "rotations": np.zeros((3, 22, 3)), "offsets": O.copy()}
    args[which][-1, -1] = bad
    with pytest.raises(ValueError, match=rf"^{which} holds NaN or infinite values"):
        grammar.forward_kinematics(**args)
    # the single-frame form too
    single = {"trans": np.zeros(3), "rotations": np.zeros((22, 3)), "offsets": O.copy()}
    single[which][-1] = bad
    with pytest.raises(ValueError, match=which):
        grammar.forward_kinematics(**single)


@pytest.mark.parametrize("kwargs, what, actual", [
    (dict(trans=np.zeros((1, 3))), "trans", "1 x 3"),
    (dict(rotations=np.zeros((5, 22, 3))), "rotations", "5 x 22 x 3"),
    (dict(offsets=np.zeros((22, 2))), "offsets", "22 x 2"),
    (dict(grad_joints=np.zeros((21, 3))), "grad_joints", "21 x 3"),
])
def test_forward_kinematics_backward_bad_shape(kwargs, what, actual):
    args = dict(trans=np.zeros(3), rotations=np.zeros((22, 3)), offsets=O, grad_joints=np.ones((22, 3)))
    args.update(kwargs)
    with pytest.raises(ValueError, match=rf"^{what}: expected .*, got {re.escape(actual)}$"):
        grammar.forward_kinematics_backward(**args)


def test_forward_kinematics_backward_nan_offsets_raise():
    off = O.copy()
    off[3, 1] = np.nan
    with pytest.raises(ValueError, match="offsets holds NaN"):
        grammar.forward_kinematics_backward(np.zeros(3), np.zeros((22, 3)), off, np.ones((22, 3)))


@pytest.mark.parametrize("which", ["trans", "rotations", "grad_joints"])
def test_forward_kinematics_backward_nan_inputs_raise(which):
    args = dict(trans=np.zeros(3), rotations=np.zeros((22, 3)), offsets=O.copy(), grad_joints=np.ones((22, 3)))
    args[which][..., -1] = np.nan
    with pytest.raises(ValueError, match=which):
        grammar.forward_kinematics_backward(**args)
