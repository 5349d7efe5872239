"""`grammar eval noisy`: the paper's noisy-joints setting (Tables 1 and 2) on our test split.

The test split is cut into 90-frame clips at 30 Hz; every joint gets Gaussian noise (sigma 0.04 m)
from a fixed seed; the ground (z = 0) is known. Rows: the noisy input, the initialiser, the HuMoR
baseline and GraMMaR, all through grammar.fit_joints3d. Metrics, per clip then averaged:

  MPJPE-G    mean joint error in the world (mm)
  MPJPE      the same after moving both pelvises to the origin (mm)
  PA-MPJPE   the same after a per-frame similarity (Procrustes) alignment (mm)
  contact    accuracy of contact > 0.5 against the labels on the 9 contact joints (the noisy input
             and the initialiser get the labelling rule of the data set, metrics.contact_labels,
             applied to their joints)
  accel err  mean |a - a_true| of joint accelerations, second differences (mm / frame^2)
  accel      mean |a| (mm / frame^2); the truth's is printed as its own row
  skating    mean horizontal speed of the toes in frames the labels say they touch the floor (cm/s)
  penetr.    mean depth below the floor over all joints and frames (mm)

Clips are bucketed by the truth's minimum pelvis height (0-0.3, 0.3-0.6, 0.6-1.0 m), as in Table 2.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from .. import _native, api
from . import metrics
from .harness import benchmark

SIGMA = 0.04
BUCKETS = ((0.0, 0.3), (0.3, 0.6), (0.6, 1.0))
ROWS = ("truth", "noisy", "initialiser", "humor", "grammar")


def row_metrics(joints: np.ndarray, contacts: np.ndarray | None, truth: np.ndarray, labels: np.ndarray) -> dict:
    """The table's metrics of one row on one clip (the module's text)."""
    m = metrics.mpjpe_variants(joints, truth)
    m["accel_err"] = metrics.accel_error_mm(joints, truth)
    m["accel"] = metrics.accel_mm(joints)
    m["contact_acc"] = metrics.contact_accuracy(contacts, labels)
    m["skating"] = metrics.skating_cm_s(joints, labels)
    m["penetration"] = metrics.penetration_mm(joints)
    return m


def _fit_one(args) -> dict:
    piece, seed, options = args
    options = dict(options)
    quality = "high" if options.pop("high", False) else "standard"
    _native.set_num_threads(1)
    truth = piece["joints"]
    noisy = truth + np.random.default_rng(seed).normal(0.0, SIGMA, truth.shape)
    out = dict(name=piece["name"], seed=seed, min_pelvis=float(truth[:, 0, 2].min()), rows={}, seconds={}, fallbacks={})
    labels = piece["contacts"]
    out["rows"]["truth"] = row_metrics(truth, labels, truth, labels)
    out["rows"]["noisy"] = row_metrics(noisy, metrics.contact_labels(noisy), truth, labels)
    for prior in ("humor", "grammar"):
        t0 = time.time()
        r = api.fit_joints3d(noisy, 30.0, prior=prior, options=options, quality=quality)
        out["seconds"][prior] = time.time() - t0
        out["fallbacks"][prior] = r.timings["fallbacks"]
        out["rows"][prior] = row_metrics(r.joints, r.contacts, truth, labels)
        if prior == "grammar":
            out["rows"]["initialiser"] = row_metrics(r.initial, metrics.contact_labels(r.initial), truth, labels)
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


def main(argv=None) -> int:
    return benchmark(argv, "noisy", __doc__, _fit_one, summarise, markdown,
                     flags={"high": "fit both priors at quality high (the track and its mirror image, averaged)"})


if __name__ == "__main__":
    sys.exit(main())
