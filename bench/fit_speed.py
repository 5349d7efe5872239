"""Speed of the fitter: `python bench/fit_speed.py [--long 3000] [--huge 20000] [--no-torch]`.

Prints, in one run on this machine:
  1. the full default schedule on a 90-frame clip and on a long track (frames per second, and
     where the time goes: initialiser, rollout forward, backward, the rest in Ceres);
  2. one objective-plus-gradient evaluation of the same 90-frame rollout and loss, ours against
     PyTorch autograd on the CPU (bench/fit_speed_torch.py mirrors fit.cpp term by term), and the ratio;
  3. peak resident memory and time of a 20,000-frame track (11 minutes), in a child process, and
     the time per frame against the long track's (linear time means a ratio near 1).
Tracks are test-split capture with sigma 0.04 m noise (needs build/data/motion_v1.grmd), repeated
end to end to reach the long lengths.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "python"))
sys.path.insert(0, HERE)

import grammar  # noqa: E402
from grammar import _native, dataset  # noqa: E402


def track(frames: int, seed: int = 0, data: str = "build/data/motion_v1.grmd") -> np.ndarray:
    d = dataset.read(data)
    parts, n = [], 0
    for i, c in enumerate(d.clips):
        if c.split == "test" and c.frames >= 90:
            j = d.clip_arrays(i)["joints"].astype(np.float64)
            if parts:  # continue where the last clip ended, so the track has no jumps
                j = j - j[:1, :1] + parts[-1][-1:, :1]
            parts.append(j)
            n += len(j)
            if n >= frames:
                break
    while n < frames:
        parts += parts
        n *= 2
    truth = np.concatenate(parts)[:frames]
    return truth + np.random.default_rng(seed).normal(0, 0.04, truth.shape)


def timed_fit(joints: np.ndarray, prior: str = "grammar") -> dict:
    t0 = time.time()
    r = grammar.fit_joints3d(joints, 30.0, prior=prior)
    wall = time.time() - t0
    t = r.timings
    return dict(frames=len(joints), wall=wall, fps=len(joints) / wall, **{k: t[k] for k in t})


def row(name: str, r: dict) -> str:
    return (f"{name:28s} {r['frames']:6d} frames {r['wall']:8.2f} s {r['fps']:8.1f} frames/s | initialiser "
            f"{r['initialiser']:.2f} s, forward {r['forward']:.2f} s, backward {r['backward']:.2f} s, "
            f"Ceres and the rest {r['wall'] - r['initialiser'] - r['forward'] - r['backward']:.2f} s, "
            f"{r['evaluations']} evaluations")


def evaluation_ratio(windows: int = 1, repeats: int = 20) -> tuple[float, float]:
    from fit_speed_torch import TorchObjective, time_evaluations
    models = grammar.models_dir()
    model = _native.MotionModel.load(os.path.join(models, "grammar.grmw"))
    prior = _native.PosePrior.load(os.path.join(models, "pose_prior.grmw"))
    obs = [track(90, seed=k)[:90] for k in range(windows)]
    inits = [_native.fit_initial(o, 30.0, prior)["clip"] for o in obs]
    ours = _native.RolloutObjective(model, prior, obs, {})
    p = ours.initial_parameters(inits)
    torch_obj = TorchObjective(os.path.join(models, "grammar.grmw"), prior, obs)
    t_ours = time_evaluations(ours, p, repeats)
    t_torch = time_evaluations(torch_obj, p, max(3, repeats // 4))
    return t_ours, t_torch


def child(frames: int) -> None:
    joints = track(frames)
    r = timed_fit(joints)
    r["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(r))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--long", type=int, default=3000)
    p.add_argument("--huge", type=int, default=20000, help="0 to skip")
    p.add_argument("--no-torch", action="store_true")
    p.add_argument("--child", type=int, default=0, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        child(a.child)
        return 0
    print(f"threads: {os.cpu_count()} cores")
    short = timed_fit(track(90))
    print(row("90-frame clip (target 5 s)", short))
    long = timed_fit(track(a.long))
    print(row(f"{a.long}-frame track", long))
    if not a.no_torch:
        for b in (1, 8):
            ours, torch_s = evaluation_ratio(b)
            print(f"objective + gradient, {b} x 90 frames: ours {ours * 1000:.1f} ms, PyTorch autograd "
                  f"{torch_s * 1000:.1f} ms, ratio {torch_s / ours:.1f}x (target 5x)")
    if a.huge:
        out = subprocess.run([sys.executable, __file__, "--child", str(a.huge)], capture_output=True, text=True)
        if out.returncode != 0:
            print(out.stderr[-2000:])
            return 1
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(row(f"{a.huge}-frame track", r))
        print(f"peak resident memory {r['peak_rss_mb']:.0f} MB (target < 1024); time per frame "
              f"{r['wall'] / r['frames'] * 1000:.2f} ms vs {long['wall'] / long['frames'] * 1000:.2f} ms at "
              f"{a.long} frames (ratio {(r['wall'] / r['frames']) / (long['wall'] / long['frames']):.2f}; 1 is linear)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
