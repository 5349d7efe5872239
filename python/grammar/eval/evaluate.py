"""Validation metrics of trained motion models (the numbers in docs/MODEL.md).

One step: the posterior mean of each validation transition decoded, errors per part of the state.
Rollouts: 30 steps from real initial states, with latents from the posterior encoders (the model
follows real motion feeding back its own predictions) and from the conditional priors (free
generation); ground penetration, foot skating, bone-length drift, joint error, contact accuracy.

    python -m grammar.eval.evaluate models/grammar.grmw models/humor.grmw --json build/eval/metrics.json
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from .. import _native, dataset, train
from ..atomic import atomic_write
from ..rollout import LAYOUT, WorldFrames, rollout

FOOT = [7, 8, 10, 11]                        # ankles, toes (SMPL "foot")
_CONTACT = _native.CONTACT_OPTIONS           # contact_labels' heights (m): ankles, then toes
FOOT_HEIGHT = np.array([_CONTACT["other_height"]] * 2 + [_CONTACT["toe_height"]] * 2)
FEET_IN_CONTACTS = [3, 4, 5, 6]              # ankles and toes among the 9 contact joints


def _angle_deg(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Geodesic angle between rotation matrices (... x 3 x 3), degrees."""
    c = (np.einsum("...ij,...ij->...", A, B) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def one_step(model, s: _native.TransitionSet, n: int = 20000) -> dict:
    idx = list(np.linspace(0, s.size - 1, min(n, s.size)).astype(int))
    t = s.gather(idx)
    zm, _ = model.encode_motion(t["x_prev"], t["x_next"])
    z = zm
    gi = model.config["interaction"]
    if gi:
        zg, _ = model.encode_interaction(t["g_prev"], t["g_next"])
        z = np.concatenate([zm, zg], axis=1)
    out = model.decode(z, t["x_prev"], t["g_prev"] if gi else None)
    x, y = out["x"], t["x_next"]
    B = len(x)
    rot = lambda v: v[:, LAYOUT["local_rotations"]].reshape(B, 21, 3, 3)
    root = lambda v: v[:, LAYOUT["root"]].reshape(B, 3, 3)
    error_cm = lambda part: 100 * np.linalg.norm((x[:, LAYOUT[part]] - y[:, LAYOUT[part]]).reshape(B, 22, 3),
                                                 axis=2).mean()
    g, gt = out["g"].reshape(B, 22, 2), t["g_next"].reshape(B, 22, 2)
    c = out["contact_logits"] > 0
    return dict(
        trans_cm=100 * np.linalg.norm(x[:, LAYOUT["trans"]] - y[:, LAYOUT["trans"]], axis=1).mean(),
        root_orientation_deg=_angle_deg(root(x), root(y)).mean(),
        joint_rotations_deg=_angle_deg(rot(x), rot(y)).mean(),
        joints_cm=error_cm("joints"),
        joint_velocities_cm_s=error_cm("joint_velocities"),
        ground_distance_cm=100 * np.abs(g[..., 0] - gt[..., 0]).mean(),
        ground_velocity_cm_s=100 * np.abs(g[..., 1] - gt[..., 1]).mean(),
        contact_accuracy_feet=(c[:, FEET_IN_CONTACTS] == (t["contacts"][:, FEET_IN_CONTACTS] > 0.5)).mean(),
        transitions=B)


def _chain_truth(next_states: np.ndarray) -> np.ndarray:
    """World joints (B x T x 22 x 3, frame of step 0) of true next states (B x T x 339)."""
    B, T, _ = next_states.shape
    world = WorldFrames(B)
    joints = np.zeros((B, T, 22, 3))
    for t in range(T):
        xs = next_states[:, t]
        joints[:, t] = world.points(xs[:, LAYOUT["joints"]].reshape(B, 22, 3))
        _, yaw, origin = _native.recanonicalize(xs)
        world.advance(yaw, origin)
    return joints


def plausibility(joints: np.ndarray, offsets: np.ndarray) -> dict:
    """Penetration, skating and bone drift of world joints B x T x 22 x 3 (frame 0 is the given state)."""
    z = joints[..., 2]
    low = np.maximum(0.0, -z.min(axis=2))
    foot = joints[:, :, FOOT]
    near = foot[..., 2] < FOOT_HEIGHT
    both = near[:, 1:] & near[:, :-1]
    slide = np.linalg.norm(foot[:, 1:, :, :2] - foot[:, :-1, :, :2], axis=-1) * 30.0
    lengths = np.linalg.norm(offsets.reshape(-1, 22, 3), axis=2)[:, 1:]           # B x 21
    parents = np.array(_native.PARENTS)[1:]
    bones = np.linalg.norm(joints[:, :, 1:] - joints[:, :, parents], axis=-1)      # B x T x 21
    return dict(
        penetration_cm=100 * low[:, 1:].mean(),
        penetrating_frames=float((z[:, 1:].min(axis=2) < -0.02).mean()),
        foot_skating_cm_s=100 * float(slide[both].mean()) if both.any() else 0.0,
        bone_drift_cm=100 * np.abs(bones[:, 1:] - lengths[:, None]).mean())


def rollouts(model, s: _native.TransitionSet, steps: int = 30, n: int = 256, seed: int = 0) -> dict:
    starts = np.array(s.window_starts(steps))
    if len(starts) == 0:
        raise ValueError(f"no clip of the set has {steps + 1} frames for a {steps}-step rollout")
    starts = starts[np.linspace(0, len(starts) - 1, min(n, len(starts))).astype(int)]
    t0 = s.gather(list(starts))
    seq = [s.gather(list(starts + k)) for k in range(steps)]
    truth_next = np.stack([q["x_next"] for q in seq], axis=1)
    truth_g = np.stack([q["g_next"] for q in seq], axis=1)
    labels = np.stack([q["contacts"] for q in seq], axis=1) > 0.5
    gi = model.config["interaction"]
    truth = np.concatenate([t0["x_prev"][:, None, LAYOUT["joints"]].reshape(-1, 1, 22, 3), _chain_truth(truth_next)], axis=1)
    out = {"truth": plausibility(truth, t0["offsets"])}
    for mode in ("posterior", "prior"):
        r = rollout(model, t0["x_prev"], t0["g_prev"] if gi else None, steps, seed=seed, mode=mode,
                    truth_next=truth_next, truth_g_next=truth_g)
        m = plausibility(r.joints, t0["offsets"])
        if mode == "posterior":
            err = np.linalg.norm(r.joints[:, 1:] - truth[:, 1:], axis=-1)
            m["joint_error_cm"] = 100 * err.mean()
            m["joint_error_final_cm"] = 100 * err[:, -1].mean()
            pred = r.contacts[:, 1:] > 0.5
            m["contact_accuracy_feet"] = float((pred[..., FEET_IN_CONTACTS] == labels[..., FEET_IN_CONTACTS]).mean())
            m["contact_accuracy_all"] = float((pred == labels).mean())
        out[mode] = m
    out["sequences"] = len(starts)
    out["steps"] = steps
    return out


def long_horizon(model, s: _native.TransitionSet, steps: int = 150, n: int = 256, seed: int = 1,
                 temperatures=((1.0, 1.0), (0.5, 0.5), (0.5, 0.0), (0.0, 0.0))) -> list[dict]:
    """Free generation for `steps` steps (5 s) from real states, on the skeleton (joints = FK of the
    predicted rotations after every step), at several prior temperatures (motion, interaction).

    floating: share of sequences whose lowest joint stays above 15 cm over the last second;
    sinking: below -5 cm at some point of it; upright: share of last-second frames with the head
    30 cm above the pelvis.
    """
    starts = np.array(s.window_starts(1))
    starts = starts[np.linspace(0, len(starts) - 1, min(n, len(starts))).astype(int)]
    t0 = s.gather(list(starts))
    gi = model.config["interaction"]
    out = []
    for tm, tg in temperatures:
        if not gi and tg != tm:
            continue
        r = rollout(model, t0["x_prev"], t0["g_prev"] if gi else None, steps, seed=seed, temperature=tm,
                    interaction_temperature=tg, offsets=t0["offsets"])
        J = r.joints
        end = J[:, -30:, :, 2].min(axis=2)
        m = dict(temperature=tm, interaction_temperature=tg if gi else None,
                 floating=float((end.min(axis=1) > 0.15).mean()), sinking=float((end.min(axis=1) < -0.05).mean()),
                 upright=float((J[:, -30:, 15, 2] - J[:, -30:, 0, 2] > 0.3).mean()))
        m.update(plausibility(J, t0["offsets"]))
        out.append(m)
    return out


def start_samples(model_path: str, start: str, count: int = 4, temperature: float = 0.5, steps: int = 150,
                  seed: int = 0) -> dict:
    """`count` motions of `steps` steps (5 s) sampled at `temperature` from one start's second frame
    (a result file, e.g. CMU 01_01 by `grammar data convert`), on its skeleton. A sample is plausible
    when it stays upright (head 30 cm above the pelvis in 95% of the frames; CMU 01_01's own first
    5 s are in every frame), never sinks (lowest joint above -5 cm) and ends on the floor (lowest
    joint below 15 cm in some frame of the last second)."""
    from .. import rollout as ro
    model = _native.MotionModel.load(model_path)
    clip = ro._start_clip(start)
    if abs(clip.fps - 30.0) > 1e-6:
        clip = _native.resample(clip, 30.0)
    x0, g0 = ro.initial_states(clip, [1] * count)
    offsets = np.repeat(np.asarray(clip.offsets)[None], count, axis=0)
    r = ro.rollout(model, x0, g0, steps, seed=seed, temperature=temperature, offsets=offsets)
    J = r.joints
    lowest = J[..., 2].min(axis=2)
    upright = (J[:, :, 15, 2] - J[:, :, 0, 2] > 0.3).mean(axis=1) >= 0.95
    sinks = lowest.min(axis=1) < -0.05
    grounded = lowest[:, -30:].min(axis=1) < 0.15
    plausible = upright & ~sinks & grounded
    return dict(model=model_path, start=start, temperature=temperature, seconds=steps / 30, samples=count,
                plausible=int(plausible.sum()), upright=upright.tolist(), sinks=sinks.tolist(),
                grounded=grounded.tolist(), pelvis_min=J[:, :, 0, 2].min(axis=1).tolist(),
                pelvis_max=J[:, :, 0, 2].max(axis=1).tolist())


def evaluate(model_path: str, val: _native.TransitionSet, seed: int = 0) -> dict:
    model = _native.MotionModel.load(model_path)
    return dict(model=model_path, description=model.description, parameters=model.parameter_count,
                one_step=one_step(model, val), rollout=rollouts(model, val, seed=seed),
                long_horizon=long_horizon(model, val, seed=seed + 1))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m grammar.eval.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("models", nargs="+")
    p.add_argument("--data", default="build/data/motion_v1.grmd")
    p.add_argument("--split", default="val")
    p.add_argument("--json", default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--start", default=None,
                   help="a result file: sample 4 motions of 5 s at temperature 0.5 from it instead (start_samples)")
    a = p.parse_args(argv)
    if a.start:
        results = [start_samples(m, a.start, seed=a.seed) for m in a.models]
    else:
        s = train.load_split(dataset.read(a.data), a.split)
        results = [evaluate(m, s, a.seed) for m in a.models]
    text = json.dumps(results, indent=1, default=float)
    if a.json:
        atomic_write(a.json, lambda f: f.write(text), mode="w")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
