"""What a reconstruction puts into the scene: objects, bones, keys, the motion itself, the ground, BVH export."""
# Tolerances: 1e-6 for values stored as float32 custom properties and F-curves; 1e-3 m for bone
# heads read back through Blender's float32 matrices (2e-3 after a BVH export's 6 digits); 2 cm
# for a planted sole above the ground (the fit's contact cleanup, 4 mm, plus the foot bone's own
# geometry); a walk has a foot down in more than half its frames.
from __future__ import annotations


import bpy
import numpy as np
import pytest

from conftest import clear_scene

PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)


def grammar_objects():
    return sorted(o.name for o in bpy.data.objects)


def fcurves_of(addon, obj):
    return addon.compat.action_fcurves(obj)


def bone_heads(arm, frames):
    """World positions of the 22 bone heads (T x 22 x 3, SMPL joint order) at the given scene frames."""
    import grammar
    scene = bpy.context.scene
    out = np.empty((len(frames), 22, 3))
    for i, f in enumerate(frames):
        scene.frame_set(int(f))
        m = np.array(arm.matrix_world)
        for j, name in enumerate(grammar.JOINT_NAMES):
            out[i, j] = m[:3, :3] @ np.array(arm.pose.bones[name].head) + m[:3, 3]
    return out


@pytest.fixture(scope="module")
def reconstructed(addon, walk):
    """The noisy walk reconstructed through the operator, as a script calls it."""
    clear_scene()
    assert bpy.ops.grammar.reconstruct(filepath=walk["npz"], quality="DRAFT", name="walk") == {"FINISHED"}
    collection = bpy.data.collections["walk"]
    yield collection
    clear_scene()


def test_the_scene_holds_a_named_armature_body_and_ground(reconstructed, grammar):
    names = sorted(o.name for o in reconstructed.objects)
    assert names == ["walk_armature", "walk_body", "walk_ground"]
    arm = reconstructed.objects["walk_armature"]
    assert sorted(b.name for b in arm.data.bones) == sorted(grammar.JOINT_NAMES)
    for j, name in enumerate(grammar.JOINT_NAMES):
        b = arm.data.bones[name]
        assert (b.parent.name if b.parent else None) == (grammar.JOINT_NAMES[PARENTS[j]] if j else None)
        # identity rest orientation: the file's rotations are the pose bones' quaternions as they are
        assert np.allclose(np.array(b.matrix_local)[:3, :3], np.eye(3), atol=1e-6), b.name
    body = reconstructed.objects["walk_body"]
    assert body.parent == arm and body.modifiers["Armature"].object == arm
    assert {g.name for g in body.vertex_groups} <= set(grammar.JOINT_NAMES)


def test_every_channel_has_a_key_per_frame(reconstructed, addon, walk):
    arm = reconstructed.objects["walk_armature"]
    T = len(walk["noisy"])
    curves = fcurves_of(addon, arm)
    paths = {(c.data_path, c.array_index) for c in curves}
    assert len(curves) == 3 + 22 * 4 + 22 * 2 + 9 == len(paths)
    assert ('pose.bones["pelvis"].location', 2) in paths
    assert ('pose.bones["left_foot"]["contact"]', 0) in paths
    for c in curves:
        assert len(c.keyframe_points) == T, c.data_path
        frames = np.empty(2 * T)
        c.keyframe_points.foreach_get("co", frames)
        assert np.array_equal(frames[0::2], np.arange(1, T + 1))
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end, scene.render.fps) == (1, T, 30)


def test_the_operator_gives_the_api_result_bone_for_bone(reconstructed, walk):
    """Pelvis trajectory within 1 mm of the result file's, and so is every other joint."""
    result = np.load(walk["fit"])
    arm = reconstructed.objects["walk_armature"]
    T = len(result["trans"])
    heads = bone_heads(arm, np.arange(1, T + 1))
    assert np.abs(heads[:, 0] - result["trans"]).max() < 1e-3
    assert np.linalg.norm(heads - result["joints"], axis=2).max() < 1e-3


TOE_CLEARANCE = 0.02  # m: a toe joint rests this far above the floor (the training data's floors)


def test_feet_in_contact_are_on_the_ground_mesh(reconstructed, walk, grammar):
    """Where a toe's contact probability is over 0.5, its sole (the toe joint less its 2 cm
    clearance) is within 2 cm of the ground mesh."""
    arm = reconstructed.objects["walk_armature"]
    ground = reconstructed.objects["walk_ground"]
    corners = np.array([ground.matrix_world @ v.co for v in ground.data.vertices])
    normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
    normal /= np.linalg.norm(normal)
    result = np.load(walk["fit"])
    T = len(result["trans"])
    heads = bone_heads(arm, np.arange(1, T + 1))
    checked = 0
    for side in ("left", "right"):
        j = grammar.JOINT_NAMES.index(f"{side}_foot")
        touching = result["contacts"][:, grammar.CONTACT_JOINT_NAMES.index(f"{side}_foot")] > 0.5
        sole = (heads[touching, j] - corners[0]) @ normal - TOE_CLEARANCE
        checked += touching.sum()
        assert np.abs(sole).max() < 0.02, f"{side} foot: {np.abs(sole).max():.3f} m from the ground"
    assert checked > 0.5 * T  # a walk has a foot down most of the time


def test_contacts_and_ground_distances_are_animated_properties(reconstructed, addon, walk, grammar):
    arm = reconstructed.objects["walk_armature"]
    result = np.load(walk["fit"])
    curves = {(c.data_path, c.array_index): c for c in fcurves_of(addon, arm)}
    c = curves[('pose.bones["left_foot"]["contact"]', 0)]
    k = grammar.CONTACT_JOINT_NAMES.index("left_foot")
    values = [c.evaluate(f + 1) for f in range(len(result["trans"]))]
    assert np.allclose(values, result["contacts"][:, k], atol=1e-6)
    d = curves[('pose.bones["right_ankle"]["ground_distance"]', 0)]
    j = grammar.JOINT_NAMES.index("right_ankle")
    assert np.allclose([d.evaluate(f + 1) for f in range(10)], result["interaction"][:10, j, 0], atol=1e-6)
    bpy.context.scene.frame_set(5)
    assert arm.pose.bones["left_foot"]["contact"] == pytest.approx(result["contacts"][4, k], abs=1e-6)


def test_blenders_bvh_exporter_writes_the_result(reconstructed, walk, grammar, tmp_path):
    arm = reconstructed.objects["walk_armature"]
    for o in bpy.context.view_layer.objects:
        o.select_set(o == arm)
    bpy.context.view_layer.objects.active = arm
    path = tmp_path / "walk.bvh"
    T = len(walk["noisy"])
    assert bpy.ops.export_anim.bvh(filepath=str(path), frame_start=1, frame_end=T) == {"FINISHED"}
    motion = grammar.read_bvh(str(path))
    assert set(grammar.JOINT_NAMES) <= set(motion.joint_names)
    assert motion.num_frames == T
    positions = np.asarray(grammar.bvh_forward_kinematics(motion)[0])
    order = [motion.joint_names.index(name) for name in grammar.JOINT_NAMES]
    assert np.linalg.norm(positions[:, order] - np.load(walk["fit"])["joints"], axis=2).max() < 2e-3


def test_the_preview_renders_front_and_side(reconstructed, addon, tmp_path):
    path = tmp_path / "preview.png"
    addon.render_preview(reconstructed, str(path), size=(160, 180))
    image = bpy.data.images.load(str(path))
    try:
        assert tuple(image.size) == (320, 180)
        pixels = np.empty(320 * 180 * 4, dtype=np.float32)
        image.pixels.foreach_get(pixels)
        rgb = pixels.reshape(180, 320, 4)[..., :3]
        # the body's skin colour shows in both halves
        skin = (rgb[..., 0] > rgb[..., 2] + 0.1)
        assert skin[:, :160].sum() > 50 and skin[:, 160:].sum() > 50
    finally:
        bpy.data.images.remove(image)
