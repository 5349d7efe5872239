"""Retargeting onto an animator's rig, foot locking and FBX / BVH export, in the running Blender.

The rigs: Rigify's basic human metarig (the rigify add-on ships with Blender), the rig Rigify
generates from it (a control rig: the keys go on its FK controls and its deform bones must follow),
a Mixamo-named armature built here in centimetres under a 0.01-scaled, turned object, and the same
armature with meaningless names, which the user maps by hand through the API.
Measures (the add-on's report, from Blender's own evaluation): the feet's error relative to the
hips in units of leg length, at most 3% (the issue's bound); toe sliding on the target at most 1.5x
the source's. Round trips: 1 mm, the issue's bound.
"""
from __future__ import annotations

import addon_utils
import bpy
import numpy as np
import pytest

from conftest import clear_scene

FEET_BOUND = 3.0  # per cent of leg length
SLIDING_RATIO = 1.5
MIXAMO = {"spine": "Hips", "spine.001": "Spine", "spine.002": "Spine1", "spine.003": "Spine2", "spine.004": "Neck",
          "spine.006": "Head"}
for _side, _word in (("L", "Left"), ("R", "Right")):
    MIXAMO.update({f"shoulder.{_side}": f"{_word}Shoulder", f"upper_arm.{_side}": f"{_word}Arm",
                   f"forearm.{_side}": f"{_word}ForeArm", f"hand.{_side}": f"{_word}Hand",
                   f"thigh.{_side}": f"{_word}UpLeg", f"shin.{_side}": f"{_word}Leg", f"foot.{_side}": f"{_word}Foot",
                   f"toe.{_side}": f"{_word}ToeBase"})


@pytest.fixture(scope="module")
def scene_with_source(addon, walk):
    """An empty scene holding the walk's result, its armature the source."""
    clear_scene()
    addon_utils.enable("rigify", default_set=True)
    collection = addon.import_result(walk["fit"], name="walk")
    yield collection.objects["walk_armature"]
    clear_scene()


def active(obj):
    for o in bpy.context.view_layer.objects:
        o.select_set(o == obj)
    bpy.context.view_layer.objects.active = obj


def metarig(location=(1.0, 0.0, 0.0)) -> bpy.types.Object:
    before = set(bpy.data.objects)
    bpy.ops.object.armature_basic_human_metarig_add()
    (obj,) = set(bpy.data.objects) - before
    bpy.ops.object.mode_set(mode="OBJECT")
    obj.location = location
    return obj


def renamed_rig(names: dict, unit_scale: float = 100.0) -> bpy.types.Object:
    """The metarig cut to the bones in `names`, renamed, its bones `unit_scale` times larger under
    an object scaled by 1 / unit_scale and turned 90 degrees about z (a rig in centimetres)."""
    obj = metarig(location=(-1.0, 0.0, 0.0))
    active(obj)
    bpy.ops.object.mode_set(mode="EDIT")
    bones = obj.data.edit_bones
    bones["spine.006"].use_connect = False
    bones["spine.006"].parent = bones["spine.004"]
    for b in list(bones):
        if b.name not in names:
            bones.remove(b)
    ends = [(b, b.head * unit_scale, b.tail * unit_scale) for b in bones]  # a connected child shares its head
    for b, head, tail in ends:
        b.head, b.tail = head, tail
    for b in list(bones):
        b.name = names[b.name]
    bpy.ops.object.mode_set(mode="OBJECT")
    obj.scale = (1 / unit_scale,) * 3
    obj.rotation_euler = (0.0, 0.0, np.pi / 2)
    obj.data.pose_position = "POSE"
    return obj


def check_report(addon, target):
    report = addon.retarget_report(target)
    print(f"{target.name}: " + ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}"
                                         for k, v in report.items()))
    assert report["frames"] > 100
    assert report["feet"] <= FEET_BOUND
    assert report["hands"] is not None and report["head"] is not None  # reported beside the feet
    assert report["sliding_target"] <= SLIDING_RATIO * report["sliding_source"]
    return report


def test_a_rigify_metarig_takes_the_walk(addon, scene_with_source):
    rig = metarig()
    bone_map, how = addon.proposed_map(rig)
    assert how == "rigify_metarig" and bone_map["left_hip"] == "thigh.L" and bone_map["head"] == "spine.006"
    action = addon.retarget(scene_with_source, rig)
    assert rig.animation_data.action == action and action.name == f"{rig.name}_walk_armature"
    check_report(addon, rig)


def test_a_generated_rigify_rig_moves_its_deform_bones(addon, scene_with_source):
    meta = metarig(location=(2.0, 0.0, 0.0))
    active(meta)
    before = set(bpy.data.objects)
    assert bpy.ops.pose.rigify_generate() == {"FINISHED"}
    rig = next(o for o in set(bpy.data.objects) - before if o.type == "ARMATURE")
    bone_map, how = addon.proposed_map(rig)
    assert how == "rigify" and bone_map["left_knee"] == "shin_fk.L"
    # through the operator, as a script or `blender -b` calls it
    assert bpy.ops.grammar.retarget(source=scene_with_source.name, target=rig.name) == {"FINISHED"}
    check_report(addon, rig)
    assert rig.pose.bones["thigh_parent.L"]["IK_FK"] == 1.0  # the FK chain, which the keys drive
    # what deforms the mesh follows the keyed controls
    pairs = [("thigh_fk.L", "DEF-thigh.L"), ("shin_fk.L", "DEF-shin.L"), ("foot_fk.L", "DEF-foot.L"),
             ("hand_fk.R", "DEF-hand.R"), ("head", "DEF-spine.006")]
    heads = addon.rig.evaluated_heads(rig, [n for pair in pairs for n in pair], [1, 50, 100])
    assert np.abs(heads[:, 0::2] - heads[:, 1::2]).max() < 1e-3


def test_a_mixamo_rig_in_centimetres_takes_the_walk(addon, scene_with_source):
    rig = renamed_rig({k: "mixamorig:" + v for k, v in MIXAMO.items()})
    bone_map, how = addon.proposed_map(rig)
    assert how == "mixamo" and bone_map["left_ankle"] == "mixamorig:LeftFoot" and len(bone_map) == 22
    addon.retarget(scene_with_source, rig)
    check_report(addon, rig)


def test_a_rig_without_names_is_mapped_by_hand(addon, scene_with_source):
    anonymous = {k: f"Bone.{i:03d}" for i, k in enumerate(MIXAMO)}
    rig = renamed_rig(anonymous)
    by_hand = {joint: anonymous[{v: k for k, v in MIXAMO.items()}[bone]]
               for joint, bone in addon.proposed_map(renamed_rig({k: v for k, v in MIXAMO.items()}))[0].items()}
    addon.retarget(scene_with_source, rig, bone_map=by_hand)
    check_report(addon, rig)
    assert rig["grammar_bone_map_found_by"] == "given"


def test_bad_targets_and_maps_are_reports_not_tracebacks(addon, scene_with_source, capfd):
    mesh = bpy.data.objects.new("not_a_rig", bpy.data.meshes.new("not_a_rig"))
    bpy.context.scene.collection.objects.link(mesh)
    with pytest.raises(ValueError, match="'not_a_rig' is a mesh, not an armature"):
        addon.retarget(scene_with_source, mesh)
    with pytest.raises(RuntimeError, match="not an armature"):  # the operator's ERROR report
        bpy.ops.grammar.retarget(source=scene_with_source.name, target="not_a_rig")
    with pytest.raises(RuntimeError, match="no object of that name"):
        bpy.ops.grammar.retarget(source=scene_with_source.name, target="nobody")
    rig = metarig()
    bone_map = dict(addon.proposed_map(rig)[0])
    del bone_map["right_knee"]
    with pytest.raises(ValueError, match="no bone for right_knee"):
        addon.retarget(scene_with_source, rig, bone_map=bone_map)
    with pytest.raises(ValueError, match="not a GraMMaR result's armature"):
        addon.retarget(rig, scene_with_source)
    s = bpy.context.scene.grammar
    s.retarget_source, s.retarget_target = scene_with_source, rig
    assert bpy.ops.grammar.propose_bone_map() == {"FINISHED"}
    assert len(s.bone_map) == 22 and {i.joint: i.bone for i in s.bone_map}["left_hip"] == "thigh.L"
    next(i for i in s.bone_map if i.joint == "left_ankle").bone = ""
    with pytest.raises(RuntimeError, match="no bone for left_ankle"):
        bpy.ops.grammar.retarget()
    assert rig.animation_data is None or rig.animation_data.action is None  # nothing half-written


def test_bone_map_presets_round_trip(addon, scene_with_source, tmp_path):
    rig = metarig()
    s = bpy.context.scene.grammar
    s.retarget_target = rig
    bpy.ops.grammar.propose_bone_map()
    next(i for i in s.bone_map if i.joint == "head").bone = "spine.005"  # an edit by hand
    path = str(tmp_path / "metarig_map.json")
    assert bpy.ops.grammar.save_bone_map(filepath=path) == {"FINISHED"}
    bpy.ops.grammar.propose_bone_map()
    assert bpy.ops.grammar.load_bone_map(filepath=path) == {"FINISHED"}
    assert {i.joint: i.bone for i in s.bone_map}["head"] == "spine.005"
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(RuntimeError, match="not a bone-map preset"):
        bpy.ops.grammar.load_bone_map(filepath=str(tmp_path / "bad.json"))


def world_heads(addon, obj, names, frames):
    return addon.rig.evaluated_heads(obj, names, frames)


def imported_heads(addon, path, kind, names, frames, first):
    """The bones' world heads at the frames after Blender imports the file into the scene. Debian's
    Blender 3.4 cannot import BVH under Python 3.11 (its importer opens files with mode 'rU'):
    there the file is read by grammar.read_bvh and its forward kinematics instead."""
    before = set(bpy.data.objects)
    if kind == "fbx":  # the importer's default puts the first key one frame later (anim_offset 1)
        assert bpy.ops.import_scene.fbx(filepath=path, automatic_bone_orientation=False, anim_offset=0.0) == {"FINISHED"}
    else:
        try:
            bpy.ops.import_anim.bvh(filepath=path, global_scale=1.0, frame_start=first, use_fps_scale=False,
                                    rotate_mode="NATIVE", axis_forward="Y", axis_up="Z")
        except RuntimeError as e:
            if "'rU'" not in str(e):
                raise
            import grammar
            motion = grammar.read_bvh(path)
            positions = np.asarray(grammar.bvh_forward_kinematics(motion)[0])
            return positions[np.asarray(frames) - first][:, [motion.joint_names.index(n) for n in names]]
    back = next(o for o in set(bpy.data.objects) - before if o.type == "ARMATURE")
    assert {b.name for b in back.data.bones} >= set(names)
    return world_heads(addon, back, names, frames)


@pytest.mark.parametrize("kind", ["fbx", "bvh"])
def test_export_and_import_keep_the_joints(addon, scene_with_source, tmp_path, kind):
    rig = renamed_rig({k: "mixamorig:" + v for k, v in MIXAMO.items()})
    addon.retarget(scene_with_source, rig)
    for obj in (scene_with_source, rig):
        path = str(tmp_path / f"{obj.name}.{kind}")
        assert addon.export_motion(obj, path) == path
        names = [b.name for b in obj.data.bones]
        first, last = (int(v) for v in obj.animation_data.action.frame_range)
        frames = list(range(first, last + 1, 7))
        got = imported_heads(addon, path, kind, names, frames, first)
        expected = world_heads(addon, obj, names, frames)
        if kind == "bvh":  # no object in a BVH: the armature's own axes, in metres
            M = np.array(obj.matrix_world)
            scale = np.cbrt(np.linalg.det(M[:3, :3]))
            expected = (expected - M[:3, 3]) @ (M[:3, :3] / scale)
        error = np.linalg.norm(got - expected, axis=2)
        print(f"{kind} round trip of {obj.name}: {error.max() * 1000:.3f} mm")
        assert error.max() < 1e-3
