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


def load_split(data: dataset.MotionDataset, split: str, max_clips: int | None = None) -> _native.TransitionSet:
    """The transitions of one split ("train", "val", "test") of a data set read by dataset.read."""
    s = _native.TransitionSet()
    for i, c in enumerate(data.clips):
        if c.split != split or c.frames < 2:
            continue
        s.add_clip(dataset.motion_clip(data, i), data.clip_arrays(i)["contacts"].astype(np.float64))
        if max_clips and s.num_clips >= max_clips:
            break
    if s.size == 0:
        raise ValueError(f"the data set has no {split} clips")
    return s


def load_splits(path: str, max_clips: int | None = None) -> dict:
    data = dataset.read(path)
    return {split: load_split(data, split, max_clips) for split in ("train", "val")}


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
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=os.path.dirname(__file__), timeout=5).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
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
          **overrides) -> dict:
    """Trains one model; writes out (best weights), out + ".ckpt", out + ".csv" and out + ".png".

    init: start from these weights instead of a fresh model (fine-tuning; variant and size are
    then the file's), with the whole run in full rollouts. Returns the summary stored in the weight
    file's metadata.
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
    summary = dict(variant=variant, size=size, seed=seed, command=command, commit=_git_commit(),
                   train_transitions=sets["train"].size, train_clips=sets["train"].num_clips,
                   val_transitions=sets["val"].size, machine=f"{platform.machine()}, {os.cpu_count()} cores")
    options = dict(DEFAULTS, **schedule(epochs), seed=seed, checkpoint_path=ckpt, best_path=out)
    if start_model is not None:  # fine-tuning: rollouts from the first epoch, full KL weight
        options.update(teacher_forcing_epochs=0, scheduled_sampling_epochs=1, kl_anneal_epochs=1)
        summary["init"] = dict(path=init, summary=json.loads(_native.read_weight_file(init)["metadata"]
                                                             .get("summary", "{}")))
    options.update(overrides)
    model = start_model if start_model is not None else _native.MotionModel.create(config, sets["train"], seed)
    summary["parameters"] = model.parameter_count
    summary["architecture"] = model.description
    meta = [("summary", json.dumps(summary)), ("options", json.dumps({k: v for k, v in options.items()
                                                                        if k not in ("checkpoint_path", "best_path")}))]
    options["metadata"] = meta
    trainer = _native.Trainer(model, sets["train"], sets["val"], options)
    rows = []
    if resume and os.path.exists(ckpt):
        trainer.resume(ckpt)
        if os.path.exists(log_path):
            with open(log_path) as f:
                rows = [r for r in csv.DictReader(f) if int(r["epoch"]) <= trainer.epoch]
        if not quiet:
            print(f"resumed from {ckpt} after epoch {trainer.epoch}", file=sys.stderr)
    if not quiet:
        print(f"{model.description}: {model.parameter_count:,} parameters; {sets['train'].size:,} training "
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
