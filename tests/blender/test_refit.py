"""Re-fitting a range: frames 40-80 of a reconstruction fitted again with other settings replace the
old keys there and fade in and out over 5 frames on each side, the rest of the motion untouched.
Tolerances: 1e-6 for float32 keys written from the same float64 values."""
from __future__ import annotations

import bpy
import numpy as np
import pytest

from conftest import clear_scene

START, END, BLEND = 40, 80, 5


def keys(armature, addon):
    """{(data_path, index): values per frame} of the armature's action."""
    out = {}
    for fc in addon.compat.action_fcurves(armature):
        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out[fc.data_path, fc.array_index] = co[1::2].copy()
    return out


@pytest.fixture(scope="module")
def refitted(addon, walk, grammar):
    clear_scene()
    assert bpy.ops.grammar.reconstruct(filepath=walk["npz"], quality="DRAFT", name="walk") == {"FINISHED"}
    collection = bpy.data.collections["walk"]
    armature = collection.objects["walk_armature"]
    before = keys(armature, addon)
    assert bpy.ops.grammar.reconstruct(replace_in="walk", frame_start=START, frame_end=END, prior="NONE",
                                       quality="DRAFT") == {"FINISHED"}
    after = keys(armature, addon)
    direct = grammar.fit_joints3d(walk["noisy"][START - BLEND - 1:END + BLEND], 30.0, ground=(0.0, 0.0, 1.0, 0.0),
                                  prior="none", quality="draft")
    yield collection, armature, before, after, direct
    clear_scene()


def test_only_the_range_and_its_blend_change(refitted):
    collection, _, before, after, _ = refitted
    frames = len(next(iter(before.values())))
    outside = np.r_[0:START - BLEND - 1, END + BLEND:frames]  # 0-based key indices
    changed = 0
    for key in before:
        assert np.array_equal(before[key][outside], after[key][outside]), key
        changed += not np.array_equal(before[key][START - 1:END], after[key][START - 1:END])
    assert changed > 50  # the motion itself was fitted again
    assert list(collection["grammar_refits"]) == [f"frames {START}-{END}: prior none, quality draft"]


def test_the_range_holds_the_new_fit_and_the_ends_blend(refitted):
    _, armature, before, after, direct = refitted
    rest = np.asarray(armature["grammar_rest_pelvis"])
    new = np.asarray(direct.trans) - rest  # the re-fit's pelvis location, its frame 0 on scene frame 35
    for i in range(3):
        got = after['pose.bones["pelvis"].location', i]
        assert np.allclose(got[START - 1:END], new[BLEND:BLEND + END - START + 1, i], atol=1e-6)
        old = before['pose.bones["pelvis"].location', i]
        for k in range(1, BLEND + 1):  # k frames outside the range: the new fit's share is (BLEND + 1 - k) / (BLEND + 1)
            w = (BLEND + 1 - k) / (BLEND + 1)
            f = START - 1 - k  # before, as a 0-based key index (scene frame START - k)
            assert got[f] == pytest.approx((1 - w) * old[f] + w * new[BLEND - k, i], abs=1e-6)
            f = END - 1 + k  # after (scene frame END + k)
            assert got[f] == pytest.approx((1 - w) * old[f] + w * new[END - START + BLEND + k, i], abs=1e-6)
    for joint in ("pelvis", "left_knee", "right_wrist", "head"):
        q = np.stack([after[f'pose.bones["{joint}"].rotation_quaternion', i] for i in range(4)], -1)
        assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)
        assert (np.einsum("ti,ti->t", q[1:], q[:-1]) >= 0).all(), joint  # every key the short way from the last


def test_bad_ranges_and_results_without_a_track_are_errors(refitted, addon, walk):
    with pytest.raises(RuntimeError, match="not inside"):
        bpy.ops.grammar.reconstruct(replace_in="walk", frame_start=140, frame_end=170)
    imported = addon.import_result(walk["fit"], name="imported")
    with pytest.raises(ValueError, match="does not say which track"):
        addon.refit_range(imported, 10, 20)
    with pytest.raises(ValueError, match="no collection"):
        addon.refit_range("nobody", 10, 20)
