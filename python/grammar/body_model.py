"""A body mesh from the user's own SMPL-family model file (SMPL, SMPL+H or SMPL-X in the .npz
layout: v_template, f, weights, J_regressor, kintree_table), fitted to a result's bone lengths.
GraMMaR never ships or downloads such a file; without one the add-on keeps its low-poly body.

    >>> model = read_body_model("SMPLX_NEUTRAL.npz")          # checked; ValueError names the field
    >>> mesh = fit_body_mesh(model, rest_joints)               # rest_joints: 22 x 3, ours (z up)
    >>> mesh.vertices.shape, mesh.weights.shape                  # (V, 3), (V, 22)

The template is turned and moved onto the rest joints (the rigid fit of its first 22 regressed
joints to them), then each vertex is moved by the joints' remaining offsets, blended by its
weights: the joints land on the fit's, and a limb's skin follows its two ends (translated, not
reshaped; no shape coefficients are fitted). Weights of the hand, jaw and eye
joints go to the body joint they hang from (wrist, head).
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np

from . import _native

PARENTS = tuple(int(p) for p in _native.PARENTS)
FIELDS = ("v_template", "f", "weights", "J_regressor", "kintree_table")


@dataclasses.dataclass
class BodyModel:
    """A model file's template: vertices V x 3, faces F x 3, weights V x J, J_regressor J x V,
    parents (J,) (-1 for the root); path, for messages."""
    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    regressor: np.ndarray
    parents: np.ndarray
    path: str = ""


@dataclasses.dataclass
class BodyMesh:
    """A mesh on the 22 SMPL joints: vertices V x 3 (ours: metres, z up, on the rest joints),
    faces F x 3, weights V x 22 (rows summing to 1)."""
    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray


def read_body_model(path: str) -> BodyModel:
    """The model at path (.npz), checked field by field. Raises ValueError naming the file, the
    field and what it holds, OSError when it cannot be read. A .pkl (the original SMPL release,
    pickled with chumpy) is refused with how to convert it."""
    name = os.path.basename(path)
    if path.lower().endswith(".pkl"):
        raise ValueError(f"{name}: a pickled model (.pkl) needs chumpy to read; save it as .npz first "
                         "(numpy.savez with v_template, f, weights, J_regressor, kintree_table as arrays)")
    try:
        data = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as e:
        raise ValueError(f"{name}: not a body model file (.npz): {e}") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ValueError(f"{name}: not a body model file (.npz): it holds a single array")
    with data:
        missing = [k for k in FIELDS if k not in data.files]
        if missing:
            raise ValueError(f"{name}: not an SMPL-family model: no {', '.join(missing)} (it holds "
                             f"{', '.join(data.files) or 'nothing'})")
        fields = {}
        for k in FIELDS:
            try:
                fields[k] = np.asarray(data[k])
            except ValueError as e:  # an object array, which needs pickle
                raise ValueError(f"{name}: '{k}' is not a plain numeric array ({e})") from None
            if not (np.issubdtype(fields[k].dtype, np.number) or fields[k].dtype == bool):
                raise ValueError(f"{name}: '{k}' holds {fields[k].dtype}, not numbers")
    v, f, w, tree = fields["v_template"], fields["f"], fields["weights"], fields["kintree_table"]
    reg = fields["J_regressor"].astype(np.float64)
    V = len(v)
    _shape(name, "v_template", v, v.ndim == 2 and v.shape[1] == 3 and V >= 22, "V x 3")
    J = w.shape[1] if w.ndim == 2 else 0
    _shape(name, "weights", w, w.ndim == 2 and w.shape[0] == V and J >= 22, f"{V} x J, J >= 22 joints")
    _shape(name, "J_regressor", reg, reg.shape == (J, V), f"{J} x {V}")
    _shape(name, "kintree_table", tree, tree.shape == (2, J), f"2 x {J}")
    _shape(name, "f", f, f.ndim == 2 and f.shape[1] == 3 and len(f) > 0, "F x 3")
    if not np.issubdtype(f.dtype, np.integer) or f.min() < 0 or f.max() >= V:
        raise ValueError(f"{name}: 'f' must index the {V} vertices, got values {f.min()} to {f.max()}")
    for field, a in (("v_template", v), ("weights", w), ("J_regressor", reg)):
        if not np.isfinite(a).all():
            raise ValueError(f"{name}: '{field}' holds NaN or infinity")
    parents = tree[0].astype(np.int64)
    parents[0] = -1
    bad = [j for j in range(1, J) if not 0 <= parents[j] < j]
    if bad:
        raise ValueError(f"{name}: 'kintree_table' gives joint {bad[0]} the parent {parents[bad[0]]}; each joint's "
                         "parent must come before it")
    if tuple(parents[:22]) != PARENTS:
        raise ValueError(f"{name}: its first 22 joints are not SMPL's body (parents {tuple(parents[:22])}, "
                         f"expected {PARENTS})")
    return BodyModel(v.astype(np.float64), f.astype(np.int64), w.astype(np.float64), reg, parents, path)


def _shape(name, field, a, ok, expected):
    if not ok:
        raise ValueError(f"{name}: '{field}' has shape {a.shape}; expected {expected}")


def body_weights(model: BodyModel) -> np.ndarray:
    """V x 22: each joint beyond the body's 22 adds its weight to the body joint it hangs from."""
    w = model.weights[:, :22].copy()
    for j in range(22, model.weights.shape[1]):
        k = j
        while k >= 22:
            k = model.parents[k]
        w[:, k] += model.weights[:, j]
    total = w.sum(axis=1, keepdims=True)
    return np.where(total > 1e-12, w / np.where(total > 1e-12, total, 1.0), 1.0 / 22)


def _rigid(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t with R a + t closest to b (least squares, a proper rotation)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cb - R @ ca


def fit_body_mesh(model: BodyModel, rest_joints: np.ndarray) -> BodyMesh:
    """The model's template on our rest joints (22 x 3): see the module's docstring."""
    rest_joints = np.asarray(rest_joints, dtype=np.float64)
    if rest_joints.shape != (22, 3) or not np.isfinite(rest_joints).all():
        raise ValueError(f"rest joints: expected 22 x 3 finite values, got {rest_joints.shape}")
    joints = (model.regressor @ model.vertices)[:22]
    R, t = _rigid(joints, rest_joints)
    vertices = model.vertices @ R.T + t
    weights = body_weights(model)
    residual = rest_joints - (joints @ R.T + t)  # what is left for each joint after the rigid fit
    return BodyMesh(vertices=vertices + weights @ residual, faces=model.faces, weights=weights)
