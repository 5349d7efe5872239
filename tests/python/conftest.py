"""Shared fixtures for the grammar package tests: data paths and the converted CMU 01_01 clip.

The package is imported normally (`import grammar`): installed with pip in CI, or found through
PYTHONPATH=python when run from a checkout (`PYTHONPATH=python python3 -m pytest -q tests/python`).
Optional data (Debian's assimp-testmodels, ../shared/data) is skipped when absent.
"""
from __future__ import annotations

import os
import pathlib
import tarfile

import numpy as np
import pytest

import grammar

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
ASSIMP_BVH_DIR = pathlib.Path("/usr/share/assimp/models/BVH")
CMU_01_01 = ASSIMP_BVH_DIR / "01_01.bvh"
BOXING_TOES = ASSIMP_BVH_DIR / "Boxing_Toes.bvh"
BANDAI_FIXTURE = REPO_ROOT / "native" / "tests" / "data" / "bandai_walk_normal_001_5frames.bvh"
SHARED_DATA = (REPO_ROOT / ".." / "shared" / "data").resolve()
BANDAI1_ARCHIVE = SHARED_DATA / "bandai-namco-1.tar.xz"
BANDAI1_WALK_MEMBER = "Bandai-Namco-Research-Motiondataset-1/data/dataset-1_walk_normal_001.bvh"

def _require(path: pathlib.Path, why: str) -> pathlib.Path:
    if not path.exists():
        pytest.skip(f"{path} not present ({why})")
    return path


@pytest.fixture(scope="session")
def repo_root() -> pathlib.Path:
    return REPO_ROOT


@pytest.fixture(scope="session")
def shared_data_dir() -> pathlib.Path:
    """../shared/data beside the checkout (see shared/DATA.md); skips when absent."""
    return _require(SHARED_DATA, "shared/data is not beside this checkout")


@pytest.fixture(scope="session")
def cmu_01_01_path() -> pathlib.Path:
    return _require(CMU_01_01, "apt-get install assimp-testmodels")


@pytest.fixture(scope="session")
def boxing_toes_path() -> pathlib.Path:
    return _require(BOXING_TOES, "apt-get install assimp-testmodels")


@pytest.fixture(scope="session")
def bandai_fixture_path() -> pathlib.Path:
    return _require(BANDAI_FIXTURE, "the project's native test fixture")


@pytest.fixture(scope="session")
def cmu_01_01_motion(cmu_01_01_path) -> grammar.BvhMotion:
    return grammar.read_bvh(str(cmu_01_01_path))


@pytest.fixture(scope="session")
def cmu_01_01_capture(cmu_01_01_path) -> grammar.CaptureClip:
    """01_01 converted once per session: SMPL-22 at 30 Hz, floor at z = 0."""
    return grammar.convert_bvh(str(cmu_01_01_path))


@pytest.fixture(scope="session")
def bandai1_walk_path(tmp_path_factory) -> pathlib.Path:
    """The full take the 5-frame Bandai fixture was cut from, unpacked from shared/data."""
    archive = _require(BANDAI1_ARCHIVE, "shared/data is not beside this checkout")
    dest = tmp_path_factory.mktemp("bandai1")
    with tarfile.open(archive) as tar:
        member = tar.getmember(BANDAI1_WALK_MEMBER)
        if hasattr(tarfile, "data_filter"):
            tar.extract(member, dest, filter="data")
        else:  # Python without extraction filters: the member name is a fixed, safe path
            tar.extract(member, dest)
    return dest / BANDAI1_WALK_MEMBER


def _canonical(clip):
    """(joints, to_canon): the joints (T x 22 x 3) in each frame's own canonical frame and the
    canonical-from-world rotations (T x 3 x 3), computed here independently of the package's
    motion_states: yaw removed so the root's y axis (the body's forward in the rest pose) points
    at +y, the pelvis above the origin, height kept."""
    R = np.stack([grammar.exp_so3(w) for w in clip.rotations[:, 0]])
    forward = R[:, :, 1]
    yaw = np.arctan2(-forward[:, 0], forward[:, 1])
    c, s = np.cos(yaw), np.sin(yaw)
    # world-from-canonical is Rz(yaw); canonical-from-world is its transpose.
    to_canon = np.zeros((len(yaw), 3, 3))
    to_canon[:, 0, 0], to_canon[:, 0, 1] = c, s
    to_canon[:, 1, 0], to_canon[:, 1, 1] = -s, c
    to_canon[:, 2, 2] = 1.0
    origin = clip.trans.copy()
    origin[:, 2] = 0.0
    return np.einsum("tab,tjb->tja", to_canon, clip.joints - origin[:, None, :]), to_canon


@pytest.fixture(scope="session")
def canonical():
    """The function computing (joints, to_canon) of a clip in each frame's canonical frame."""
    return _canonical


@pytest.fixture(scope="session")
def joint():
    """Index of an SMPL-22 joint by name."""
    return grammar.JOINT_NAMES.index


def pytest_report_header(config):
    return [f"grammar {grammar.__version__} from {os.path.dirname(grammar.__file__)}"]


@pytest.fixture
def check_window_records(tmp_path):
    """check_window_records(result, windows): the per-window records of a fit agree with its
    timings' counts and its summary line, each reason is one of the documented kinds, and they
    survive a save and load."""
    def check(r: grammar.FitResult, windows: int) -> None:
        assert r.windows == r.timings["windows"] == windows and r.window_kept.dtype == bool
        assert len(r.window_reason) == windows and r.windows - r.prior_kept == r.timings["fallbacks"]
        for kept, reason in zip(r.window_kept, r.window_reason):
            assert (reason == "kept") == kept
            assert kept or reason.startswith(("ran away: data error ", "non-finite rollout")), reason
        assert r.prior_summary().startswith(f"prior kept on {r.prior_kept} of {windows} windows")
        path = str(tmp_path / "window_records.npz")
        r.save(path)
        back = grammar.FitResult.load(path)
        np.testing.assert_array_equal(back.window_kept, r.window_kept)
        assert back.window_reason == r.window_reason and back.prior_summary() == r.prior_summary()
        with np.load(path) as f:
            assert f["window_kept"].dtype == bool and f["window_reason"].dtype.kind == "U"
    return check
