"""Training the motion model: `grammar train` and its pieces.

The loop itself is native (``grammar._native.Trainer``); this module loads the data set's splits
into transition sets, picks the network size, writes the CSV log, the loss-curve PNG and the
weight file with its training summary, and resumes from a checkpoint.

    >>> from grammar import train
    >>> sets = train.load_splits("build/data/motion_v1.grmd")
    >>> result = train.train(sets, "models/grammar.grmw", variant="grammar", size="medium", epochs=30)
"""
from __future__ import annotations

import csv
import json
import os
import platform
import subprocess
import sys
import time

import numpy as np

from . import _native, dataset
from .atomic import atomic_write

# Network sizes for two CPU cores; "medium" is the shipped one (see docs/MODEL.md for the sweep).
SIZES = {
    "small": dict(hidden=128, depth=2, decoder_hidden=128, decoder_depth=2, interaction_hidden=64,
                  latent_motion=32, latent_interaction=8),
    "medium": dict(hidden=256, depth=2, decoder_hidden=256, decoder_depth=3, interaction_hidden=128,
                   latent_motion=48, latent_interaction=16),
    "large": dict(hidden=512, depth=3, decoder_hidden=512, decoder_depth=3, interaction_hidden=256,
                  latent_motion=48, latent_interaction=16),
}
VARIANTS = ("grammar", "humor")

# Training schedule defaults, as fractions of the epochs (HuMoR: teacher forcing, then scheduled
# sampling, then full rollouts; KL annealed over the first quarter).
DEFAULTS = dict(rollout_steps=10, batch_sequences=100, learning_rate=1e-3, kl_weight=0.01, clip_norm=10.0,
                validation_transitions=20000)


# The recipe that makes the prior hold on people, rigs and speeds it never saw (docs/MODEL.md,
# "Generalisation"). The native trainer draws every epoch anew: each clip's copies are mirrored,
# re-posed on a sampled skeleton and replayed at another speed with these probabilities.
AUGMENT = dict(mirror_probability=0.5, skeleton_probability=0.75, stature_min=1.45, stature_max=2.0,
               bone_jitter=0.12, spine3_min=0.1, spine3_max=0.8, collar_shift=0.4,
               speed_probability=0.5, speed_min=0.8, speed_max=1.25)
# Conditioning noise (Trainer option): the inputs x_{t-1}, g_{t-1} of every step moved by up to this
# many per-frame changes of each dimension.
CONDITIONING_NOISE = 0.2
# Copies per epoch of each rig's training clips: CMU's dance and martial arts are 6% of the frames;
# five copies make them a quarter of what the model sees.
SOURCE_WEIGHTS = {"cmu_daz": 5.0}
# The recipe's parts by name (`grammar train --augment`), for ablations.
AUGMENTATIONS = ("mirror", "skeleton", "speed", "noise", "cmu")


def recipe(parts) -> dict:
    """Trainer settings of a recipe made of some of AUGMENTATIONS ("all" or "none" also accepted):
    dict(augment=..., conditioning_noise=..., source_weights=...)."""
    if isinstance(parts, str):
        parts = {"all": AUGMENTATIONS, "none": ()}.get(parts, [p for p in parts.split(",") if p])
    unknown = set(parts) - set(AUGMENTATIONS)
    if unknown:
        raise ValueError(f"unknown augmentation {sorted(unknown)[0]!r}; expected some of "
                         f"{', '.join(AUGMENTATIONS)}, 'all' or 'none'")
    augment = dict(AUGMENT)
    for name, key in (("mirror", "mirror_probability"), ("skeleton", "skeleton_probability"),
                      ("speed", "speed_probability")):
        if name not in parts:
            augment[key] = 0.0
    return dict(augment=augment, conditioning_noise=CONDITIONING_NOISE if "noise" in parts else 0.0,
                source_weights=dict(SOURCE_WEIGHTS) if "cmu" in parts else {}, parts=sorted(parts))


def _clips_of(data: dataset.MotionDataset, split: str, max_clips: int | None):
    """(index, ClipInfo) of the split's clips of at least 2 frames, the first max_clips of them."""
    n = 0
    for i, c in enumerate(data.clips):
        if c.split != split or c.frames < 2:
            continue
        yield i, c
        n += 1
        if max_clips and n >= max_clips:
            break


def load_split(data: dataset.MotionDataset, split: str, max_clips: int | None = None) -> _native.TransitionSet:
    """The transitions of one split ("train", "val", "test") of a data set read by dataset.read."""
    s = _native.TransitionSet()
    for i, _ in _clips_of(data, split, max_clips):
        s.add_clip(dataset.motion_clip(data, i), data.clip_arrays(i)["contacts"].astype(np.float64))
    if s.size == 0:
        raise ValueError(f"the data set has no {split} clips")
    return s


def load_training_clips(data: dataset.MotionDataset, source_weights: dict | None = None,
                        max_clips: int | None = None) -> _native.TrainingClips:
    """The training split as TrainingClips, each clip weighted by its rig (SOURCE_WEIGHTS)."""
    clips = _native.TrainingClips()
    for i, c in _clips_of(data, "train", max_clips):
        clips.add(dataset.motion_clip(data, i), data.clip_arrays(i)["contacts"].astype(np.float64),
                  (source_weights or {}).get(c.rig, 1.0))
    if clips.size == 0:
        raise ValueError("the data set has no train clips")
    return clips


def load_splits(path: str, max_clips: int | None = None, recipe_settings: dict | None = None) -> dict:
    """The splits a run trains on: "train" (a TransitionSet) and "val"; with an augmenting recipe
    (see recipe), "train_clips" (TrainingClips) in place of "train"."""
    data = dataset.read(path)
    sets = {"val": load_split(data, "val", max_clips)}
    if recipe_settings and recipe_settings["parts"]:  # some augmentation is on
        sets["train_clips"] = load_training_clips(data, recipe_settings["source_weights"], max_clips)
    else:
        sets["train"] = load_split(data, "train", max_clips)
    return sets


def schedule(epochs: int) -> dict:
    """Epoch counts of the phases for a run of `epochs` epochs."""
    tf = max(1, round(0.2 * epochs))
    ss = max(1, round(0.4 * epochs))
    return dict(epochs=epochs, teacher_forcing_epochs=tf, scheduled_sampling_epochs=ss,
                kl_anneal_epochs=max(1, round(0.25 * epochs)))


def model_config(variant: str, size: str) -> dict:
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")
    if size not in SIZES:
        raise ValueError(f"unknown size {size!r}; expected one of {', '.join(SIZES)}")
    return dict(SIZES[size], interaction=(variant == "grammar"))


def _git_commit() -> str:
    """The project checkout's commit, for model cards: the working folder's (a run from the
    repository with the package installed), else the package's own folder's; "unknown" where
    neither is in this project's git repository (an installed package may sit inside another
    one, pyenv's for one)."""
    for folder in (os.getcwd(), os.path.dirname(os.path.abspath(__file__))):
        try:
            git = lambda *a: subprocess.run(["git", *a], capture_output=True, text=True, cwd=folder,  # noqa: E731
                                            timeout=5).stdout.strip()
            top = git("rev-parse", "--show-toplevel")
            if top and os.path.isdir(os.path.join(top, "native", "include", "grammar")):
                return git("rev-parse", "--short", "HEAD") or "unknown"
        except (OSError, subprocess.SubprocessError):
            pass
    return "unknown"


def _fmt_time(s: float) -> str:
    s = int(max(0, s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


LOG_FIELDS = ["epoch", "seconds", "elapsed", "sampling_probability", "kl_weight", "learning_rate", "gradient_norm"] + [
    f"{part}_{term}" for part in ("train", "val", "val_rollout") for term in
    ("total", "reconstruction_x", "reconstruction_g", "kl_motion", "kl_interaction", "consistency", "contact",
     "joint_consistency")]


def train(sets: dict, out: str, variant: str = "grammar", size: str = "medium", epochs: int = 30, seed: int = 1,
          resume: bool = False, command: str = "", quiet: bool = False, init: str | None = None,
          recipe_settings: dict | None = None, **overrides) -> dict:
    """Trains one model; writes out (best weights), out + ".ckpt", out + ".csv" and out + ".png".

    init: start from these weights instead of a fresh model (fine-tuning; variant and size are
    then the file's), with the whole run in full rollouts. recipe_settings: recipe(...) (default
    none); its augmentation needs sets from load_splits with the same settings. Returns the summary
    stored in the weight file's metadata.
    """
    start_model = _native.MotionModel.load(init) if init else None
    if start_model is not None:
        c = start_model.config
        variant = "grammar" if c["interaction"] else "humor"
        size = next((k for k, v in SIZES.items() if all(c[f] == v[f] for f in v)), "custom")
    config = model_config(variant, size) if start_model is None else start_model.config
    base, _ = os.path.splitext(out)
    ckpt, log_path, png = base + ".ckpt", base + ".csv", base + ".png"
    os.makedirs(os.path.dirname(os.path.abspath(out)) or ".", exist_ok=True)
    clips = sets.get("train_clips")
    r = recipe_settings or recipe("none")
    # With TrainingClips, one draw like an epoch's (the trainer draws its own) stands for the data:
    # its size and, for a new model, its normalisation statistics.
    first = clips.sample(r["augment"], seed) if clips is not None else sets["train"]
    summary = dict(variant=variant, size=size, seed=seed, command=command, commit=_git_commit(),
                   train_transitions=first.size, train_clips=clips.size if clips is not None else first.num_clips,
                   val_transitions=sets["val"].size, machine=f"{platform.machine()}, {os.cpu_count()} cores",
                   recipe=dict(parts=r["parts"], augment=r["augment"], conditioning_noise=r["conditioning_noise"],
                               source_weights=r["source_weights"]))
    options = dict(DEFAULTS, **schedule(epochs), seed=seed, checkpoint_path=ckpt, best_path=out)
    if clips is not None:
        options.update(augment=r["augment"], conditioning_noise=r["conditioning_noise"])
    if start_model is not None:  # fine-tuning: rollouts from the first epoch, full KL weight
        options.update(teacher_forcing_epochs=0, scheduled_sampling_epochs=1, kl_anneal_epochs=1)
        summary["init"] = dict(path=init, summary=json.loads(_native.read_weight_file(init)["metadata"]
                                                             .get("summary", "{}")))
    options.update(overrides)
    model = start_model if start_model is not None else _native.MotionModel.create(config, first, seed)
    del first
    summary["parameters"] = model.parameter_count
    summary["architecture"] = model.description
    meta = [("summary", json.dumps(summary)), ("options", json.dumps({k: v for k, v in options.items()
                                                                        if k not in ("checkpoint_path", "best_path")}))]
    options["metadata"] = meta
    trainer = _native.Trainer(model, clips if clips is not None else sets["train"], sets["val"], options)
    rows = []
    if resume and os.path.exists(ckpt):
        trainer.resume(ckpt)
        if os.path.exists(log_path):
            with open(log_path) as f:
                rows = [r for r in csv.DictReader(f) if int(r["epoch"]) <= trainer.epoch]
        if not quiet:
            print(f"resumed from {ckpt} after epoch {trainer.epoch}", file=sys.stderr)
    if not quiet:
        print(f"{model.description}: {model.parameter_count:,} parameters; {summary['train_transitions']:,} training "
              f"transitions, {sets['val'].size:,} validation", file=sys.stderr)

    last_print = [0.0]

    def progress(p):
        r = p["report"]
        if r is None:
            if not quiet and time.time() - last_print[0] > 30:
                last_print[0] = time.time()
                print(f"  epoch {p['epoch']}/{p['epochs']} step {p['step']}/{p['steps']}  elapsed "
                      f"{_fmt_time(p['elapsed'])}  eta {_fmt_time(p['eta'])}", file=sys.stderr)
            return True
        row = dict(epoch=r["epoch"], seconds=round(r["seconds"], 2), elapsed=round(p["elapsed"], 1),
                   sampling_probability=r["sampling_probability"], kl_weight=r["kl_weight"],
                   learning_rate=r["learning_rate"], gradient_norm=r["gradient_norm"])
        for part, key in (("train", "train"), ("val", "validation"), ("val_rollout", "validation_rollout")):
            for term, v in r[key].items():
                row[f"{part}_{term}"] = v
        rows.append(row)
        _write_log(log_path, rows)
        if not quiet:
            v = r["validation"]
            print(f"epoch {r['epoch']}/{p['epochs']}  train {r['train']['total']:.2f}  val {v['total']:.2f} "
                  f"rollout {r['validation_rollout']['total']:.2f} "
                  f"(x {v['reconstruction_x']:.1f}, g {v['reconstruction_g']:.1f}, kl {v['kl_motion']:.1f}+"
                  f"{v['kl_interaction']:.1f})  p_sample {r['sampling_probability']:.2f}  {r['seconds']:.0f} s"
                  f"{'  best' if r['best'] else ''}  eta {_fmt_time(p['eta'])}", file=sys.stderr)
        return True

    start = time.time()
    trainer.run(progress)
    summary["train_seconds"] = round(float(rows[-1]["elapsed"]) if rows else time.time() - start, 1)
    summary["epochs"] = len(rows)
    best = min(rows, key=lambda r: float(r["val_rollout_total"])) if rows else None
    if best:
        summary["best_epoch"] = int(best["epoch"])
        summary["validation"] = {k[4:]: float(v) for k, v in best.items()
                                 if k.startswith("val_") and not k.startswith("val_rollout_")}
        summary["validation_rollout"] = {k[12:]: float(v) for k, v in best.items() if k.startswith("val_rollout_")}
    # Rewrite the best weights with the final summary.
    final = _native.MotionModel.load(out)
    final.save(out, [("summary", json.dumps(summary)), meta[1]])
    plot_losses(rows, png, title=f"{variant} ({size})")
    return summary


def _write_log(path: str, rows: list) -> None:
    def write(f):
        w = csv.DictWriter(f, fieldnames=LOG_FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    atomic_write(path, write, mode="w")


def plot_losses(rows: list, png: str, title: str = "") -> None:
    """Training and validation loss per epoch, with the phase of the schedule shaded."""
    if not rows:
        return
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    e = [int(r["epoch"]) for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    ax = axes[0]
    ax.plot(e, [float(r["train_total"]) for r in rows], label="train (with rollouts)")
    ax.plot(e, [float(r["val_total"]) for r in rows], label="validation (one step)")
    ax.plot(e, [float(r["val_rollout_total"]) for r in rows], label="validation (10-step rollouts)")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss")
    ax.set_title(f"{title}: total loss")
    ax2 = ax.twinx()
    ax2.plot(e, [float(r["sampling_probability"]) for r in rows], "k:", label="P(feed back prediction)")
    ax2.set_ylim(0, 1.05)
    ax2.set_ylabel("scheduled sampling")
    ax.legend(loc="upper right", fontsize=8)
    ax = axes[1]
    for term in ("reconstruction_x", "reconstruction_g", "kl_motion", "kl_interaction", "consistency", "contact",
                 "joint_consistency"):
        v = [float(r[f"val_{term}"]) for r in rows]
        if max(v) > 0:
            ax.plot(e, v, label=term)
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_title("validation terms")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write(png, lambda f: fig.savefig(f, dpi=90, format="png"))
    plt.close(fig)
