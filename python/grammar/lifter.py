"""The 2D-to-3D lifter (native/include/grammar/lifter.h) at inference: loading a weight file and
lifting a keypoint track. Its training is grammar.lifter_train.

    >>> from grammar import lifter
    >>> lifted = lifter.lift(points, confidence, K, "models/lifter.grmw")   # joints, depth, up, contacts
"""
from __future__ import annotations

import os

import numpy as np

from . import _native

_LOADED: dict = {}


def load(path: str):
    """The lifter of a weight file, loaded once per process and file version (grammar.api finds
    the shipped one)."""
    key = (os.path.abspath(path), os.stat(path).st_mtime_ns)
    if key not in _LOADED:
        _LOADED[key] = _native.Lifter.load(path)
    return _LOADED[key]


def lift(points: np.ndarray, confidence: np.ndarray, K: np.ndarray, path: str,
         weights: np.ndarray | None = None) -> dict:
    """A keypoint track (T x 22 x 2 pixels, T x 22 confidences) lifted by the lifter at `path`:
    dict of joints T x 22 x 3 (root-relative, camera frame, m), depth T (m), up T x 3, contacts
    T x 9. weights (22, as grammar.read_keypoints gives them): joints of weight 0
    have no detector counterpart and are shown to the lifter as missing, as in its training."""
    confidence = np.asarray(confidence, float)
    if weights is not None:
        confidence = np.where(np.asarray(weights, float)[None, :] > 0, confidence, 0.0)
    return load(path).lift(_native.lifter_input(points, confidence, np.asarray(K, float)))
