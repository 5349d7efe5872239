"""Motion re-posed as a person seated on a chair (seated()): the training data holds hardly any
seated bodies, so the lifter learns them from these (lifter_train, `train-lifter --seated`) and
`grammar eval video --seated` measures the fit on them (docs/MODEL.md "Seated bodies")."""
from __future__ import annotations

import numpy as np

from . import _native

J = {name: k for k, name in enumerate(_native.JOINT_NAMES)}
CONTACT_JOINTS = tuple(_native.CONTACT_JOINTS)  # the contacts' columns

# The pose's ranges, each drawn once per clip, uniform, in degrees: the thighs above the horizontal
# (negative: knees below the hips), the shins ahead of the vertical (negative: ankles behind the
# knees), each thigh turned outward, the trunk reclined about the hips (negative: leaning forward).
SEATED = dict(thigh_deg=(-20.0, 10.0), shin_deg=(-25.0, 20.0), spread_deg=(0.0, 20.0),
              recline_deg=(-10.0, 20.0))
_UPPER_BODY = [J[n] for n in ("spine1", "spine2", "spine3", "neck", "left_collar", "right_collar", "head",
                              "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist")]
_LEGS = (("left_hip", "left_knee", "left_ankle", "left_foot", 1.0),
         ("right_hip", "right_knee", "right_ankle", "right_foot", -1.0))
_UP = np.array([0.0, 0.0, 1.0])


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Vectors v (T x 3) turned by angle (radians, right-handed) about unit axes (T x 3)."""
    c, s = np.cos(angle), np.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * (axis * v).sum(-1, keepdims=True) * (1.0 - c)


def _held(joints: np.ndarray) -> np.ndarray:
    """A clip's joints with the pelvis held at its first place and heading: each frame turned
    about the vertical through its pelvis and moved there (what the upper body does relative to
    the hips is kept)."""
    side = joints[:, J["left_hip"]] - joints[:, J["right_hip"]]
    heading = np.arctan2(-side[:, 0], side[:, 1])  # of the facing direction, side x up
    turn = heading[0] - heading
    c, s = np.cos(turn)[:, None], np.sin(turn)[:, None]
    rel = joints - joints[:, :1]
    out = np.stack([c * rel[..., 0] - s * rel[..., 1], s * rel[..., 0] + c * rel[..., 1], rel[..., 2]], axis=-1)
    out[..., :2] += joints[0, 0, :2]
    out[..., 2] += joints[:, :1, 2]
    return out


def _knee(hip: np.ndarray, ankle: np.ndarray, thigh: float, shin: float, pole: np.ndarray) -> np.ndarray:
    """Knees (T x 3) between hips and ankles with the bones' lengths, bent toward pole (3)."""
    axis = ankle - hip
    d = np.clip(np.linalg.norm(axis, axis=-1, keepdims=True), abs(thigh - shin) + 1e-6, thigh + shin - 1e-6)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    along = (thigh ** 2 - shin ** 2 + d ** 2) / (2 * d)
    bend = pole - (axis @ pole)[:, None] * axis
    bend /= np.maximum(np.linalg.norm(bend, axis=-1, keepdims=True), 1e-9)
    return hip + along * axis + np.sqrt(np.maximum(thigh ** 2 - along ** 2, 0.0)) * bend


def seated(rng: np.random.Generator, joints: np.ndarray, contacts: np.ndarray):
    """(joints, contacts) of a clip (T x 22 x 3 world joints, z up, floor at 0; T x 9 contacts)
    re-posed as a person sitting on a chair while the upper body moves as it did (_held: the
    pelvis at its first place, height and heading), the trunk reclined, the thighs near the
    horizontal, the shins near the vertical and the feet flat and still on the floor, every bone
    its clip's length (SEATED, one draw per clip). The feet are in contact, nothing else (the seat
    is not the ground)."""
    u = lambda key: np.radians(rng.uniform(*SEATED[key]))  # noqa: E731
    length = lambda a, b: float(np.median(np.linalg.norm(joints[:, J[b]] - joints[:, J[a]], axis=-1)))  # noqa: E731
    out = _held(joints)
    out[..., 2] -= out[:, :1, 2]  # the pelvis at height 0 for now
    pelvis = out[:, J["pelvis"]]
    side = out[:, J["left_hip"]] - out[:, J["right_hip"]]
    side[:, 2] = 0.0
    side /= np.maximum(np.linalg.norm(side, axis=-1, keepdims=True), 1e-9)
    recline = u("recline_deg")
    out[:, _UPPER_BODY] = pelvis[:, None] + np.stack(
        [_rotate(out[:, k] - pelvis, side, -recline) for k in _UPPER_BODY], axis=1)
    forward = np.cross(np.median(side, axis=0), _UP)
    forward /= np.linalg.norm(forward)
    thigh_angle, shin_angle = u("thigh_deg"), u("shin_deg")
    for hip, knee, ankle, toe, outward in _LEGS:
        leg_forward = _rotate(forward[None], _UP[None], outward * u("spread_deg"))[0]
        leg_side = np.cross(_UP, leg_forward)
        foot = joints[:, J[toe]] - joints[:, J[ankle]]
        drop = np.arcsin(np.clip(np.median(foot[:, 2] / np.maximum(np.linalg.norm(foot, axis=-1), 1e-9)), -0.9, 0.9))
        # the still feet: where the legs put them from the hip's median place
        knee_at = np.median(out[:, J[hip]], axis=0) + length(hip, knee) * (
            np.cos(thigh_angle) * leg_forward + np.sin(thigh_angle) * _UP)
        ankle_at = knee_at + length(knee, ankle) * _rotate(-_UP[None], leg_side[None], -shin_angle)[0]
        out[:, J[ankle]] = ankle_at
        out[:, J[toe]] = ankle_at + length(ankle, toe) * (np.cos(drop) * leg_forward + np.sin(drop) * _UP)
        out[:, J[knee]] = _knee(out[:, J[hip]], out[:, J[ankle]], length(hip, knee), length(knee, ankle), leg_forward)
    ankles = [J["left_ankle"], J["right_ankle"]]
    rest = np.percentile(joints[:, ankles, 2], 5)  # the ankles' height over the floor when standing
    out[..., 2] += rest - out[0, ankles, 2].mean()
    feet = np.zeros_like(contacts)
    feet[:, [CONTACT_JOINTS.index(J[n]) for n in ("left_ankle", "right_ankle", "left_foot", "right_foot")]] = 1.0
    return out, feet
