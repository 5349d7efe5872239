"""The 3D fit presents every body to the motion model at the size it was trained on
(FitOptions.normalise_size) and returns the motion at the input's size."""
from __future__ import annotations

import numpy as np
import pytest

import grammar
from grammar.mocap import convert_bvh

QUICK = dict(iterations=20, warmup_iterations=5, init=dict(max_iterations=5))


@pytest.fixture(scope="module")
def walk(repo_root):
    joints = np.asarray(convert_bvh(str(repo_root / "examples" / "cmu_01_01_walk.bvh")).clip.joints)[:60]
    return joints + np.random.default_rng(1).normal(0.0, 0.02, joints.shape)


def test_a_larger_body_is_fitted_at_the_models_size_and_returned_at_its_own(walk):
    base = grammar.fit_joints3d(walk, 30.0, options=QUICK)
    big = grammar.fit_joints3d(walk * 1.25, 30.0, options=QUICK)
    # The scale is the initialiser's leg length over the mean skeleton's: 1.25 times as large.
    assert big.timings["body_scale"] == pytest.approx(1.25 * base.timings["body_scale"], rel=0.03)
    # The result is at the input's size: bones 1.25 times as long, the motion near the input's.
    # Short bones such as spine3's move by a centimetre between fits, so the whole skeleton is
    # compared; the initialiser is not scale-free (its smoothness costs are in metres): measured
    # 3.3% apart. A result left at the model's size would be 20% short.
    assert big.bone_lengths.sum() == pytest.approx(1.25 * base.bone_lengths.sum(), rel=0.06)
    # Measured 12 mm apart per joint; at the model's size the larger fit would be about 0.2 m off.
    assert np.linalg.norm(big.joints - 1.25 * base.joints, axis=2).mean() < 0.03
    off = grammar.fit_joints3d(walk * 1.25, 30.0, options=dict(QUICK, normalise_size=False))
    assert off.timings["body_scale"] == 1.0
    assert grammar.fit_joints3d(walk, 30.0, prior="none").timings["body_scale"] == 1.0
