"""Validation rollouts per data source: how well a model follows real motion from each collection
and rig, the ones it trained on and the ones it never saw.

    python -m grammar.source_report models/grammar.grmw models/humor.grmw --json build/source_metrics.json

Sources: the validation clips of Bandai Namco 1 and 2; CMU dance and martial arts (DAZ rig; it has
no validation clips, so its held-out test takes); CMU subject 131 (3dsMax rig, test only, never
trained on); CMU 01_01 and 01_03 (MotionBuilder rig, Debian's assimp-testmodels, never trained on).
Each gets the trainer's validation loss over rollouts that feed back the predictions (latents at
the posterior means), in units of each dimension's per-frame change: lower is better. Every clip
is first scaled to the mean skeleton's leg length, as the fit presents a body to the model
(--own-size leaves them as captured). --canonical-skeleton mean|training instead re-poses each clip,
its local rotations and root, on the mean skeleton or on the one most training frames are on: what
a prior decoupled from the user's skeleton would see.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from . import _native, dataset, train
from .data import EXTRA_FIXTURES

# (label, collection prefix of the clip names, split); None: the assimp fixtures.
SOURCES = (
    ("Bandai Namco 1 (val)", "bandai-namco-1", "val"),
    ("Bandai Namco 2 (val)", "bandai-namco-2", "val"),
    ("CMU DAZ (test takes)", "cmu-acrnn-dance-martial", "test"),
    ("CMU 3dsMax, unseen rig (131)", "cmu-131-bvh11", "test"),
    ("CMU MotionBuilder, unseen rig (01_01, 01_03)", None, None),
)


def _at_model_size(clip, leg: float):
    """The clip scaled about the origin so that its legs are `leg` long, as the fit presents a
    body to the model (FitOptions.normalise_size)."""
    s = leg / _native.leg_length(np.asarray(clip.offsets))
    return _native.MotionClip(clip.fps, np.asarray(clip.offsets) * s, np.asarray(clip.trans) * s,
                              np.asarray(clip.rotations))


def _on_skeleton(clip, offsets):
    """The clip's local rotations, and its root scaled by the leg lengths, by FK on `offsets`."""
    c = _at_model_size(clip, _native.leg_length(offsets))
    return _native.MotionClip(c.fps, offsets, np.asarray(c.trans), np.asarray(c.rotations))


def training_skeleton(data) -> np.ndarray:
    """The offsets (22 x 3) that most training frames are on."""
    frames = {}
    for i, c in enumerate(data.clips):
        if c.split == "train":
            offsets = np.asarray(dataset.motion_clip(data, i).offsets)
            key = np.round(offsets, 3).tobytes()
            n, _ = frames.get(key, (0, offsets))
            frames[key] = (n + c.frames, offsets)
    return max(frames.values(), key=lambda v: v[0])[1]


def source_sets(data_path: str, normalise_size: bool = True, canonical_skeleton: str | None = None) -> dict:
    """The TransitionSet of each source that has clips here (label -> set), every clip at the mean
    skeleton's leg length unless normalise_size is False, or re-posed on the "mean" or the
    "training" skeleton (canonical_skeleton)."""
    from . import api
    data = dataset.read(data_path)
    mean = np.asarray(_native.mean_skeleton(api.load_prior("none")[1]))
    leg = _native.leg_length(mean)
    if canonical_skeleton not in (None, "mean", "training"):
        raise ValueError(f"canonical_skeleton must be 'mean' or 'training', not {canonical_skeleton!r}")
    canonical = training_skeleton(data) if canonical_skeleton == "training" else mean if canonical_skeleton else None
    sets = {}
    for label, collection, split in SOURCES:
        s = _native.TransitionSet()
        if collection is None:
            from .mocap import convert_bvh
            clips = [(c.clip, c.contacts) for c in (convert_bvh(p) for p in EXTRA_FIXTURES if os.path.exists(p))]
        else:
            clips = [(dataset.motion_clip(data, i), data.clip_arrays(i)["contacts"]) for i, c in enumerate(data.clips)
                     if c.split == split and c.name.startswith(collection + "/") and c.frames >= 2]
        for clip, contacts in clips:
            if canonical is not None:
                clip = _on_skeleton(clip, canonical)
            elif normalise_size:
                clip = _at_model_size(clip, leg)
            s.add_clip(clip, np.asarray(contacts, np.float64))
        if s.size:
            sets[label] = s
    return sets


def evaluate(model_paths: list[str], data_path: str, steps: int = 30, max_transitions: int = 12000,
             normalise_size: bool = True, canonical_skeleton: str | None = None) -> dict:
    """{model path: {source label: loss terms}} for rollouts of `steps` steps."""
    sets = source_sets(data_path, normalise_size, canonical_skeleton)
    out = {}
    for path in model_paths:
        model = _native.MotionModel.load(path)
        out[path] = {label: _native.rollout_loss(model, s, steps, max_transitions) for label, s in sets.items()}
    return dict(steps=steps, normalise_size=normalise_size, canonical_skeleton=canonical_skeleton, transitions={k: s.size for k, s in sets.items()},
                models=out)


# The transforms of transform_losses: (label, augment options over recipe("none"), conditioning noise).
TRANSFORMS = (
    ("as captured", {}, 0.0),
    ("replayed 0.8x to 1.25x as fast", dict(speed_probability=1.0), 0.0),
    ("conditioning noise up to 0.1 per-frame changes", {}, 0.1),
    ("conditioning noise up to 0.25 per-frame changes", {}, 0.25),
    ("conditioning noise up to 0.5 per-frame changes", {}, 0.5),
    ("other proportions, legs as long as before", dict(skeleton_probability=1.0), 0.0),
    ("other sizes (stature 1.45 to 2.0 m, spine3 half-way to the neck)",
     dict(skeleton_probability=1.0, keep_leg_length=False, bone_jitter=0.0, spine3_min=0.5, spine3_max=0.5,
          collar_shift=0.0), 0.0),
)


def transform_losses(model_path: str, data_path: str, clips: int = 300, windows: int = 60, steps: int = 30) -> dict:
    """A model's training loss (latents at the posterior means) on `windows` windows of the first
    `clips` training clips, as captured and under each of TRANSFORMS: what the prior copes with and
    what it must be taught. {label: {"rollout": loss, "one_step": loss}}."""
    data = dataset.read(data_path)
    source = train.load_training_clips(data, train.SOURCE_WEIGHTS, max_clips=clips)
    val = train.load_split(data, "val", max_clips=10)
    out = {}
    for label, augment, noise in TRANSFORMS:
        drawn = source.sample(dict(train.recipe("none")["augment"], **augment), 1)
        options = dict(train.DEFAULTS, epochs=1, teacher_forcing_epochs=0, scheduled_sampling_epochs=1,
                       kl_anneal_epochs=1, rollout_steps=steps, learning_rate=1e-12, conditioning_noise=noise)
        trainer = _native.Trainer(_native.MotionModel.load(model_path), drawn, val, options)
        starts = drawn.window_starts(steps)
        picked = [starts[i] for i in np.linspace(0, len(starts) - 1, windows).astype(int)]
        # Trainer.step updates the model: a learning rate of 1e-12 leaves it as it was.
        rollout = trainer.step(picked, 1.0, 0.01, 5)["total"]
        one_step = trainer.step(picked, 0.0, 0.01, 5)["total"]
        out[label] = dict(rollout=rollout, one_step=one_step)
    return out


def markdown(result: dict, names: dict | None = None) -> str:
    labels = list(result["transitions"])
    models = list(result["models"])
    names = names or {}
    lines = [f"| {result['steps']}-step rollout loss (x part) | " +
             " | ".join(names.get(m, os.path.basename(m)) for m in models) + " |",
             "|---|" + "---|" * len(models)]
    for label in labels:
        cells = [f"{result['models'][m][label]['total']:.1f} ({result['models'][m][label]['reconstruction_x']:.1f})"
                 for m in models]
        lines.append(f"| {label}, {result['transitions'][label]:,} transitions | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m grammar.source_report", description=__doc__.split("\n\n")[0])
    p.add_argument("models", nargs="+", help="weight files (.grmw); NAME=PATH names a column")
    p.add_argument("--data", default="build/data/motion_v1.grmd")
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--json", default=None, help="write the numbers here")
    p.add_argument("--own-size", action="store_true", help="each clip at its own size (default: the model's)")
    p.add_argument("--canonical-skeleton", choices=("mean", "training"), default=None,
                   help="each clip re-posed on this skeleton (what a decoupled prior would see)")
    p.add_argument("--transforms", action="store_true",
                   help="instead: each model's training loss on transformed training clips (transform_losses)")
    a = p.parse_args(argv)
    if a.transforms:
        for m in a.models:
            path = m.rpartition("=")[2]
            print(f"| {os.path.basename(path)}: training clips | {a.steps}-step rollout loss | one step |\n|---|---|---|")
            for label, v in transform_losses(path, a.data, steps=a.steps).items():
                print(f"| {label} | {v['rollout']:.0f} | {v['one_step']:.0f} |")
        return 0
    names, paths = {}, []
    for m in a.models:
        name, _, path = m.rpartition("=")
        paths.append(path)
        if name:
            names[path] = name
    result = evaluate(paths, a.data, a.steps, normalise_size=not a.own_size,
                      canonical_skeleton=a.canonical_skeleton)
    result["names"] = names
    if a.json:
        from .atomic import atomic_write
        atomic_write(a.json, lambda f: json.dump(result, f, indent=1), mode="w")
    print(markdown(result, names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
