"""Re-fitting part of a result: frames start..end of a GraMMaR collection are fitted again from the
3D track it came from (with other settings, on the collection's ground), and the new motion
replaces the old there in the armature's own keys, blended over BLEND_FRAMES frames on each side.

    grammar_blender.refit_range(bpy.data.collections["walk"], 40, 80, prior="humor", quality="high")
"""
from __future__ import annotations

import bpy
import numpy as np

from grammar.rig_retarget import short_way

from . import compat
from .scene import CONTACT_JOINTS, JOINT_NAMES, quaternions

BLEND_FRAMES = 5  # the new motion fades in over this many frames before the range and out after it


def armature_of(collection) -> bpy.types.Object:
    name = f"{collection.name}_armature"
    if name not in collection.objects:
        raise ValueError(f"{collection.name!r} is not a GraMMaR result (it has no {name})")
    return collection.objects[name]


def result_frames(collection) -> tuple[int, int]:
    """The scene frames the collection's motion covers (first, last)."""
    first, last = (int(round(v)) for v in armature_of(collection).animation_data.action.frame_range)
    return first, last


def fit_range(collection, start: int, end: int) -> tuple[str, int, int]:
    """(the track file, the first and last scene frame to fit: start..end and BLEND_FRAMES more on
    each side where the motion has them). Scene frame f is track frame f. Raises ValueError for a
    collection that cannot be re-fitted or a range outside it."""
    if isinstance(collection, str):
        found = bpy.data.collections.get(collection)
        if found is None:
            raise ValueError(f"there is no collection {collection!r} to re-fit")
        collection = found
    armature_of(collection)
    path, kind = collection.get("grammar_input", ""), collection.get("grammar_format", "")
    if not path:
        raise ValueError(f"{collection.name!r} does not say which track it came from; Reconstruct it again first")
    if kind != "joints3d":
        raise ValueError(f"{collection.name!r} came from {kind} input; re-fitting a range works on 3D joint tracks, "
                         "whose ground and camera stay the same")
    first, last = result_frames(collection)
    if not first <= start <= end <= last:
        raise ValueError(f"frames {start}-{end} are not inside {collection.name!r}'s frames {first}-{last}")
    return path, max(first, start - BLEND_FRAMES), min(last, end + BLEND_FRAMES)


def weights(frames: np.ndarray, start: int, end: int) -> np.ndarray:
    """The new motion's share on each frame: 1 on start..end, falling linearly to 0 over
    BLEND_FRAMES frames outside it."""
    before = (frames - (start - BLEND_FRAMES - 1)) / (BLEND_FRAMES + 1)
    after = ((end + BLEND_FRAMES + 1) - frames) / (BLEND_FRAMES + 1)
    return np.clip(np.minimum(before, after), 0.0, 1.0)


def _channels(armature, result) -> dict:
    """The result's values per F-curve, as scene.write_result keys them: {(data_path, index): T}."""
    T = result.num_frames
    out = {}
    location = np.asarray(result.trans) - np.asarray(armature["grammar_rest_pelvis"])
    for i in range(3):
        out['pose.bones["pelvis"].location', i] = location[:, i]
    rotations = np.concatenate([np.asarray(result.root_orient)[:, None],
                                np.asarray(result.pose_body).reshape(T, 21, 3)], axis=1)
    interaction, contacts = np.asarray(result.interaction), np.asarray(result.contacts)
    for j, joint in enumerate(JOINT_NAMES):
        q = quaternions(rotations[:, j])
        for i in range(4):
            out[f'pose.bones["{joint}"].rotation_quaternion', i] = q[:, i]
        out[f'pose.bones["{joint}"]["ground_distance"]', 0] = interaction[:, j, 0]
        out[f'pose.bones["{joint}"]["ground_velocity"]', 0] = interaction[:, j, 1]
        if joint in CONTACT_JOINTS:
            out[f'pose.bones["{joint}"]["contact"]', 0] = contacts[:, CONTACT_JOINTS.index(joint)]
    return out


def blend_into(collection, result, first: int, start: int, end: int, settings: str = "") -> None:
    """Writes result (its frame k on scene frame first + k) over the collection's motion: all of it on
    start..end, blended with the old keys over BLEND_FRAMES frames on each side (rotations by
    normalised interpolation on the old key's side). The keys stay one per frame."""
    armature = armature_of(collection)
    frames = first + np.arange(result.num_frames, dtype=np.float64)
    w = weights(frames, start, end)
    curves = {(c.data_path, c.array_index): c for c in compat.action_fcurves(armature)}
    new = _channels(armature, result)
    olds, where = {}, {}
    for key in new:
        fc = curves[key]
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float64)
        fc.keyframe_points.foreach_get("co", co)
        at = np.searchsorted(co[0::2], frames)
        if (at >= len(co) // 2).any() or not np.array_equal(co[0::2][np.minimum(at, len(co) // 2 - 1)], frames):
            raise ValueError(f"{armature.name}: {fc.data_path} has no key on every frame {int(frames[0])}-"
                             f"{int(frames[-1])}; re-fitting needs the keys Reconstruct wrote")
        olds[key], where[key] = co, at
    for joint in JOINT_NAMES:  # a rotation's four channels together, on the old key's side
        keys = [(f'pose.bones["{joint}"].rotation_quaternion', i) for i in range(4)]
        old = np.stack([olds[k][1::2][where[k]] for k in keys], -1)
        fresh = np.stack([new[k] for k in keys], -1)
        fresh *= np.where(np.einsum("ti,ti->t", old, fresh) < 0, -1.0, 1.0)[:, None]
        q = (1 - w)[:, None] * old + w[:, None] * fresh
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        for i, k in enumerate(keys):
            new[k] = q[:, i]
    for key, values in new.items():
        co, at = olds[key], where[key]
        y = co[1::2]
        y[at] = values if key[0].endswith("rotation_quaternion") else (1 - w) * y[at] + w * values
        co[1::2] = y
    for joint in JOINT_NAMES:  # each re-fitted key on the side of the one before it (the old one first)
        keys = [(f'pose.bones["{joint}"].rotation_quaternion', i) for i in range(4)]
        at = where[keys[0]]
        q = np.stack([olds[k][1::2] for k in keys], -1)
        short_way(q[max(0, at[0] - 1):at[-1] + 1])  # a view: from the key before the re-fitted ones
        for i, key in enumerate(keys):
            olds[key][1::2][at] = q[at, i]
    for key in new:
        co = olds[key]
        fc = curves[key]
        fc.keyframe_points.foreach_set("co", co.astype(np.float32))
        fc.update()
    done = list(collection.get("grammar_refits", []))
    done.append(f"frames {start}-{end}" + (f": {settings}" if settings else ""))
    collection["grammar_refits"] = done
