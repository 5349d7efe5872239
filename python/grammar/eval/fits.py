"""Figure-5-like picture of the noisy-joints fits: `python -m grammar.eval.fits --eval build/eval/noisy.json
--png docs/fit_noisy.png`. Picks the evaluated clip with the lowest pelvis that both priors fitted (the hard case of Table 2),
fits it again exactly as `grammar eval noisy` did (same noise seed), and draws front and side views
of the ground truth, the noisy input, the initialiser, the HuMoR baseline and GraMMaR.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from .. import api, figures
from ..atomic import atomic_write
from . import metrics, noisy
from .harness import test_clips


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m grammar.eval.fits", description=__doc__.split("\n\n")[0])
    p.add_argument("--eval", default="build/eval/noisy.json", help="grammar eval noisy's JSON")
    p.add_argument("--data", default="build/data/motion_v1.grmd")
    p.add_argument("--png", default="docs/fit_noisy.png")
    p.add_argument("--clip", default=None, help="clip name (default: the lowest minimum pelvis height)")
    p.add_argument("--frames", type=int, default=5)
    p.add_argument("--any", action="store_true",
                   help="pick among all clips, also those where a rollout ran away and fell back")
    p.add_argument("--no-fallback", action="store_true",
                   help="show the rollouts' own results even where they ran away")
    a = p.parse_args(argv)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(a.eval) as f:
        ev = json.load(f)
    clips, summary = ev["clips"], ev["summary"]
    command = summary["command"].split()
    every = int(command[command.index("--every") + 1]) if "--every" in command else 1
    seed0 = int(command[command.index("--seed") + 1]) if "--seed" in command else 0
    # Default: the lowest pelvis among the clips that both priors fitted (no fallback to the
    # initialiser), so that the picture compares the three fits.
    fitted = [i for i, c in enumerate(clips) if a.any or not any(c.get("fallbacks", {}).values())]
    fitted = fitted or list(range(len(clips)))
    k = ([i for i, c in enumerate(clips) if c["name"] == a.clip] if a.clip else
         [min(fitted, key=lambda i: clips[i]["min_pelvis"])])
    if not k:
        print(f"grammar.eval.fits: clip {a.clip!r} is not in {a.eval}", file=sys.stderr)
        return 2
    k = k[0]
    pieces = test_clips(a.data, every)
    piece = pieces[k]
    truth = piece["joints"]
    seed = clips[k].get("seed", seed0 + k)
    noisy = truth + np.random.default_rng(seed).normal(0.0, noisy.SIGMA, truth.shape)
    options = dict(fallback_ratio=1e9) if a.no_fallback else {}
    fits = {prior: api.fit_joints3d(noisy, 30.0, prior=prior, options=options) for prior in ("humor", "grammar")}
    err = lambda j: np.linalg.norm(j - truth, axis=2).mean() * 1000  # noqa: E731
    rows = [("ground truth", truth, piece["contacts"]),
            (f"noisy input ({err(noisy):.0f} mm)", noisy, metrics.contact_labels(noisy)),
            (f"initialiser ({err(fits['grammar'].initial):.0f} mm)", fits["grammar"].initial,
             metrics.contact_labels(fits["grammar"].initial)),
            (f"HuMoR baseline ({err(fits['humor'].joints):.0f} mm)", fits["humor"].joints, fits["humor"].contacts),
            (f"GraMMaR ({err(fits['grammar'].joints):.0f} mm)", fits["grammar"].joints, fits["grammar"].contacts)]
    idx = np.linspace(0, len(truth) - 1, a.frames).round().astype(int)
    fig, axes = plt.subplots(len(rows), 2, figsize=(16, 3.0 * len(rows)), squeeze=False,
                             gridspec_kw={"width_ratios": [1, 1.25]})
    for r, (title, joints, contacts) in enumerate(rows):
        poses = [joints[i] - np.array([truth[i, 0, 0], truth[i, 0, 1], 0.0]) for i in idx]
        labels = [f"t = {i / 30:.1f} s" for i in idx]
        cts = [np.asarray(contacts[i]) > 0.5 for i in idx]
        figures.draw_view(axes[r, 0], poses, cts, labels, lambda q: q[:, 0], f"{title}: front (x-z)", "x (m)")
        figures.draw_view(axes[r, 1], poses, cts, labels, lambda q: q[:, 1], f"{title}: side (y-z)", "y (m)")
    fig.suptitle(f"{piece['name']} (minimum pelvis height {truth[:, 0, 2].min():.2f} m), noise sigma 0.04 m"
                 f"{', rollouts without the fallback' if a.no_fallback else ''}; "
                 "each pose is centred on the true pelvis; green rings: contact; black line: the floor", y=0.995)
    fig.tight_layout()
    atomic_write(a.png, lambda f: fig.savefig(f, dpi=80, format="png"))
    plt.close(fig)
    print(f"wrote {a.png}: clip {piece['name']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
