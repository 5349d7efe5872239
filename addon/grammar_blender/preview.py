"""A preview picture of a reconstruction: the person from the front (or, for a fit of 2D
keypoints, through its camera) and from the side, on the ground, rendered with Workbench (fast,
no GPU needed) side by side into one PNG."""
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
    its aspect at that height). The scene's camera, engine and resolution are put back
    afterwards. Returns filepath."""
    context = context or bpy.context
    scene = context.scene
    armature = next(o for o in collection.objects if o.type == "ARMATURE")
    if frame is None:
        start = int(collection.get("grammar_frame_start", scene.frame_start))
        frame = start + (scene.frame_end - start) // 2
    saved = (scene.camera, scene.render.engine, scene.render.resolution_x, scene.render.resolution_y,
             scene.render.resolution_percentage, scene.render.filepath, scene.frame_current,
             scene.render.image_settings.file_format)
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
                scene.render.filepath = os.path.join(tmp, f"view{k}.png")
                bpy.ops.render.render(write_still=True)
                image = bpy.data.images.load(scene.render.filepath)
                pixels = np.empty(image.size[0] * image.size[1] * 4, dtype=np.float32)
                image.pixels.foreach_get(pixels)
                tiles.append(pixels.reshape(image.size[1], image.size[0], 4))
                bpy.data.images.remove(image)
        finally:
            bpy.data.objects.remove(cam)
            bpy.data.cameras.remove(cam_data)
            if world is not None:
                scene.world = None
                bpy.data.worlds.remove(world)
            (scene.camera, scene.render.engine, scene.render.resolution_x, scene.render.resolution_y,
             scene.render.resolution_percentage, scene.render.filepath, frame_now,
             scene.render.image_settings.file_format) = saved
            scene.frame_set(frame_now)
    both = np.concatenate(tiles, axis=1)
    out = bpy.data.images.new("grammar_preview", both.shape[1], both.shape[0], alpha=True)
    out.pixels.foreach_set(both.ravel())
    out.filepath_raw = os.path.abspath(filepath)
    out.file_format = "PNG"
    out.save()
    bpy.data.images.remove(out)
    return filepath
