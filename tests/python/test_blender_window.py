"""The Reconstruct button's modal path in a real Blender window (Debian's Blender 3.4 on a virtual
screen): progress, Cancel leaving the scene as it was, a finished reconstruction, its undo. The
work is done by tests/blender/modal_in_window.py inside Blender; this test starts it and judges
its report. Needs the add-on's packages (scripts/build_addon.sh), Xvfb and Blender."""
# The progress bound (30 to 100): the rollout's share of the progress bar starts at 30%.
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(not (shutil.which("blender") and shutil.which("xvfb-run")),
                                reason="needs Blender and xvfb-run (scripts/install_deps.sh installs both)")


def test_reconstruct_button_shows_progress_cancels_finishes_and_undoes(tmp_path):
    package = ROOT / "build" / "addon" / "grammar_blender-0.1.0-legacy.zip"
    assert package.exists(), f"{package} is missing: run scripts/build_addon.sh first"
    import grammar
    joints = grammar.convert_bvh(str(ROOT / "examples" / "cmu_01_01_walk.bvh")).clip.joints
    track = tmp_path / "track.npz"
    np.savez(track, joints=joints + np.random.default_rng(0).normal(0, 0.04, joints.shape), fps=30.0)
    report = tmp_path / "report.json"
    # Debian's Blender embeds the system Python but takes its prefix from the first python3 on
    # PATH: drop this interpreter's own bin folder (pyenv puts it first), or Blender finds no numpy.
    path = os.pathsep.join(p for p in os.environ.get("PATH", "").split(os.pathsep) if not p.startswith(sys.prefix))
    env = dict(os.environ, PATH=path, BLENDER_USER_SCRIPTS=tempfile.mkdtemp(dir=tmp_path))
    run = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1280x720x24", "blender", "--factory-startup",
                          "--python", str(ROOT / "tests" / "blender" / "modal_in_window.py"), "--", str(track),
                          str(report)], env=env, capture_output=True, text=True, timeout=300)
    assert report.exists(), f"Blender wrote no report (exit {run.returncode}):\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}"
    r = json.loads(report.read_text())
    assert "error" not in r, r
    steps = {s["name"]: s for s in r["steps"]}
    assert steps["invoked"]["result"] == ["RUNNING_MODAL"] and steps["invoked"]["running"]
    assert 30 < steps["progress"]["progress"] < 100 and "iteration" in steps["progress"]["status"]
    assert steps["cancelled"]["objects_unchanged"] and steps["cancelled"]["progress"] == 0
    assert {"track_armature", "track_body", "track_ground"} <= set(steps["finished"]["objects"])
    assert steps["finished"]["frames"] == [1, 150]
    assert steps["undone"]["objects_unchanged"]
