"""grammar.rig_retarget: bone maps, the transfer onto another skeleton, foot locking, the measures.

The targets are built here from the shipped CMU walk's skeleton: the same topology with other
proportions, bones pointing along the limbs (as rigs have them, not the identity of our own
armature), other names and an object matrix in centimetres. The transfer's poses are checked by
an independent forward kinematics written the way Blender composes a pose (parent pose, rest
offset, basis), so a wrong basis cannot hide behind the module's own positions.
Tolerances: 1e-6 m for the same positions computed twice in float64; the feet's retarget error at
most 1% of leg length with IK (the issue allows 3%; 0.5% measured), 6% without it (1.2% measured:
the thigh and shin proportions differ from the source's); hands and head within 15% on a body
with other proportions (7.6% and 8.1% measured; reported, not required).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

import grammar
from grammar import rig_retarget as rr

ROOT_TO_EXAMPLES = __import__("pathlib").Path(__file__).resolve().parents[2] / "examples"
J = grammar.JOINT_NAMES.index


@pytest.fixture(scope="module")
def walk():
    capture = grammar.convert_bvh(str(ROOT_TO_EXAMPLES / "cmu_01_01_walk.bvh"))
    c = capture.clip
    source = rr.SourceMotion.from_pose(c.offsets, c.rotations, c.trans, contacts=capture.contacts.astype(float),
                                       fps=c.fps)
    return source, np.asarray(c.offsets)


def make_target(offsets, names, legs=1.15, arms=0.9, hips=1.3, units=1.0, turn=0.0, identity=False, roll=0.3):
    """An SMPL-topology skeleton with the given proportions, its bones along the limbs (or the
    identity rest of our own armature), names[j] for joint j, in `units` per metre, the object
    turned by `turn` radians about z and scaled back to metres."""
    factor = np.ones(22)
    for j, name in enumerate(grammar.JOINT_NAMES):
        if any(k in name for k in ("knee", "ankle", "foot")):
            factor[j] = legs
        elif any(k in name for k in ("elbow", "wrist", "shoulder")):
            factor[j] = arms
    off = np.asarray(offsets) * factor[:, None]
    off[[J("left_hip"), J("right_hip")], 0] *= hips
    rest_heads = np.zeros((22, 3))
    for j in range(1, 22):
        rest_heads[j] = rest_heads[grammar.PARENTS[j]] + off[j]
    rest_heads[:, 2] -= rest_heads[:, 2].min()
    rest_heads *= units
    child = {j: [c for c in range(22) if grammar.PARENTS[c] == j] for j in range(22)}
    rest, tails = np.zeros((22, 4, 4)), np.zeros((22, 3))
    rng = np.random.default_rng(3)
    for j in range(22):
        if identity:
            R = np.eye(3)
            tails[j] = rest_heads[j] + [0, 0.1 * units, 0]
            if grammar.JOINT_NAMES[j].endswith("_foot"):  # the toe bone reaches the sole, 2 cm under the joint
                tails[j] = rest_heads[j] + np.array([0, 0.05, -rr.TOE_CLEARANCE]) * units
        else:
            ends = [c for c in child[j] if "spine" in grammar.JOINT_NAMES[c] or "neck" in grammar.JOINT_NAMES[c]] \
                or child[j]
            tip = rest_heads[ends[0]] if ends else rest_heads[j] + 0.5 * (rest_heads[j] - rest_heads[grammar.PARENTS[j]])
            y = (tip - rest_heads[j]) / np.linalg.norm(tip - rest_heads[j])
            x = np.cross(y, rng.normal(size=3))
            x /= np.linalg.norm(x)
            x = np.cos(roll) * x + np.sin(roll) * np.cross(y, x)
            R = np.stack([x, y, np.cross(x, y)], axis=1)
            tails[j] = tip
        rest[j, :3, :3], rest[j, :3, 3], rest[j, 3, 3] = R, rest_heads[j], 1.0
    world = np.eye(4)
    c, s = np.cos(turn), np.sin(turn)
    world[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) / units
    world[:3, 3] = [0.5, -0.2, 0.0]
    return rr.Skeleton(names, grammar.PARENTS, rest, tails, world)


def blender_heads(target: rr.Skeleton, motion: rr.TargetMotion) -> np.ndarray:
    """World heads T x N x 3 from the basis, composed as Blender does: pose = parent pose @
    parent rest^-1 @ rest @ basis; the keyed root's basis carries its location."""
    T, N = len(motion.location), len(target.names)
    keyed = {b: k for k, b in enumerate(target.index(n) for n in motion.bones)}
    pose = np.empty((T, N, 4, 4))
    for b in range(N):
        basis = np.tile(np.eye(4), (T, 1, 1))
        if b in keyed:
            basis[:, :3, :3] = rr.quaternion_matrix(motion.rotations[:, keyed[b]])
        if target.names[b] == motion.root:
            basis[:, :3, 3] = motion.location
        p = target.parents[b]
        local = target.rest[b] if p < 0 else np.linalg.inv(target.rest[p]) @ target.rest[b]
        pose[:, b] = (pose[:, p] if p >= 0 else np.eye(4)) @ local @ basis
    return pose[:, :, :3, 3] @ target.world[:3, :3].T + target.world[:3, 3]


def leg(points):
    return rr.leg_length(lambda j: points[J(j)])


def test_our_own_skeleton_takes_the_motion_unchanged(walk):
    source, offsets = walk
    target = make_target(offsets, grammar.JOINT_NAMES, legs=1, arms=1, hips=1, identity=True)
    target = rr.Skeleton(target.names, target.parents, target.rest, target.tails)  # object at the origin
    motion = rr.transfer(source, target, {j: j for j in grammar.JOINT_NAMES}, foot_lock=False)
    assert motion.scale == pytest.approx(1.0, abs=1e-12)
    assert np.abs(motion.joints - source.joints).max() < 1e-6
    assert np.abs(blender_heads(target, motion) - source.joints).max() < 1e-6
    local = rr.axis_angle_matrix(np.asarray(grammar.convert_bvh(str(ROOT_TO_EXAMPLES / "cmu_01_01_walk.bvh"))
                                            .clip.rotations))
    assert np.abs(rr.quaternion_matrix(motion.rotations) - local).max() < 1e-6


@pytest.mark.parametrize("foot_lock", [False, True])
def test_a_rig_of_other_proportions_in_centimetres_follows_the_walk(walk, foot_lock):
    source, offsets = walk
    names = tuple(rr.convention_map("mixamo")[j] for j in grammar.JOINT_NAMES)
    names = tuple("mixamorig:" + n for n in names)
    target = make_target(offsets, names, units=100.0, turn=np.pi / 2)
    bone_map, convention = rr.propose_bone_map(target)
    assert convention == "mixamo" and bone_map == dict(zip(grammar.JOINT_NAMES, names))
    motion = rr.transfer(source, target, bone_map, foot_lock=foot_lock)
    heads = blender_heads(target, motion)
    assert np.abs(heads - motion.joints).max() < 1e-6  # the basis says what the module thinks it does
    t_rest = target.world_points(target.heads)
    assert motion.scale == pytest.approx(leg(t_rest) / leg(source.rest))
    errors = rr.retarget_error(source.joints, heads, leg(source.rest), leg(t_rest))
    print("retarget error, % of leg length:", {k: round(v, 2) for k, v in errors.items()}, "lock", foot_lock)
    assert errors["feet"] < (1.0 if foot_lock else 6.0)
    assert errors["hands"] < 15 and errors["head"] < 15
    # bone lengths are the target's: a rig is moved, never stretched
    for j in range(1, 22):
        p = grammar.PARENTS[j]
        rest_len = np.linalg.norm(t_rest[j] - t_rest[p])
        assert np.abs(np.linalg.norm(heads[:, j] - heads[:, p], axis=1) - rest_len).max() < 1e-6


def test_foot_locking_keeps_planted_feet_still(walk):
    source, offsets = walk
    target = make_target(offsets, grammar.JOINT_NAMES)
    planted = np.stack([(source.contacts[:, rr.CONTACT_JOINTS.index(f"{s}_foot")] >= 0.5) |
                        (source.contacts[:, rr.CONTACT_JOINTS.index(f"{s}_ankle")] >= 0.5)
                        for s in ("left", "right")], axis=1)
    assert planted.mean() > 0.4  # a walk has a foot down most of the time
    slide = lambda joints: rr.foot_sliding_cm_s(joints, planted, source.ground, source.fps)  # noqa: E731
    free = rr.transfer(source, target, {j: j for j in grammar.JOINT_NAMES}, foot_lock=False)
    locked = rr.transfer(source, target, {j: j for j in grammar.JOINT_NAMES}, foot_lock=True)
    print(f"toe sliding cm/s: source {slide(source.joints):.2f}, target free {slide(free.joints):.2f}, "
          f"locked {slide(locked.joints):.2f}")
    assert slide(locked.joints) <= 0.5 * slide(free.joints)
    assert slide(locked.joints) <= 1.5 * slide(source.joints)
    # without toe bones only the heel's contact can lock a foot
    no_toes = {j: j for j in grammar.JOINT_NAMES if not j.endswith("_foot")}
    heels = rr.transfer(source, target, no_toes, foot_lock=True)
    ankle_down = np.stack([source.contacts[:, rr.CONTACT_JOINTS.index(f"{s}_ankle")] >= 0.5
                           for s in ("left", "right")], axis=1)
    assert (heels.locked == ankle_down).all() and ankle_down.sum() < planted.sum()
    # keys go the short way: each quaternion on the side of the one before
    assert (np.einsum("tbi,tbi->tb", locked.rotations[1:], locked.rotations[:-1]) >= 0).all()


def test_names_of_other_conventions_and_the_shape_alone_give_the_same_map(walk):
    _, offsets = walk
    truth = {j: j for j in grammar.JOINT_NAMES}
    for convention in ("rigify_metarig", "unreal", "cmu_bvh", "rigify"):
        names = tuple(rr.convention_map(convention)[j] for j in grammar.JOINT_NAMES)
        found, how = rr.propose_bone_map(make_target(offsets, names))
        assert how == convention and found == dict(zip(grammar.JOINT_NAMES, names)), convention
    generic = {"pelvis": "Pelvis", "spine1": "Spine", "spine2": "Chest", "spine3": "UpperChest", "neck": "Neck",
               "head": "Head"}
    for side, tag in (("left", "L"), ("right", "R")):
        generic.update({f"{side}_hip": f"Thigh_{tag}", f"{side}_knee": f"Calf_{tag}", f"{side}_ankle": f"Foot_{tag}",
                        f"{side}_foot": f"Toes_{tag}", f"{side}_collar": f"Clavicle_{tag}",
                        f"{side}_shoulder": f"UpperArm_{tag}", f"{side}_elbow": f"ForeArm_{tag}",
                        f"{side}_wrist": f"Hand_{tag}"})
    generic = tuple(generic[j] for j in grammar.JOINT_NAMES)
    found, how = rr.propose_bone_map(make_target(offsets, generic))
    assert how == "names" and found == dict(zip(grammar.JOINT_NAMES, generic))
    anonymous = tuple(f"Bone.{k:03d}" for k in range(22))
    found, how = rr.propose_bone_map(make_target(offsets, anonymous))
    assert how == "shape"
    assert {j: found.get(j) for j in truth} == dict(zip(grammar.JOINT_NAMES, anonymous))


def with_fingers_and_end_bones(target: rr.Skeleton) -> rr.Skeleton:
    """The target with two finger bones on each hand and an end bone past each toe, as rigs have."""
    names, parents = list(target.names), list(target.parents)
    rest, tails = list(target.rest), list(target.tails)
    for j, tip in ((J("left_wrist"), 0.08), (J("right_wrist"), 0.08), (J("left_foot"), 0.03), (J("right_foot"), 0.03)):
        count = 2 if "wrist" in grammar.JOINT_NAMES[j] else 1
        for k in range(count):
            m = target.rest[j].copy()
            m[:3, 3] = target.tails[j]
            names.append(f"{target.names[j]}_end{k}")
            parents.append(j)
            rest.append(m)
            tails.append(target.tails[j] + (target.tails[j] - target.heads[j]) / np.linalg.norm(
                target.tails[j] - target.heads[j]) * tip * target.world[0, 0] ** -1 + [0, 0.01 * k, 0])
    return rr.Skeleton(names, parents, np.array(rest), np.array(tails), target.world)


def test_the_shape_alone_copes_with_fingers_and_end_bones(walk):
    _, offsets = walk
    anonymous = tuple(f"Bone.{k:03d}" for k in range(22))
    found, how = rr.propose_bone_map(with_fingers_and_end_bones(make_target(offsets, anonymous)))
    assert how == "shape" and {j: found.get(j) for j in grammar.JOINT_NAMES} == dict(zip(grammar.JOINT_NAMES, anonymous))


def test_bad_maps_and_presets_are_clear_errors(walk, tmp_path):
    _, offsets = walk
    target = make_target(offsets, grammar.JOINT_NAMES)
    good = {j: j for j in grammar.JOINT_NAMES}
    with pytest.raises(ValueError, match="no bone for left_knee"):
        rr.check_bone_map({k: v for k, v in good.items() if k != "left_knee"}, target)
    with pytest.raises(ValueError, match="no bone of that name"):
        rr.check_bone_map({**good, "head": "skull"}, target)
    with pytest.raises(ValueError, match="mapped twice"):
        rr.check_bone_map({**good, "head": "neck"}, target)
    with pytest.raises(ValueError, match="not an SMPL-22 joint"):
        rr.check_bone_map({**good, "tail": "head"}, target)
    path = tmp_path / "map.json"
    rr.save_bone_map(str(path), good, rig="test")
    assert rr.load_bone_map(str(path)) == good
    for text, message in (("{", "not JSON"), ('{"format": "x"}', "not a bone-map preset"),
                          (json.dumps({"format": rr.BONE_MAP_FORMAT, "version": 9, "map": {}}), "version 9"),
                          (json.dumps({"format": rr.BONE_MAP_FORMAT, "version": 1, "map": {"tail": "x"}}),
                           "not SMPL-22 joints")):
        path.write_text(text)
        with pytest.raises(ValueError, match=message):
            rr.load_bone_map(str(path))
    with pytest.raises(ValueError, match="expected shape"):
        rr.Skeleton(("a", "b"), (-1, 0), np.tile(np.eye(4), (3, 1, 1)), np.zeros((2, 3)))
    for scale in ([1, 1, -1], [1, 2, 1], [0, 0, 0]):  # mirrored, uneven, flat
        with pytest.raises(ValueError, match="apply its scale"):
            rr.Skeleton(target.names, target.parents, target.rest, target.tails, np.diag(scale + [1]))
    source, _ = walk
    elsewhere = make_target(offsets, grammar.JOINT_NAMES)
    with pytest.raises(ValueError, match="do not hang from the pelvis bone"):
        rr.transfer(source, elsewhere, {**{k: v for k, v in good.items() if k != "spine1"}, "pelvis": "spine1"})
    with pytest.raises(ValueError, match="before its children"):
        rr.Skeleton(("a", "b"), (1, -1), np.tile(np.eye(4), (2, 1, 1)), np.zeros((2, 3)))


def test_rotation_helpers_agree():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3))
    R = rr.axis_angle_matrix(v)
    assert np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max() < 1e-12
    assert np.abs(rr.quaternion_matrix(rr.matrix_quaternion(R)) - R).max() < 1e-12
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    a[0], b[0] = [1, 0, 0], [-1, 0, 0]  # opposite
    a[1], b[1] = [0, 0, 1], [0, 0, 2]  # the same
    turn = rr.rotation_between(a, b)
    got = np.einsum("nij,nj->ni", turn, a / np.linalg.norm(a, axis=1, keepdims=True))
    assert np.abs(got - b / np.linalg.norm(b, axis=1, keepdims=True)).max() < 1e-12
