"""Benchmark: writing a reconstruction's keys into Blender, the add-on's way (a whole F-curve at a
time: keyframe_points.add + foreach_set) against keyframe_insert in a loop, in the same run.

    bash scripts/build_addon.sh          # once: the add-on packages this installs from
    BLENDER_USER_SCRIPTS=$(mktemp -d) blender -b --factory-startup --python bench/blender_keys.py -- [--frames 10000]
    build/bpy-venv/bin/python bench/blender_keys.py [--frames 10000]        # PyPI's bpy (Blender 5.x)

Both write 10,000 frames x 22 bones (quaternions, 4 channels each) plus the pelvis location:
910,000 keys. The add-on's complete scene write (armature, 144 F-curves with the contact and
ground-distance properties, body and ground meshes) is timed too. Prints one row per method and the ratio.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import platform
import subprocess
import sys
import tempfile
import time
import types

if "bpy" not in sys.modules:  # PyPI's bpy: its user folders go somewhere disposable
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="grammar_bench_"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from blender_env import install_addon  # noqa: E402


def synthetic_motion(frames: int, seed: int = 0):
    """A result-like motion: smooth random rotations, a pelvis walking along x (not a fit)."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / 30.0
    amplitude = rng.uniform(0.05, 0.5, (1, 22, 3))
    rate = rng.uniform(0.3, 2.0, (1, 22, 3))
    phase = rng.uniform(0, 2 * np.pi, (1, 22, 3))
    rotations = amplitude * np.sin(2 * np.pi * rate * t + phase)
    trans = np.stack([1.2 * t[:, 0, 0], np.zeros(frames), 0.93 + 0.02 * np.sin(2 * np.pi * 2 * t[:, 0, 0])], axis=1)
    offsets = np.zeros((22, 3))
    parents = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19)
    for j in range(1, 22):
        offsets[j] = rng.normal(0.0, 0.05, 3) + [0.0, 0.0, -0.2 if j in (1, 2, 4, 5, 7, 8) else 0.15]
    joints = np.repeat(trans[:, None], 22, axis=1)  # only for the ground's size
    return types.SimpleNamespace(num_frames=frames, trans=trans, root_orient=rotations[:, 0],
                                 pose_body=rotations[:, 1:].reshape(frames, 63), offsets=offsets, joints=joints,
                                 contacts=rng.uniform(0, 1, (frames, 9)), interaction=rng.normal(0, 0.1, (frames, 22, 2)),
                                 ground=np.array([0.0, 0.0, 1.0, 0.0]), fps=30.0, prior="synthetic"), parents


def keyframe_insert_loop(obj, motion, frames: np.ndarray) -> None:
    """The usual way: set each pose, key it, frame by frame."""
    from bl_scene import JOINT_NAMES, quaternions
    T = motion.num_frames
    rotations = np.concatenate([motion.root_orient[:, None], motion.pose_body.reshape(T, 21, 3)], axis=1)
    q = np.stack([quaternions(rotations[:, j]) for j in range(22)], axis=1)
    location = motion.trans - np.asarray(obj["grammar_rest_pelvis"])
    bones = [obj.pose.bones[name] for name in JOINT_NAMES]
    pelvis = bones[0]
    for i, f in enumerate(frames):
        pelvis.location = location[i]
        pelvis.keyframe_insert("location", frame=f, group="pelvis")
        for j, b in enumerate(bones):
            b.rotation_quaternion = q[i, j]
            b.keyframe_insert("rotation_quaternion", frame=f, group=b.name)


def main(argv=None) -> int:
    argv = sys.argv[sys.argv.index("--") + 1:] if argv is None and "--" in sys.argv else (argv or [])
    p = argparse.ArgumentParser(prog="bench/blender_keys.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=10000)
    a = p.parse_args(argv)

    addon = install_addon()
    sys.modules["bl_scene"] = addon.scene
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    motion, _ = synthetic_motion(a.frames)
    frames = 1 + np.arange(a.frames, dtype=np.float64)
    T = a.frames
    rotations = np.concatenate([motion.root_orient[:, None], motion.pose_body.reshape(T, 21, 3)], axis=1)
    keys = T * (3 + 22 * 4)

    start = time.perf_counter()
    collection = addon.scene.write_result(motion, bpy.context.scene, "bench", 1, bpy.context.view_layer)
    full = time.perf_counter() - start
    armature = collection.objects["bench_armature"]

    fast_action, fcurves = addon.compat.new_action(armature, "bench_fast")
    start = time.perf_counter()
    addon.scene.key_pose(armature, fcurves, motion.trans, rotations, frames)
    fast = time.perf_counter() - start

    armature.animation_data.action = None
    bpy.data.actions.new("bench_insert")
    armature.animation_data.action = bpy.data.actions["bench_insert"]
    start = time.perf_counter()
    keyframe_insert_loop(armature, motion, frames)
    slow = time.perf_counter() - start

    # Both ways key the same values.
    fast_curves = {(c.data_path, c.array_index): c for c in addon.compat.action_fcurves_of(fast_action)}
    slow_curves = {(c.data_path, c.array_index): c for c in addon.compat.action_fcurves(armature)}
    worst = 0.0
    for k, c in slow_curves.items():
        for f in (1, T // 2, T):
            worst = max(worst, abs(c.evaluate(f) - fast_curves[k].evaluate(f)))
    assert len(slow_curves) == len(fast_curves) == 91 and worst < 1e-5, (len(slow_curves), worst)

    try:
        cpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        cpu = next(line.split(":", 1)[1].strip() for line in cpu.splitlines() if line.startswith("Model name"))
    except (OSError, StopIteration):
        cpu = platform.processor()
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    print(f"Blender {bpy.app.version_string}, {cpu}, commit {commit}: {T} frames x 22 bones + pelvis location = "
          f"{keys} keys")
    print(f"{'method':<44} {'seconds':>9} {'keys/s':>12}")
    print(f"{'keyframe_points.add + foreach_set (add-on)':<44} {fast:9.3f} {keys / fast:12.0f}")
    print(f"{'keyframe_insert in a loop (baseline)':<44} {slow:9.3f} {keys / slow:12.0f}")
    print(f"{'add-on scene write (all 144 curves, meshes)':<44} {full:9.3f}")
    print(f"ratio: foreach_set is {slow / fast:.0f}x faster than keyframe_insert "
          f"(target: at most 1 s and at least 50x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
