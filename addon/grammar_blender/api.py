"""The add-on's scripting functions: the same work as the Reconstruct button, synchronously, for
scripts and `blender -b` (where modal operators do not run).

    import grammar_blender
    collection = grammar_blender.reconstruct("walk.npz", prior="grammar", quality="draft")
    grammar_blender.import_result("walk_fit.npz")          # a `grammar fit` result, as it is
"""
from __future__ import annotations

import dataclasses
import os

import bpy
import numpy as np

import grammar

from . import scene as scene_writer

PRIORS = ("grammar", "humor", "none")
GROUNDS = ("known", "estimate")
QUALITIES = tuple(grammar.QUALITY)


def read_track(filepath: str, frame_start: int = 1, frame_end: int = 0) -> tuple[grammar.Track, int, int]:
    """The track at filepath and the frame range to use (1-based, inclusive; frame_end 0 means
    the last frame), checked. Raises ValueError (grammar.TrackFormatError for a bad file)."""
    if not filepath:
        raise ValueError("no track file given: choose a .npz or .csv track first")
    track = grammar.read_track(bpy.path.abspath(filepath))
    end = track.num_frames if frame_end <= 0 else frame_end
    if not 1 <= frame_start <= end <= track.num_frames:
        raise ValueError(f"frame range {frame_start}-{end} is outside the track's frames 1-{track.num_frames}")
    return track, frame_start, end


def check_choice(kind: str, value: str, choices) -> str:
    value = value.lower()
    if value not in choices:
        raise ValueError(f"unknown {kind} {value!r}; expected one of {', '.join(choices)}")
    return value


def ground_argument(ground: str):
    return (0.0, 0.0, 1.0, 0.0) if check_choice("ground", ground, GROUNDS) == "known" else "estimate"


def sliced(result, start: int, end: int):
    """A FitResult cut to frames start..end (1-based, inclusive)."""
    if start == 1 and end == result.num_frames:
        return result
    cut = {}
    for f in dataclasses.fields(result):
        v = getattr(result, f.name)
        if isinstance(v, np.ndarray) and v.ndim >= 1 and len(v) == result.num_frames:
            v = v[start - 1:end]
        cut[f.name] = v
    return type(result)(**cut)


def default_name(filepath: str) -> str:
    return os.path.splitext(os.path.basename(bpy.path.abspath(filepath)))[0] or "grammar"


def unique_name(name: str) -> str:
    """name, or name_2, name_3... so that a second reconstruction of a file gets its own names."""
    taken = lambda n: n in bpy.data.collections or f"{n}_armature" in bpy.data.objects  # noqa: E731
    if not taken(name):
        return name
    k = 2
    while taken(f"{name}_{k}"):
        k += 1
    return f"{name}_{k}"


def write(result, name: str, frame_start: int, context=None) -> bpy.types.Collection:
    """Writes a FitResult into the context's scene (see scene.write_result) under a name not
    yet taken (unique_name)."""
    context = context or bpy.context
    name = unique_name(name)
    if context.mode != "OBJECT" and context.view_layer.objects.active is not None:
        bpy.ops.object.mode_set(mode="OBJECT")
    collection = scene_writer.write_result(result, context.scene, name, frame_start, context.view_layer)
    for obj in context.view_layer.objects:
        obj.select_set(False)
    armature = collection.objects[f"{name}_armature"] if f"{name}_armature" in collection.objects else None
    if armature is not None:
        armature.select_set(True)
        context.view_layer.objects.active = armature
    return collection


def reconstruct(filepath: str, *, prior: str = "grammar", ground: str = "known", quality: str = "standard",
                frame_start: int = 1, frame_end: int = 0, name: str = "", context=None,
                progress=None, cancel=None) -> bpy.types.Collection | None:
    """Fits the 3D joint track at filepath and writes the result into the scene; a result file is
    written as it is. prior: grammar, humor or none; ground: known (z = 0) or estimate; quality:
    draft, standard or high; frames frame_start..frame_end of the track (1-based, 0: to the end)
    land on the same scene frames. progress and cancel as for grammar.fit_joints3d. Returns the
    new collection, or None when cancelled (the scene is then untouched). Raises ValueError."""
    track, start, end = read_track(filepath, frame_start, frame_end)
    prior = check_choice("prior", prior, PRIORS)
    quality = check_choice("quality", quality, QUALITIES)
    g = ground_argument(ground)
    if track.is_result:
        result = sliced(track.result, start, end)
    else:
        result = grammar.fit_joints3d(track.joints[start - 1:end], track.fps, ground=g, prior=prior,
                                      quality=quality, progress=progress, cancel=cancel)
        if result.cancelled:
            return None
    return write(result, name or default_name(filepath), start, context)


def write_track(track: grammar.Track, name: str = "", context=None) -> bpy.types.Collection:
    """Writes a joint track into the scene as it is: an empty per joint, animated, to compare the
    reconstruction with."""
    context = context or bpy.context
    return scene_writer.write_track(track.joints, track.fps, context.scene,
                                    unique_name((name or default_name(track.path)) + "_track"))


def import_result(filepath: str, name: str = "", context=None) -> bpy.types.Collection:
    """Writes a result file (`grammar fit`, `grammar data convert`) into the scene as it is."""
    track = grammar.read_track(bpy.path.abspath(filepath))
    if not track.is_result:
        raise ValueError(f"{filepath}: a joint track, not a result; reconstruct it instead")
    return write(track.result, name or default_name(filepath), 1, context)
