"""Rolling the motion model out: autoregressive generation from initial states, tracked in the
world, and turned back into poses. Used by `grammar sample`, by the evaluation and by the figures.

Latents come from the conditional priors (sampling: ``mode="prior"``, or their means with
``temperature=0``) or from the posterior encoders given the true next states
(``mode="posterior"``: how well the model follows real motion when it has to feed back its own
predictions).

    >>> model = grammar.MotionModel.load("models/grammar.grmw")
    >>> out = rollout(model, x0, g0, steps=150, seed=1)      # x0: B x 339, g0: B x 44
    >>> out.joints.shape                                     # (B, 151, 22, 3), world = x0's frame
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np

from . import _native

LAYOUT = _native.STATE_LAYOUT  # where each part of a motion state lies (state.h), as slices
J_AT, JV_AT = LAYOUT["joints"].start, LAYOUT["joint_velocities"].start


@dataclasses.dataclass
class Rollout:
    states: np.ndarray          # B x (T+1) x 339, each in its own canonical frame
    joints: np.ndarray          # B x (T+1) x 22 x 3, world (the initial state's canonical frame)
    root: np.ndarray            # B x (T+1) x 3 x 3, world root orientation
    trans: np.ndarray           # B x (T+1) x 3, world pelvis position
    local_rotations: np.ndarray  # B x (T+1) x 21 x 3 x 3
    interaction: np.ndarray     # B x (T+1) x 44 (predicted g; the baseline's is recomputed from joints)
    contacts: np.ndarray        # B x (T+1) x 9 contact probabilities (row 0: NaN, no prediction)


class WorldFrames:
    """Where each sequence's current canonical frame sits in the world (the first state's frame),
    chained step by step from what recanonicalize returns."""

    def __init__(self, batch: int):
        self.yaw = np.repeat(np.eye(3)[None], batch, axis=0)
        self.origin = np.zeros((batch, 3))

    def points(self, p: np.ndarray) -> np.ndarray:
        """B x N x 3 points of the current frames in the world."""
        return np.einsum("bij,bkj->bki", self.yaw, p) + self.origin[:, None]

    def advance(self, yaw: np.ndarray, origin: np.ndarray) -> None:
        """Moves on to the next frames, given as (yaw, origin) in the current ones."""
        self.origin = np.einsum("bij,bj->bi", self.yaw, origin) + self.origin
        self.yaw = self.yaw @ yaw


def _rotations(x: np.ndarray):
    """Root (B x 3 x 3) and local rotations (B x 21 x 3 x 3) of motion states."""
    root = x[:, LAYOUT["root"]].reshape(-1, 3, 3)
    local = x[:, LAYOUT["local_rotations"]].reshape(-1, 21, 3, 3)
    return root, local


def rollout(model, x0: np.ndarray, g0: np.ndarray | None, steps: int, seed: int = 0, mode: str = "prior",
            temperature: float = 1.0, truth_next: np.ndarray | None = None,
            truth_g_next: np.ndarray | None = None, interaction_temperature: float | None = None,
            offsets: np.ndarray | None = None) -> Rollout:
    """Rolls B sequences out for `steps` steps.

    x0, g0: initial states (B x 339 in their own canonical frame, B x 44). For mode "posterior",
    truth_next (B x steps x 339: x_{t+1} in the true frame of step t, as transition_states gives)
    and for GraMMaR truth_g_next (B x steps x 44) drive the encoders. temperature scales the
    prior's standard deviation (0: its mean); interaction_temperature, if given, that of z^g alone.
    offsets (B x 22 x 3 bone offsets of each sequence's subject), if given, puts the predicted joints
    back on the skeleton after every step: they become the forward kinematics of the predicted
    rotations, as HuMoR does at test time, so that bones cannot stretch over long rollouts.
    """
    if mode not in ("prior", "posterior"):
        raise ValueError(f"mode must be 'prior' or 'posterior', got {mode!r}")
    x0 = np.asarray(x0, np.float32)
    if x0.ndim != 2 or x0.shape[1] != _native.MOTION_STATE_SIZE:
        raise ValueError(f"x0: expected B x 339, got {x0.shape}")
    if steps < 1:
        raise ValueError(f"steps: expected at least 1, got {steps}")
    interaction = model.config["interaction"]
    B = len(x0)
    if g0 is None:  # heights and vertical speeds of the joints (ground z = 0)
        g0 = np.stack([x0[:, J_AT + 2:J_AT + 66:3], x0[:, JV_AT + 2::3]], axis=2).reshape(B, 44)
    g0 = np.asarray(g0, np.float32)
    if mode == "posterior" and (truth_next is None or truth_next.shape[:2] != (B, steps)):
        raise ValueError("mode 'posterior' needs truth_next, B x steps x 339")
    rng = np.random.default_rng(seed)
    states = np.zeros((B, steps + 1, 339), np.float32)
    gs = np.zeros((B, steps + 1, 44), np.float32)
    contacts = np.full((B, steps + 1, 9), np.nan, np.float32)
    world = WorldFrames(B)
    joints = np.zeros((B, steps + 1, 22, 3))
    root = np.zeros((B, steps + 1, 3, 3))
    trans = np.zeros((B, steps + 1, 3))
    x, g = x0, g0
    states[:, 0], gs[:, 0] = x, g

    def record(t, xs):
        r, _ = _rotations(xs)
        joints[:, t] = world.points(xs[:, J_AT:J_AT + 66].reshape(B, 22, 3))
        root[:, t] = world.yaw @ r
        trans[:, t] = world.points(xs[:, None, :3])[:, 0]

    record(0, x)
    for t in range(steps):
        if mode == "prior":
            mean, log_var = model.prior_motion(x)
            z = mean + temperature * np.exp(0.5 * log_var) * rng.standard_normal(mean.shape).astype(np.float32)
            if interaction:
                mg, lg = model.prior_interaction(g)
                tg = temperature if interaction_temperature is None else interaction_temperature
                zg = mg + tg * np.exp(0.5 * lg) * rng.standard_normal(mg.shape).astype(np.float32)
                z = np.concatenate([z, zg], axis=1)
        else:
            z, _ = model.encode_motion(x, truth_next[:, t])
            if interaction:
                zg, _ = model.encode_interaction(g, truth_g_next[:, t])
                z = np.concatenate([z, zg], axis=1)
        out = model.decode(z.astype(np.float32), x, g if interaction else None)
        if offsets is not None:
            out["x"] = on_skeleton(out["x"], offsets)
        record(t + 1, out["x"])  # the prediction, in the frame of step t
        contacts[:, t + 1] = 1.0 / (1.0 + np.exp(-np.clip(out["contact_logits"], -30.0, 30.0)))
        x, yaw, origin = _native.recanonicalize(out["x"])
        world.advance(yaw, origin)
        g = out["g"]
        states[:, t + 1], gs[:, t + 1] = x, g
    _, local = _rotations(states.reshape(-1, 339))
    return Rollout(states, joints, root, trans, local.reshape(B, steps + 1, 21, 3, 3), gs, contacts)


def on_skeleton(x: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Motion states with their joints replaced by forward kinematics of their rotations and the
    given bone offsets (B x 22 x 3)."""
    x = x.copy()
    B = len(x)
    off = np.asarray(offsets, np.float64).reshape(B, 22, 3)
    root, local = _rotations(x)
    G = [root.astype(np.float64)]
    p = [x[:, :3].astype(np.float64)]
    for j in range(1, 22):
        par = _native.PARENTS[j]
        p.append(p[par] + np.einsum("bij,bj->bi", G[par], off[:, j]))
        G.append(G[par] @ local[:, j - 1])
    x[:, J_AT:J_AT + 66] = np.stack(p, axis=1).reshape(B, 66)
    return x


def initial_states(clip, frames) -> tuple:
    """x (len(frames) x 339, own canonical frames) and g (len(frames) x 44) of a clip at these frames."""
    x = np.asarray(_native.motion_states(clip))[frames]
    g = np.asarray(_native.interaction_states(clip)).reshape(len(clip), 44)[frames]
    return x.astype(np.float32), g.astype(np.float32)


def _axis_angle(R: np.ndarray) -> np.ndarray:
    flat = R.reshape(-1, 3, 3)
    return np.stack([_native.log_so3(r) for r in flat]).reshape(R.shape[:-2] + (3,))


def to_pose(r: Rollout, b: int = 0) -> dict:
    """One rolled-out sequence as the project's result fields (axis-angle, world frame)."""
    root_orient = _axis_angle(r.root[b])
    pose_body = _axis_angle(r.local_rotations[b]).reshape(-1, 63)
    return dict(trans=r.trans[b], root_orient=root_orient, pose_body=pose_body, joints=r.joints[b],
                contacts=np.nan_to_num(r.contacts[b], nan=0.0), interaction=r.interaction[b].reshape(-1, 22, 2),
                ground=np.array([0.0, 0.0, 1.0, 0.0]), fps=30.0, joint_names=np.array(_native.JOINT_NAMES))


def sample_to_file(model_path: str, out: str, seconds: float = 5.0, seed: int = 0, start: str | None = None,
                   data: str | None = None, count: int = 1, temperature: float = 0.0) -> str:
    """`grammar sample`: generate `count` motions of `seconds` from real initial states, on the
    subject's skeleton (see rollout's offsets)."""
    from . import limits
    from .atomic import atomic_write, check_output_path
    seconds = limits.number(seconds, "seconds")
    if not 0 < seconds <= 3600:
        raise ValueError(f"seconds: expected a duration in (0, 3600], got {seconds!r}")
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ValueError(f"count: expected a whole number of motions, 1 or more, got {count!r}")
    steps = max(1, int(round(seconds * 30)))
    limits.check_frames(count * steps, f"count {count} x {seconds:g} seconds")
    temperature = limits.number(temperature, "temperature")
    if not 0 <= temperature <= 10:
        raise ValueError(f"temperature: expected a scale from 0 to 10, got {temperature!r}")
    check_output_path(out, what="out")
    out = check_output_path(out if out.endswith(".npz") else out + ".npz", ".npz", what="out")
    model = _native.MotionModel.load(model_path)
    rng = np.random.default_rng(seed)
    if start:
        clip = _start_clip(start)
        if abs(clip.fps - 30.0) > 1e-6:
            clip = _native.resample(clip, 30.0)
        if len(clip) < 3:
            raise ValueError(f"{start}: need at least 3 frames for an initial state, got {len(clip)}")
        x0, g0 = initial_states(clip, [1] * count)
        offsets = np.repeat(np.asarray(clip.offsets)[None], count, axis=0)
    else:
        from . import dataset
        if not data or not os.path.exists(data):
            raise ValueError(f"{data}: no data set for initial states; pass --start FILE.npz")
        d = dataset.read(data)
        test = [i for i, c in enumerate(d.clips) if c.split == "test" and c.frames > 30]
        xs, gs, offs = [], [], []
        for i in rng.choice(test, size=count, replace=len(test) < count):
            c = d.clips[i]
            x, g = initial_states(dataset.motion_clip(d, i), [int(rng.integers(1, c.frames - 1))])
            xs.append(x)
            gs.append(g)
            offs.append(c.offsets)
        x0, g0, offsets = np.concatenate(xs), np.concatenate(gs), np.stack(offs)
    r = rollout(model, x0, g0, steps, seed=seed, temperature=temperature, offsets=offsets)
    poses = [to_pose(r, b) for b in range(count)]
    fields = poses[0] if count == 1 else {k: np.stack([p[k] for p in poses])
                                          for k in ("trans", "root_orient", "pose_body", "joints", "contacts",
                                                    "interaction")}
    fields.update(ground=np.array([0.0, 0.0, 1.0, 0.0]), fps=30.0, joint_names=np.array(_native.JOINT_NAMES),
                  model=os.path.basename(model_path), seed=seed)
    atomic_write(out, lambda f: np.savez(f, **fields))
    return out


def _start_clip(start: str):
    """The motion of a --start file: a result of `grammar data convert` or `grammar fit`."""
    from .io.tracks import read_track
    if str(start).lower().endswith(".bvh"):
        raise ValueError(f"{start}: a BVH file; convert it first (grammar data convert {start} --out START.npz)")
    track = read_track(start)
    if not track.is_result:
        raise ValueError(f"{start}: joints only; an initial state needs a motion file with trans, root_orient, "
                         "pose_body and offsets (`grammar data convert` or `grammar fit` writes one)")
    r = track.result
    rotations = np.concatenate([r.root_orient[:, None], r.pose_body.reshape(-1, 21, 3)], axis=1)
    return _native.MotionClip(r.fps, r.offsets, r.trans, rotations)
