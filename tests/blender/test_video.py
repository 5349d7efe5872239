"""Format "Video": a video file in, the person detected offline, fitted, and written as the camera
with the video behind it, the armature on the ground and the contact curves. In the 4.2+
extension the detector runs from the wheels the extension bundles; in the legacy add-on (Blender
3.4) from scripts/install_detector.sh's environment. The video is the sports2d demo
(scripts/fetch_videos.sh); without it or the detector these tests skip, except in CI."""
# Tolerances: 8 cm for the lower toe's 10th percentile around its 2 cm clearance (a 2D fit of 30
# frames by the initialiser alone: the depth ambiguity of issue 15); 0.1 in mean grey level between
# the preview's corner and the video frame's (Blender scales the frame with its own filter).
from __future__ import annotations

import os
import sys
import threading

import bpy
import numpy as np
import pytest

from conftest import ROOT, clear_scene
from test_scene import bone_heads

DEMO = ROOT / "build" / "videos" / "sports2d_demo.mp4"
FRAMES = (91, 120)  # the woman walking by, the largest person in frame 91 (the man waits on his box)


def skip_or_fail(reason: str):
    if os.environ.get("CI"):
        pytest.fail(reason)
    pytest.skip(reason)


@pytest.fixture(scope="module")
def detector(grammar):
    if not DEMO.exists():
        skip_or_fail(f"{DEMO} missing (scripts/fetch_videos.sh)")
    try:
        return grammar.detector.detector_python()
    except grammar.DetectorUnavailable as e:
        skip_or_fail(str(e))


@pytest.fixture(scope="module")
def demo(detector):
    """The demo's frames 91-120 reconstructed through the operator (initialiser only: quick)."""
    clear_scene()
    s = bpy.context.scene.grammar
    s.input_format = "VIDEO"
    s.input_path = str(DEMO)
    assert s.input_info.startswith("video 1768 x 994, 230 frames"), s.input_info
    assert bpy.ops.grammar.reconstruct(prior="NONE", quality="DRAFT", frame_start=FRAMES[0], frame_end=FRAMES[1],
                                       name="demo") == {"FINISHED"}
    yield bpy.data.collections["demo"]
    s.input_format, s.input_path = "JOINTS3D", ""
    clear_scene()


def test_the_detector_is_the_bundled_one_in_the_extension(detector, grammar):
    if bpy.app.version >= (4, 2, 0):  # the extension's wheels, run by Blender's own Python
        assert detector == sys.executable
    else:
        assert detector == os.path.join(grammar.detector.default_venv(), "bin", "python")


def test_a_video_becomes_a_camera_with_the_video_behind_it(demo):
    cam = bpy.data.objects["demo_camera"]
    scene = bpy.context.scene
    assert scene.camera == cam and cam.name in demo.objects
    assert (scene.render.resolution_x, scene.render.resolution_y) == (1768, 994)
    background = cam.data.background_images[0]
    assert background.source == "MOVIE_CLIP"
    assert bpy.path.abspath(background.clip.filepath) == str(DEMO)
    assert background.clip.frame_start == 1  # video frame k is scene frame k
    assert (scene.frame_start, scene.frame_end) == FRAMES


def test_the_armature_stands_on_the_ground_with_contact_curves(demo, addon, grammar):
    armature = bpy.data.objects["demo_armature"]
    frames = np.arange(FRAMES[0], FRAMES[1] + 1)
    heads = bone_heads(armature, frames)
    toes = heads[:, [10, 11], 2].min(axis=1)  # the lower toe's height
    assert abs(np.percentile(toes, 10) - 0.02) < 0.08
    curves = [fc for fc in addon.compat.action_fcurves(armature) if fc.data_path.endswith('["contact"]')]
    assert len(curves) == len(grammar.CONTACT_JOINT_NAMES)
    keyed = curves[0].keyframe_points
    assert (keyed[0].co[0], keyed[-1].co[0]) == FRAMES


def test_the_panel_says_what_is_missing_without_the_detector(addon, grammar, monkeypatch):
    monkeypatch.setenv("GRAMMAR_DETECT_PYTHON", "/nonexistent/python3")
    s = bpy.context.scene.grammar
    before = len(bpy.data.objects)
    try:
        s.input_format = "VIDEO"
        s.input_path = str(DEMO)
        assert s.input_info.startswith("Error: GRAMMAR_DETECT_PYTHON=/nonexistent/python3 cannot import mediapipe")
        with pytest.raises(RuntimeError, match="cannot import mediapipe"):
            bpy.ops.grammar.reconstruct(prior="NONE", quality="DRAFT", name="missing")
        assert "missing" not in bpy.data.collections and len(bpy.data.objects) == before
    finally:
        s.input_format, s.input_path = "JOINTS3D", ""


def test_cancel_during_detection_leaves_the_scene_as_it_was(detector, addon):
    cancel = threading.Event()

    def progress(report):
        if report["stage"] == "detect":
            cancel.set()
        return True

    before = len(bpy.data.objects)
    assert addon.reconstruct(str(DEMO), format="video", prior="none", quality="draft", frame_start=1, frame_end=60,
                             progress=progress, cancel=cancel) is None
    assert len(bpy.data.objects) == before and "sports2d_demo" not in bpy.data.collections


def test_the_preview_lies_over_the_video_frame(demo, addon, grammar, tmp_path):
    out = addon.render_preview(demo, str(tmp_path / "preview.png"), frame=105, size=(200, 240))
    frame = grammar.video_frame(str(DEMO), 104, str(tmp_path / "frame.png"))
    preview, still = bpy.data.images.load(out), bpy.data.images.load(frame)
    try:
        width = round(240 * 1768 / 994)
        still.scale(width, 240)
        a = np.empty(preview.size[0] * preview.size[1] * 4, np.float32)
        preview.pixels.foreach_get(a)
        b = np.empty(width * 240 * 4, np.float32)
        still.pixels.foreach_get(b)
        a = a.reshape(preview.size[1], preview.size[0], 4)[:, :width, :3]
        b = b.reshape(240, width, 3 + 1)[..., :3]
        corner = (slice(0, 40), slice(0, 60))  # the lower left: floor, no person
        assert abs(a[corner].mean() - b[corner].mean()) < 0.1
        assert a[corner].std() > 0.01  # the video's texture, not a plain sky
    finally:
        bpy.data.images.remove(preview)
        bpy.data.images.remove(still)
