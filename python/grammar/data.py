"""`grammar data build`: the real motion capture in shared/data turned into the training data set.

Unpacks the archives (once), converts every clip (see mocap.py), applies the split from
shared/DATA.md, and writes `motion_v1.grmd` (see dataset.py) plus `summary.json` with clips,
frames and hours per split, the minimum-pelvis-height histogram, contact rates and the
retargeting error per rig.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import glob
import hashlib
import json
import os
import re
import sys
import tarfile
import time

import numpy as np

from . import _native, dataset
from .atomic import atomic_write
from .mocap import convert_bvh

ARCHIVES = ("bandai-namco-1", "bandai-namco-2", "cmu-acrnn-dance-martial", "cmu-131-bvh11")
# The CMU MotionBuilder rig is only in Debian's assimp-testmodels: retargeted for the error
# table, not part of the data set (it is a single subject's fixture).
EXTRA_FIXTURES = ("/usr/share/assimp/models/BVH/01_01.bvh", "/usr/share/assimp/models/BVH/01_03.bvh")
DATASET_FILE = "motion_v1.grmd"
PELVIS_BUCKETS = (0.0, 0.3, 0.6, 1.0, 2.0)
CMU_DANCE_TEST = {("martial", "10"), ("salsa", "10"), ("salsa", "25"), ("indian", "15")}


@dataclasses.dataclass
class Source:
    path: str
    name: str       # <archive>/<path inside>
    collection: str
    split: str      # train, val, test, or "" for report-only fixtures


def default_data_dir() -> str:
    """shared/data beside the project root (the checkout's parent's `shared/data`)."""
    here = os.path.dirname(os.path.abspath(__file__))
    for root in (os.getcwd(), os.path.join(here, "..", ".."), os.path.join(here, "..", "..", "..")):
        cand = os.path.normpath(os.path.join(root, "..", "shared", "data"))
        if os.path.isdir(cand):
            return cand
    return os.path.normpath(os.path.join(os.getcwd(), "..", "shared", "data"))


def unpack(data_dir: str, raw_dir: str) -> None:
    """Unpacks each archive into raw_dir/<archive>/ once (a marker file records it)."""
    for name in ARCHIVES:
        src = os.path.join(data_dir, name + ".tar.xz")
        if not os.path.exists(src):
            raise FileNotFoundError(f"missing archive {src} (see shared/DATA.md)")
        dest = os.path.join(raw_dir, name)
        marker = os.path.join(dest, ".unpacked")
        stamp = f"{os.path.getsize(src)} {int(os.path.getmtime(src))}"
        if os.path.exists(marker):
            with open(marker) as f:
                if f.read() == stamp:
                    continue
        print(f"unpacking {name}.tar.xz", file=sys.stderr)
        os.makedirs(dest, exist_ok=True)
        with tarfile.open(src) as tar:
            tar.extractall(dest, filter="data")
        atomic_write(marker, lambda f: f.write(stamp), mode="w")


def split_of(collection: str, rel: str) -> str:
    """The train/val/test split from shared/DATA.md."""
    base = os.path.basename(rel)[:-4]
    if collection == "bandai-namco-2":
        number = int(base.rsplit("_", 1)[1])
        return "test" if number % 10 == 5 else "val" if number % 10 == 0 else "train"
    if collection == "bandai-namco-1":
        style = base.split("_")[-2]
        return "test" if style in ("giant", "chimpira") else "val" if style == "musical" else "train"
    if collection == "cmu-acrnn-dance-martial":
        return "test" if (os.path.basename(os.path.dirname(rel)), base) in CMU_DANCE_TEST else "train"
    if collection == "cmu-131-bvh11":
        return "test"
    raise ValueError(f"unknown collection {collection}")


def list_sources(raw_dir: str) -> list[Source]:
    out = []
    for collection in ARCHIVES:
        root = os.path.join(raw_dir, collection)
        for path in sorted(glob.glob(os.path.join(root, "**", "*.bvh"), recursive=True)):
            rel = os.path.relpath(path, root)
            base = os.path.basename(rel)
            short = rel.split(os.sep, 1)[1] if os.sep in rel else rel  # drop the archive's top folder
            short = short.replace("data" + os.sep, "", 1) if collection.startswith("bandai") else short
            if base == "standard.bvh" or base.startswith("scaled_"):
                continue  # a rest-pose file; metre copies of takes already included
            out.append(Source(path, f"{collection}/{short}", collection, split_of(collection, rel)))
    seen, unique = set(), []
    for src in out:  # the archives carry a few takes twice, under two paths
        with open(src.path, "rb") as f:
            digest = hashlib.sha1(f.read()).hexdigest()
        if digest not in seen:
            seen.add(digest)
            unique.append(src)
    out = unique
    for path in EXTRA_FIXTURES:
        if os.path.exists(path):
            out.append(Source(path, "assimp-testmodels/" + os.path.basename(path), "assimp-testmodels", ""))
    return out


def _convert(src: Source):
    try:
        return src, convert_bvh(src.path), None
    except (ValueError, OSError) as e:
        return src, None, str(e)


class _Progress:
    """One line on a terminal, redrawn at most 4 times a second; a line per 10% otherwise."""

    def __init__(self, total: int):
        self.total, self.started, self.last, self.tty = total, time.time(), 0.0, sys.stderr.isatty()

    def __call__(self, done: int, name: str) -> None:
        now = time.time()
        elapsed = now - self.started
        eta = elapsed / done * (self.total - done)
        line = f"[{done}/{self.total}] {elapsed:4.0f}s elapsed, ETA {eta:4.0f}s  {name[-50:]}"
        if self.tty and (now - self.last > 0.25 or done == self.total):
            sys.stderr.write("\r" + line.ljust(100) + ("\n" if done == self.total else ""))
            self.last = now
        elif not self.tty and (done * 10 // self.total != (done - 1) * 10 // self.total):
            sys.stderr.write(line + "\n")
        sys.stderr.flush()


def build(out_dir: str, data_dir: str | None = None, force: bool = False, workers: int = 2) -> dict:
    """Builds the data set in out_dir (idempotent: a finished build is reused unless force)."""
    data_dir = data_dir or default_data_dir()
    summary_path = os.path.join(out_dir, "summary.json")
    dataset_path = os.path.join(out_dir, DATASET_FILE)
    if not force and os.path.exists(summary_path) and os.path.exists(dataset_path):
        with open(summary_path) as f:
            summary = json.load(f)
        if summary.get("format_version") == dataset.VERSION:
            print(f"data set up to date: {dataset_path} (use --force to rebuild)", file=sys.stderr)
            return summary
    raw_dir = os.path.join(out_dir, "raw")
    unpack(data_dir, raw_dir)
    sources = list_sources(raw_dir)
    started = time.time()
    progress = _Progress(len(sources))
    results, failures = [], []
    with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as pool:
        for done, (src, cap, err) in enumerate(pool.map(_convert, sources), 1):
            progress(done, src.name)
            if err:
                failures.append({"clip": src.name, "error": err})
            else:
                results.append((src, cap))

    # Each glitch-free segment of a clip becomes a clip of the data set ("name#k" after the first).
    clips, pieces, start = [], [], 0
    for s, c in results:
        if not s.split:
            continue
        for k, (a, b) in enumerate(c.segments):
            clips.append(dataset.ClipInfo(s.name + (f"#{k}" if k else ""), s.split, c.rig, b - a, start,
                                          c.floor_offset, c.unit, c.source_fps, c.clip.offsets))
            pieces.append((c, a, b))
            start += b - a
    os.makedirs(out_dir, exist_ok=True)
    dataset.write(dataset_path, 30.0, clips,
                  np.concatenate([c.clip.trans[a:b] for c, a, b in pieces]),
                  np.concatenate([c.clip.rotations[a:b] for c, a, b in pieces]),
                  np.concatenate([c.clip.joints[a:b] for c, a, b in pieces]),
                  np.concatenate([c.contacts[a:b] for c, a, b in pieces]))
    summary = summarize(results, failures, time.time() - started)
    atomic_write(summary_path, lambda f: json.dump(summary, f, indent=1), mode="w")
    print(f"wrote {dataset_path} ({start} frames) and {summary_path}", file=sys.stderr)
    return summary


def summarize(results, failures, seconds: float) -> dict:
    names = [_native.JOINT_NAMES[j] for j in _native.CONTACT_JOINTS]
    splits = {}
    for split in dataset.SPLITS:
        pieces = [(c, a, b) for s, c in results if s.split == split for a, b in c.segments]
        frames = sum(b - a for _, a, b in pieces)
        min_pelvis = [float(c.clip.joints[a:b, 0, 2].min()) for c, a, b in pieces]
        hist = np.histogram(min_pelvis, bins=PELVIS_BUCKETS)[0] if pieces else np.zeros(4, int)
        contacts = np.concatenate([c.contacts[a:b] for c, a, b in pieces]).mean(0) if pieces else np.zeros(9)
        splits[split] = {
            "clips": len(pieces), "frames": frames, "hours": frames / 30.0 / 3600.0,
            "min_pelvis_height_histogram": {f"{a}-{b}": int(h) for a, b, h in zip(PELVIS_BUCKETS, PELVIS_BUCKETS[1:], hist)},
            "contact_rate": {n: float(r) for n, r in zip(names, contacts)},
        }
    by_collection = {}
    for s, c in results:
        d = by_collection.setdefault(s.collection, {"rig": c.rig, "clips": 0, "err": [], "err30": [],
                                                     "max": 0.0, "max30": 0.0, "fps": set(), "unit": set(),
                                                     "trimmed": 0, "floor": [], "glitches": 0,
                                                     "frames": 0, "kept": 0})
        d["clips"] += 1
        d["err"].append(c.fk_error.ravel())
        d["err30"].append(c.fk_error_30hz.ravel())
        d["max"] = max(d["max"], float(c.fk_error.max()))
        d["max30"] = max(d["max30"], float(c.fk_error_30hz.max(initial=0.0)))
        d["fps"].add(round(c.source_fps, 3))
        d["unit"].add(round(c.unit, 6))
        d["trimmed"] += c.trimmed_frames
        d["glitches"] += c.glitches
        d["frames"] += len(c.clip)
        d["kept"] += sum(b - a for a, b in c.segments)
        d["floor"].append(c.floor_offset)
    retarget = {}
    for name, d in by_collection.items():
        e, e30 = np.concatenate(d["err"]), np.concatenate(d["err30"])
        retarget[name] = {"rig": d["rig"], "clips": d["clips"], "source_fps": sorted(d["fps"]),
                          "unit_m": sorted(d["unit"]), "trimmed_tpose_frames": d["trimmed"],
                          "fk_error_mean_cm": 100 * float(e.mean()), "fk_error_max_cm": 100 * d["max"],
                          "fk_error_30hz_mean_cm": 100 * float(e30.mean()), "fk_error_30hz_max_cm": 100 * d["max30"],
                          "floor_shift_median_cm": 100 * float(np.median(d["floor"])),
                          "glitch_frames": d["glitches"], "frames_30hz": d["frames"], "frames_kept": d["kept"]}
    return {"format_version": dataset.VERSION, "fps": 30.0, "seconds": seconds, "splits": splits,
            "retarget": retarget, "failures": failures}


def report(summary: dict, command: str) -> str:
    """The summary as Markdown, for docs/DATA_REPORT.md."""
    lines = ["# Data report", "",
             f"Produced by `{command}` in {summary['seconds']:.0f} s on this project's 2-core machine.", "",
             "## Clips per split (30 Hz, SMPL-22)", "",
             "| split | clips | frames | hours |", "|---|---:|---:|---:|"]
    for split, s in summary["splits"].items():
        lines.append(f"| {split} | {s['clips']} | {s['frames']} | {s['hours']:.2f} |")
    lines += ["", "## Minimum pelvis height per clip (number of clips)", "",
              "| split | " + " | ".join(f"{k} m" for k in summary["splits"]["train"]["min_pelvis_height_histogram"]) + " |",
              "|---|" + "---:|" * 4]
    for split, s in summary["splits"].items():
        lines.append(f"| {split} | " + " | ".join(str(v) for v in s["min_pelvis_height_histogram"].values()) + " |")
    names = list(summary["splits"]["train"]["contact_rate"])
    lines += ["", "## Contact rate per joint (share of frames labelled in contact)", "",
              "| split | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for split, s in summary["splits"].items():
        lines.append(f"| {split} | " + " | ".join(f"{v:.3f}" for v in s["contact_rate"].values()) + " |")
    lines += ["", "## Retargeting error", "",
              "Distance between each SMPL joint from forward kinematics of the retargeted rotations and bone",
              "offsets and the source rig's point it was mapped to, over every joint of every frame; at the",
              "source rate, and after both are resampled to 30 Hz.", "",
              "| collection | rig | clips | source fps | metres per unit | T-pose frames dropped | glitch frames | 30 Hz frames kept | mean (cm) | max (cm) | mean 30 Hz (cm) | max 30 Hz (cm) |",
              "|---|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r in summary["retarget"].items():
        lines.append(f"| {name} | {r['rig']} | {r['clips']} | {', '.join(f'{x:g}' for x in r['source_fps'])} | "
                     f"{', '.join(f'{x:.5g}' for x in r['unit_m'])} | {r['trimmed_tpose_frames']} | {r['glitch_frames']} | "
                     f"{r['frames_kept']} of {r['frames_30hz']} | "
                     f"{r['fk_error_mean_cm']:.3f} | {r['fk_error_max_cm']:.2f} | "
                     f"{r['fk_error_30hz_mean_cm']:.3f} | {r['fk_error_30hz_max_cm']:.2f} |")
    if summary["failures"]:
        lines += ["", "## Files that could not be converted", ""]
        lines += [f"- `{f['clip']}`: {f['error']}" for f in summary["failures"]]
    return "\n".join(lines) + "\n"
