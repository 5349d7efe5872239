"""Onto the animator's own character: reads a GraMMaR armature's motion and a target armature's
rest into grammar.rig_retarget (where the numerics live), bakes the transferred motion into a new
action on the target, measures what Blender then evaluates (constraints included), and exports
through Blender's own FBX and BVH exporters.

    import grammar_blender
    action = grammar_blender.retarget(bpy.data.objects["walk_armature"], bpy.data.objects["rig"])
    grammar_blender.retarget_report(bpy.data.objects["rig"])  # {"feet": 0.4, ...} per cent of leg length
    grammar_blender.export_motion(bpy.data.objects["rig"], "/tmp/walk.fbx")
"""
from __future__ import annotations

import json

import bpy
import numpy as np

from grammar import rig_retarget as rr

from . import compat
from .scene import CONTACT_JOINTS, JOINT_NAMES, key_channel

MEASURED_FRAMES = 600  # the report measures at most this many frames, from the first
# Blender's FBX exporter, set for a clean import into Unreal, Unity and Maya (README, "Export"):
# bones along +Y with X second (Blender's own), no leaf bones, every frame baked with nothing
# simplified away, the armature itself as no extra node, metres written as FBX centimetres.
FBX_SETTINGS = dict(use_selection=True, object_types={"ARMATURE", "MESH"}, apply_unit_scale=True,
                    apply_scale_options="FBX_SCALE_NONE", global_scale=1.0, axis_forward="-Z", axis_up="Y",
                    add_leaf_bones=False, primary_bone_axis="Y", secondary_bone_axis="X", armature_nodetype="NULL",
                    use_armature_deform_only=False, bake_anim=True, bake_anim_use_all_bones=True,
                    bake_anim_use_nla_strips=False, bake_anim_use_all_actions=False,
                    bake_anim_force_startend_keying=True, bake_anim_step=1.0, bake_anim_simplify_factor=0.0)
BVH_SETTINGS = dict(rotate_mode="NATIVE", root_transform_only=False)  # and global_scale: the object's scale


def check_armature(obj, role: str) -> bpy.types.Object:
    """obj as an armature object, or ValueError naming the role and what came."""
    if obj is None:
        raise ValueError(f"no {role} armature given")
    if isinstance(obj, str):
        found = bpy.data.objects.get(obj)
        if found is None:
            raise ValueError(f"the {role} {obj!r}: there is no object of that name")
        obj = found
    if getattr(obj, "type", None) != "ARMATURE":
        raise ValueError(f"the {role} {obj.name!r} is a {getattr(obj, 'type', type(obj).__name__).lower()}, "
                         "not an armature")
    return obj


def check_source(obj) -> bpy.types.Object:
    obj = check_armature(obj, "source")
    if "grammar_rest_pelvis" not in obj or obj.animation_data is None or obj.animation_data.action is None:
        raise ValueError(f"the source {obj.name!r} is not a GraMMaR result's armature (Reconstruct or import one)")
    return obj


def skeleton_of(obj: bpy.types.Object) -> rr.Skeleton:
    """The armature's rest as a rig_retarget.Skeleton, parents before children."""
    bpy.context.view_layer.update()  # matrix_world after a script's change to the object
    order, stack = [], [b for b in reversed(obj.data.bones) if b.parent is None]
    while stack:  # depth first: every parent before its children
        b = stack.pop()
        order.append(b)
        stack.extend(reversed(b.children))
    index = {b.name: k for k, b in enumerate(order)}
    return rr.Skeleton(names=[b.name for b in order],
                       parents=[index[b.parent.name] if b.parent else -1 for b in order],
                       rest=np.array([np.array(b.matrix_local) for b in order]),
                       tails=np.array([np.array(b.tail_local) for b in order]),
                       world=np.array(obj.matrix_world),
                       constrained=[any(not c.mute for c in obj.pose.bones[b.name].constraints) for b in order])


def source_frames(obj) -> np.ndarray:
    """The scene frames the source's action covers, one per frame."""
    start, end = (int(round(v)) for v in obj.animation_data.action.frame_range)
    return np.arange(start, end + 1, dtype=np.float64)


def _sample(fc, frames: np.ndarray) -> np.ndarray:
    """fc at the frames: its keys as they are when it has one on each of them, else evaluated."""
    n = len(fc.keyframe_points)
    if n == len(frames):
        co = np.empty(2 * n, dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        if np.array_equal(co[0::2], frames.astype(np.float32)):
            return co[1::2].astype(np.float64)
    return np.array([fc.evaluate(f) for f in frames])


def source_motion(obj) -> rr.SourceMotion:
    """The GraMMaR armature's motion (world space), contacts and ground, for rig_retarget."""
    obj = check_source(obj)
    frames = source_frames(obj)
    curves = {(c.data_path, c.array_index): c for c in compat.action_fcurves(obj)}
    T = len(frames)

    def channel(path, index, default):
        fc = curves.get((path, index))
        return _sample(fc, frames) if fc is not None else np.full(T, default)

    quats = np.stack([np.stack([channel(f'pose.bones["{j}"].rotation_quaternion', i, 1.0 if i == 0 else 0.0)
                                for i in range(4)], -1) for j in JOINT_NAMES], 1)
    location = np.stack([channel('pose.bones["pelvis"].location', i, 0.0) for i in range(3)], -1)
    contacts = np.stack([channel(f'pose.bones["{j}"]["contact"]', 0, 0.0) for j in CONTACT_JOINTS], -1)
    rest = np.array([np.array(obj.data.bones[j].head_local) for j in JOINT_NAMES])
    collection = obj.users_collection[0] if obj.users_collection else None
    ground = collection.get("grammar_ground", (0.0, 0.0, 1.0, 0.0)) if collection is not None else (0, 0, 1, 0)
    scene = bpy.context.scene
    return rr.SourceMotion.from_local(rest, rr.quaternion_matrix(quats), rest[0] + location,
                                      world=np.array(obj.matrix_world), ground=np.array(ground, dtype=np.float64),
                                      contacts=contacts, fps=scene.render.fps / scene.render.fps_base)


def proposed_map(target) -> tuple[dict, str]:
    """(a proposed bone map for the target armature, how it was found: a convention's name,
    "names" or "shape")."""
    return rr.propose_bone_map(skeleton_of(check_armature(target, "target")))


def _prepare_rig(target, skeleton: rr.Skeleton, motion: rr.TargetMotion) -> list:
    """Readies the target's pose for the baked keys; returns what was changed, for the report:
    keyed bones in quaternion mode, the unmapped bones between them and the bones above the root
    at rest (the transfer takes their basis as the identity), a Rigify rig's limbs in FK."""
    changed = []
    for name in motion.bones:
        pb = target.pose.bones[name]
        if pb.rotation_mode != "QUATERNION":
            pb.rotation_mode = "QUATERNION"
            changed.append(f"{name}: rotation mode quaternion")
    above, p = [], skeleton.parents[skeleton.index(motion.root)]
    while p >= 0:
        above.append(skeleton.names[p])
        p = skeleton.parents[p]
    for name in list(motion.at_rest) + above:
        pb = target.pose.bones[name]
        pb.location, pb.rotation_quaternion, pb.rotation_euler, pb.scale = (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), (1, 1, 1)
        pb.rotation_axis_angle = (0, 0, 1, 0)
    if motion.at_rest or above:
        changed.append(f"at rest: {', '.join(list(motion.at_rest) + above)}")
    for pb in target.pose.bones:
        if "IK_FK" in pb.keys() and pb["IK_FK"] != 1.0:  # Rigify: 1 is FK (the keyed chain), 0 is IK
            pb["IK_FK"] = 1.0
            changed.append(f"{pb.name}: IK_FK 1 (FK)")
    target.update_tag()
    return changed


def _constrained(target, skeleton: rr.Skeleton, motion: rr.TargetMotion) -> bool:
    """Whether constraints act on the mapped bones' ancestors, so that Blender's pose differs
    from the hierarchy's (a control rig such as a generated Rigify rig)."""
    for name in motion.bones:
        p = skeleton.parents[skeleton.index(name)]
        while p >= 0:
            if skeleton.constrained[p]:
                return True
            p = skeleton.parents[p]
    return False


def _key(fcurves, motion: rr.TargetMotion, frames: np.ndarray) -> dict:
    """The keys of the transfer, a curve per channel: {(bone, "rotation_quaternion" | "location", i): F-curve}."""
    curves = {}
    for k, name in enumerate(motion.bones):
        for i in range(4):
            curves[name, "rotation_quaternion", i] = key_channel(
                fcurves, f'pose.bones["{name}"].rotation_quaternion', i, name, frames, motion.rotations[:, k, i])
    for i in range(3):
        curves[motion.root, "location", i] = key_channel(
            fcurves, f'pose.bones["{motion.root}"].location', i, motion.root, frames, motion.location[:, i])
    return curves


def _rekey(fc, values: np.ndarray) -> None:
    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
    fc.keyframe_points.foreach_get("co", co)
    co[1::2] = values
    fc.keyframe_points.foreach_set("co", co)
    fc.update()


def _follow_constraints(target, skeleton: rr.Skeleton, motion: rr.TargetMotion, curves: dict,
                        frames: np.ndarray) -> None:
    """Re-keys the mapped bones, parents first, from the poses their parents take in Blender
    (constraints included), so each bone's evaluated pose is the transfer's: basis = (parent pose
    @ parent rest^-1 @ rest)^-1 @ pose. One pass over the frames per level of the map."""
    index = {n: k for k, n in enumerate(motion.bones)}
    level = {}
    for name in motion.bones:  # hierarchy order: a mapped ancestor's level is known
        p = skeleton.parents[skeleton.index(name)]
        while p >= 0 and skeleton.names[p] not in index:
            p = skeleton.parents[p]
        level[name] = 0 if p < 0 else level[skeleton.names[p]] + 1
    scene = bpy.context.scene
    current = scene.frame_current
    try:
        for depth in range(max(level.values()) + 1):
            names = [n for n in motion.bones if level[n] == depth]
            parent_pose = np.tile(np.eye(4), (len(frames), len(names), 1, 1))
            for i, f in enumerate(frames):
                scene.frame_set(int(f))
                for k, n in enumerate(names):
                    parent = target.pose.bones[n].parent
                    if parent is not None:
                        parent_pose[i, k] = np.array(parent.matrix)
            for k, n in enumerate(names):
                bone = target.data.bones[n]
                offset = np.linalg.inv(np.array(bone.parent.matrix_local)) @ np.array(bone.matrix_local) \
                    if bone.parent else np.array(bone.matrix_local)
                basis = np.linalg.inv(parent_pose[:, k] @ offset) @ motion.pose[:, index[n]]
                R = basis[:, :3, :3] / np.linalg.norm(basis[:, :3, :3], axis=1, keepdims=True)
                q = rr.short_way(rr.matrix_quaternion(R))
                for c in range(4):
                    _rekey(curves[n, "rotation_quaternion", c], q[:, c])
                if n == motion.root:
                    for c in range(3):
                        _rekey(curves[n, "location", c], basis[:, c, 3])
    finally:
        scene.frame_set(current)


def retarget(source, target, bone_map: dict | None = None, foot_lock: bool = True) -> bpy.types.Action:
    """Carries the GraMMaR armature `source`'s motion onto the armature `target` (objects or
    names): bone_map {SMPL joint: target bone} (None: proposed from the target's bone names, or
    its hierarchy's shape), foot_lock to keep planted feet still by the source's contact curves.
    The result is a new action `<target>_<source>` on the target, one key per frame, linear, on
    the mapped bones; on a control rig (constraints above the mapped bones, as in a generated
    Rigify rig) the keys are solved against Blender's own evaluation. The map, the way it was found,
    what was changed on the rig and the retarget report are stored on the target (retarget_report).
    Raises ValueError for an object that is not an armature or a map that cannot move the legs."""
    source, target = check_source(source), check_armature(target, "target")
    if source == target:
        raise ValueError(f"the source and the target are the same armature ({source.name!r})")
    skeleton = skeleton_of(target)
    how = "given"
    if bone_map is None:
        bone_map, how = rr.propose_bone_map(skeleton)
    bone_map = rr.check_bone_map(bone_map, skeleton)
    root = target.data.bones[bone_map["pelvis"]]
    if root.parent is not None and root.use_connect:
        raise ValueError(f"the pelvis bone {root.name!r} is connected to its parent {root.parent.name!r}, so it cannot "
                         "move; map the pelvis to a bone that can (or disconnect it)")
    motion_in = source_motion(source)
    motion = rr.transfer(motion_in, skeleton, bone_map, foot_lock=foot_lock)
    previous = target.animation_data.action if target.animation_data else None
    changed = _prepare_rig(target, skeleton, motion)
    frames = source_frames(source)
    action, fcurves = compat.new_action(target, f"{target.name}_{source.name}")
    try:
        curves = _key(fcurves, motion, frames)
        if _constrained(target, skeleton, motion):
            _follow_constraints(target, skeleton, motion, curves, frames)
            changed.append("keys solved against the rig's constraints")
        report = measure(source, target, skeleton, motion_in, bone_map, foot_lock)
    except Exception:  # no half-written action is left behind
        target.animation_data.action = previous
        bpy.data.actions.remove(action)
        raise
    target["grammar_bone_map"] = json.dumps(bone_map)
    target["grammar_bone_map_found_by"] = how
    target["grammar_source"] = source.name
    target["grammar_rig_changes"] = "; ".join(changed)
    target["grammar_retarget_report"] = json.dumps(report)
    return action


def evaluated_heads(target, names, frames) -> np.ndarray:
    """World heads (len(frames) x len(names) x 3) of the target's bones as Blender evaluates
    them (constraints and drivers included) at the scene frames."""
    scene = bpy.context.scene
    current = scene.frame_current
    out = np.empty((len(frames), len(names), 3))
    try:
        for i, f in enumerate(frames):
            scene.frame_set(int(f))
            m = np.array(target.matrix_world)
            for k, name in enumerate(names):
                out[i, k] = m[:3, :3] @ np.array(target.pose.bones[name].head) + m[:3, 3]
    finally:
        scene.frame_set(current)
    return out


def measure(source, target, skeleton: rr.Skeleton, motion_in: rr.SourceMotion, bone_map: dict,
            foot_lock: bool) -> dict:
    """The retarget report: feet, toes, hands and head against the source (per cent of leg length,
    relative to the hips), the toes' sliding in planted frames (cm/s) of the source, of the target
    without locking and of the target as baked, over the first MEASURED_FRAMES frames."""
    frames = source_frames(source)[:MEASURED_FRAMES]
    T = len(frames)
    mapped = [j for j in JOINT_NAMES if j in bone_map]
    heads = evaluated_heads(target, [bone_map[j] for j in mapped], frames)
    joints = np.full((T, 22, 3), np.nan)
    joints[:, [JOINT_NAMES.index(j) for j in mapped]] = heads
    s_joints = motion_in.joints[:T]
    t_rest = skeleton.world_points(skeleton.heads)
    t_leg = rr.leg_length(lambda j: t_rest[skeleton.index(bone_map[j])])
    s_leg = rr.leg_length(lambda j: motion_in.rest[JOINT_NAMES.index(j)])
    report = {"frames": T, **rr.retarget_error(s_joints, joints, s_leg, t_leg)}
    if motion_in.contacts is not None:
        c = motion_in.contacts[:T]
        planted = np.stack([(c[:, CONTACT_JOINTS.index(f"{s}_foot")] >= rr.CONTACT_THRESHOLD) |
                            (c[:, CONTACT_JOINTS.index(f"{s}_ankle")] >= rr.CONTACT_THRESHOLD)
                            for s in ("left", "right")], axis=1)
        free = rr.transfer(motion_in, skeleton, bone_map, foot_lock=False).joints[:T]
        slide = lambda j: rr.foot_sliding_cm_s(j, planted, motion_in.ground, motion_in.fps)  # noqa: E731
        report.update(sliding_source=slide(s_joints), sliding_unlocked=slide(free), sliding_target=slide(joints),
                      foot_lock=bool(foot_lock))
    return report


def retarget_report(target) -> dict:
    """The report of the target's last retarget (measure()), {} if it has none."""
    target = check_armature(target, "target")
    return json.loads(target["grammar_retarget_report"]) if "grammar_retarget_report" in target else {}


def report_lines(report: dict) -> list:
    """The report as (label, value) rows for the panel's table and the operator's message."""
    rows = []
    for key, label in (("feet", "Feet"), ("toes", "Toes"), ("hands", "Hands"), ("head", "Head")):
        if report.get(key) is not None:
            rows.append((f"{label} error", f"{report[key]:.1f}% of leg"))
    for key, label in (("sliding_source", "Sliding, source"), ("sliding_unlocked", "Sliding, no lock"),
                       ("sliding_target", "Sliding, target")):
        if report.get(key) is not None:
            rows.append((label, f"{report[key]:.1f} cm/s"))
    return rows


def export_motion(obj, filepath: str, frame_start: int | None = None, frame_end: int | None = None) -> str:
    """Writes the armature obj (and the meshes it deforms, for FBX) with its action through
    Blender's FBX (.fbx) or BVH (.bvh) exporter, with FBX_SETTINGS / BVH_SETTINGS; frames default
    to the action's. FBX keeps the object's transform; BVH, which has no objects, holds the
    armature in its own axes, scaled to metres by the object's scale. The selection is put back
    afterwards. Returns filepath."""
    obj = check_armature(obj, "exported")
    path = bpy.path.abspath(filepath)
    kind = path.lower().rsplit(".", 1)[-1]
    if kind not in ("fbx", "bvh"):
        raise ValueError(f"{filepath}: export writes .fbx or .bvh, not .{kind}")
    context = bpy.context
    if obj.animation_data and obj.animation_data.action:
        first, last = (int(round(v)) for v in obj.animation_data.action.frame_range)
    else:
        first, last = context.scene.frame_start, context.scene.frame_end
    first = first if frame_start is None else frame_start
    last = last if frame_end is None else frame_end
    selected = [o for o in context.view_layer.objects if o.select_get()]
    active = context.view_layer.objects.active
    scene = context.scene
    saved_range = (scene.frame_start, scene.frame_end)
    try:
        for o in context.view_layer.objects:
            o.select_set(o == obj or (o.parent == obj and o.type == "MESH"))
        context.view_layer.objects.active = obj
        if kind == "fbx":
            scene.frame_start, scene.frame_end = first, last
            result = bpy.ops.export_scene.fbx(filepath=path, **FBX_SETTINGS)
        else:
            # BVH has no object: the armature is written in its own axes, at the object's scale (metres)
            scale = float(np.cbrt(abs(np.linalg.det(np.array(obj.matrix_world)[:3, :3]))))
            result = bpy.ops.export_anim.bvh(filepath=path, frame_start=first, frame_end=last, global_scale=scale,
                                             **BVH_SETTINGS)
    finally:
        scene.frame_start, scene.frame_end = saved_range
        for o in context.view_layer.objects:
            o.select_set(o in selected)
        context.view_layer.objects.active = active
    if result != {"FINISHED"}:
        raise RuntimeError(f"Blender's {kind.upper()} exporter did not finish ({result})")
    return path
