"""The body from the user's own SMPL-family model file: built from a synthetic file of the SMPL
layout (tests/python/test_body_model.py's, never the real model), skinned to the result's bones,
moving with them; a file of another layout is a report. Tolerance: 1 mm for sphere centres read
back through Blender's float32 evaluated mesh."""
from __future__ import annotations

import importlib.util
import os

import bpy
import numpy as np
import pytest

PYTHON_TEST = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "python", "test_body_model.py")


@pytest.fixture
def model_file(grammar, walk, tmp_path):
    spec = importlib.util.spec_from_file_location("python_test_body_model", PYTHON_TEST)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # imports grammar: only once the add-on is enabled
    synthetic_model = module.synthetic_model
    rest = np.asarray(walk["result"].offsets)
    joints = np.zeros((22, 3))
    for j in range(1, 22):
        joints[j] = joints[grammar.PARENTS[j]] + rest[j]
    return synthetic_model(tmp_path / "model.npz", joints)


def test_the_models_body_follows_the_bones(empty_scene, addon, walk, model_file, grammar):
    collection = addon.import_result(walk["fit"], name="smpl", body_model=model_file)
    body, arm = collection.objects["smpl_body"], collection.objects["smpl_armature"]
    assert len(body.data.vertices) == 24 * 8 and {g.name for g in body.vertex_groups} == set(grammar.JOINT_NAMES)
    assert body.parent == arm and body.modifiers["Armature"].object == arm
    bpy.context.scene.frame_set(60)
    evaluated = body.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    try:
        co = np.empty(3 * len(mesh.vertices), dtype=np.float32)
        mesh.vertices.foreach_get("co", co)
    finally:
        evaluated.to_mesh_clear()
    centres = (np.array(body.matrix_world)[:3, :3] @ co.reshape(24, 8, 3).mean(axis=1).T).T
    for j in (0, 7, 15, 20):  # pelvis, left ankle, head, left wrist
        head = np.array(arm.matrix_world @ arm.pose.bones[grammar.JOINT_NAMES[j]].head)
        assert np.linalg.norm(centres[j] - head) < 1e-3, grammar.JOINT_NAMES[j]


def test_a_model_file_of_another_layout_is_a_report(empty_scene, addon, walk, tmp_path):
    bad = tmp_path / "not_a_model.npz"
    np.savez(bad, v_template=np.zeros((10, 3)))
    with pytest.raises(ValueError, match="not an SMPL-family model: no f, weights"):
        addon.import_result(walk["fit"], body_model=str(bad))
    bpy.context.scene.grammar.body_model_path = str(bad)
    try:
        with pytest.raises(RuntimeError, match="not an SMPL-family model"):
            bpy.ops.grammar.import_track(filepath=walk["fit"])
    finally:
        bpy.context.scene.grammar.body_model_path = ""
    assert not bpy.data.objects  # nothing half-written
