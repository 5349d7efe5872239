"""The motion data set file (grammar.dataset): a write/read round trip of a small synthetic data
set, the documented layout, and refusal of corrupt files with a message naming file and problem."""
from __future__ import annotations

import os
import pathlib
import re
import struct
import zlib

import numpy as np
import pytest

from grammar import dataset

HEADER_SIZE = 8 + 4 + 4 + 8 + 4 + 4          # magic, version, clip count, frame count, fps, 0
CLIP_SIZE = 96 + 1 + 1 + 2 + 4 + 8 + 4 + 4 + 4 + 66 * 4


def f32(x):
    return float(np.float32(x))


@pytest.fixture
def synthetic():
    """Two clips (7 and 5 frames) of random data, fixed seed."""
    rng = np.random.default_rng(7)
    frames = (7, 5)
    n = sum(frames)
    clips = [
        dataset.ClipInfo("bandai-namco-1/dataset-1_walk_normal_001.bvh", "train", "bandai_namco", frames[0], 0,
                         0.0123, 0.01, 30.0, rng.normal(0, 0.2, (22, 3))),
        dataset.ClipInfo("cmu-131-bvh11/131_03.bvh#1 (ü, 走る)", "test", "cmu_3dsmax", frames[1], frames[0],
                         -0.0456, 0.0564444, 120.0, rng.normal(0, 0.2, (22, 3))),
    ]
    arrays = dict(trans=rng.normal(0, 1, (n, 3)), rotations=rng.normal(0, 1, (n, 22, 3)),
                  joints=rng.normal(0, 1, (n, 22, 3)), contacts=rng.integers(0, 2, (n, 9)).astype(np.uint8))
    return clips, arrays


@pytest.fixture
def written(tmp_path, synthetic):
    clips, arrays = synthetic
    path = str(tmp_path / "motion_v1.grmd")
    dataset.write(path, 30.0, clips, **arrays)
    return path


def test_round_trip_preserves_every_field(written, synthetic):
    clips, arrays = synthetic
    d = dataset.read(written)
    assert d.fps == 30.0
    assert len(d.clips) == 2
    for got, want in zip(d.clips, clips):
        assert got.name == want.name
        assert got.split == want.split
        assert got.rig == want.rig
        assert got.frames == want.frames
        assert got.start == want.start
        assert got.floor_offset == f32(want.floor_offset)
        assert got.unit == f32(want.unit)
        assert got.source_fps == f32(want.source_fps)
        assert got.offsets.shape == (22, 3)
        np.testing.assert_array_equal(got.offsets, want.offsets.astype(np.float32))
    assert d.trans.dtype == d.rotations.dtype == d.joints.dtype == np.float32
    assert d.contacts.dtype == np.uint8
    assert d.trans.shape == (12, 3) and d.rotations.shape == (12, 22, 3)
    assert d.joints.shape == (12, 22, 3) and d.contacts.shape == (12, 9)
    for key in ("trans", "rotations", "joints"):
        np.testing.assert_array_equal(getattr(d, key), arrays[key].astype(np.float32), err_msg=key)
    np.testing.assert_array_equal(d.contacts, arrays["contacts"])
    # Per-clip views.
    second = d.clip_arrays(1)
    np.testing.assert_array_equal(second["trans"], arrays["trans"][7:].astype(np.float32))
    np.testing.assert_array_equal(second["contacts"], arrays["contacts"][7:])
    assert len(d.clip_arrays(0)["joints"]) == 7


def test_layout_matches_documentation(written):
    """Header, records, then four arrays each starting at a multiple of 64 bytes, CRC-32 last."""
    blob = pathlib.Path(written).read_bytes()
    magic, version, nclips, n, fps, zero = struct.unpack_from("<8sIIQfI", blob, 0)
    assert (magic, version, nclips, n, fps, zero) == (b"GRMMDATA", 1, 2, 12, 30.0, 0)
    at = HEADER_SIZE + 2 * CLIP_SIZE
    for width in (3 * 4, 66 * 4, 66 * 4, 9):
        at += (-at) % 64
        at += n * width
    assert len(blob) == at + 4
    assert struct.unpack_from("<I", blob, len(blob) - 4)[0] == zlib.crc32(blob[:-4])
    name = blob[HEADER_SIZE:HEADER_SIZE + 96].rstrip(b"\0").decode()
    assert name == "bandai-namco-1/dataset-1_walk_normal_001.bvh"


def test_write_is_atomic_and_overwrites(tmp_path, written, synthetic):
    clips, arrays = synthetic
    assert os.listdir(tmp_path) == ["motion_v1.grmd"]  # no temporary file left behind
    dataset.write(written, 30.0, clips[:1], **{k: v[:7] for k, v in arrays.items()})
    assert len(dataset.read(written).clips) == 1


def test_empty_data_set_round_trip(tmp_path):
    path = str(tmp_path / "empty.grmd")
    dataset.write(path, 30.0, [], np.zeros((0, 3)), np.zeros((0, 22, 3)), np.zeros((0, 22, 3)), np.zeros((0, 9)))
    d = dataset.read(path)
    assert d.clips == [] and d.trans.shape == (0, 3) and d.contacts.shape == (0, 9)


def test_write_refuses_long_name(tmp_path, synthetic):
    clips, arrays = synthetic
    clips[0].name = "x" * 96
    with pytest.raises(ValueError, match="longer than 95 bytes"):
        dataset.write(str(tmp_path / "x.grmd"), 30.0, clips, **arrays)


# --- corrupt files ----------------------------------------------------------------------------------

def corrupt(path, edit):
    blob = bytearray(pathlib.Path(path).read_bytes())
    blob = edit(blob)
    with open(path, "wb") as f:
        f.write(blob)


def expect_refusal(path, *parts):
    with pytest.raises(ValueError) as info:
        dataset.read(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    for part in parts:
        assert re.search(part, msg), msg
    return msg


def test_refuses_wrong_magic(written):
    corrupt(written, lambda b: b"NOTGRMMD" + b[8:])
    expect_refusal(written, "not a GraMMaR data set", "NOTGRMMD")


def test_refuses_other_version(written):
    def bump(b):
        b[8:12] = struct.pack("<I", 2)
        b[-4:] = struct.pack("<I", zlib.crc32(bytes(b[:-4])))  # a consistent file of another version
        return b
    corrupt(written, bump)
    expect_refusal(written, "version 2", "reads version 1", "rebuild")


@pytest.mark.parametrize("where", ["record", "array", "last data byte", "crc"])
def test_refuses_flipped_byte(written, where):
    size = os.path.getsize(written)
    at = {"record": HEADER_SIZE + 100, "array": size // 2, "last data byte": size - 5, "crc": size - 1}[where]

    def flip(b):
        b[at] ^= 0x10
        return b
    corrupt(written, flip)
    expect_refusal(written, "checksum mismatch")


@pytest.mark.parametrize("keep", [-1, -100, HEADER_SIZE + CLIP_SIZE])
def test_refuses_truncated_file(written, keep):
    corrupt(written, lambda b: b[:keep])
    expect_refusal(written, "checksum mismatch", "truncated")


@pytest.mark.parametrize("keep", [0, 10, HEADER_SIZE + 3])
def test_refuses_file_too_short_for_a_header(written, keep):
    corrupt(written, lambda b: b[:keep])
    expect_refusal(written, "too short", f"\\({keep} bytes\\)")


def test_refuses_missing_file(tmp_path):
    with pytest.raises(OSError):
        dataset.read(str(tmp_path / "nope.grmd"))
