"""The training recipe that makes the prior hold on other people, rigs and speeds: the augmentations
on real capture (CMU 01_01), the recipe's parts by name, and an augmented `grammar train` whose
weight file and model card say what it was trained with."""
from __future__ import annotations

import json

import numpy as np
import pytest

from grammar import _native, cli, dataset, model_report, train
from grammar.eval import evaluate
from grammar.mocap import convert_bvh


@pytest.fixture(scope="module")
def walk(repo_root):
    return convert_bvh(str(repo_root / "examples" / "cmu_01_01_walk.bvh"))


def test_the_recipe_is_made_of_named_parts():
    everything = train.recipe("all")
    assert everything["parts"] == sorted(train.AUGMENTATIONS)
    assert everything["augment"]["mirror_probability"] == 0.5 and everything["conditioning_noise"] > 0
    assert everything["source_weights"] == {"cmu_daz": 5.0}
    nothing = train.recipe("none")
    assert nothing["conditioning_noise"] == 0 and nothing["source_weights"] == {}
    assert all(nothing["augment"][k] == 0 for k in ("mirror_probability", "skeleton_probability",
                                                     "speed_probability"))
    mirror_only = train.recipe("mirror")
    assert mirror_only["augment"]["mirror_probability"] == 0.5 and mirror_only["augment"]["speed_probability"] == 0
    with pytest.raises(ValueError, match="unknown augmentation 'flip'"):
        train.recipe("mirror,flip")


def test_the_augmentations_keep_the_walk_a_walk_on_the_floor(walk):
    c = walk.clip
    m = _native.mirror(c)
    # Left ankle of the mirror = right ankle of the original, x negated.
    np.testing.assert_allclose(m.joints[:, 7] * [-1, 1, 1], c.joints[:, 8], atol=1e-9)
    options = dict(train.AUGMENT, keep_leg_length=False)
    tall = _native.sample_skeleton(c.offsets, dict(options, stature_min=1.95, stature_max=1.95), 1)
    assert _native.skeleton_height(tall) == pytest.approx(1.95, abs=1e-9)
    on_tall = _native.with_skeleton(c, tall)
    assert _native.estimate_floor(on_tall) == pytest.approx(0.0, abs=1e-9)
    # Strides grow with the legs: the pelvis travels further (measured 1.7% short of the leg ratio,
    # from the per-frame correction that keeps the planted feet planted).
    ratio = _native.leg_length(tall) / _native.leg_length(c.offsets)
    travel = lambda clip: np.linalg.norm(clip.trans[-1, :2] - clip.trans[0, :2])  # noqa: E731
    assert travel(on_tall) == pytest.approx(ratio * travel(c), rel=0.05)
    kept = _native.sample_skeleton(c.offsets, train.AUGMENT, 2)
    assert _native.leg_length(kept) == pytest.approx(_native.leg_length(c.offsets), abs=1e-9)
    a = _native.augment(c, train.AUGMENT, 5)
    assert a["contacts"].shape == (a["clip"].num_frames, 9) and set(np.unique(a["contacts"])) <= {0.0, 1.0}
    assert a["contacts"][:, 5:7].mean() > 0.3  # the toes still touch the floor (measured: 76% of frames)
    with pytest.raises(ValueError, match="unknown augment option 'mirror'"):
        _native.augment(c, dict(mirror=1.0), 1)
    with pytest.raises(ValueError, match=r"speed_max must be in \[0.8, 4\], got 0.5"):
        _native.augment(c, dict(speed_min=0.8, speed_max=0.5), 1)


def test_training_clips_weight_a_rig_and_draw_each_epoch_from_the_seed(walk):
    clips = _native.TrainingClips()
    clips.add(walk.clip, walk.contacts.astype(np.float64), 3.0)
    a, b = clips.sample(train.AUGMENT, 4), clips.sample(train.AUGMENT, 4)
    assert a.num_clips == 3 and a.size == b.size
    np.testing.assert_array_equal(a.gather([0, a.size - 1])["x_next"], b.gather([0, b.size - 1])["x_next"])


def test_an_augmented_training_run_records_its_recipe_in_the_weights_and_the_card(tmp_path, walk):
    c = walk.clip
    n, cut = c.num_frames, 60
    clips = [dataset.ClipInfo("cmu-acrnn-dance-martial/walk-a", "train", "cmu_daz", cut, 0, 0.0, 0.01, 120.0,
                              c.offsets),
             dataset.ClipInfo("walk-b", "val", "cmu_daz", n - cut, cut, 0.0, 0.01, 120.0, c.offsets)]
    data = str(tmp_path / "motion_v1.grmd")
    dataset.write(data, 30.0, clips, trans=c.trans, rotations=c.rotations, joints=c.joints,
                  contacts=walk.contacts.astype(np.uint8))
    out = str(tmp_path / "m.grmw")
    assert cli.main(["train", "--data", data, "--out", out, "--size", "small", "--epochs", "1",
                     "--windows-per-epoch", "20", "--seed", "2"]) == 0
    summary = json.loads(_native.read_weight_file(out)["metadata"]["summary"])
    r = summary["recipe"]
    assert r["parts"] == sorted(train.AUGMENTATIONS) and r["source_weights"] == {"cmu_daz": 5.0}
    # Five copies of the one training clip, each augmented (a replayed copy changes its length).
    assert 5 * 40 < summary["train_transitions"] < 5 * 80
    result = evaluate.evaluate(out, train.load_split(dataset.read(data), "val"))
    card = model_report.model_card(out, result)
    assert "mirrored with probability 0.5" in card and "cmu_daz x5" in card
