"""Writes a fitted motion into the scene: one collection holding an SMPL-22 armature with its
action, a body mesh skinned to it, the ground plane and, for a fit of 2D keypoints, the camera.

Every rest bone has the identity orientation (head to tail along +Y, roll 0), so a file's local
axis-angle rotation is the pose bone's quaternion as it is and the pelvis bone's location is the
file's `trans` less its rest head. Keys are written a whole F-curve at a time
(`keyframe_points.add` + `foreach_set`), linear, one per frame.
"""
from __future__ import annotations

import math

import bpy
import numpy as np

from . import compat

JOINT_NAMES = ("pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
               "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
               "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist")
PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
CONTACT_JOINTS = ("pelvis", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_foot", "right_foot",
                  "left_wrist", "right_wrist")
LINEAR = 1  # the KEYFRAME interpolation enum's LINEAR, for foreach_set

# Radius (m) of the body mesh's limb from a joint's parent to it, by the child joint.
_LIMB_RADIUS = {"left_hip": 0.075, "right_hip": 0.075, "spine1": 0.11, "left_knee": 0.07, "right_knee": 0.07,
                "spine2": 0.12, "left_ankle": 0.05, "right_ankle": 0.05, "spine3": 0.13, "left_foot": 0.045,
                "right_foot": 0.045, "neck": 0.06, "left_collar": 0.06, "right_collar": 0.06, "head": 0.05,
                "left_shoulder": 0.06, "right_shoulder": 0.06, "left_elbow": 0.05, "right_elbow": 0.05,
                "left_wrist": 0.04, "right_wrist": 0.04}


def rest_positions(offsets: np.ndarray) -> np.ndarray:
    """Rest joint positions (22 x 3) from the offsets, moved so the lowest joint is at z = 0."""
    rest = np.zeros((22, 3))
    for j in range(1, 22):
        rest[j] = rest[PARENTS[j]] + offsets[j]
    rest[:, 2] -= rest[:, 2].min()
    return rest


def quaternions(axis_angle: np.ndarray) -> np.ndarray:
    """(w, x, y, z) for axis-angle vectors (T x 3), each frame on the side of the one before so
    that interpolating between keys never turns the long way round."""
    angle = np.linalg.norm(axis_angle, axis=-1, keepdims=True)
    safe = np.where(angle > 1e-12, angle, 1.0)
    q = np.concatenate([np.cos(angle / 2), axis_angle / safe * np.sin(angle / 2)], axis=-1)
    q[angle[:, 0] <= 1e-12] = (1.0, 0.0, 0.0, 0.0)
    flips = np.cumsum(np.einsum("ti,ti->t", q[1:], q[:-1]) < 0) % 2
    q[1:][flips == 1] *= -1
    return q


def key_channel(fcurves, data_path: str, index: int, group: str, frames: np.ndarray, values: np.ndarray):
    """One F-curve with a linear key per frame, written in one go."""
    fc = compat.new_fcurve(fcurves, data_path, index, group)
    n = len(frames)
    fc.keyframe_points.add(n)
    co = np.empty(2 * n, dtype=np.float32)
    co[0::2] = frames
    co[1::2] = values
    fc.keyframe_points.foreach_set("co", co)
    fc.keyframe_points.foreach_set("interpolation", np.full(n, LINEAR, dtype=np.int32))
    fc.update()
    return fc


def write_result(result, scene: bpy.types.Scene, name: str, frame_start: int = 1,
                 view_layer: bpy.types.ViewLayer | None = None, video: str = "", body=None) -> bpy.types.Collection:
    """Adds a collection `name` to the scene with the armature `<name>_armature` (action
    `<name>_action`, bone shapes in the hidden `<name>_widgets`), the body `<name>_body`, the
    ground `<name>_ground` and, where the result has one, the camera `<name>_camera` (the
    scene's camera from then on, its resolution the scene's, `video` behind it); result frame k
    is scene frame frame_start + k; body, a grammar.body_model.BodyMesh from the user's own model
    file, replaces the low-poly body. Sets the scene's frame rate and range. Returns the collection."""
    T = result.num_frames
    collection = bpy.data.collections.new(name)
    scene.collection.children.link(collection)
    armature = _armature(result, collection, name, view_layer or bpy.context.view_layer)
    _animate(armature, result, name, frame_start)
    if body is None:
        _body(armature, result, collection, name)
    else:
        model_body(armature, body, collection, name)
    _ground(result, collection, name)
    if getattr(result, "camera_R", None) is not None:
        _camera(result, scene, collection, name, video)
        collection["grammar_video"] = video
    collection["grammar_prior"] = result.prior
    collection["grammar_ground"] = [float(v) for v in result.ground]
    collection["grammar_fps"] = float(result.fps)
    collection["grammar_frame_start"] = int(frame_start)

    fps = max(1, int(round(result.fps)))
    scene.render.fps = fps
    scene.render.fps_base = fps / result.fps
    scene.frame_start = frame_start
    scene.frame_end = frame_start + T - 1
    scene.frame_set(frame_start)
    return collection


def write_track(joints: np.ndarray, fps: float, scene: bpy.types.Scene, name: str,
                frame_start: int = 1) -> bpy.types.Collection:
    """A collection `name` with an animated empty per joint (`<name>_<joint>`), keyed where the
    joint was seen; sets the scene's frame range to the track's if it is shorter."""
    collection = bpy.data.collections.new(name)
    scene.collection.children.link(collection)
    frames = frame_start + np.arange(len(joints), dtype=np.float64)
    for j, joint in enumerate(JOINT_NAMES):
        obj = bpy.data.objects.new(f"{name}_{joint}", None)
        obj.empty_display_type = "SPHERE"
        obj.empty_display_size = 0.02
        collection.objects.link(obj)
        seen = np.isfinite(joints[:, j]).all(axis=1)
        if not seen.any():
            continue
        _, fcurves = compat.new_action(obj, f"{name}_{joint}_action")
        for i in range(3):
            key_channel(fcurves, "location", i, joint, frames[seen], joints[seen, j, i])
    fps_int = max(1, int(round(fps)))
    scene.render.fps, scene.render.fps_base = fps_int, fps_int / fps
    scene.frame_start = frame_start
    scene.frame_end = max(scene.frame_end, frame_start + len(joints) - 1)
    return collection


def _armature(result, collection, name: str, view_layer) -> bpy.types.Object:
    data = bpy.data.armatures.new(f"{name}_skeleton")
    obj = bpy.data.objects.new(f"{name}_armature", data)
    obj.show_in_front = True
    collection.objects.link(obj)
    rest = rest_positions(np.asarray(result.offsets))
    children = {j: [c for c in range(22) if PARENTS[c] == j] for j in range(22)}

    previous_active = view_layer.objects.active
    view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        bones = []
        for j, joint in enumerate(JOINT_NAMES):
            b = data.edit_bones.new(joint)
            lengths = [np.linalg.norm(result.offsets[c]) for c in children[j]] or [np.linalg.norm(result.offsets[j])]
            length = float(np.clip(0.5 * np.mean(lengths), 0.03, 0.2))
            b.head = rest[j]
            b.tail = rest[j] + np.array([0.0, length, 0.0])  # +Y, roll 0: the identity rest orientation
            b.roll = 0.0
            if PARENTS[j] >= 0:
                b.parent = bones[PARENTS[j]]
            bones.append(b)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    view_layer.objects.active = previous_active if previous_active is not None else obj
    widgets = _widgets(rest, children, collection, name)
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
        pb.custom_shape = widgets[pb.name]
        pb.use_custom_shape_bone_size = False
    obj["grammar_rest_pelvis"] = [float(v) for v in rest[0]]
    return obj


def key_pose(obj, fcurves, trans: np.ndarray, rotations: np.ndarray, frames: np.ndarray) -> None:
    """Keys the pelvis location (trans T x 3, less its rest head) and the 22 bones' quaternions
    (from axis-angle rotations T x 22 x 3) on the given frames: 91 F-curves."""
    location = trans - np.asarray(obj["grammar_rest_pelvis"])
    for i in range(3):
        key_channel(fcurves, 'pose.bones["pelvis"].location', i, "pelvis", frames, location[:, i])
    for j, joint in enumerate(JOINT_NAMES):
        q = quaternions(rotations[:, j])
        for i in range(4):
            key_channel(fcurves, f'pose.bones["{joint}"].rotation_quaternion', i, joint, frames, q[:, i])


def _widgets(rest: np.ndarray, children: dict, collection, name: str) -> dict:
    """A custom bone shape per bone (a line from its joint to each child joint, or on past a
    leaf joint), so the identity-oriented bones are drawn along the limbs. They live in the
    hidden collection `<name>_widgets`."""
    holder = bpy.data.collections.new(f"{name}_widgets")
    collection.children.link(holder)
    holder.hide_viewport = holder.hide_render = True
    shapes = {}
    for j, joint in enumerate(JOINT_NAMES):
        if children[j]:
            ends = [rest[c] - rest[j] for c in children[j]]
        else:
            along = rest[j] - rest[PARENTS[j]]
            ends = [0.5 * along if joint != "head" else np.array([0.0, 0.0, 0.18])]
        mesh = bpy.data.meshes.new(f"{name}_widget_{joint}")
        mesh.from_pydata([(0.0, 0.0, 0.0)] + [tuple(e) for e in ends], [(0, k + 1) for k in range(len(ends))], [])
        obj = bpy.data.objects.new(f"{name}_widget_{joint}", mesh)
        holder.objects.link(obj)
        shapes[joint] = obj
    return shapes


def _animate(obj, result, name: str, frame_start: int) -> None:
    T = result.num_frames
    frames = frame_start + np.arange(T, dtype=np.float64)
    _, fcurves = compat.new_action(obj, f"{name}_action")
    rotations = np.concatenate([np.asarray(result.root_orient)[:, None],
                                np.asarray(result.pose_body).reshape(T, 21, 3)], axis=1)
    key_pose(obj, fcurves, np.asarray(result.trans), rotations, frames)

    # Per-joint ground interaction as animated custom properties, for drivers (foot locking).
    interaction = np.asarray(result.interaction)
    contacts = np.asarray(result.contacts)
    for j, joint in enumerate(JOINT_NAMES):
        pb = obj.pose.bones[joint]
        props = [("ground_distance", interaction[:, j, 0], "Signed distance to the ground plane (m)"),
                 ("ground_velocity", interaction[:, j, 1], "Rate of change of the ground distance (m/s)")]
        if joint in CONTACT_JOINTS:
            props.append(("contact", contacts[:, CONTACT_JOINTS.index(joint)], "Probability of ground contact"))
        for prop, values, description in props:
            pb[prop] = float(values[0])
            ui = pb.id_properties_ui(prop)
            ui.update(description=description, **({"min": 0.0, "max": 1.0} if prop == "contact" else {}))
            key_channel(fcurves, f'pose.bones["{joint}"]["{prop}"]', 0, joint, frames, values)


def _body(armature, result, collection, name: str) -> bpy.types.Object:
    """A low-poly body: a tapered octagonal tube per bone and a ball for the head, each part bound
    rigidly to the bone it moves with, so renders show the motion from any side."""
    rest = rest_positions(np.asarray(result.offsets))
    verts, faces, groups = [], [], []
    sides = 8
    for j in range(1, 22):
        p = PARENTS[j]
        radius = _LIMB_RADIUS[JOINT_NAMES[j]]
        start, end = rest[p], rest[j]
        if JOINT_NAMES[j] in ("left_hip", "right_hip", "left_collar", "right_collar"):
            start = start + 0.3 * (end - start)
        # A toe joint rests 2 cm above the floor (the data's toe clearance): the foot ends that thick.
        end_radius = 0.02 if JOINT_NAMES[j] in ("left_foot", "right_foot") else 0.8 * radius
        _tube(verts, faces, start, end, radius, end_radius, sides)
        groups.append((JOINT_NAMES[p], len(verts)))
    head = rest[JOINT_NAMES.index("head")]
    _ball(verts, faces, head + np.array([0.0, 0.0, 0.08]), 0.1)
    groups.append(("head", len(verts)))
    for side in ("left", "right"):
        wrist = rest[JOINT_NAMES.index(f"{side}_wrist")]
        elbow = rest[JOINT_NAMES.index(f"{side}_elbow")]
        d = (wrist - elbow) / max(1e-9, np.linalg.norm(wrist - elbow))
        _tube(verts, faces, wrist, wrist + 0.16 * d, 0.045, 0.03, sides)
        groups.append((f"{side}_wrist", len(verts)))

    mesh = bpy.data.meshes.new(f"{name}_body")
    mesh.from_pydata([tuple(v) for v in verts], [], faces)
    mesh.update()
    obj = bpy.data.objects.new(f"{name}_body", mesh)
    collection.objects.link(obj)
    begin = 0
    for bone, end in groups:
        vg = obj.vertex_groups.get(bone) or obj.vertex_groups.new(name=bone)
        vg.add(list(range(begin, end)), 1.0, "REPLACE")
        begin = end
    obj.parent = armature
    modifier = obj.modifiers.new("Armature", "ARMATURE")
    modifier.object = armature
    obj.data.materials.append(_material(f"{name}_body", (0.85, 0.55, 0.35, 1.0)))
    return obj


def model_body(armature, body, collection, name: str) -> bpy.types.Object:
    """`<name>_body` from a BodyMesh (vertices at the armature's rest, weights on its 22 bones),
    skinned with an Armature modifier."""
    mesh = bpy.data.meshes.new(f"{name}_body")
    mesh.from_pydata([tuple(v) for v in body.vertices], [], [tuple(f) for f in body.faces])
    mesh.update()
    obj = bpy.data.objects.new(f"{name}_body", mesh)
    collection.objects.link(obj)
    for j, joint in enumerate(JOINT_NAMES):
        group = obj.vertex_groups.new(name=joint)
        for weight in np.unique(np.round(body.weights[:, j], 4)):
            if weight <= 0:
                continue
            members = np.flatnonzero(np.round(body.weights[:, j], 4) == weight)
            group.add(members.tolist(), float(weight), "REPLACE")
    obj.parent = armature
    obj.modifiers.new("Armature", "ARMATURE").object = armature
    obj.data.materials.append(_material(f"{name}_body", (0.85, 0.55, 0.35, 1.0)))
    return obj


def _frame(axis: np.ndarray):
    """Two unit vectors perpendicular to axis and to each other."""
    a = axis / max(1e-12, np.linalg.norm(axis))
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


def _tube(verts, faces, start, end, r0, r1, sides):
    u, v = _frame(end - start)
    base = len(verts)
    for centre, r in ((start, r0), (end, r1)):
        for k in range(sides):
            a = 2 * math.pi * k / sides
            verts.append(centre + r * (math.cos(a) * u + math.sin(a) * v))
    for k in range(sides):
        k1 = (k + 1) % sides
        faces.append((base + k, base + k1, base + sides + k1, base + sides + k))
    faces.append(tuple(base + k for k in reversed(range(sides))))
    faces.append(tuple(base + sides + k for k in range(sides)))


def _ball(verts, faces, centre, radius, rings=6, sides=10):
    base = len(verts)
    verts.append(centre + np.array([0.0, 0.0, -radius]))
    for i in range(1, rings):
        polar = math.pi * i / rings
        for k in range(sides):
            a = 2 * math.pi * k / sides
            verts.append(centre + radius * np.array([math.sin(polar) * math.cos(a), math.sin(polar) * math.sin(a),
                                                     -math.cos(polar)]))
    verts.append(centre + np.array([0.0, 0.0, radius]))
    top = len(verts) - 1
    ring = lambda i, k: base + 1 + (i - 1) * sides + k % sides  # noqa: E731
    for k in range(sides):
        faces.append((base, ring(1, k + 1), ring(1, k)))
        faces.append((top, ring(rings - 1, k), ring(rings - 1, k + 1)))
    for i in range(1, rings - 1):
        for k in range(sides):
            faces.append((ring(i, k), ring(i, k + 1), ring(i + 1, k + 1), ring(i + 1, k)))


def ground_corners(result, margin: float = 1.0) -> np.ndarray:
    """The ground mesh's 4 corners: a square on the plane n.p + d = 0 around where the motion goes,
    `margin` metres beyond it on every side."""
    g = np.asarray(result.ground, dtype=np.float64)
    n, d = g[:3] / np.linalg.norm(g[:3]), g[3] / np.linalg.norm(g[:3])
    joints = np.asarray(result.joints).reshape(-1, 3)
    joints = joints[np.isfinite(joints).all(axis=1)]
    on_plane = joints - np.outer(joints @ n + d, n)
    u, v = _frame(n)
    cu, cv = on_plane @ u, on_plane @ v
    half = 0.5 * max(np.ptp(cu), np.ptp(cv)) + margin
    centre = 0.5 * (cu.min() + cu.max()) * u + 0.5 * (cv.min() + cv.max()) * v - d * n
    return np.array([centre + half * (su * u + sv * v) for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def _ground(result, collection, name: str) -> bpy.types.Object:
    mesh = bpy.data.meshes.new(f"{name}_ground")
    mesh.from_pydata([tuple(c) for c in ground_corners(result)], [], [(0, 1, 2, 3)])
    mesh.update()
    obj = bpy.data.objects.new(f"{name}_ground", mesh)
    collection.objects.link(obj)
    obj.data.materials.append(_material(f"{name}_ground", (0.45, 0.5, 0.55, 1.0)))
    return obj


# OpenCV's camera axes (x right, y down, z forward) to Blender's (x right, y up, looking down -z).
_OPENCV_TO_BLENDER = np.diag([1.0, -1.0, -1.0])


def camera_matrix_world(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The 4 x 4 matrix_world of a Blender camera for a world-to-camera pose (OpenCV axes)."""
    M = np.eye(4)
    M[:3, :3] = R.T @ _OPENCV_TO_BLENDER
    M[:3, 3] = -R.T @ t
    return M


def image_size_of(K: np.ndarray) -> tuple[int, int]:
    """The image size a camera's intrinsics stand for: twice the principal point."""
    return max(1, int(round(2 * K[0, 2]))), max(1, int(round(2 * K[1, 2])))


def _camera(result, scene, collection, name: str, video: str) -> bpy.types.Object:
    K, R, t = (np.asarray(a, dtype=np.float64) for a in (result.camera_K, result.camera_R, result.camera_t))
    W, H = image_size_of(K)
    data = bpy.data.cameras.new(f"{name}_camera")
    data.sensor_fit = "HORIZONTAL"
    data.sensor_width = 36.0
    data.lens = K[0, 0] / W * data.sensor_width
    data.shift_x = (W / 2 - K[0, 2]) / max(W, H)
    data.shift_y = (K[1, 2] - H / 2) / max(W, H)
    data.clip_start, data.clip_end = 0.05, 1000.0
    obj = bpy.data.objects.new(f"{name}_camera", data)
    collection.objects.link(obj)
    from mathutils import Matrix
    obj.matrix_world = Matrix([list(row) for row in camera_matrix_world(R, t)])  # rows (a plain list is read as columns)
    scene.camera = obj
    scene.render.resolution_x, scene.render.resolution_y = W, H
    scene.render.resolution_percentage = 100
    if video:
        _background(data, video)
    return obj


IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".bmp")  # a still, not a movie


def _background(data, path: str) -> None:
    """The video (a movie clip) or image at path behind the camera's view. The track's frame k
    came from the video's frame k, so the clip starts at scene frame 1 whatever part was fitted."""
    movie = not path.lower().endswith(IMAGE_EXTENSIONS)
    data.show_background_images = True
    bg = data.background_images.new()
    if movie:
        clip = bpy.data.movieclips.load(path)
        clip.frame_start = 1
        bg.source = "MOVIE_CLIP"
        bg.clip = clip
    else:
        bg.source = "IMAGE"
        bg.image = bpy.data.images.load(path)
    bg.alpha = 1.0


def _material(name: str, colour) -> bpy.types.Material:
    m = bpy.data.materials.new(name)
    m.diffuse_color = colour  # what Workbench and the viewport's solid mode show
    return m
