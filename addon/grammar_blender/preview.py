"""A preview picture of a reconstruction: the person from the front (or, for a fit of 2D
keypoints, through its camera, over the video's frame when the fit has its video) and from the
side, on the ground, rendered with Workbench (fast, no GPU needed) side by side into one PNG."""
from __future__ import annotations

import os
import tempfile

import bpy
import numpy as np
from mathutils import Vector


def _views(armature: bpy.types.Object):
    """(pelvis, forward, left) at the current frame, from the armature's evaluated bone heads."""
    heads = {b.name: armature.matrix_world @ b.head for b in armature.pose.bones}
    pelvis = np.array(heads["pelvis"])
    left = np.array(heads["left_hip"]) - np.array(heads["right_hip"])
    left[2] = 0.0
    left /= max(1e-9, np.linalg.norm(left))
    forward = np.cross(left, [0.0, 0.0, 1.0])
    return pelvis, forward, left


def render_preview(collection: bpy.types.Collection, filepath: str, frame: int | None = None,
                   size: tuple[int, int] = (640, 720), context=None) -> str:
    """Renders the collection's armature and body at `frame` (default: the middle of its action)
    from the front, or through the collection's camera when it has one, and from the side, and
    writes both, side by side, to filepath (PNG; size is the side view's, the camera view keeps
    its aspect at that height). The camera view lies over the frame of the video the fit came
    from (the collection's "grammar_video": a movie, through grammar.video_frame, or an image). The scene's camera, engine and resolution are put back
    afterwards. Returns filepath."""
    context = context or bpy.context
    scene = context.scene
    armature = next(o for o in collection.objects if o.type == "ARMATURE")
    if frame is None:
        start = int(collection.get("grammar_frame_start", scene.frame_start))
        frame = start + (scene.frame_end - start) // 2
    saved = (scene.camera, scene.render.engine, scene.render.resolution_x, scene.render.resolution_y,
             scene.render.resolution_percentage, scene.render.filepath, scene.frame_current,
             scene.render.image_settings.file_format, scene.render.film_transparent)
    scene.frame_set(frame)
    pelvis, forward, left = _views(armature)
    world = None
    if scene.world is None:  # an empty scene renders on black; a grey sky separates the horizon
        world = scene.world = bpy.data.worlds.new("grammar_preview")
        world.color = (0.32, 0.34, 0.38)
    cam_data = bpy.data.cameras.new("grammar_preview")
    cam_data.lens = 40
    cam = bpy.data.objects.new("grammar_preview", cam_data)
    scene.collection.objects.link(cam)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "MATERIAL"
    scene.display.shading.show_shadows = True
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.camera = cam
    tiles = []
    with tempfile.TemporaryDirectory() as tmp:
        try:
            fitted = next((o for o in collection.objects if o.type == "CAMERA"), None)
            views = [("camera", fitted) if fitted else ("look", forward), ("look", left)]
            W, H = saved[2], saved[3]
            for k, (kind, view) in enumerate(views):
                if kind == "camera":
                    scene.camera = view
                    scene.render.resolution_x = max(1, round(size[1] * W / H))
                    scene.render.resolution_y = size[1]
                else:
                    scene.camera = cam
                    scene.render.resolution_x, scene.render.resolution_y = size
                    target = pelvis + np.array([0.0, 0.0, -0.1])
                    eye = target + 3.6 * view + np.array([0.0, 0.0, 0.6])
                    cam.location = Vector(eye)
                    cam.rotation_euler = (Vector(target) - Vector(eye)).to_track_quat("-Z", "Y").to_euler()
                backdrop = _video_still(collection, frame, tmp) if kind == "camera" else None
                scene.render.film_transparent = backdrop is not None
                # Over the video the real floor shows; the fitted one would hide it.
                grounds = [o for o in collection.objects if o.name.endswith("_ground")] if backdrop else []
                for o in grounds:
                    o.hide_render = True
                scene.render.filepath = os.path.join(tmp, f"view{k}.png")
                try:
                    bpy.ops.render.render(write_still=True)
                finally:
                    for o in grounds:
                        o.hide_render = False
                tile = _pixels(scene.render.filepath)
                if backdrop is not None:
                    tile = _over(tile, _pixels(backdrop, size=(tile.shape[1], tile.shape[0])))
                tiles.append(tile)
        finally:
            bpy.data.objects.remove(cam)
            bpy.data.cameras.remove(cam_data)
            if world is not None:
                scene.world = None
                bpy.data.worlds.remove(world)
            (scene.camera, scene.render.engine, scene.render.resolution_x, scene.render.resolution_y,
             scene.render.resolution_percentage, scene.render.filepath, frame_now,
             scene.render.image_settings.file_format, scene.render.film_transparent) = saved
            scene.frame_set(frame_now)
    both = np.concatenate(tiles, axis=1)
    out = bpy.data.images.new("grammar_preview", both.shape[1], both.shape[0], alpha=True)
    out.pixels.foreach_set(both.ravel())
    out.filepath_raw = os.path.abspath(filepath)
    out.file_format = "PNG"
    out.save()
    bpy.data.images.remove(out)
    return filepath


def _video_still(collection, frame: int, folder: str) -> str | None:
    """A PNG of the video frame behind scene frame `frame` (video frame k is scene frame k), or
    None when the fit has no video."""
    video = collection.get("grammar_video", "")
    if not video or not os.path.isfile(video):
        return None
    from .scene import IMAGE_EXTENSIONS
    if video.lower().endswith(IMAGE_EXTENSIONS):
        return video
    import grammar
    return grammar.video_frame(video, max(0, frame - 1), os.path.join(folder, "video_frame.png"))


def _pixels(path: str, size: tuple[int, int] | None = None) -> np.ndarray:
    """An image file's RGBA pixels (rows bottom up, as Blender keeps them), scaled to size (W, H)."""
    image = bpy.data.images.load(path)
    try:
        if size is not None and tuple(image.size) != tuple(size):
            image.scale(*size)
        pixels = np.empty(image.size[0] * image.size[1] * 4, dtype=np.float32)
        image.pixels.foreach_get(pixels)
        return pixels.reshape(image.size[1], image.size[0], 4)
    finally:
        bpy.data.images.remove(image)


def _over(front: np.ndarray, back: np.ndarray) -> np.ndarray:
    """front over back (straight alpha), opaque."""
    a = front[..., 3:4]
    out = front * a + back * (1.0 - a)
    out[..., 3] = 1.0
    return out
