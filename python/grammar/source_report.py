"""Validation rollouts per data source: how well a model follows real motion from each collection
and rig, the ones it trained on and the ones it never saw.

    python -m grammar.source_report models/grammar.grmw models/humor.grmw --json docs/source_metrics.json

Sources: the validation clips of Bandai Namco 1 and 2; CMU dance and martial arts (DAZ rig; it has
no validation clips, so its held-out test takes); CMU subject 131 (3dsMax rig, test only, never
trained on); CMU 01_01 and 01_03 (MotionBuilder rig, Debian's assimp-testmodels, never trained on).
Each gets the trainer's validation loss over rollouts that feed back the predictions (latents at
the posterior means), in units of each dimension's per-frame change: lower is better.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from . import _native, dataset, train

# (label, collection prefix of the clip names, split); None: the assimp fixtures.
SOURCES = (
    ("Bandai Namco 1 (val)", "bandai-namco-1", "val"),
    ("Bandai Namco 2 (val)", "bandai-namco-2", "val"),
    ("CMU DAZ (test takes)", "cmu-acrnn-dance-martial", "test"),
    ("CMU 3dsMax, unseen rig (131)", "cmu-131-bvh11", "test"),
    ("CMU MotionBuilder, unseen rig (01_01, 01_03)", None, None),
)
FIXTURES = ("/usr/share/assimp/models/BVH/01_01.bvh", "/usr/share/assimp/models/BVH/01_03.bvh")


def source_sets(data_path: str) -> dict:
    """The TransitionSet of each source that has clips here (label -> set)."""
    data = dataset.read(data_path)
    sets = {}
    for label, collection, split in SOURCES:
        if collection is None:
            s = _native.TransitionSet()
            for path in FIXTURES:
                if os.path.exists(path):
                    from .mocap import convert_bvh
                    c = convert_bvh(path)
                    s.add_clip(c.clip, c.contacts.astype(np.float64))
            if s.size:
                sets[label] = s
            continue
        try:
            sets[label] = train.load_split(data, split, collection=collection)
        except ValueError:
            pass
    return sets


def evaluate(model_paths: list[str], data_path: str, steps: int = 30, max_transitions: int = 12000) -> dict:
    """{model path: {source label: loss terms}} for rollouts of `steps` steps."""
    sets = source_sets(data_path)
    out = {}
    for path in model_paths:
        model = _native.MotionModel.load(path)
        out[path] = {label: _native.rollout_loss(model, s, steps, max_transitions) for label, s in sets.items()}
    return dict(steps=steps, transitions={k: s.size for k, s in sets.items()}, models=out)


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
    a = p.parse_args(argv)
    names, paths = {}, []
    for m in a.models:
        name, _, path = m.rpartition("=")
        paths.append(path)
        if name:
            names[path] = name
    result = evaluate(paths, a.data, a.steps)
    result["names"] = names
    if a.json:
        from .atomic import atomic_write
        atomic_write(a.json, lambda f: json.dump(result, f, indent=1), mode="w")
    print(markdown(result, names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
