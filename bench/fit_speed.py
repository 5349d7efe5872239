"""Speed of the fitter: `python bench/fit_speed.py [--long 3000] [--huge 20000] [--repeats 3] [--no-torch]`
(--long 0 --huge 0: the 90-frame fits only).

Prints, in one run on this machine:
  0. the machine's float32 limits through the networks' Eigen build: a GEMM (256 x 320 by
     320 x 1024) and a GEMV (256 x 320 by 320), on one thread and on all;
  1. the full default schedule on a 90-frame clip, beside the schedule before issue 18
     (OLD_SCHEDULE) on the same clip, the 2D fit of the example's first 90 frames of OpenPose
     keypoints (beside its initialiser's old iteration count, OLD_SCHEDULE_2D), and the 3D fit
     on a long track (frames per second, and where the time goes: initialiser, rollout forward,
     backward, the rest in Ceres), and the GFLOP/s the rollout reached forward and backward
     (step_flops: two FLOPs a weight of each network run per window-step). Each 90-frame fit
     runs --repeats times (3) in pairs with its old schedule, the median run is reported, and
     the speed-up as the median of the pairs' ratios;
  2. one objective-plus-gradient evaluation of the same 90-frame rollout and loss, ours against
     PyTorch autograd on the CPU (bench/fit_speed_torch.py mirrors fit.cpp term by term), and the ratio;
  3. peak resident memory and time of a 20,000-frame track (4 to 11 minutes a run), in a child
     process, and its time per frame against the mean of the long track's runs before and after
     it (linear time means a ratio near 1); --repeats times (20 to 30 minutes in all), alternating
     with the long track, and the median of the ratios reported. The huge track is the long
     one's motion repeated, so that the two differ in length alone: a track of other clips has
     other work per frame (other contacts to clean up, other windows falling back).
Tracks are test-split capture with sigma 0.04 m noise (needs build/data/motion_v1.grmd), clip after
clip, each moved horizontally to continue where the last one ended, the floor kept at z = 0.
"""
from __future__ import annotations

import argparse
import importlib.util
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


def chain(parts: list[np.ndarray]) -> np.ndarray:
    """Joint tracks (frames, joints, 3) end to end, each moved horizontally to start where the last
    one's root ended, so that the root does not jump across the floor (the pose still changes where
    two parts meet); heights are kept, so the floor stays at z = 0."""
    out = [parts[0]]
    for p in parts[1:]:
        q = p.copy()
        q[..., :2] += out[-1][-1, 0, :2] - p[0, 0, :2]
        out.append(q)
    return np.concatenate(out)


def track(frames: int, seed: int = 0, data: str = "build/data/motion_v1.grmd", period: int = 0) -> np.ndarray:
    """frames of test-split capture, clip after clip, chained (chain()), with sigma 0.04 m noise.
    period > 0: the chained track's first `period` frames, chained again as often as needed, so
    that a longer track has the same motion, and so the same work per frame, as a shorter one."""
    d = dataset.read(data)
    clips, n = [], 0
    for i, c in enumerate(d.clips):
        if c.split == "test" and c.frames >= 90:
            clips.append(d.clip_arrays(i)["joints"].astype(np.float64))
            n += len(clips[-1])
            if n >= (period or frames):
                break
    base = chain(clips)[:period or None]
    truth = chain([base] * -(-frames // len(base)))[:frames]
    return truth + np.random.default_rng(seed).normal(0, 0.04, truth.shape)


# The schedule before issue 18 (its 6.6 s): 10 initialiser iterations, L-BFGS of rank 20 for 300
# iterations. The kernels of that time are not kept; this measures the schedule's share.
OLD_SCHEDULE = {"iterations": 300, "lbfgs_rank": 20, "init": {"max_iterations": 10}}


def timed_fit(joints: np.ndarray, prior: str = "grammar", options: dict | None = None) -> dict:
    t0 = time.time()
    r = grammar.fit_joints3d(joints, 30.0, prior=prior, options=options)
    wall = time.time() - t0
    t = r.timings
    return dict(frames=len(joints), wall=wall, fps=len(joints) / wall, **{k: t[k] for k in t})


# The 2D initialiser's iterations before it started at the lifted pose (30 a pass, not 10). Its
# rest-pose start is not kept; this measures the iterations' share.
OLD_SCHEDULE_2D = {"init2d": {"lifted_iterations": 30}}


def timed_fit_2d(frames: int = 90, options: dict | None = None) -> dict:
    """The 2D fit of the example's OpenPose keypoints (its first `frames` frames), intrinsics given."""
    kp = grammar.read_keypoints(os.path.join(HERE, "..", "examples", "cmu_01_01_openpose"), "openpose")
    t0 = time.time()
    r = grammar.fit_keypoints2d(kp.points[:frames], fps=30.0, confidence=kp.confidence[:frames],
                                intrinsics=(1400, 1400, 960, 540), image_size=(1920, 1080), prior="grammar",
                                options=options)
    wall = time.time() - t0
    return dict(frames=frames, wall=wall, fps=frames / wall, **r.timings)


def alternate(first, second, repeats: int) -> tuple[list[dict], list[dict]]:
    """repeats pairs of runs of two timed fits, one right after the other and the order swapped
    from pair to pair (first, second; second, first; ...), so that a change in this machine's speed
    during the run (it swings by half here from one quarter hour to the next) falls on both alike."""
    a, b = [], []
    for k in range(repeats):
        if k % 2:
            b.append(second())
            a.append(first())
        else:
            a.append(first())
            b.append(second())
    return a, b


def paired_ratio(slow: list[dict], fast: list[dict]) -> float:
    """The median over pairs of the two runs' wall-time ratio."""
    return float(np.median([s["wall"] / f["wall"] for s, f in zip(slow, fast)]))


def median(runs: list[dict]) -> dict:
    """The run of median wall time (the lower middle one for an even count)."""
    return sorted(runs, key=lambda r: r["wall"])[(len(runs) - 1) // 2]


def spread(runs: list[dict]) -> str:
    walls = ", ".join(f"{r['wall']:.2f}" for r in runs)
    return f" (median of {len(runs)}: {walls} s)" if len(runs) > 1 else ""


def step_flops(prior: str = "grammar") -> tuple[float, float]:
    """FLOPs of one window-step of the rollout, forward and backward, at 2 a weight: forward runs
    the decoder and both priors, and the priors' input gradients too (MotionModel::prior_nll, for
    the dual prior's gradient); backward runs the decoder's input gradient. The encoders run only
    when latents are re-encoded."""
    f = _native.read_weight_file(os.path.join(grammar.models_dir(), f"{prior}.grmw"))

    def weights(*nets: str) -> int:
        return sum(t.size for name, t in f["tensors"].items() if name.startswith(nets) and name.endswith("weight"))
    decoder, priors = weights("decoder."), weights("motion_prior.", "interaction_prior.")
    return 2.0 * (decoder + 2 * priors), 2.0 * decoder


def row(name: str, r: dict, flops: tuple[float, float]) -> str:
    forward = r["forward_steps"] * flops[0] / max(r["forward"], 1e-9) / 1e9
    backward = r["backward_steps"] * flops[1] / max(r["backward"], 1e-9) / 1e9
    return (f"{name:28s} {r['frames']:6d} frames {r['wall']:8.2f} s {r['fps']:8.1f} frames/s | initialiser "
            f"{r['initialiser']:.2f} s, forward {r['forward']:.2f} s ({forward:.1f} GFLOP/s), backward "
            f"{r['backward']:.2f} s ({backward:.1f} GFLOP/s), Ceres and the rest "
            f"{r['wall'] - r['initialiser'] - r['forward'] - r['backward']:.2f} s, {r['evaluations']} evaluations")


def machine_limits() -> str:
    """The GEMM and GEMV rates (GFLOP/s) of this machine's Eigen float32, on one thread and on all."""
    out = []
    for threads in sorted({1, os.cpu_count() or 1}):
        _native.set_num_threads(threads)
        gemm = 2 * 256 * 320 * 1024 / _native.matmul_seconds(256, 320, 1024, 20) / 1e9
        gemv = 2 * 256 * 320 / _native.matmul_seconds(256, 320, 1, 2000) / 1e9
        out.append(f"{threads} thread{'s' if threads > 1 else ''}: GEMM {gemm:.0f} GFLOP/s, GEMV {gemv:.1f} GFLOP/s")
    _native.set_num_threads(os.cpu_count() or 1)
    return "machine limits (Eigen float32), " + "; ".join(out)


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


def per_frame(run: dict) -> float:
    """A timed fit's milliseconds a frame."""
    return run["wall"] / run["frames"] * 1000


def child(frames: int, period: int) -> None:
    joints = track(frames, period=period)
    r = timed_fit(joints)
    r["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(r))


def huge_fit(frames: int, period: int) -> dict:
    """A timed fit of `frames` frames of the `period`-frame track repeated, in a child process so
    that its peak memory is its own."""
    out = subprocess.run([sys.executable, __file__, "--child", str(frames), "--period", str(period)],
                         capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"the {frames}-frame child failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def length_scaling(a: argparse.Namespace, long: dict, flops: tuple[float, float]) -> int:
    """Item 3: --repeats huge fits, each between two runs of the long track (the first of them the
    long run already timed), each compared with the mean of its two neighbours, so that a steady
    change in this machine's speed over the minutes falls on both sides alike; the median ratio."""
    longs, huges = [long], []
    for _ in range(a.repeats):
        try:
            huges.append(huge_fit(a.huge, a.long))
        except RuntimeError as e:
            print(e)
            return 1
        print(row(f"{a.huge}-frame track", huges[-1], flops))
        longs.append(timed_fit(track(a.long)))
        print(row(f"{a.long}-frame track, again", longs[-1], flops))
    ratios = [per_frame(h) / (0.5 * (per_frame(b) + per_frame(f))) for h, b, f in zip(huges, longs, longs[1:])]
    peak = max(h["peak_rss_mb"] for h in huges)
    print(f"peak resident memory {peak:.0f} MB (target < 1024); time per frame at {a.huge} against {a.long} "
          f"frames (each huge run against the mean of the long runs before and after it): "
          f"{', '.join(f'{r:.2f}' for r in ratios)}; median {np.median(ratios):.2f} (target within 1.1; 1 is "
          f"linear); ms a frame {', '.join(f'{per_frame(h):.2f}' for h in huges)} against "
          f"{', '.join(f'{per_frame(r):.2f}' for r in longs)}; evaluations a frame "
          f"{huges[0]['evaluations'] / huges[0]['frames']:.2f} against {long['evaluations'] / long['frames']:.2f}")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--long", type=int, default=3000, help="0 to skip (and --huge 0)")
    p.add_argument("--huge", type=int, default=20000, help="0 to skip")
    p.add_argument("--no-torch", action="store_true")
    p.add_argument("--repeats", type=int, default=3,
                   help="runs of each 90-frame fit (the median reported) and of the huge track (the median ratio)")
    p.add_argument("--child", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--period", type=int, default=0, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        child(a.child, a.period)
        return 0
    if a.repeats < 1:
        p.error(f"--repeats must be at least 1, not {a.repeats}")
    if a.huge and not a.long:
        p.error("--huge needs --long: the long track is its baseline (--huge 0 to skip both)")
    if not a.no_torch and importlib.util.find_spec("torch") is None:
        print("bench/fit_speed.py: the comparison with PyTorch needs torch (pip install torch==2.13.0+cpu, "
              "the CPU build), or pass --no-torch", file=sys.stderr)
        return 2
    print(f"threads: {os.cpu_count()} cores")
    print(machine_limits())
    flops = step_flops()
    print(f"rollout: {flops[0] / 1e6:.2f} MFLOP per window-step forward, {flops[1] / 1e6:.2f} backward")
    clip = track(90)
    old, short = alternate(lambda: timed_fit(clip, options=OLD_SCHEDULE), lambda: timed_fit(clip), a.repeats)
    print(row("90-frame clip, old schedule", median(old), flops) + spread(old))
    print(row("90-frame clip (target 2 s)", median(short), flops) + spread(short))
    print(f"90-frame clip: {paired_ratio(old, short):.2f}x faster than the old schedule in this run (the median "
          f"of {a.repeats} pairs' ratios)")
    old_2d, fit_2d = alternate(lambda: timed_fit_2d(options=OLD_SCHEDULE_2D), timed_fit_2d, a.repeats)
    print(row("90-frame 2D fit, 30 init. its", median(old_2d), flops) + spread(old_2d))
    print(row("90-frame 2D fit (target 4 s)", median(fit_2d), flops) + spread(fit_2d))
    print(f"90-frame 2D fit: {paired_ratio(old_2d, fit_2d):.2f}x faster than 30 initialiser iterations a pass "
          f"(the median of {a.repeats} pairs' ratios)")
    if a.long:
        long = timed_fit(track(a.long))
        print(row(f"{a.long}-frame track", long, flops))
    if not a.no_torch:
        for b in (1, 8):
            ours, torch_s = evaluation_ratio(b)
            print(f"objective + gradient, {b} x 90 frames: ours {ours * 1000:.1f} ms, PyTorch autograd "
                  f"{torch_s * 1000:.1f} ms, ratio {torch_s / ours:.1f}x (target 10x)")
    if a.huge:
        return length_scaling(a, long, flops)
    return 0


if __name__ == "__main__":
    sys.exit(main())
