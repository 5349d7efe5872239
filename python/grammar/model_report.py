"""The reports of trained motion models: validation metrics (grammar.eval.evaluate), a PNG strip of
motions sampled from each model's conditional priors (front and side views), and a model card
per weight file.

    python -m grammar.model_report models/grammar.grmw models/humor.grmw \\
        --json docs/model_metrics.json --png docs/model_samples.png --cards
    python -m grammar.model_report models/grammar.grmw models/humor.grmw --png docs/model_samples_t05.png \\
        --temperature 0.5

The cards go next to the weights (models/NAME.md); the tables it prints go into docs/MODEL.md.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from . import _native, dataset, train
from .eval import evaluate
from .rollout import initial_states, rollout

LICENCE = """\
## Data and licence
Trained on the training split of the project's motion capture data (`grammar data build`, see
docs/DATA_REPORT.md for the split and the clean-up):
- CMU Graphics Lab Motion Capture Database. "The data used in this project was obtained from
  mocap.cs.cmu.edu. The database was created with funding from NSF EIA-0196217." Free for all uses.
- Bandai Namco Research Motion dataset 1 and 2 (Kobayashi et al., 2023, arXiv:2306.08861),
  CC BY-NC 4.0.

The training split holds every CMU take of `../shared/data` outside the test split: the salsa, Indian
dance and martial arts takes (cgspeed's DAZ rig). CMU subject 131 (3dsMax rig) is test data, and CMU
01_01 and 01_03 (Debian's assimp-testmodels, MotionBuilder rig) are test fixtures: neither rig was
trained on.

**Because the Bandai Namco data is CC BY-NC 4.0, these weights are for non-commercial use only.**
No SMPL model file was used: the skeleton is the project's own SMPL-22 topology with per-subject
bone lengths.
"""


def sample_strip(models: list[str], png: str, data: str, seconds: float = 5.0, seed: int = 3, count: int = 2,
                 frames: int = 6, temperature: float = 0.0) -> None:
    """Front and side views of `count` motions per model, sampled from the same real initial states."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from . import figures

    d = dataset.read(data)
    rng = np.random.default_rng(seed)
    test = [i for i, c in enumerate(d.clips) if c.split == "test" and c.frames > 60 and "walk" in c.name]
    picks = rng.choice(test, size=count, replace=False)
    xs, gs, names, offs = [], [], [], []
    for i in picks:
        c = d.clips[i]
        x, g = initial_states(dataset.motion_clip(d, i), [30])
        xs.append(x)
        gs.append(g)
        names.append(c.name.split("/")[-1])
        offs.append(c.offsets)
    x0, g0 = np.concatenate(xs), np.concatenate(gs)
    steps = int(seconds * 30)
    rows = []
    for path in models:
        m = _native.MotionModel.load(path)
        r = rollout(m, x0, g0 if m.config["interaction"] else None, steps, seed=seed, offsets=np.stack(offs),
                    temperature=temperature)
        label = "GraMMaR" if m.config["interaction"] else "HuMoR baseline"
        for b in range(count):
            rows.append((f"{label}, start: {names[b]}", r.joints[b], np.nan_to_num(r.contacts[b]) > 0.5))
    fig, axes = plt.subplots(len(rows), 2, figsize=(16, 3.3 * len(rows)), squeeze=False,
                             gridspec_kw={"width_ratios": [1, 1.25]})
    for row, (title, joints, contacts) in enumerate(rows):
        idx = np.linspace(0, steps, frames).round().astype(int)
        poses = [joints[i] - np.array([joints[i, 0, 0], joints[i, 0, 1], 0.0]) for i in idx]
        labels = [f"t = {i / 30:.1f} s" for i in idx]
        cts = [contacts[i] for i in idx]
        figures.draw_view(axes[row, 0], poses, cts, labels, lambda p: p[:, 0], f"{title}: front (x-z)", "x (m)")
        figures.draw_view(axes[row, 1], poses, cts, labels, lambda p: p[:, 1], f"{title}: side (y-z)", "y (m)")
    fig.suptitle(f"{seconds:g} s sampled from the conditional priors (temperature {temperature:g}, seed {seed}); "
                 "green rings: predicted contact; black line: the floor", y=0.995)
    fig.tight_layout()
    from .atomic import atomic_write
    atomic_write(png, lambda f: fig.savefig(f, dpi=90, format="png"))
    plt.close(fig)


def _fmt(v, digits=2):
    return f"{v:.{digits}f}" if isinstance(v, (float, np.floating)) else str(v)


def tables(results: list[dict]) -> str:
    names = ["GraMMaR" if "GraMMaR" in r["description"] else "HuMoR baseline" for r in results]
    out = ["| one step (validation, posterior mean) | " + " | ".join(names) + " |",
           "|---|" + "---|" * len(results)]
    for key in results[0]["one_step"]:
        if key != "transitions":
            out.append(f"| {key} | " + " | ".join(_fmt(r["one_step"][key], 3) for r in results) + " |")
    out += ["", "| 30-step rollouts from real states | " + " | ".join(names) + " | real motion |",
            "|---|" + "---|" * (len(results) + 1)]
    keys = ["joint_error_cm", "joint_error_final_cm", "contact_accuracy_feet", "contact_accuracy_all",
            "penetration_cm", "penetrating_frames", "foot_skating_cm_s", "bone_drift_cm"]
    for mode in ("posterior", "prior"):
        for key in keys:
            if key not in results[0]["rollout"][mode]:
                continue
            truth = results[0]["rollout"]["truth"].get(key, "")
            out.append(f"| {mode}: {key} | " + " | ".join(_fmt(r["rollout"][mode][key], 3) for r in results) +
                       f" | {_fmt(truth, 3) if truth != '' else ''} |")
    out += ["", "| 5 s of free generation (on the skeleton), temperature motion/interaction | " +
            " | ".join(names) + " |", "|---|" + "---|" * len(results)]
    for k, row in enumerate(results[0]["long_horizon"]):
        t = f"{row['temperature']:g}/{row['interaction_temperature']:g}" if row["interaction_temperature"] is not None \
            else f"{row['temperature']:g}"
        for key in ("floating", "sinking", "upright", "penetration_cm", "foot_skating_cm_s"):
            vals = []
            for r in results:
                match = [q for q in r["long_horizon"] if q["temperature"] == row["temperature"] and
                         q["interaction_temperature"] in (row["interaction_temperature"], None)]
                vals.append(_fmt(match[0][key], 3) if match else "")
            out.append(f"| {t}: {key} | " + " | ".join(vals) + " |")
    return "\n".join(out)


def _stages(summary: dict) -> list:
    """The training summaries of a run and of the runs it was fine-tuned from, first stage first."""
    chain = [summary]
    while chain[-1].get("init"):
        chain.append(chain[-1]["init"].get("summary", {}))
    return chain[::-1]


def _recipe_words(recipe: dict | None) -> str:
    """The augmentation of a training run in words (docs/MODEL.md, "Generalisation")."""
    if not recipe or not recipe.get("parts"):
        return "no augmentation (the training clips as captured)"
    a, parts = recipe["augment"], recipe["parts"]
    words = []
    if "mirror" in parts:
        words.append(f"mirrored with probability {a['mirror_probability']:g}")
    if "skeleton" in parts:
        words.append(f"re-posed on a sampled skeleton with probability {a['skeleton_probability']:g} (stature "
                     f"{a['stature_min']:g} to {a['stature_max']:g} m, bones ±{a['bone_jitter'] * 100:.0f}%, spine3 at "
                     f"{a['spine3_min']:g} to {a['spine3_max']:g} of spine2 to neck, collars ±{a['collar_shift']:g})")
    if "speed" in parts:
        words.append(f"replayed {a['speed_min']:g}x to {a['speed_max']:g}x as fast with probability "
                     f"{a['speed_probability']:g}")
    if "noise" in parts:
        words.append(f"conditioning states perturbed by up to {recipe['conditioning_noise']:g} per-frame changes")
    if "cmu" in parts:
        words.append("clips weighted by rig " + ", ".join(f"{k} x{v:g}" for k, v in recipe["source_weights"].items()))
    return "; ".join(words) + "; drawn anew every epoch"


def model_card(path: str, result: dict) -> str:
    f = _native.read_weight_file(path)
    meta = f["metadata"]
    s = json.loads(meta.get("summary", "{}"))
    name = os.path.basename(path)
    lines = [f"# Model card: `{name}`", "",
             f"{meta['architecture']}; {s.get('parameters', 0):,} parameters; weight file format "
             f"v{_native.WEIGHT_FILE_VERSION}, kind `{f['kind']}`.", "",
             "The " + ("GraMMaR" if s.get("variant") == "grammar" else "HuMoR-baseline") +
             " transition model of this project (docs/MODEL.md): a conditional VAE over one 30 Hz step of the "
             "motion state" + (" and the ground interaction state" if s.get("variant") == "grammar" else "") +
             ", used as the motion prior of the fitter.", "",
             "## Training", ""]
    stages = _stages(s)
    total = sum(st.get("train_seconds", 0) for st in stages)
    if len(stages) > 1:
        lines += [f"{len(stages)} stages, {total / 60:.0f} min in all on this machine (each stage's log next to its "
                  f"weights; the shipped models' stage 1 in models/stage1/):", ""]
        for k, st in enumerate(stages, 1):
            lines.append(f"{k}. `{st.get('command', '?')}`: {st.get('epochs')} epochs in "
                         f"{st.get('train_seconds', 0) / 60:.0f} min, seed {st.get('seed')}, commit {st.get('commit')}; "
                         f"{_recipe_words(st.get('recipe'))}")
        lines.append("")
    lines += [f"- Recipe of the last stage: {_recipe_words(s.get('recipe'))}"]
    lines += [
             f"- Command: `{s.get('command', '?')}`",
             f"- Seed {s.get('seed')}, code commit {s.get('commit')}, {s.get('machine')}",
             f"- {s.get('epochs')} epochs in {s.get('train_seconds', 0) / 60:.0f} min; the weights are those of epoch "
             f"{s.get('best_epoch')}, the lowest validation loss over "
             f"{json.loads(meta.get('options', '{}')).get('rollout_steps', 10)}-step rollouts",
             f"- {s.get('train_clips')} training clips, {s.get('train_transitions'):,} transitions at 30 Hz; "
             f"{s.get('val_transitions'):,} validation transitions",
             f"- Options: `{meta.get('options', '')}`", "",
             "## Validation metrics (validation split)", "",
             tables([result]), "",
             LICENCE]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m grammar.model_report", description=__doc__.split("\n")[0])
    p.add_argument("models", nargs="+")
    p.add_argument("--data", default="build/data/motion_v1.grmd")
    p.add_argument("--json", default=None)
    p.add_argument("--png", default=None)
    p.add_argument("--cards", action="store_true", help="write models/NAME.md next to each weight file")
    p.add_argument("--temperature", type=float, default=0.0, help="prior temperature of the PNG's samples")
    a = p.parse_args(argv)
    val = train.load_split(dataset.read(a.data), "val")
    results = [evaluate.evaluate(m, val) for m in a.models]
    from .atomic import atomic_write
    if a.json:
        atomic_write(a.json, lambda f: json.dump(results, f, indent=1, default=float), mode="w")
    if a.cards:
        for m, r in zip(a.models, results):
            card = model_card(m, r)
            atomic_write(os.path.splitext(m)[0] + ".md", lambda f: f.write(card), mode="w")
    if a.png:
        sample_strip(a.models, a.png, a.data, temperature=a.temperature)
    print(tables(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
