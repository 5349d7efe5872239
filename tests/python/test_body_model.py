"""grammar.body_model on a synthetic file of the SMPL layout (never the real model): a small sphere
of vertices at each of SMPL's 24 joints, in SMPL's own axes (y up, facing +z) and 10% larger than
the fit, one-hot weights, a regressor that averages each sphere. Fitted to the walk's rest joints,
every sphere must land on its joint (to 1e-9 m: one-hot weights move each sphere rigidly), and the
hand joints' weights go to the wrists. Bad files are errors naming the field."""
from __future__ import annotations

import pathlib

import numpy as np
import pytest

import grammar
from grammar import body_model

ROOT = pathlib.Path(__file__).resolve().parents[2]
SMPL_PARENTS = tuple(grammar.PARENTS) + (20, 21)  # 22, 23: the hands, below the wrists


def rest_joints() -> np.ndarray:
    offsets = np.asarray(grammar.convert_bvh(str(ROOT / "examples" / "cmu_01_01_walk.bvh")).clip.offsets)
    rest = np.zeros((22, 3))
    for j in range(1, 22):
        rest[j] = rest[grammar.PARENTS[j]] + offsets[j]
    rest[:, 2] -= rest[:, 2].min()
    return rest


def synthetic_model(path, joints22: np.ndarray, **replace) -> str:
    """An SMPL-layout .npz whose spheres sit on joints22 turned into SMPL's axes and scaled 1.1."""
    smpl = 1.1 * np.stack([-joints22[:, 0], joints22[:, 2], joints22[:, 1]], axis=1)  # ours -> SMPL axes
    hands = smpl[[20, 21]] + 0.08 * (smpl[[20, 21]] - smpl[[18, 19]]) / np.linalg.norm(
        smpl[[20, 21]] - smpl[[18, 19]], axis=1, keepdims=True)
    centres = np.concatenate([smpl, hands])
    sphere = np.array([[np.cos(a), np.sin(a), z] for z in (-0.5, 0.5) for a in np.linspace(0, 2 * np.pi, 4, endpoint=False)])
    sphere -= sphere.mean(axis=0)
    vertices = (centres[:, None] + 0.03 * sphere[None]).reshape(-1, 3)
    J, k = 24, len(sphere)
    weights = np.repeat(np.eye(J), k, axis=0)
    regressor = weights.T / k
    faces = np.array([[j * k, j * k + a, j * k + a + 1] for j in range(J) for a in range(1, k - 1)])
    tree = np.array([[4294967295] + list(SMPL_PARENTS[1:]), list(range(J))], dtype=np.int64)
    fields = dict(v_template=vertices, f=faces, weights=weights, J_regressor=regressor, kintree_table=tree)
    fields.update(replace)
    np.savez(path, **{k_: v for k_, v in fields.items() if v is not None})
    return str(path)


def test_the_template_lands_on_the_fits_joints(tmp_path):
    rest = rest_joints()
    model = body_model.read_body_model(synthetic_model(tmp_path / "model.npz", rest))
    mesh = body_model.fit_body_mesh(model, rest)
    regressed = (model.regressor @ mesh.vertices)[:22]
    assert np.abs(regressed - rest).max() < 1e-9
    assert np.allclose(mesh.weights.sum(axis=1), 1.0)
    hand = np.flatnonzero(model.weights[:, 22])  # the left hand's sphere is skinned to the left wrist
    assert np.allclose(mesh.weights[hand, 20], 1.0)
    assert mesh.faces.shape == model.faces.shape


@pytest.mark.parametrize("change, message", [
    (dict(weights=None), "no weights"),
    (dict(weights=np.ones((192, 20)) / 20), "'weights' has shape"),
    (dict(J_regressor=np.ones((24, 5))), "'J_regressor' has shape"),
    (dict(kintree_table=np.zeros((2, 24), dtype=np.int64)), "not SMPL's body"),
    (dict(f=np.array([[0, 1, 999]])), "must index the 192 vertices"),
])
def test_files_of_another_layout_are_errors_naming_the_field(tmp_path, change, message):
    path = synthetic_model(tmp_path / "bad.npz", rest_joints(), **change)
    with pytest.raises(ValueError, match=message):
        body_model.read_body_model(path)


def test_a_pickle_and_a_non_model_file_are_refused(tmp_path):
    (tmp_path / "SMPL_NEUTRAL.pkl").write_bytes(b"\x80\x02}q\x00.")
    with pytest.raises(ValueError, match="needs chumpy"):
        body_model.read_body_model(str(tmp_path / "SMPL_NEUTRAL.pkl"))
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ValueError, match="not a body model file"):
        body_model.read_body_model(str(tmp_path / "text.npz"))
