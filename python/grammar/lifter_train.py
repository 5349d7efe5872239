"""Training the 2D-to-3D lifter (native/include/grammar/lifter.h; grammar.lifter lifts with it):
its training data, `grammar train-lifter` and its model card.

Training data: every epoch, each training clip (CMU weighted up, as the motion prior's recipe) is
augmented anew (mirrored, re-posed on another body of 1.45 to 2.0 m, replayed at 0.8 to 1.25x),
cut into WINDOW-frame sequences, and each sequence is seen by a random static camera of
`grammar eval video`'s ranges (eval/video.random_camera) as a detector would see it (keypoints):
a keypoint format drawn from FORMATS with its own joint placement (FORMAT_OFFSETS), Gaussian noise,
outliers, missing joints and frames. Optionally (off by default, and in the shipped lifters) a
share of the clips is re-posed seated (grammar.seated, `--seated`) and a share of the sequences is
seen by near cameras in portrait (NEAR_CAMERAS, `--near`). The seeds are SeedSequences of (SEED_OFFSET, seed, epoch,
clip, VIEWS) and (SEED_OFFSET, seed, epoch, 0, SHUFFLE): five words, none zero at the end, which no
plain integer below 2^128 (what the evaluation draws its cameras from) gives.

    >>> from grammar import lifter_train
    >>> lifter_train.train_lifter("build/data/motion_v1.grmd", "models/lifter.grmw", epochs=30)
"""
from __future__ import annotations

import csv
import os
import time

import numpy as np

from . import _native, dataset, train
from .seated import SEATED, seated
from .eval import video
from .io.keypoints import mapping

WINDOW = 90          # frames per training sequence (the evaluation's clip length)
STRIDE = 45          # frames between the starts of a clip's sequences
BATCH = 16           # sequences per update
SEED_OFFSET = 10**6  # the first word of every training SeedSequence
VIEWS, SHUFFLE = 1, 2  # their last word: a clip's views, an epoch's order
FORMATS = ("openpose", "coco17", "mediapipe")
# Augmentation of the motion (augment.h): the prior's recipe, but with the body's size varied too,
# since the lifter must see people of every height.
AUGMENT = dict(train.AUGMENT, keep_leg_length=False)
SOURCE_WEIGHTS = train.SOURCE_WEIGHTS

# Where detectors put the joints they share with SMPL, as per-clip random shifts in metres (the
# assumed ranges; no data here has both, see docs/MODEL.md "Lifter"): detector hips sit higher and
# wider than SMPL's hip joint centres, shoulders higher and further out, the big toe or foot index
# ahead of SMPL's toe joint; the ears' midpoint (the head keypoint) and the ankles are jittered.
FORMAT_OFFSETS = dict(hip_up=(0.0, 0.08), hip_out=(0.0, 0.05), shoulder_up=(0.0, 0.04),
                      shoulder_out=(0.0, 0.03), toe_forward=(0.0, 0.06), head=0.03, ankle=0.02)
# Cameras nearer than the benchmark's, in portrait, as webcams and phones stand (`--near`):
# caliscope's two full-body webcams see a seated person's pelvis from 0.98 and 1.03 m, 720 x 1280
# upright, focal 706 and 634 px, and look up at them. Where no near camera sees a stretch whole, it
# gets a benchmark camera instead.
NEAR_CAMERAS = dict(video.CAMERA_RANGES, height=(0.3, 2.5), distance=(0.7, 2.2), pitch=(-30.0, 40.0),
                    focal=(400.0, 1400.0), size=(1080, 1920))
# Detector noise per clip: Gaussian sigma (px), outlier rate, missing keypoints and frames.
NOISE = dict(sigma=(1.0, 10.0), outliers=(0.0, 0.08), missing=(0.0, 0.06), missing_frames=(0.0, 0.04))

J = {name: k for k, name in enumerate(_native.JOINT_NAMES)}
CONTACT_JOINTS = tuple(_native.CONTACT_JOINTS)  # the contacts' columns


def detector_joints(rng: np.random.Generator, joints: np.ndarray) -> np.ndarray:
    """World joints (T x 22 x 3, z up) moved to where a detector's keypoints would be (FORMAT_OFFSETS,
    one draw per clip); the pelvis and neck keypoints follow the hips' and shoulders' midpoints."""
    o = FORMAT_OFFSETS
    u = lambda r: rng.uniform(*r)  # noqa: E731
    out = joints.copy()
    up = np.array([0.0, 0.0, 1.0])
    for left, right, rise, spread in (("left_hip", "right_hip", u(o["hip_up"]), u(o["hip_out"])),
                                      ("left_shoulder", "right_shoulder", u(o["shoulder_up"]), u(o["shoulder_out"]))):
        a, b = joints[:, J[left]], joints[:, J[right]]
        side = (a - b) / np.maximum(np.linalg.norm(a - b, axis=-1, keepdims=True), 1e-6)
        out[:, J[left]] = a + spread * side + rise * up
        out[:, J[right]] = b - spread * side + rise * up
    out[:, J["pelvis"]] = 0.5 * (out[:, J["left_hip"]] + out[:, J["right_hip"]])
    out[:, J["neck"]] = 0.5 * (out[:, J["left_shoulder"]] + out[:, J["right_shoulder"]])
    forward = u(o["toe_forward"])
    for ankle, toe in (("left_ankle", "left_foot"), ("right_ankle", "right_foot")):
        d = joints[:, J[toe]] - joints[:, J[ankle]]
        d[:, 2] = 0.0
        d /= np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-6)
        out[:, J[toe]] += forward * d
        out[:, J[ankle], 2] += rng.uniform(-o["ankle"], o["ankle"])
    out[:, J["head"]] += rng.uniform(-o["head"], o["head"], 3)
    return out


def keypoints(rng: np.random.Generator, joints: np.ndarray, camera: dict, layout: str):
    """(points T x 22 x 2, confidence T x 22): the world joints as `layout`'s detector would give
    them through `camera` (NOISE; joints the layout lacks are missing)."""
    uv, _ = video.project(detector_joints(rng, joints), camera["K"], camera["R"], camera["t"])
    T = len(uv)
    n = NOISE
    points = uv + rng.normal(0.0, rng.uniform(*n["sigma"]), uv.shape)
    confidence = rng.uniform(0.5, 1.0, (T, 22))
    outlier = rng.random((T, 22)) < rng.uniform(*n["outliers"])
    angle = rng.uniform(0.0, 2 * np.pi, (T, 22))
    size = rng.uniform(20.0, 150.0, (T, 22))
    points[outlier] += (size[..., None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1))[outlier]
    confidence[outlier] = rng.uniform(0.2, 0.9, outlier.sum())
    confidence[rng.random((T, 22)) < rng.uniform(*n["missing"])] = 0.0
    confidence[rng.random(T) < rng.uniform(*n["missing_frames"])] = 0.0
    confidence[:, [k for k, (src, _) in enumerate(mapping(layout)) if not src]] = 0.0
    W, H = camera["size"]
    inside = (points[..., 0] >= 0) & (points[..., 0] < W) & (points[..., 1] >= 0) & (points[..., 1] < H)
    confidence[~inside] = 0.0
    points[confidence <= 0] = np.nan
    return points, confidence


def target(joints: np.ndarray, contacts: np.ndarray, camera: dict) -> np.ndarray:
    """The lifter's target (T x 76, lifter.h's layout) of world joints seen by `camera`."""
    c = joints @ camera["R"].T + camera["t"]
    T = len(c)
    out = np.zeros((T, _native.LIFTER_OUTPUT_SIZE), np.float32)
    out[:, :63] = (c[:, 1:] - c[:, :1]).reshape(T, 63)
    out[:, 63] = np.log(c[:, 0, 2])
    out[:, 64:67] = camera["R"] @ np.array([0.0, 0.0, 1.0])
    out[:, 67:76] = contacts
    return out


def training_camera(rng: np.random.Generator, joints: np.ndarray, near_share: float = 0.0) -> dict:
    """A random camera that sees the whole sequence: a near one (NEAR_CAMERAS) near_share of the
    time where one does, else one of the benchmark's (at 0 no draw is made for it)."""
    if near_share > 0 and rng.random() < near_share:
        try:
            return video.random_camera(rng, joints, ranges=NEAR_CAMERAS)
        except RuntimeError:
            pass
    return video.random_camera(rng, joints)


def view(rng: np.random.Generator, joints: np.ndarray, contacts: np.ndarray, near_share: float = 0.0):
    """(input F x 90, target F x 76) of one sequence, through a random camera and detector."""
    camera = training_camera(rng, joints, near_share)
    points, confidence = keypoints(rng, joints, camera, FORMATS[rng.integers(len(FORMATS))])
    return _native.lifter_input(points, confidence, camera["K"]), target(joints, contacts, camera)


def _sequences(joints: np.ndarray) -> list:
    """Start frames of a clip's WINDOW-frame sequences, STRIDE apart, the last one ending with the
    clip (none in a clip shorter than WINDOW)."""
    starts = list(range(0, len(joints) - WINDOW + 1, STRIDE))
    if starts and starts[-1] + WINDOW < len(joints):
        starts.append(len(joints) - WINDOW)
    return starts


def epoch_data(data: dataset.MotionDataset, split: str, seed: int, epoch: int, augment: bool = True,
               max_clips: int | None = None, seated_share: float = 0.0, near_share: float = 0.0):
    """(inputs S x WINDOW x 90, targets S x WINDOW x 76) of one epoch of a split, from its seeds;
    seated_share of the clips' copies re-posed seated (seated(); at 0 no draw is made, so the
    epochs are those of the recipe before it); near_share of the sequences seen by near cameras
    (training_camera)."""
    inputs, targets = [], []
    for i, c in train._clips_of(data, split, max_clips):
        copies = SOURCE_WEIGHTS.get(c.rig, 1.0) if augment else 1.0
        rng = np.random.default_rng([SEED_OFFSET, seed, epoch, i, VIEWS])
        n = int(copies) + (rng.random() < copies - int(copies))
        for copy in range(n):
            clip = dataset.motion_clip(data, i)
            contacts = data.clip_arrays(i)["contacts"].astype(np.float64)
            if augment:
                a = _native.augment(clip, AUGMENT, int(rng.integers(2**63)))
                clip, contacts = a["clip"], a["contacts"]
            joints = np.asarray(clip.joints).reshape(-1, 22, 3)
            if seated_share > 0 and rng.random() < seated_share:
                joints, contacts = seated(rng, joints, contacts)
            for s in _sequences(joints):
                try:
                    x, y = view(rng, joints[s:s + WINDOW], contacts[s:s + WINDOW], near_share)
                except RuntimeError:  # no camera of the ranges sees this stretch whole: skipped
                    continue
                inputs.append(x)
                targets.append(y)
    if not inputs:
        raise ValueError(f"the {split} split has no clip of {WINDOW} frames or more")
    return np.stack(inputs).astype(np.float32), np.stack(targets).astype(np.float32)


LOG_FIELDS = ["epoch", "seconds", "elapsed", "learning_rate", "sequences", "train_total", "train_joint_mm",
              "val_total", "val_joints", "val_depth", "val_up", "val_contacts", "val_joint_mm", "val_up_deg",
              "val_depth_pct"]
VALIDATION_EPOCH = 10**4  # the validation views' epoch word: drawn once, never a training epoch's


def up_error_deg(outputs: np.ndarray, targets: np.ndarray) -> float:
    """Mean angle (degrees) between predicted and true up directions of S x F x 76 arrays."""
    p, t = outputs[..., 64:67], targets[..., 64:67]
    cos = (p * t).sum(-1) / np.maximum(np.linalg.norm(p, axis=-1) * np.linalg.norm(t, axis=-1), 1e-9)
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).mean())


def _learning_rate(base: float, progress: float) -> float:
    """Cosine decay from base to base / 20 as progress goes from 0 to 1."""
    return base / 20 + (base - base / 20) * 0.5 * (1 + np.cos(np.pi * min(1.0, progress)))


# What a checkpoint written before the trainer took these options was trained with.
RUN_DEFAULTS = dict(learning_rate=repr(1e-3), loss_weights="{}", init_from="", seated_share=repr(0.0),
                    near_share=repr(0.0))


def _loss_weights_text(weights: dict) -> str:
    """The loss weights that differ from lifter.h's defaults (100), as the metadata records them:
    sorted, as floats, so that one choice always reads the same."""
    return repr({k: float(v) for k, v in sorted(weights.items()) if float(v) != 100.0})


def _weights_id(path: str) -> str:
    """A weight file as the metadata names it: its name and the start of its SHA-256."""
    import hashlib
    with open(path, "rb") as f:
        return f"{os.path.basename(path)} sha256:{hashlib.sha256(f.read()).hexdigest()[:12]}"


def _resumed(trainer, checkpoint: str, log_path: str, meta: dict) -> tuple:
    """(epochs done, best validation loss, seconds trained, log rows) of a checkpoint, checked to be
    of the same run: seed and epochs (the learning rate's schedule depends on them), the learning
    rate, the loss weights and the starting weights (a checkpoint older than these three was of
    the defaults)."""
    saved = dict(RUN_DEFAULTS, **trainer.resume(checkpoint))
    for key in ("seed", "epochs", *RUN_DEFAULTS):
        if saved.get(key) != meta[key]:
            raise ValueError(f"{checkpoint}: the checkpoint is of a run with {key} {saved.get(key)}, this one has "
                             f"{meta[key]}; give the same, or another --out")
    done = int(saved["epoch"])
    rows = []
    if os.path.exists(log_path):
        with open(log_path) as f:
            rows = [r for r in csv.DictReader(f) if int(r["epoch"]) <= done]
    return done, float(saved["best"]), float(saved["elapsed"]), rows


def _train_epoch(trainer, x: np.ndarray, y: np.ndarray, seed: int, epoch: int, epochs: int, base_lr: float):
    """One epoch's updates in its shuffled order: (mean loss, mean joint error in m)."""
    order = np.random.default_rng([SEED_OFFSET, seed, epoch, 0, SHUFFLE]).permutation(len(x))
    batches = range(0, len(order), BATCH)  # the last one may be smaller
    sums = np.zeros(2)
    for k, b in enumerate(batches):
        trainer.set_learning_rate(_learning_rate(base_lr, (epoch + k / len(batches)) / epochs))
        idx = order[b:b + BATCH]
        loss = trainer.step(x[idx], y[idx])
        sums += (loss.total, loss.joint_error)
    return sums / len(batches)


def _validate(trainer, x: np.ndarray, y: np.ndarray, chunk: int = 64) -> dict:
    """The validation loss and, from the outputs (chunk sequences at a time), the up direction's
    mean angle error and the root depth's mean relative error."""
    val = trainer.evaluate(x, y)
    net = trainer.lifter
    up, depth = [], []
    for c in range(0, len(x), chunk):
        out = net.forward(x[c:c + chunk])
        up.append(up_error_deg(out, y[c:c + chunk]) * len(out))
        depth.append(float(np.abs(np.expm1(out[..., 63] - y[c:c + chunk, :, 63])).mean()) * len(out))
    return dict(val_total=val.total, val_joints=val.joints, val_depth=val.depth, val_up=val.up,
                val_contacts=val.contacts, val_joint_mm=1000 * val.joint_error, val_up_deg=sum(up) / len(x),
                val_depth_pct=100 * sum(depth) / len(x))


def train_lifter(data_path: str, out: str, epochs: int = 30, seed: int = 1, channels: int = 256, blocks: int = 3,
                 learning_rate: float = 1e-3, resume: bool = True, max_clips: int | None = None,
                 command: str = "", quiet: bool = False, max_epochs: int | None = None,
                 init_from: str | None = None, loss_weights: dict | None = None, seated_share: float = 0.0,
                 near_share: float = 0.0) -> dict:
    """Trains a lifter on the data set's training split (module text), keeping the weights of the
    lowest validation loss at `out`; OUT.ckpt (after every epoch) resumes it, OUT.csv logs it, and
    OUT.md is its model card once every epoch is done. max_epochs stops this run after that many
    epochs (a session's share of a longer run). init_from: a lifter weight file to start from (a
    second stage; its architecture replaces channels and blocks) instead of seed's He
    initialisation. loss_weights: the loss's weights by name (joints, depth, up, contacts; lifter.h's
    LifterLossWeights, 100 each) that differ from the defaults. seated_share: the share of the
    training clips re-posed seated (seated(), SEATED; 0 to 1); near_share, of the sequences seen
    by near cameras (NEAR_CAMERAS); both apply to the validation views too. Returns dict(out, epochs,
    best_validation, elapsed, log, trained: the epochs this call trained)."""
    from concurrent.futures import ThreadPoolExecutor
    from .atomic import atomic_write
    say = (lambda text: None) if quiet else (lambda text: print(text, flush=True))
    stem = out[:-5] if out.endswith(".grmw") else out
    checkpoint, log_path = stem + ".ckpt", stem + ".csv"
    for name, share in (("seated_share", seated_share), ("near_share", near_share)):
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"train_lifter: {name} must be within 0 and 1, got {share}")
    data = dataset.read(data_path)
    val_x, val_y = epoch_data(data, "val", seed, VALIDATION_EPOCH, augment=False, max_clips=max_clips,
                              seated_share=seated_share, near_share=near_share)
    loss_weights = dict(loss_weights or {})
    if init_from:
        net = _native.Lifter.load(init_from)
    else:
        net = _native.Lifter(channels, blocks)
        net.init(seed)
    trainer = _native.LifterTrainer(net, learning_rate=learning_rate, weights=loss_weights)
    meta = dict(recipe="lifter v1: augment " + ",".join(f"{k}={v}" for k, v in AUGMENT.items()) +
                f"; CMU weights {SOURCE_WEIGHTS}; formats {','.join(FORMATS)}; offsets {FORMAT_OFFSETS}; noise {NOISE}" +
                (f"; seated {seated_share:g} of the clips, {SEATED}" if seated_share else "") +
                (f"; near cameras {near_share:g} of the time, {NEAR_CAMERAS}" if near_share else ""),
                seed=str(seed), epochs=str(epochs), window=str(WINDOW), data=os.path.basename(data_path),
                learning_rate=repr(float(learning_rate)), loss_weights=_loss_weights_text(loss_weights),
                init_from=_weights_id(init_from) if init_from else "", seated_share=repr(float(seated_share)),
                near_share=repr(float(near_share)),
                command=command,
                commit=train._git_commit())
    done, best, elapsed, rows = 0, float("inf"), 0.0, []
    if resume and os.path.exists(checkpoint):
        done, best, elapsed, rows = _resumed(trainer, checkpoint, log_path, meta)
        say(f"resumed {checkpoint} after epoch {done} of {epochs}")
    last = epochs if max_epochs is None else min(epochs, done + max_epochs)
    pool = ThreadPoolExecutor(1)
    draw = lambda e: pool.submit(epoch_data, data, "train", seed, e, True, max_clips, seated_share,
                                       near_share) if e < last else None  # noqa: E731
    upcoming, trained = draw(done), []
    try:
        for epoch in range(done, last):
            t0 = time.time()
            x, y = upcoming.result()
            upcoming = draw(epoch + 1)  # drawn while this one trains
            train_loss, train_joint = _train_epoch(trainer, x, y, seed, epoch, epochs, learning_rate)
            row = dict(epoch=epoch + 1, learning_rate=_learning_rate(learning_rate, (epoch + 1) / epochs),
                       sequences=len(x), train_total=train_loss, train_joint_mm=1000 * train_joint,
                       **_validate(trainer, val_x, val_y))
            seconds = time.time() - t0
            elapsed += seconds
            row.update(seconds=round(seconds, 1), elapsed=round(elapsed, 1))
            rows.append(row)
            improved = row["val_total"] < best
            if improved:
                best = row["val_total"]
                trainer.lifter.save(out, dict(meta, epoch=str(epoch + 1), validation_loss=f"{best:.6f}",
                                              validation_joint_mm=f"{row['val_joint_mm']:.1f}",
                                              validation_up_deg=f"{row['val_up_deg']:.2f}"))
            # The log first: a checkpoint never runs ahead of it (a resumed run drops rows past it).
            atomic_write(log_path, lambda f: _write_rows(f, rows), mode="w")
            trainer.save_checkpoint(checkpoint, dict(meta, epoch=str(epoch + 1), best=repr(best),
                                                     elapsed=repr(elapsed)))
            trained.append(epoch + 1)
            say(f"epoch {epoch + 1}/{epochs}  train {train_loss:.3f}  val {row['val_total']:.3f}  joints "
                f"{row['val_joint_mm']:.1f} mm  up {row['val_up_deg']:.2f} deg  depth {row['val_depth_pct']:.1f}%  "
                f"{len(x)} sequences  {seconds:.0f} s" + ("  best" if improved else ""))
    finally:
        pool.shutdown(wait=False, cancel_futures=True)  # an interrupted run does not wait for the next epoch's data
    if len(rows) >= epochs and os.path.exists(out):
        card = model_card(out, rows)
        atomic_write(stem + ".md", lambda f: f.write(card), mode="w")
    return dict(out=out, epochs=epochs, best_validation=best, elapsed=elapsed, log=rows, trained=trained)


def model_card(path: str, rows: list) -> str:
    """The model card of a trained lifter: what it is, how it was trained, its validation numbers
    and the data's licences."""
    from .model_report import LICENCE
    meta = _native.read_weight_file(path)["metadata"]
    net = _native.Lifter.load(path)
    best = next(r for r in rows if int(r["epoch"]) == int(meta["epoch"]))
    f = lambda r, k, d=1: f"{float(r[k]):.{d}f}"  # noqa: E731
    lr = float(meta.get("learning_rate", "1e-3"))
    weights = meta.get("loss_weights", "{}")
    weights = "as lifter.h's defaults (100 each)" if weights in ("{}", "") else weights + ", any other 100"
    return "\n".join([
        f"# Model card: `{os.path.basename(path)}`", "",
        f"{meta['architecture']}: {net.parameter_count:,} parameters, receptive field {net.receptive_field} frames "
        f"(centred); weight file format v{_native.WEIGHT_FILE_VERSION}, kind `{_native.LIFTER_FILE_KIND}`.", "",
        "The 2D-to-3D lifter of this project (native/include/grammar/lifter.h, docs/MODEL.md \"Lifter\"): from a "
        "static camera's SMPL-22 keypoint track (normalised by the focal length, with confidences and a missing "
        "mask) to each frame's root-relative 3D joints in the camera, the root's depth, the up direction in the "
        "camera and the 9 contact joints' probabilities. The 2D initialiser and the first ground estimate use it.", "",
        "## Training", "",
        f"- Command: `{meta.get('command', '?')}`",
        f"- Seed {meta.get('seed')}, code commit {meta.get('commit')}, {len(rows)} epochs in "
        f"{float(rows[-1]['elapsed']) / 60:.0f} min on one core (a second draws the next epoch's data)",
        f"- Data: {meta.get('recipe')}",
        f"- Sequences of {meta.get('window')} frames at 30 Hz, {rows[-1]['sequences']} in the last epoch; Adam, "
        f"cosine decay of the learning rate from {lr:g} to {lr / 20:g}; loss weights {weights}" +
        (f"; started from the weights of `{meta['init_from'].split()[0]}` ({meta['init_from'].split()[-1]})"
         if meta.get("init_from") else ""),
        f"- The weights are those of epoch {meta['epoch']}, the lowest validation loss", "",
        "## Validation (the validation split, one random camera per sequence, no augmentation)", "",
        "| root-relative joint error mm | up direction error ° | root depth error % | loss |",
        "|---|---|---|---|",
        f"| {f(best, 'val_joint_mm')} | {f(best, 'val_up_deg', 2)} | {f(best, 'val_depth_pct')} | "
        f"{f(best, 'val_total', 3)} |", "",
        LICENCE]) + "\n"


def _write_rows(f, rows: list) -> None:
    w = csv.DictWriter(f, fieldnames=LOG_FIELDS, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
