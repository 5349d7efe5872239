"""The add-on's scripting functions: the same work as the Reconstruct button, synchronously, for
scripts and `blender -b` (where modal operators do not run).

    import grammar_blender
    collection = grammar_blender.reconstruct("walk.npz", prior="grammar", quality="draft")
    grammar_blender.import_result("walk_fit.npz")          # a `grammar fit` result, as it is
    grammar_blender.reconstruct("video/json/", format="openpose", image_size=(1920, 1080),
                                video="video.mp4")          # 2D keypoints: ground and camera found
    grammar_blender.reconstruct("take.mp4", format="video")  # the person detected first (MediaPipe)
"""
from __future__ import annotations

import dataclasses
import functools
import os

import bpy
import numpy as np

import grammar
from grammar import lifter as grammar_lifter

from . import refit
from . import scene as scene_writer

PRIORS = ("grammar", "humor", "none")
KEYPOINT_FORMATS = tuple(grammar.io.keypoints.FORMATS)
FORMATS = ("joints3d",) + KEYPOINT_FORMATS + ("video",)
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


def read_keypoints(filepath: str, format: str, image_size=None) -> grammar.Keypoints2D:
    """A 2D keypoint track (grammar.read_keypoints). Raises ValueError."""
    if not filepath:
        raise ValueError("no track given: choose a keypoint file or folder first")
    return grammar.read_keypoints(bpy.path.abspath(filepath), check_choice("format", format, KEYPOINT_FORMATS),
                                  image_size=image_size)


def read_video(filepath: str) -> dict:
    """The video's width, height, fps, frames and rotation (grammar.video_info). Raises ValueError
    for a file that cannot be read, grammar.DetectorUnavailable (an OSError) saying what to
    install when the detector is missing."""
    if not filepath:
        raise ValueError("no video given: choose a video file first")
    return grammar.video_info(bpy.path.abspath(filepath))


def person_argument(person: int):
    """The panel's person (0: the largest, K: the K-th from the left) as grammar.detect's."""
    if isinstance(person, bool) or not isinstance(person, int) or person < 0:
        raise ValueError(f"person must be 0 (the largest) or K (the K-th from the left), got {person!r}")
    return "auto" if person == 0 else person - 1


def camera_arguments(settings) -> dict:
    """image_size for read_keypoints from the panel's settings (None where unknown)."""
    size = (settings.image_width, settings.image_height)
    return dict(image_size=size if size[0] > 0 and size[1] > 0 else None)


def intrinsics_of(image_size, focal_length: float = 0.0):
    """(fx, fy, cx, cy) for a focal length in pixels and an image size, or None to let
    fit_keypoints2d take its default from the image size."""
    if focal_length and focal_length > 0:
        if image_size is None:
            raise ValueError("a focal length needs the video's width and height too")
        return (focal_length, focal_length, image_size[0] / 2, image_size[1] / 2)
    return None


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


def write(result, name: str, frame_start: int, context=None, video: str = "", source: tuple = ("", ""),
          body_model: str = "") -> bpy.types.Collection:
    """Writes a FitResult into the context's scene (see scene.write_result) under a name not
    yet taken (unique_name); video (optional) is shown behind a 2D result's camera; source, the
    (track file, format) it was fitted from, is kept on the collection for re-fitting a range;
    body_model, the user's own SMPL-family model file (.npz), gives the body (body_mesh)."""
    context = context or bpy.context
    name = unique_name(name)
    body = body_mesh(body_model, result) if body_model else None
    if context.mode != "OBJECT" and context.view_layer.objects.active is not None:
        bpy.ops.object.mode_set(mode="OBJECT")
    collection = scene_writer.write_result(result, context.scene, name, frame_start, context.view_layer,
                                           video=bpy.path.abspath(video) if video else "", body=body)
    if source[0]:
        collection["grammar_input"], collection["grammar_format"] = bpy.path.abspath(source[0]), source[1]
    if result.window_kept is not None:  # what became of the prior, for the operator's reports
        collection["grammar_windows"] = result.windows
        collection["grammar_prior_kept"] = result.prior_kept
        collection["grammar_prior_summary"] = result.prior_summary()
    if result.lifter is not None:  # a 2D fit: which lifter guided its initialiser ("none": none)
        collection["grammar_lifter"] = result.lifter
    if result.seated_share is not None:  # how much of the clip the lifted body sits or crouches
        collection["grammar_seated_share"] = float(result.seated_share)
    if result.focal is not None:  # where the camera's focal length came from
        collection["grammar_focal"] = result.focal
        collection["grammar_focal_px"] = float(result.camera_K[0, 0])
    for obj in context.view_layer.objects:
        obj.select_set(False)
    armature = collection.objects[f"{name}_armature"] if f"{name}_armature" in collection.objects else None
    if armature is not None:
        armature.select_set(True)
        context.view_layer.objects.active = armature
    return collection


def body_mesh(path: str, result):
    """The user's body model at path fitted to the result's bone lengths (grammar.body_model).
    Raises ValueError for a file of another layout."""
    from grammar import body_model
    model = body_model.read_body_model(bpy.path.abspath(path))
    return body_model.fit_body_mesh(model, scene_writer.rest_positions(np.asarray(result.offsets)))


def prior_report(collection) -> tuple[str, bool]:
    """(the prior's summary line, whether the user should be warned) of a result written by
    write(): warned when some window fell back to the initialiser's motion, or when a 2D fit ran
    without a lifter or on a person seated or crouching (grammar.lifter.seated_note: the ground is
    then less sure); a focal length the lifter chose is said, not
    warned about. ("", False) where the result records none of these."""
    parts, warn = [], False
    if "grammar_prior_summary" in collection:
        parts.append(str(collection["grammar_prior_summary"]))
        warn = collection["grammar_prior_kept"] < collection["grammar_windows"]
    lifter = collection.get("grammar_lifter")
    shipped = grammar_lifter.SHIPPED
    if lifter == "none":
        parts.append(f"the 2D initialiser ran without a lifter (models/ has none of {', '.join(shipped)}), so the "
                     "ground and the legs' depths are less sure")
        warn = True
    elif lifter is not None and len(str(lifter).split(grammar_lifter.SEPARATOR)) < len(shipped):
        used = [os.path.basename(p) for p in str(lifter).split(grammar_lifter.SEPARATOR)]
        parts.append(f"lifted by {', '.join(used)} alone ({', '.join(sorted(set(shipped) - set(used)))} missing), "
                     "so the ground is less sure")
        warn = True
    seated = grammar_lifter.seated_note(collection.get("grammar_seated_share"))
    if seated:
        parts.append(seated)
        warn = True
    if collection.get("grammar_focal") == "lifter":
        parts.append(f"focal length {collection['grammar_focal_px']:.0f} px, chosen by the lifter (set the focal "
                     "length if you know it)")
    return "; ".join(parts), warn


def reconstruct(filepath: str, *, prior: str = "grammar", ground: str = "known", quality: str = "standard",
                frame_start: int = 1, frame_end: int = 0, name: str = "", context=None,
                progress=None, cancel=None, format: str = "joints3d", image_size=None, focal_length: float = 0.0,
                height: float = 0.0, video: str = "", person: int = 0, body_model: str = ""
                ) -> bpy.types.Collection | None:
    """Fits the track at filepath and writes the result into the scene; a result file is written
    as it is. prior: grammar, humor or none; quality: draft, standard or high; frames
    frame_start..frame_end of the track (1-based, 0: to the end) land on the same scene frames.
    format: joints3d (a 3D joint track; ground: known (z = 0) or estimate) or a 2D keypoint layout
    (openpose, openpose25b, openpose18, coco17, mediapipe), for which the ground and the camera
    are found: image_size (W, H) and focal_length (pixels; 0: the default for the size) give the
    camera, height (m; 0: an average body) the scale, and video (optional) is shown behind the new
    camera. format video: filepath is a video file from a static camera, in which the person
    (person: 0 the largest, K the K-th from the left) is detected first (grammar.fit_video); the
    video is shown behind the camera, and its frames are the scene's. progress and cancel as for
    grammar.fit_joints3d (and fit_video). body_model: the user's own SMPL, SMPL+H or SMPL-X model
    file (.npz) for the body mesh (empty: the low-poly body). Returns the new collection, or None
    when cancelled (the scene is then untouched). Raises ValueError, or grammar.DetectorUnavailable
    (an OSError)."""
    fit = prepare(filepath, prior=prior, ground=ground, quality=quality, frame_start=frame_start,
                  frame_end=frame_end, format=format, image_size=image_size, focal_length=focal_length,
                  height=height, person=person)
    if body_model:  # a bad file is an error before the fit, not after it
        from grammar import body_model as bm
        bm.read_body_model(bpy.path.abspath(body_model))
    result = fit.run(progress=progress, cancel=cancel)
    if result is None:
        return None
    return write(result, name or default_name(filepath), fit.frame_start, context, video=fit.video or video,
                 source=(filepath, format.lower()), body_model=body_model)


def prepare_refit(collection, frame_start: int, frame_end: int, *, prior: str, quality: str) -> "PreparedFit":
    """A fit of scene frames frame_start..frame_end of a GraMMaR collection (or its name) from
    the 3D track it came from, BLEND_FRAMES frames wider on each side, on the collection's ground;
    run it, then finish_refit writes it in. Raises ValueError."""
    name = collection if isinstance(collection, str) else collection.name
    path, first, last = refit.fit_range(name, frame_start, frame_end)
    prior, quality = check_choice("prior", prior, PRIORS), check_choice("quality", quality, QUALITIES)
    track, first, last = read_track(path, first, last)
    if track.is_result:
        raise ValueError(f"{path} is a result, not a track: there is nothing to fit again")
    ground = tuple(float(v) for v in bpy.data.collections[name]["grammar_ground"])
    fn = functools.partial(grammar.fit_joints3d, track.joints[first - 1:last], track.fps, ground=ground, prior=prior,
                           quality=quality)
    return PreparedFit(first, last - first + 1, fn, options=grammar.api.fit_options(quality),
                       replace=(name, frame_start, frame_end, f"prior {prior}, quality {quality}"))


def finish_refit(fit: "PreparedFit", result) -> bpy.types.Collection:
    """Writes a finished re-fit (prepare_refit) into its collection."""
    name, start, end, settings = fit.replace
    collection = bpy.data.collections[name]
    refit.blend_into(collection, result, fit.frame_start, start, end, settings)
    return collection


def refit_range(collection, frame_start: int, frame_end: int, *, prior: str = "grammar",
                quality: str = "standard", progress=None, cancel=None) -> bpy.types.Collection | None:
    """Fits frames frame_start..frame_end of a GraMMaR collection again with other settings and
    writes the new motion over the old there, blended over refit.BLEND_FRAMES frames on each side
    (the keys of the rest of the motion stay as they are). Returns the collection, or None when
    cancelled (nothing is changed). Raises ValueError."""
    fit = prepare_refit(collection, frame_start, frame_end, prior=prior, quality=quality)
    result = fit.run(progress=progress, cancel=cancel)
    return None if result is None else finish_refit(fit, result)


@dataclasses.dataclass
class PreparedFit:
    """A checked reconstruction, ready to run (on any thread: no bpy in run())."""
    frame_start: int
    frames: int
    function: object  # (progress, cancel) -> FitResult, or None for a result file as it is
    result: object = None
    options: dict = dataclasses.field(default_factory=dict)
    video: str = ""  # the video the fit came from, shown behind its camera
    replace: tuple | None = None  # a re-fit: (collection, start, end, settings), see prepare_refit

    def run(self, progress=None, cancel=None):
        """The FitResult, or None when cancelled."""
        if self.function is None:
            return self.result
        try:
            r = self.function(progress=progress, cancel=cancel)
        except grammar.DetectionCancelled:
            return None
        return None if r.cancelled else r


def prepare(filepath: str, *, prior: str, ground: str, quality: str, frame_start: int = 1, frame_end: int = 0,
            format: str = "joints3d", image_size=None, focal_length: float = 0.0, height: float = 0.0,
            person: int = 0) -> PreparedFit:
    """Reads and checks the track and the settings of a reconstruction (reconstruct's arguments)."""
    prior = check_choice("prior", prior, PRIORS)
    quality = check_choice("quality", quality, QUALITIES)
    format = check_choice("format", format, FORMATS)
    options = grammar.api.fit_options(quality, keypoints=format != "joints3d")
    if format == "joints3d":
        track, start, end = read_track(filepath, frame_start, frame_end)
        g = ground_argument(ground)
        if track.is_result:
            return PreparedFit(start, end - start + 1, None, result=sliced(track.result, start, end))
        fn = functools.partial(grammar.fit_joints3d, track.joints[start - 1:end], track.fps, ground=g, prior=prior,
                               quality=quality)
        return PreparedFit(start, end - start + 1, fn, options=options)
    if format == "video":
        return prepare_video(filepath, prior=prior, quality=quality, frame_start=frame_start, frame_end=frame_end,
                             focal_length=focal_length, height=height, person=person)
    kp = read_keypoints(filepath, format, image_size)
    end = kp.num_frames if frame_end <= 0 else frame_end
    if not 1 <= frame_start <= end <= kp.num_frames:
        raise ValueError(f"frame range {frame_start}-{end} is outside the track's frames 1-{kp.num_frames}")
    size = image_size or kp.image_size
    intrinsics = intrinsics_of(size, focal_length)
    if intrinsics is None and size is None:
        raise ValueError("2D keypoints need the camera: give the video's width and height (and its focal length "
                         "in pixels if known)")
    cut = dataclasses.replace(kp, points=kp.points[frame_start - 1:end], confidence=kp.confidence[frame_start - 1:end],
                              raw=kp.raw[frame_start - 1:end])
    fn = functools.partial(grammar.fit_keypoints2d, cut, intrinsics=intrinsics, image_size=size,
                           height=height if height and height > 0 else None, prior=prior, quality=quality)
    return PreparedFit(frame_start, end - frame_start + 1, fn, options=options)


def prepare_video(filepath: str, *, prior: str, quality: str, frame_start: int, frame_end: int,
                  focal_length: float, height: float, person: int) -> PreparedFit:
    """A fit of a video file (prepare's arguments; its frames are the track's)."""
    info = read_video(filepath)
    frames = info["frames"]
    end = frames if frame_end <= 0 else frame_end
    if frames > 0 and not 1 <= frame_start <= end <= frames:
        raise ValueError(f"frame range {frame_start}-{end} is outside the video's frames 1-{frames}")
    path = bpy.path.abspath(filepath)
    fn = functools.partial(grammar.fit_video, path, person=person_argument(person), start=frame_start - 1,
                           end=frame_end if frame_end > 0 else None,
                           intrinsics=intrinsics_of((info["width"], info["height"]), focal_length),
                           height=height if height and height > 0 else None, prior=prior, quality=quality)
    return PreparedFit(frame_start, max(0, end - frame_start + 1), fn,
                       options=grammar.api.fit_options(quality, keypoints=True), video=path)


def write_track(track: grammar.Track, name: str = "", context=None) -> bpy.types.Collection:
    """Writes a joint track into the scene as it is: an empty per joint, animated, to compare the
    reconstruction with."""
    context = context or bpy.context
    return scene_writer.write_track(track.joints, track.fps, context.scene,
                                    unique_name((name or default_name(track.path)) + "_track"))


def import_results(folder: str, context=None) -> tuple[list, list]:
    """Every result file in folder (a `grammar batch fit` output: one collection per take, named
    after its file), in name order. Returns (the new collections, [(file, error)] for the .npz
    files that are not readable results); raises ValueError for a folder that is not one."""
    folder = bpy.path.abspath(folder)
    if not os.path.isdir(folder):
        raise ValueError(f"{folder}: not a folder")
    added, skipped = [], []
    for name in sorted(os.listdir(folder)):
        if not name.endswith(".npz"):
            continue
        path = os.path.join(folder, name)
        try:
            added.append(import_result(path, context=context))
        except (ValueError, OSError) as e:
            skipped.append((name, str(e)))
    return added, skipped


def import_result(filepath: str, name: str = "", context=None, body_model: str = "") -> bpy.types.Collection:
    """Writes a result file (`grammar fit`, `grammar data convert`) into the scene as it is
    (body_model as for reconstruct)."""
    track = grammar.read_track(bpy.path.abspath(filepath))
    if not track.is_result:
        raise ValueError(f"{filepath}: a joint track, not a result; reconstruct it instead")
    return write(track.result, name or default_name(filepath), 1, context, body_model=body_model)
