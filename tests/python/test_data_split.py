"""The train/val/test split of grammar.data (split_of, list_sources) against shared/DATA.md:

- Bandai 2: take number NNN (the last field of the file name): NNN % 10 == 5 test, == 0 validation.
- Bandai 1: styles giant and chimpira test, musical validation.
- CMU dance/martial: martial take 10, salsa takes 10 and 25, Indian take 15 test.
- CMU 131: test.
"""
from __future__ import annotations

import os
import tarfile

import pytest

from grammar import data

B1 = "Bandai-Namco-Research-Motiondataset-1/data/dataset-1_{}.bvh"
B2 = "Bandai-Namco-Research-Motiondataset-2/data/dataset-2_{}.bvh"
CMU_DANCE = "cmu-acrnn-dance-martial/train_data_bvh/{}.bvh"
CMU_131 = "cmu-131-bvh11/resources/{}.bvh"


@pytest.mark.parametrize("take, split", [
    ("run_feminine_021", "train"),
    ("walk_normal_001", "train"),
    ("walk-turn-left_active_005", "test"),
    ("raise-up-both-hands_elderly_015", "test"),
    ("wave-right-hand_youthful_105", "test"),
    ("walk_masculine_010", "val"),
    ("run_exhausted_100", "val"),
    ("walk_normal_009", "train"),
    ("walk_normal_050", "val"),
    ("walk_normal_055", "test"),
    ("walk_normal_056", "train"),
])
def test_bandai2_split_by_take_number(take, split):
    assert data.split_of("bandai-namco-2", B2.format(take)) == split


@pytest.mark.parametrize("take, split", [
    ("walk_giant_001", "test"),
    ("walk-left_giant_001", "test"),
    ("punch_chimpira_002", "test"),
    ("dance-short_musical_001", "val"),
    ("walk-back_musical_001", "val"),
    ("walk_normal_001", "train"),
    ("bye_not-confident_001", "train"),
    ("bow_masculinity_001", "train"),
    ("run_tired_005", "train"),  # take numbers do not matter for Bandai 1
    ("run_old_010", "train"),
])
def test_bandai1_split_by_style(take, split):
    assert data.split_of("bandai-namco-1", B1.format(take)) == split


@pytest.mark.parametrize("take, split", [
    ("martial/10", "test"),
    ("salsa/10", "test"),
    ("salsa/25", "test"),
    ("indian/15", "test"),
    ("martial/15", "train"),
    ("martial/25", "train"),
    ("salsa/15", "train"),
    ("indian/10", "train"),
    ("indian/25", "train"),
    ("salsa/01", "train"),
    ("martial/01", "train"),
])
def test_cmu_dance_split_by_take(take, split):
    assert data.split_of("cmu-acrnn-dance-martial", CMU_DANCE.format(take)) == split


@pytest.mark.parametrize("take", ["131_01", "131_02", "131_03", "scaled_131_01"])
def test_cmu_131_is_test(take):
    assert data.split_of("cmu-131-bvh11", CMU_131.format(take)) == "test"


def test_unknown_collection_raises():
    with pytest.raises(ValueError, match="unknown collection"):
        data.split_of("cmu-mocap-full", "x/01_01.bvh")


# --- list_sources on a small unpacked tree ------------------------------------------------------------

def test_list_sources_names_splits_and_skips(tmp_path):
    """Names drop the archive's top folder (and Bandai's data/); rest-pose and metre copies are
    skipped; identical takes under two paths are kept once."""
    files = {
        "bandai-namco-1/" + B1.format("walk_giant_001"): "a",
        "bandai-namco-1/" + B1.format("walk_normal_001"): "b",
        "bandai-namco-2/" + B2.format("run_feminine_020"): "c",
        "cmu-acrnn-dance-martial/" + CMU_DANCE.format("salsa/25"): "d",
        "cmu-acrnn-dance-martial/" + CMU_DANCE.format("salsa/26"): "d",  # a duplicate of salsa/25
        "cmu-acrnn-dance-martial/" + CMU_DANCE.format("standard"): "e",
        "cmu-131-bvh11/" + CMU_131.format("131_01"): "f",
        "cmu-131-bvh11/" + CMU_131.format("scaled_131_01"): "g",
    }
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    sources = [s for s in data.list_sources(str(tmp_path)) if s.collection != "assimp-testmodels"]
    got = {s.name: s.split for s in sources}
    assert got == {
        "bandai-namco-1/dataset-1_walk_giant_001.bvh": "test",
        "bandai-namco-1/dataset-1_walk_normal_001.bvh": "train",
        "bandai-namco-2/dataset-2_run_feminine_020.bvh": "val",
        "cmu-acrnn-dance-martial/train_data_bvh/salsa/25.bvh": "test",
        "cmu-131-bvh11/resources/131_01.bvh": "test",
    }
    for s in sources:
        assert os.path.isfile(s.path) and s.path.startswith(str(tmp_path))
        assert s.name.startswith(s.collection + "/")


# --- the real archives ----------------------------------------------------------------------------------

def bvh_members(archive):
    with tarfile.open(archive) as tar:
        return [m for m in tar.getnames() if m.endswith(".bvh")]


def test_split_of_bandai1_archive(shared_data_dir):
    archive = shared_data_dir / "bandai-namco-1.tar.xz"
    if not archive.exists():
        pytest.skip(f"{archive} not present")
    takes = bvh_members(archive)
    assert len(takes) == 174
    splits = [data.split_of("bandai-namco-1", t) for t in takes]
    assert splits.count("test") == 22   # 11 giant + 11 chimpira
    assert splits.count("val") == 11    # musical
    assert splits.count("train") == 174 - 33
    for t, s in zip(takes, splits):
        style = os.path.basename(t)[:-4].split("_")[-2]
        assert (s == "test") == (style in ("giant", "chimpira")), t
        assert (s == "val") == (style == "musical"), t


def test_split_of_cmu_archives(shared_data_dir):
    dance = shared_data_dir / "cmu-acrnn-dance-martial.tar.xz"
    c131 = shared_data_dir / "cmu-131-bvh11.tar.xz"
    if not (dance.exists() and c131.exists()):
        pytest.skip("CMU archives not present in shared/data")
    takes = [t for t in bvh_members(dance) if os.path.basename(t) != "standard.bvh"]
    test = sorted(t.split("train_data_bvh/")[1] for t in takes if data.split_of("cmu-acrnn-dance-martial", t) == "test")
    assert test == ["indian/15.bvh", "martial/10.bvh", "salsa/10.bvh", "salsa/25.bvh"]
    assert all(data.split_of("cmu-131-bvh11", t) == "test" for t in bvh_members(c131))
