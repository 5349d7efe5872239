"""The add-on's operators and functions: registration, import, bad input, cancel, undo."""
# Tolerances: 1e-5 .. 1e-3 m for positions and joints read back from Blender (float32 matrices of
# metre-sized values, composed along the armature's chain); 0.15 m for a knee from noisy input
# (the test walk's noise level); progress 0.3 is where the rollout starts on the bar.
from __future__ import annotations

import threading

import bpy
import numpy as np
import pytest


from test_scene import bone_heads, grammar_objects


def test_the_addon_registers_its_operators_panel_and_settings(addon):
    for op in ("reconstruct", "import_track", "cancel"):
        assert hasattr(bpy.ops.grammar, op)
    assert hasattr(bpy.types, "GRAMMAR_PT_reconstruct")
    s = bpy.context.scene.grammar
    assert (s.prior, s.ground, s.quality) == ("GRAMMAR", "KNOWN", "STANDARD")


def test_import_reads_npz_and_csv_tracks_alike(empty_scene, walk):
    assert bpy.ops.grammar.import_track(filepath=walk["csv"]) == {"FINISHED"}
    s = empty_scene.grammar
    assert s.input_path == walk["csv"] and s.input_frames == len(walk["noisy"])
    assert "3D joints, 150 frames at 30 fps" in s.input_info
    track = bpy.data.collections["walk_track"]
    assert len(track.objects) == 22
    empty_scene.frame_set(10)
    pelvis = track.objects["walk_track_pelvis"]
    assert np.allclose(np.array(pelvis.matrix_world.translation), walk["noisy"][9, 0], atol=1e-5)
    import grammar
    a, b = grammar.read_track(walk["csv"]), grammar.read_track(walk["npz"])
    assert np.allclose(a.joints, b.joints, atol=1e-6) and a.fps == b.fps == 30.0


def test_import_of_a_result_file_builds_it_as_it_is(empty_scene, walk):
    assert bpy.ops.grammar.import_track(filepath=walk["fit"]) == {"FINISHED"}
    arm = bpy.data.objects["walk_fit_armature"]
    heads = bone_heads(arm, [1, 100])
    assert np.linalg.norm(heads - np.load(walk["fit"])["joints"][[0, 99]], axis=2).max() < 1e-3


def test_a_folder_of_results_becomes_one_collection_per_take(empty_scene, walk, tmp_path, capfd):
    import shutil
    for name in ("take_a.npz", "take_b.npz"):  # what grammar batch fit writes: results, and its summary
        shutil.copy(walk["fit"], tmp_path / name)
    shutil.copy(walk["npz"], tmp_path / "joints_only.npz")  # a track, not a result: skipped, said so
    (tmp_path / "summary.csv").write_text("input,output,status\n")
    assert bpy.ops.grammar.import_results(directory=str(tmp_path)) == {"FINISHED"}
    assert {"take_a", "take_b"} <= set(bpy.data.collections.keys())
    assert "joints_only" not in bpy.data.collections
    printed = capfd.readouterr()
    assert "joints_only.npz skipped" in printed.out + printed.err
    (tmp_path / "empty").mkdir()
    with pytest.raises(RuntimeError, match="no result files"):
        bpy.ops.grammar.import_results(directory=str(tmp_path / "empty"))
    with pytest.raises(RuntimeError, match="not a folder"):
        bpy.ops.grammar.import_results(directory=str(tmp_path / "missing"))


def test_a_frame_range_lands_on_the_same_scene_frames(empty_scene, addon, walk):
    collection = addon.reconstruct(walk["fit"], frame_start=41, frame_end=60, name="part")
    arm = collection.objects["part_armature"]
    assert (empty_scene.frame_start, empty_scene.frame_end) == (41, 60)
    heads = bone_heads(arm, [41, 60])
    joints = np.load(walk["fit"])["joints"]
    assert np.linalg.norm(heads - joints[[40, 59]], axis=2).max() < 1e-3


def test_bad_files_are_reported_and_leave_the_scene_alone(empty_scene, walk, tmp_path):
    before = grammar_objects()
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a zip file")
    text = tmp_path / "text.csv"
    text.write_text("pelvis_x,pelvis_y\n1,2\n")
    for path, message in ((tmp_path / "missing.npz", "no such file"), (broken, "not a readable .npz"),
                          (text, "no column 'pelvis_z'")):
        with pytest.raises(RuntimeError, match=message):
            bpy.ops.grammar.reconstruct(filepath=str(path))
        assert grammar_objects() == before
    with pytest.raises(RuntimeError, match="outside the track's frames 1-150"):
        bpy.ops.grammar.reconstruct(filepath=walk["npz"], frame_start=100, frame_end=200)


def test_cancel_leaves_the_scene_as_it_was(empty_scene, addon, walk):
    before = grammar_objects()
    stop = threading.Event()
    reports = []

    def progress(report):
        reports.append(report)
        if len(reports) == 3:
            stop.set()

    assert addon.reconstruct(walk["npz"], quality="draft", progress=progress, cancel=stop) is None
    assert grammar_objects() == before and len(reports) == 3


def test_the_worker_thread_cancels_between_iterations(addon, walk):
    """What the modal operator runs (modal operators do not run under blender -b)."""
    fit = addon.api.prepare(walk["npz"], prior="grammar", ground="known", quality="standard")
    job = addon.job.FitJob(fit).start()
    while job.poll()[0] < 0.31 and not job.done:  # into the rollout
        job.wait(0.05)
    fraction, text = job.poll()
    assert 0.3 <= fraction < 1.0 and "iteration" in text
    job.cancel()
    assert job.wait(10.0)
    assert job.result is None and job.error is None and job.cancelled


def test_one_undo_step_removes_the_whole_reconstruction(empty_scene, walk):
    """Clicking Reconstruct is one undo step. An operator called from Python pushes none of its
    own (its caller does), so the test pushes the two steps Blender's window manager pushes
    around a click: the state before, and the operator's step after it."""
    assert "UNDO" in bpy.types.GRAMMAR_OT_reconstruct.bl_options
    before = grammar_objects()
    window = bpy.context.window_manager.windows[0]
    with bpy.context.temp_override(window=window, screen=window.screen, area=window.screen.areas[0]):
        bpy.ops.ed.undo_push(message="before")  # also starts the undo system, off in background mode
        assert bpy.ops.grammar.reconstruct(filepath=walk["fit"], name="undo_me") == {"FINISHED"}
        bpy.ops.ed.undo_push(message="Reconstruct")
        assert "undo_me_armature" in grammar_objects()
        bpy.ops.ed.undo()
        assert grammar_objects() == before
        assert not any(name.startswith("undo_me") for blocks in (bpy.data.collections, bpy.data.actions,
                       bpy.data.armatures, bpy.data.meshes) for name in blocks.keys())
        bpy.ops.ed.redo()
        assert "undo_me_armature" in grammar_objects()


def test_one_frame_and_missing_joints_still_reconstruct(empty_scene, addon, walk, tmp_path):
    one = tmp_path / "one.npz"
    np.savez(one, joints=walk["noisy"][:1], fps=30.0)
    collection = addon.reconstruct(str(one), quality="draft")
    curves = addon.compat.action_fcurves(collection.objects["one_armature"])
    assert curves and all(len(c.keyframe_points) == 1 for c in curves)
    assert (empty_scene.frame_start, empty_scene.frame_end) == (1, 1)

    gaps = walk["noisy"][:40].copy()
    gaps[:, 20] = np.nan             # the left wrist never seen
    gaps[10:20, 4] = np.nan          # the left knee lost for a third of a second
    holes = tmp_path / "holes.npz"
    np.savez(holes, joints=gaps, fps=30.0)
    collection = addon.reconstruct(str(holes), quality="draft")
    heads = bone_heads(collection.objects["holes_armature"], [15])
    assert np.isfinite(heads).all()
    assert np.linalg.norm(heads[0, 4] - walk["noisy"][14, 4]) < 0.15  # the knee is where a knee would be


def test_a_second_reconstruction_gets_its_own_names_and_edit_mode_is_left(empty_scene, addon, walk):
    first = addon.reconstruct(walk["fit"])
    mesh = bpy.data.meshes.new("edited")
    edited = bpy.data.objects.new("edited", mesh)
    empty_scene.collection.objects.link(edited)
    bpy.context.view_layer.objects.active = edited
    bpy.ops.object.mode_set(mode="EDIT")  # the user is editing a mesh when the result comes in
    second = addon.reconstruct(walk["fit"])
    assert (first.name, second.name) == ("walk_fit", "walk_fit_2")
    assert sorted(o.name for o in second.objects) == ["walk_fit_2_armature", "walk_fit_2_body", "walk_fit_2_ground"]
    assert bpy.context.view_layer.objects.active.name == "walk_fit_2_armature"
    assert bpy.context.mode == "OBJECT"
    assert len(addon.compat.action_fcurves(first.objects["walk_fit_armature"])) == 3 + 22 * 4 + 22 * 2 + 9
