"""`grammar eval noisy`: the paper's noisy-joints setting (Tables 1 and 2) on our test split.

The test split is cut into 90-frame clips at 30 Hz; every joint gets Gaussian noise (sigma 0.04 m)
from a fixed seed; the ground (z = 0) is known. Rows: the noisy input, the initialiser, the HuMoR
baseline and GraMMaR, all through grammar.fit_joints3d. Metrics, per clip then averaged:

  MPJPE-G    mean joint error in the world (mm)
  MPJPE      the same after moving both pelvises to the origin (mm)
  PA-MPJPE   the same after a per-frame similarity (Procrustes) alignment (mm)
  contact    accuracy of contact > 0.5 against the labels on the 9 contact joints (the noisy input
             and the initialiser get the labelling rule of the data set applied to their joints)
  accel err  mean |a - a_true| of joint accelerations, second differences (mm / frame^2)
  accel      mean |a| (mm / frame^2); the truth's is printed as its own row
  skating    mean horizontal speed of the toes in frames the labels say they touch the floor (cm/s)
  penetr.    mean depth below the floor over all joints and frames (mm)

Clips are bucketed by the truth's minimum pelvis height (0-0.3, 0.3-0.6, 0.6-1.0 m), as in Table 2.
"""
from __future__ import annotations

import argparse
import concurrent.futures as futures
import json
import os
import sys
import time

import numpy as np

CLIP = 90
SIGMA = 0.04
BUCKETS = ((0.0, 0.3), (0.3, 0.6), (0.6, 1.0))
ROWS = ("truth", "noisy", "initialiser", "humor", "grammar")
TOES = (10, 11)
CONTACT_SPEED, TOE_HEIGHT, OTHER_HEIGHT, PELVIS_HEIGHT = 0.15, 0.06, 0.08, 0.20  # motion.h's labels


def test_clips(data_path: str, every: int = 1, limit: int | None = None) -> list[dict]:
    """90-frame pieces of the test clips (non-overlapping), every `every`-th, at most `limit`."""
    from . import dataset
    data = dataset.read(data_path)
    pieces = []
    for i, c in enumerate(data.clips):
        if c.split != "test" or c.frames < CLIP:
            continue
        a = data.clip_arrays(i)
        for s in range(0, c.frames - CLIP + 1, CLIP):
            pieces.append(dict(name=f"{c.name}@{s}", joints=a["joints"][s:s + CLIP].astype(np.float64),
                               contacts=a["contacts"][s:s + CLIP].astype(np.float64)))
    pieces = pieces[::every]
    return pieces[:limit] if limit else pieces


def heuristic_contacts(joints: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """The data set's contact rule applied to joints (T x 22 x 3): slow and near the floor."""
    from . import _native
    idx = list(_native.CONTACT_JOINTS)
    p = joints[:, idx]
    v = np.gradient(p, axis=0) * fps
    speed = np.linalg.norm(v, axis=2)
    height = np.array([PELVIS_HEIGHT if j == 0 else TOE_HEIGHT if j in TOES else OTHER_HEIGHT for j in idx])
    return ((speed < CONTACT_SPEED) & (p[..., 2] < height)).astype(np.float64)


def _procrustes(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """X aligned to Y by the best similarity transform, per frame (T x J x 3)."""
    out = np.empty_like(X)
    for t in range(len(X)):
        x, y = X[t] - X[t].mean(0), Y[t] - Y[t].mean(0)
        U, S, Vt = np.linalg.svd(x.T @ y)
        d = np.sign(np.linalg.det(U @ Vt))
        D = np.diag([1.0, 1.0, d])
        R = U @ D @ Vt
        s = (S * np.diag(D)).sum() / max((x ** 2).sum(), 1e-12)
        out[t] = s * x @ R + Y[t].mean(0)
    return out


def metrics(joints: np.ndarray, contacts: np.ndarray | None, truth: np.ndarray, labels: np.ndarray) -> dict:
    err = lambda a, b: float(np.linalg.norm(a - b, axis=2).mean() * 1000)  # noqa: E731
    m = dict(mpjpe_g=err(joints, truth), mpjpe=err(joints - joints[:, :1], truth - truth[:, :1]),
             pa_mpjpe=err(_procrustes(joints, truth), truth))
    acc = joints[2:] - 2 * joints[1:-1] + joints[:-2]
    acc_t = truth[2:] - 2 * truth[1:-1] + truth[:-2]
    m["accel_err"] = float(np.linalg.norm(acc - acc_t, axis=2).mean() * 1000)
    m["accel"] = float(np.linalg.norm(acc, axis=2).mean() * 1000)
    m["contact_acc"] = float(((contacts > 0.5) == (labels > 0.5)).mean() * 100) if contacts is not None else None
    toe_v = np.linalg.norm(np.gradient(joints[:, TOES, :2], axis=0), axis=2) * 30.0 * 100  # cm/s
    touching = labels[:, [5, 6]] > 0.5  # the toes' columns in CONTACT_JOINTS order
    m["skating"] = float(toe_v[touching].mean()) if touching.any() else None
    m["penetration"] = float(np.maximum(0.0, -joints[..., 2]).mean() * 1000)
    return m


def _fit_one(args) -> dict:
    piece, seed, options = args
    from . import _native, api
    _native.set_num_threads(1)
    truth = piece["joints"]
    noisy = truth + np.random.default_rng(seed).normal(0.0, SIGMA, truth.shape)
    out = dict(name=piece["name"], seed=seed, min_pelvis=float(truth[:, 0, 2].min()), rows={}, seconds={}, fallbacks={})
    labels = piece["contacts"]
    out["rows"]["truth"] = metrics(truth, labels, truth, labels)
    out["rows"]["noisy"] = metrics(noisy, heuristic_contacts(noisy), truth, labels)
    for prior in ("humor", "grammar"):
        t0 = time.time()
        r = api.fit_joints3d(noisy, 30.0, prior=prior, options=options)
        out["seconds"][prior] = time.time() - t0
        out["fallbacks"][prior] = r.timings["fallbacks"]
        out["rows"][prior] = metrics(r.joints, r.contacts, truth, labels)
        if prior == "grammar":
            out["rows"]["initialiser"] = metrics(r.initial, heuristic_contacts(r.initial), truth, labels)
            out["seconds"]["initialiser"] = r.timings["initialiser"]
    return out


def summarise(per_clip: list[dict]) -> dict:
    def mean_rows(clips):
        res = {}
        for row in ROWS:
            vals = [c["rows"][row] for c in clips]
            res[row] = {k: (float(np.mean([v[k] for v in vals if v[k] is not None]))
                            if any(v[k] is not None for v in vals) else None) for k in vals[0]} if vals else {}
        return res
    out = dict(clips=len(per_clip), overall=mean_rows(per_clip), buckets={})
    for lo, hi in BUCKETS:
        sel = [c for c in per_clip if lo <= c["min_pelvis"] < hi]
        out["buckets"][f"{lo:.1f}-{hi:.1f}"] = dict(clips=len(sel), **(mean_rows(sel) if sel else {}))
    out["seconds_per_clip"] = {k: float(np.mean([c["seconds"][k] for c in per_clip])) for k in per_clip[0]["seconds"]}
    out["fallbacks"] = {k: int(sum(c["fallbacks"][k] for c in per_clip)) for k in per_clip[0]["fallbacks"]}
    out["clips_with_fallback"] = {k: int(sum(c["fallbacks"][k] > 0 for c in per_clip)) for k in per_clip[0]["fallbacks"]}
    # The pieces of CMU takes (other subjects and rigs than most of the training data) alone.
    cmu = [c for c in per_clip if c["name"].startswith("cmu")]
    if cmu:
        out["cmu"] = dict(clips=len(cmu), **mean_rows(cmu),
                          clips_with_fallback={k: int(sum(c["fallbacks"][k] > 0 for c in cmu)) for k in cmu[0]["fallbacks"]})
    return out


NAMES = dict(truth="ground truth", noisy="noisy input", initialiser="initialiser (GMM pose prior + smoothness)",
             humor="HuMoR baseline", grammar="GraMMaR")


def markdown(s: dict) -> str:
    f = lambda v, d=1: "-" if v is None else f"{v:.{d}f}"  # noqa: E731
    lines = [f"{s['clips']} clips of 90 frames, noise sigma {SIGMA} m.", "",
             "| method | MPJPE-G mm | MPJPE mm | PA-MPJPE mm | contact % | accel err mm/f² | accel mm/f² | "
             "skating cm/s | penetration mm |", "|---|---|---|---|---|---|---|---|---|"]
    for row in ROWS:
        m = s["overall"][row]
        lines.append(f"| {NAMES[row]} | {f(m['mpjpe_g'])} | {f(m['mpjpe'])} | {f(m['pa_mpjpe'])} | "
                     f"{f(m['contact_acc'])} | {f(m['accel_err'])} | {f(m['accel'])} | {f(m['skating'])} | "
                     f"{f(m['penetration'], 2)} |")
    if s.get("cmu"):
        c = s["cmu"]
        lines += ["", f"The {c['clips']} pieces of CMU takes alone (other subjects and rigs than most of the training data):",
                  "", "| method | MPJPE-G mm | MPJPE mm | PA-MPJPE mm | contact % | accel err mm/f² | skating cm/s | "
                  "clips falling back |", "|---|---|---|---|---|---|---|---|"]
        for row in ("initialiser", "humor", "grammar"):
            m = c[row]
            fb = c["clips_with_fallback"].get(row, "-")
            lines.append(f"| {NAMES[row]} | {f(m['mpjpe_g'])} | {f(m['mpjpe'])} | {f(m['pa_mpjpe'])} | "
                         f"{f(m['contact_acc'])} | {f(m['accel_err'])} | {f(m['skating'])} | {fb} |")
    lines += ["", "By the clip's minimum pelvis height (like Table 2):", "",
              "| method | metric | " + " | ".join(f"{b} m ({s['buckets'][b]['clips']} clips)" for b in s["buckets"]) +
              " | all |", "|---|---|" + "---|" * (len(s["buckets"]) + 1)]
    for row in ("initialiser", "humor", "grammar"):
        for key, label in (("mpjpe_g", "MPJPE-G"), ("mpjpe", "MPJPE"), ("contact_acc", "contact %")):
            cells = [f(s["buckets"][b][row][key]) if s["buckets"][b]["clips"] else "-" for b in s["buckets"]]
            lines.append(f"| {NAMES[row]} | {label} | " + " | ".join(cells) + f" | {f(s['overall'][row][key])} |")
    sec = s["seconds_per_clip"]
    lines += ["", "Seconds per clip: " + ", ".join(f"{k} {v:.2f}" for k, v in sec.items()) +
              " (each fit includes its own initialiser).",
              "Windows whose rollout ran away and kept the initialiser's motion: " +
              ", ".join(f"{k} {v}" for k, v in s["fallbacks"].items()) + "; clips with at least one: " +
              ", ".join(f"{k} {v} of {s['clips']}" for k, v in s.get("clips_with_fallback", {}).items()) + "."]
    return "\n".join(lines) + "\n"


def benchmark(argv, name: str, doc: str, fit_one, summarise, markdown, describe=None) -> int:
    """The command line of a benchmark on the test clips (`grammar eval NAME`): its arguments, the
    clips fitted in parallel by fit_one((piece, seed, options)) with progress on stderr (plus
    describe(clip result) where given), and PREFIX.json (summary and clips) and PREFIX.md."""
    p = argparse.ArgumentParser(prog=f"grammar eval {name}", description=doc.split("\n\n")[0])
    p.add_argument("--data", default="build/data/motion_v1.grmd", help="data set (grammar data build)")
    p.add_argument("--out", default=f"build/eval_{name}", help="output prefix: PREFIX.json and PREFIX.md")
    p.add_argument("--seed", type=int, default=0, help="noise seed (clip k gets seed + k)")
    p.add_argument("--every", type=int, default=1, help="use every N-th clip (1: all)")
    p.add_argument("--max-clips", type=int, default=None)
    p.add_argument("--jobs", type=int, default=2, help="clips fitted in parallel, one thread each")
    p.add_argument("--iterations", type=int, default=None, help="L-BFGS iterations of the full stage")
    p.add_argument("--window", type=int, default=None, help="frames per rollout window (default: the fit's)")
    p.add_argument("--overlap", type=int, default=None, help="frames shared by neighbouring windows")
    a = p.parse_args(argv)
    if not os.path.exists(a.data):
        print(f"grammar eval {name}: {a.data} not found (run `grammar data build` first)", file=sys.stderr)
        return 2
    pieces = test_clips(a.data, a.every, a.max_clips)
    if not pieces:
        print(f"grammar eval {name}: no test clips of {CLIP} frames", file=sys.stderr)
        return 2
    options = {k: v for k, v in (("iterations", a.iterations), ("window", a.window), ("overlap", a.overlap))
               if v is not None}
    jobs = [(piece, a.seed + k, options) for k, piece in enumerate(pieces)]
    t0 = time.time()
    per_clip = []
    with futures.ProcessPoolExecutor(max_workers=max(1, a.jobs)) as pool:
        for k, r in enumerate(pool.map(fit_one, jobs)):
            per_clip.append(r)
            if describe or (k + 1) % 10 == 0 or k + 1 == len(jobs):
                el = time.time() - t0
                print(f"eval {name}: {k + 1}/{len(jobs)} clips, {el:.0f} s, eta "
                      f"{el / (k + 1) * (len(jobs) - k - 1):.0f} s" + (f" | {describe(r)}" if describe else ""),
                      file=sys.stderr, flush=True)
    s = summarise(per_clip)
    s["command"] = f"grammar eval {name} " + " ".join(sys.argv[1:] if argv is None else argv)
    s["seconds"] = time.time() - t0
    write_results(a.out, dict(summary=s, clips=per_clip), markdown(s))
    return 0


def write_results(prefix: str, record: dict, md: str) -> None:
    """PREFIX.json and PREFIX.md, and the Markdown on stdout."""
    from .atomic import atomic_write
    atomic_write(prefix + ".json", lambda f: json.dump(record, f, indent=1), mode="w")
    atomic_write(prefix + ".md", lambda f: f.write(md), mode="w")
    print(md)


def main(argv=None) -> int:
    return benchmark(argv, "noisy", __doc__, _fit_one, summarise, markdown)


if __name__ == "__main__":
    sys.exit(main())
