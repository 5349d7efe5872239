"""The metrics the evaluations share, one definition each: alignments (per-frame similarity, one
similarity for a whole clip, a rigid first-frame alignment), joint errors (mm), accelerations,
foot skating, penetration, angles, the torso's lean, and the data set's contact labels of any
joints with contact accuracy against them. Joints are T x J x 3 arrays in metres, z up, the floor at z = 0."""
from __future__ import annotations

import numpy as np

from .. import _native

TOES = (10, 11)              # SMPL's left_foot and right_foot joints
TOE_CONTACTS = [5, 6]        # their columns among the 9 contact joints (CONTACT_JOINTS order)
HIPS, SHOULDERS = (1, 2), (16, 17)  # SMPL's left and right hips and shoulders


def similarity(x: np.ndarray, y: np.ndarray):
    """(s, R, mx, my): the similarity transform p -> s (p - mx) R + my (row vectors) that best
    aligns points x (N x 3) with y (N x 3), by least squares (Umeyama)."""
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    U, S, Vt = np.linalg.svd(xc.T @ yc)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = (S * np.diag(D)).sum() / max((xc ** 2).sum(), 1e-12)
    return s, R, mx, my


def similarity_align(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Points x (N x 3) moved by the similarity transform that best aligns them with y."""
    s, R, mx, my = similarity(x, y)
    return s * (x - mx) @ R + my


def procrustes(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """X aligned to Y by the best similarity transform, per frame (T x J x 3)."""
    return np.stack([similarity_align(X[t], Y[t]) for t in range(len(X))]).reshape(X.shape)


def rigid_first_frame(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """X (T x J x 3) moved by the rigid motion that best aligns its first frame with Y's."""
    x0, y0 = X[0].mean(0), Y[0].mean(0)
    U, _, Vt = np.linalg.svd((X[0] - x0).T @ (Y[0] - y0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return (X - x0) @ R + y0


def joint_error_mm(a: np.ndarray, b: np.ndarray) -> float:
    """Mean joint distance (mm) of a to b, both T x J x 3: MPJPE as given."""
    return float(np.linalg.norm(a - b, axis=2).mean() * 1000)


def mpjpe_variants(joints: np.ndarray, truth: np.ndarray) -> dict:
    """MPJPE-G (in the world), MPJPE (both pelvises at the origin) and PA-MPJPE (per-frame
    similarity alignment), mm."""
    return dict(mpjpe_g=joint_error_mm(joints, truth),
                mpjpe=joint_error_mm(joints - joints[:, :1], truth - truth[:, :1]),
                pa_mpjpe=joint_error_mm(procrustes(joints, truth), truth))


def accelerations(joints: np.ndarray) -> np.ndarray:
    """Second differences of the joints ((T - 2) x J x 3, m / frame^2)."""
    return joints[2:] - 2 * joints[1:-1] + joints[:-2]


def accel_mm(joints: np.ndarray) -> float:
    """Mean |a| of the joint accelerations (mm / frame^2)."""
    return float(np.linalg.norm(accelerations(joints), axis=2).mean() * 1000)


def accel_error_mm(joints: np.ndarray, truth: np.ndarray) -> float:
    """Mean |a - a_true| of the joint accelerations (mm / frame^2)."""
    return float(np.linalg.norm(accelerations(joints) - accelerations(truth), axis=2).mean() * 1000)


def skating_cm_s(joints: np.ndarray, labels: np.ndarray, fps: float = 30.0) -> float | None:
    """Mean horizontal speed of the toes (cm/s) in the frames the contact labels (T x 9) say they
    touch the floor; None when they never do."""
    toe_v = np.linalg.norm(np.gradient(joints[:, TOES, :2], axis=0), axis=2) * fps * 100
    touching = labels[:, TOE_CONTACTS] > 0.5
    return float(toe_v[touching].mean()) if touching.any() else None


def penetration_mm(joints: np.ndarray) -> float:
    """Mean depth below the floor z = 0 over all joints and frames (mm)."""
    return float(np.maximum(0.0, -joints[..., 2]).mean() * 1000)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle between two vectors, degrees."""
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def torso_lean_deg(joints: np.ndarray) -> np.ndarray:
    """Each frame's forward lean of the torso (hips' to shoulders' midpoint) from the vertical, in
    degrees, positive forward: the side view's lean, forward being where the hips face."""
    hips, shoulders = joints[:, HIPS].mean(axis=1), joints[:, SHOULDERS].mean(axis=1)
    torso = shoulders - hips
    forward = np.cross(joints[:, HIPS[0]] - joints[:, HIPS[1]], [0.0, 0.0, 1.0])  # left x up
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    return np.degrees(np.arctan2(np.einsum("ij,ij->i", torso, forward), torso[:, 2]))


def contact_accuracy(contacts: np.ndarray | None, labels: np.ndarray) -> float | None:
    """The share (%) of contact-joint frames (T x 9) where contact > 0.5 agrees with the labels."""
    if contacts is None:
        return None
    return float(((contacts > 0.5) == (labels > 0.5)).mean() * 100)


def contact_labels(joints: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """The data set's contact labels (T x 9, 0 or 1) of joints (T x 22 x 3, finite) that need not
    lie on a skeleton, such as noisy input: the native rule (motion.h's ContactOptions: slow and
    near the floor, per joint)."""
    return np.asarray(_native.joint_contact_labels(np.ascontiguousarray(joints, np.float64), fps))
