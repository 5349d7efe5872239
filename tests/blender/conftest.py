"""Headless Blender tests of the add-on. They run twice, with the same files:
- through PyPI's `bpy` (Blender 5.x as a Python module) in build/bpy-venv, installing the 4.2+
  extension package, and
- inside Debian's Blender 3.4 (`blender -b ... --python tests/blender/run_pytest.py`), installing
  the legacy package.
Both need `scripts/build_addon.sh` to have written build/addon/ first. The add-on brings the
`grammar` package (the extension's wheel, or the legacy package's vendor/ folder), so `grammar`
is imported only after the add-on is enabled.
"""
from __future__ import annotations

import os
import sys
import tempfile

# Blender's user folders (where add-ons are installed) go to a throw-away place: set before bpy starts.
if "bpy" not in sys.modules:
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="grammar_bpy_"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "scripts"))
from blender_env import ROOT, install_addon  # noqa: E402


@pytest.fixture(scope="session")
def addon():
    """The add-on, installed from its package and enabled, the way a user does it."""
    try:
        return install_addon()
    except FileNotFoundError as e:
        pytest.exit(str(e), returncode=1)


@pytest.fixture(scope="session")
def grammar(addon):
    import grammar as g
    return g


@pytest.fixture(scope="session")
def walk(grammar, tmp_path_factory):
    """The shipped CMU walk (150 frames at 30 Hz) with 4 cm of noise, as .npz and .csv tracks, and
    its draft fit through the Python API, as a result file."""
    folder = tmp_path_factory.mktemp("walk")
    clean = grammar.convert_bvh(str(ROOT / "examples" / "cmu_01_01_walk.bvh")).clip.joints
    noisy = clean + np.random.default_rng(0).normal(0.0, 0.04, clean.shape)
    npz = folder / "walk.npz"
    np.savez(npz, joints=noisy, fps=30.0)
    csv = folder / "walk.csv"
    header = ",".join(f"{j}_{a}" for j in grammar.JOINT_NAMES for a in "xyz")
    np.savetxt(csv, noisy.reshape(len(noisy), 66), delimiter=",", header="# fps: 30\nframe," + header,
               comments="", fmt="%.6f")
    with open(csv) as f:  # a frame column in front, as trackers write it
        lines = f.read().splitlines()
    with open(csv, "w") as f:
        f.write("\n".join(lines[:2] + [f"{i},{line}" for i, line in enumerate(lines[2:])]) + "\n")
    result = grammar.fit_joints3d(noisy, 30.0, quality="draft")
    fit = folder / "walk_fit.npz"
    result.save(str(fit))
    return {"npz": str(npz), "csv": str(csv), "fit": str(fit), "noisy": noisy, "result": result, "folder": folder}


def clear_scene():
    """An empty scene, keeping the add-on enabled (which reading factory settings would not)."""
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    for c in list(bpy.data.collections):
        bpy.data.collections.remove(c)
    for blocks in (bpy.data.actions, bpy.data.armatures, bpy.data.meshes, bpy.data.materials, bpy.data.cameras,
                   bpy.data.lights):
        for b in list(blocks):
            blocks.remove(b)


@pytest.fixture
def empty_scene(addon):
    clear_scene()
    yield bpy.context.scene
    clear_scene()
