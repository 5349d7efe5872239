"""A reconstruction from 2D keypoints: the camera object it adds sees the armature where the
fit's own camera (K, R, t) puts it, so the render through it lines up with the video."""
# Tolerances: relative 1e-6 for the focal length (float32 in Blender); 1e-3 m for joints read back
# from Blender's float32 bones; 0.5 px for reprojection through Blender's camera (float32 matrices
# on 1920 px); 5 cm for the lower toe's 10th percentile around its 2 cm clearance (a 2D fit's
# depth ambiguity).
from __future__ import annotations

import bpy
import numpy as np
import pytest

from conftest import ROOT, clear_scene
from test_scene import bone_heads

EXAMPLE = ROOT / "examples" / "cmu_01_01_openpose"


@pytest.fixture(scope="module")
def video_fit(addon, tmp_path_factory):
    """The example OpenPose track's first 40 frames reconstructed through the operator with the
    initialiser alone (fast), a still image standing in for the video."""
    clear_scene()
    image = tmp_path_factory.mktemp("video") / "frame.png"
    picture = bpy.data.images.new("frame", 64, 36)
    picture.filepath_raw = str(image)
    picture.file_format = "PNG"
    picture.save()
    s = bpy.context.scene.grammar
    s.input_format = "OPENPOSE"
    s.image_width, s.image_height, s.focal_length = 1920, 1080, 1400.0
    s.video_path = str(image)
    assert bpy.ops.grammar.reconstruct(filepath=str(EXAMPLE), prior="NONE", frame_start=1, frame_end=40,
                                       name="video") == {"FINISHED"}
    yield bpy.data.collections["video"]
    s.input_format, s.video_path = "JOINTS3D", ""
    clear_scene()


def test_a_camera_with_the_videos_size_becomes_the_scenes(video_fit):
    cam = bpy.data.objects["video_camera"]
    assert cam.name in video_fit.objects
    scene = bpy.context.scene
    assert scene.camera == cam
    assert (scene.render.resolution_x, scene.render.resolution_y) == (1920, 1080)
    assert cam.data.lens == pytest.approx(1400.0 / 1920 * 36.0, rel=1e-6)
    assert cam.data.show_background_images and cam.data.background_images[0].image is not None


def test_the_camera_sees_the_bones_where_the_fit_projects_them(video_fit, addon, grammar):
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector
    kp = grammar.read_keypoints(str(EXAMPLE), "openpose")
    result = grammar.fit_keypoints2d(grammar.Keypoints2D(**{**kp.__dict__, "points": kp.points[:40],
                                                            "confidence": kp.confidence[:40], "raw": kp.raw[:40]}),
                                     intrinsics=(1400, 1400, 960, 540), prior="none")
    frames = np.array([1, 20, 40])
    heads = bone_heads(bpy.data.objects["video_armature"], frames)
    np.testing.assert_allclose(heads, result.joints[frames - 1], atol=1e-3)  # the same fit
    scene, cam = bpy.context.scene, bpy.data.objects["video_camera"]
    K, R, t = result.camera_K, result.camera_R, result.camera_t
    for p in heads.reshape(-1, 3):
        c = R @ p + t
        u, v = K[0, 0] * c[0] / c[2] + K[0, 2], K[1, 1] * c[1] / c[2] + K[1, 2]
        ndc = world_to_camera_view(scene, cam, Vector(p))  # x right, y up, from the bottom-left corner
        assert ndc.x * 1920 == pytest.approx(u, abs=0.5)
        assert (1 - ndc.y) * 1080 == pytest.approx(v, abs=0.5)
    # The person lands on the ground (the clip is forward jumps), in front of the camera.
    lower_toe = result.joints[:, [10, 11], 2].min(axis=1)
    assert np.percentile(lower_toe, 10) == pytest.approx(0.02, abs=0.05)
    uv = heads.reshape(-1, 3) @ R.T + t
    assert (uv[:, 2] > 0).all()


def test_a_2d_track_without_a_camera_is_refused(addon, empty_scene):
    s = bpy.context.scene.grammar
    s.input_format, s.image_width, s.image_height, s.focal_length = "OPENPOSE", 0, 0, 0.0
    try:
        assert bpy.ops.grammar.reconstruct(filepath=str(EXAMPLE), prior="NONE") == {"CANCELLED"}
    except RuntimeError as e:  # bpy.ops raises reports of ERROR as RuntimeError
        assert "width and height" in str(e)
    finally:
        s.input_format = "JOINTS3D"
    assert "grammar_camera" not in bpy.data.objects and len(bpy.data.cameras) == 0
