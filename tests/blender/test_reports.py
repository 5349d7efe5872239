"""What the Reconstruct operator tells the user about the prior: its INFO line says on how many
rollout windows the prior was kept, a WARNING gives the counts and the reasons when a window fell
back to the initialiser's motion, and a model with garbage weights is an ERROR naming the file.
Blender prints an operator's reports ("Info: ...", "Warning: ...") when Python calls it, and turns
its errors into RuntimeError."""
from __future__ import annotations

import os
import shutil

import bpy
import numpy as np
import pytest

# Few iterations: these tests are about the reports, not the fit's accuracy.
# 90-frame windows whatever the default, so that the 90-frame track below is one window.
QUICK = {"iterations": 5, "warmup_iterations": 0, "init": {"max_iterations": 5}, "window": 90, "overlap": 10}


@pytest.fixture
def short(walk, tmp_path):
    """90 frames of the noisy walk: one rollout window."""
    path = tmp_path / "short.npz"
    np.savez(path, joints=walk["noisy"][:90], fps=30.0)
    return str(path)


def test_a_fit_says_on_how_many_windows_the_prior_was_kept(empty_scene, grammar, short, monkeypatch, capfd):
    monkeypatch.setitem(grammar.api.QUALITY, "draft", dict(QUICK))
    capfd.readouterr()
    assert bpy.ops.grammar.reconstruct(filepath=short, quality="DRAFT") == {"FINISHED"}
    collection = bpy.data.collections["short"]
    kept, windows = collection["grammar_prior_kept"], collection["grammar_windows"]
    assert windows == 1
    out = capfd.readouterr().out.splitlines()
    infos = [line for line in out if line.startswith("Info: GraMMaR")]
    warnings = [line for line in out if line.startswith("Warning: GraMMaR")]
    assert len(infos) == 1 and infos[0].startswith(f"Info: GraMMaR: added short; prior kept on {kept} of 1 windows")
    assert len(warnings) == (kept < windows), out

def test_a_forced_fallback_is_a_warning_with_the_counts_and_the_reason(empty_scene, grammar, short, monkeypatch,
                                                                       capfd):
    # A fitted rollout never matches noisy joints exactly: with fallback_ratio 1e-9 every window falls back.
    monkeypatch.setitem(grammar.api.QUALITY, "draft", dict(QUICK, fallback_ratio=1e-9))
    capfd.readouterr()
    assert bpy.ops.grammar.reconstruct(filepath=short, quality="DRAFT") == {"FINISHED"}
    out = capfd.readouterr().out.splitlines()
    warnings = [line for line in out if line.startswith("Warning: GraMMaR")]
    assert len(warnings) == 1, out
    assert warnings[0].startswith("Warning: GraMMaR: prior kept on 0 of 1 windows; the initialiser's motion stands "
                                  "in for the others (window 1: ran away: data error "), warnings
    assert any(line.startswith("Info: GraMMaR: added short; prior kept on 0 of 1 windows") for line in out), out


def test_a_model_with_garbage_weights_is_an_error_naming_the_file(empty_scene, grammar, short, monkeypatch,
                                                                  tmp_path):
    folder = tmp_path / "models"
    folder.mkdir()
    shipped = grammar.api.models_dir()
    shutil.copy(os.path.join(shipped, "pose_prior.grmw"), folder)
    f = grammar._native.read_weight_file(os.path.join(shipped, "grammar.grmw"))
    tensors = dict(f["tensors"])
    # A valid file holding a broken model: the decoder's output weights scaled by 1e30.
    tensors["decoder.out.weight"] = np.asarray(tensors["decoder.out.weight"], np.float32) * np.float32(1e30)
    grammar._native.write_weight_file(str(folder / "grammar.grmw"), f["kind"], f["metadata"], tensors)
    monkeypatch.setenv("GRAMMAR_MODELS", str(folder))
    with pytest.raises(RuntimeError, match=r"grammar\.grmw: motion model refused: .*the weights are broken"):
        bpy.ops.grammar.reconstruct(filepath=short, quality="DRAFT")
    assert "short" not in bpy.data.collections


def test_a_2d_fit_without_a_lifter_is_a_warning(empty_scene, addon):
    collection = bpy.data.collections.new("take")
    collection["grammar_windows"], collection["grammar_prior_kept"] = 2, 2
    collection["grammar_prior_summary"] = "prior kept on 2 of 2 windows"
    collection["grammar_lifter"] = "/models/lifter.grmw + /models/lifter_2.grmw"
    assert addon.api.prior_report(collection) == ("prior kept on 2 of 2 windows", False)
    collection["grammar_lifter"] = "/models/lifter.grmw"  # a partial install
    summary, warn = addon.api.prior_report(collection)
    assert warn and summary.endswith("lifted by lifter.grmw alone (lifter_2.grmw missing), so the ground is less sure")
    collection["grammar_lifter"] = "none"
    summary, warn = addon.api.prior_report(collection)
    assert warn and summary.startswith("prior kept on 2 of 2 windows; the 2D initialiser ran without a lifter")


def test_a_focal_length_the_lifter_chose_is_reported(empty_scene, addon):
    collection = bpy.data.collections.new("take")
    collection["grammar_windows"], collection["grammar_prior_kept"] = 2, 2
    collection["grammar_prior_summary"] = "prior kept on 2 of 2 windows"
    collection["grammar_focal"], collection["grammar_focal_px"] = "given", 1400.0
    assert addon.api.prior_report(collection) == ("prior kept on 2 of 2 windows", False)
    collection["grammar_focal"] = "lifter"
    summary, warn = addon.api.prior_report(collection)
    assert not warn and summary.endswith("focal length 1400 px, chosen by the lifter (set the focal length if you "
                                         "know it)")


def test_a_seated_person_is_a_warning(empty_scene, addon):
    collection = bpy.data.collections.new("take")
    collection["grammar_windows"], collection["grammar_prior_kept"] = 2, 2
    collection["grammar_prior_summary"] = "prior kept on 2 of 2 windows"
    collection["grammar_seated_share"] = 0.25  # a jump's crouches
    assert addon.api.prior_report(collection) == ("prior kept on 2 of 2 windows", False)
    collection["grammar_seated_share"] = 0.8
    summary, warn = addon.api.prior_report(collection)
    assert warn and "the person sits or crouches in 80% of the frames" in summary and "check it from the side" in summary
