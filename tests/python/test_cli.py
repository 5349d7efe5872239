"""The `grammar` command line, run as `python -m grammar.cli` in a child process (the environment,
PYTHONPATH included, passed through). Exit codes: 0 success, 1 bad input, 2 usage error."""
# Tolerances: 1e-12 for the npz round trip (float64, exact up to the last bits), 1e-9 for joints
# recomputed by FK from what was written (double rounding through a chain of rotations).
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

import grammar
from grammar import cli

TWO_JOINTS = ("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
              " End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.04\n0 0 0\n")


def grammar_cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "grammar.cli", *map(str, args)], capture_output=True, text=True,
                          env=dict(os.environ), timeout=timeout)


def assert_one_line_error(run, *parts):
    assert run.returncode == 1, (run.returncode, run.stderr)
    err = run.stderr.strip("\n")
    assert "\n" not in err, run.stderr
    assert err.startswith("grammar: error: "), run.stderr
    assert "Traceback" not in run.stderr
    for part in parts:
        assert part in err, run.stderr


@pytest.fixture(scope="module")
def converted(cmu_01_01_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "tmp.npz"
    run = grammar_cli("data", "convert", cmu_01_01_path, "--out", out)
    return run, out


def test_convert_exits_0_and_writes_npz(converted, cmu_01_01_path):
    run, out = converted
    assert run.returncode == 0, run.stderr
    assert "Traceback" not in run.stderr
    assert out.is_file()
    assert str(cmu_01_01_path) in run.stdout and "cmu_motionbuilder" in run.stdout and "30 Hz" in run.stdout
    with np.load(out) as z:
        T = z["trans"].shape[0]
        assert T > 600
        assert z["trans"].shape == (T, 3)
        assert z["root_orient"].shape == (T, 3)
        assert z["pose_body"].shape == (T, 63)
        assert z["joints"].shape == (T, 22, 3)
        assert z["contacts"].shape == (T, 9)
        assert set(np.unique(z["contacts"]).tolist()) <= {0.0, 1.0}
        assert z["offsets"].shape == (22, 3)
        assert float(z["fps"]) == 30.0
        assert tuple(z["joint_names"].tolist()) == tuple(grammar.JOINT_NAMES)
        np.testing.assert_array_equal(z["ground"], [0, 0, 1, 0])


def test_convert_npz_matches_convert_bvh(converted, cmu_01_01_capture):
    """The file holds the clip grammar.convert_bvh makes, split the SMPL/AMASS way."""
    _, out = converted
    cap = cmu_01_01_capture
    c = cap.clip
    with np.load(out) as z:
        assert z["trans"].shape[0] == len(c)
        np.testing.assert_allclose(z["trans"], c.trans, atol=1e-12)
        np.testing.assert_allclose(z["root_orient"], c.rotations[:, 0], atol=1e-12)
        np.testing.assert_allclose(z["pose_body"], c.rotations[:, 1:].reshape(len(c), 63), atol=1e-12)
        np.testing.assert_allclose(z["joints"], c.joints, atol=1e-12)
        np.testing.assert_array_equal(z["contacts"], cap.contacts)
        # FK of the saved parameters reproduces the saved joints.
        rot = np.concatenate([z["root_orient"][:, None], z["pose_body"].reshape(-1, 21, 3)], axis=1)
        joints, _ = grammar.forward_kinematics(z["trans"], rot, z["offsets"])
        np.testing.assert_allclose(joints, z["joints"], atol=1e-9)


def test_convert_nonexistent_input_exits_1(tmp_path):
    missing, out = tmp_path / "missing.bvh", tmp_path / "out.npz"
    run = grammar_cli("data", "convert", missing, "--out", out)
    assert_one_line_error(run, str(missing), "cannot open")
    assert run.stdout == ""
    assert not out.exists()


def test_convert_unknown_rig_exits_1(tmp_path):
    bvh = tmp_path / "two.bvh"
    bvh.write_text(TWO_JOINTS)
    run = grammar_cli("data", "convert", bvh, "--out", tmp_path / "out.npz")
    assert_one_line_error(run, str(bvh), "unknown rig")


def test_convert_malformed_input_exits_1(tmp_path):
    bvh = tmp_path / "bad.bvh"
    bvh.write_text(TWO_JOINTS.rsplit("0 0 0\n", 1)[0] + "0 nan 0\n")  # the motion's only line, 14
    run = grammar_cli("data", "convert", bvh, "--out", tmp_path / "out.npz")
    assert_one_line_error(run, f"{bvh}:14:", "NaN")


@pytest.mark.parametrize("args", [
    ["data", "convert", "x.bvh"],                      # --out missing
    ["data", "convert", "--out", "x.npz"],             # input missing
    ["data", "convert", "x.bvh", "--out", "x.npz", "--fps", "fast"],
    ["data", "frobnicate"],
    ["data"],
    [],
])
def test_usage_error_exits_2(args, tmp_path):
    run = grammar_cli(*args)
    assert run.returncode == 2, (run.returncode, run.stderr)
    assert "usage:" in run.stderr
    assert "Traceback" not in run.stderr
    assert not (tmp_path / "x.npz").exists()


def test_help_exits_0():
    run = grammar_cli("data", "convert", "--help")
    assert run.returncode == 0
    assert "--out" in run.stdout and "--fps" in run.stdout


def test_python_m_grammar_is_the_cli(tmp_path):
    run = subprocess.run([sys.executable, "-m", "grammar", "data", "convert", "--help"], capture_output=True,
                         text=True, env=dict(os.environ), timeout=120)
    assert run.returncode == 0, run.stderr
    assert "--out" in run.stdout
    missing = subprocess.run([sys.executable, "-m", "grammar", "data", "convert", tmp_path / "none.bvh", "--out",
                              tmp_path / "o.npz"], capture_output=True, text=True, env=dict(os.environ), timeout=120)
    assert_one_line_error(missing)


def test_main_in_process_returns_1_with_message(tmp_path, capsys):
    missing = tmp_path / "missing.bvh"
    assert cli.main(["data", "convert", str(missing), "--out", str(tmp_path / "o.npz")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("grammar: error: ") and str(missing) in err
