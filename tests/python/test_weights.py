"""The weight file through the bindings (grammar._native.read_weight_file / write_weight_file): a
round trip of ordered metadata and float32 tensors, the documented layout and its CRC-32 trailer
(zlib.crc32), refusal of corrupt files as grammar.FileFormatError naming the file and the problem,
and refusal of bad arguments as ValueError."""
from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

import grammar
from grammar import _native

MAGIC = b"GRMMWGHT"


def u32(v: int) -> bytes:
    return struct.pack("<I", v)


def string(s: str) -> bytes:
    b = s.encode("utf-8")
    return u32(len(b)) + b


def with_crc(body: bytes) -> bytes:
    return body + u32(zlib.crc32(body))


@pytest.fixture
def small(tmp_path):
    """(path, bytes) of a small weight file written through the binding."""
    path = tmp_path / "small.grmw"
    _native.write_weight_file(str(path), "test-net", {"b": "2", "a": "1"},
                              {"w": np.arange(6, dtype=np.float32).reshape(2, 3), "one": np.ones((1, 1))})
    return path, path.read_bytes()


def read_error(tmp_path, blob: bytes) -> str:
    """The message of the FileFormatError that reading `blob` as a file raises; it names the file."""
    path = tmp_path / "bad.grmw"
    path.write_bytes(blob)
    with pytest.raises(grammar.FileFormatError) as info:
        _native.read_weight_file(str(path))
    message = str(info.value)
    assert str(path) in message
    return message


def test_round_trip_keeps_order_shapes_and_exact_values(tmp_path):
    rng = np.random.default_rng(3)
    metadata = {"zeta": "first key, last letter", "alpha": "gelu", "empty": "", "ünïcode": "✓ 日本語"}
    tensors = {
        "enc.w0": rng.standard_normal((17, 5)).astype(np.float32),
        "enc.b0": rng.standard_normal((17, 1)).astype(np.float32),
        "fortran": np.asfortranarray(rng.standard_normal((4, 6)).astype(np.float32)),
        "from_float64": rng.standard_normal((3, 40)),
        "from_list": [[1, 2, 3], [4, 5, 6]],
        "scalar": np.full((1, 1), -2.5, np.float32),
        "nothing": np.zeros((0, 0), np.float32),
        "no_rows": np.zeros((0, 4), np.float32),
        "special": np.array([[np.finfo(np.float32).max, np.finfo(np.float32).tiny, -0.0, 1e-45]], np.float32),
    }
    path = tmp_path / "w.grmw"
    assert _native.write_weight_file(str(path), "grammar-cvae", metadata, tensors) is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.grmw"]  # no temporary left

    got = _native.read_weight_file(str(path))
    assert set(got) == {"kind", "metadata", "tensors"}
    assert got["kind"] == "grammar-cvae"
    assert list(got["metadata"].items()) == list(metadata.items())
    assert list(got["tensors"]) == list(tensors)
    for name, value in tensors.items():
        expected = np.asarray(value, dtype=np.float32)
        a = got["tensors"][name]
        assert isinstance(a, np.ndarray) and a.dtype == np.float32 and a.shape == expected.shape, name
        assert a.tobytes() == np.ascontiguousarray(expected).tobytes(), name  # bit-exact, -0.0 included

    # What was read writes back to the same bytes.
    again = tmp_path / "again.grmw"
    _native.write_weight_file(str(again), got["kind"], got["metadata"], got["tensors"])
    assert again.read_bytes() == path.read_bytes()


def test_layout_and_crc_trailer_match_zlib(tmp_path):
    path = tmp_path / "layout.grmw"
    _native.write_weight_file(str(path), "k", {"a": "bc"}, {"t": np.array([[1, 2], [3, 4]], np.float32)})
    blob = path.read_bytes()
    (stored,) = struct.unpack("<I", blob[-4:])
    assert zlib.crc32(blob[:-4]) == stored
    body = (MAGIC + u32(_native.WEIGHT_FILE_VERSION) + string("k") + u32(1) + string("a") + string("bc")
            + u32(1) + string("t") + u32(2) + u32(2) + struct.pack("<4f", 1, 3, 2, 4))  # column-major
    assert blob == with_crc(body)


def test_corrupt_file_raises_file_format_error(tmp_path, small):
    _, blob = small
    corrupt = bytearray(blob)
    corrupt[-6] ^= 0x10  # inside the last tensor's value
    message = read_error(tmp_path, bytes(corrupt))
    assert "checksum mismatch" in message
    assert issubclass(grammar.FileFormatError, ValueError)


def test_every_truncation_and_byte_flip_raises_file_format_error(tmp_path, small):
    _, blob = small
    for n in range(len(blob)):
        read_error(tmp_path, blob[:n])
    assert "truncated" in read_error(tmp_path, blob[:-1])
    for i in range(len(blob)):
        corrupt = bytearray(blob)
        corrupt[i] ^= 0x01
        read_error(tmp_path, bytes(corrupt))


def test_wrong_magic_newer_version_trailing_bytes_and_missing_file(tmp_path, small):
    _, blob = small
    assert "not a GraMMaR weight file" in read_error(tmp_path, b"GRMMDATA" + blob[8:])
    newer = with_crc(MAGIC + u32(2) + string("k") + u32(0) + u32(0))
    message = read_error(tmp_path, newer)
    assert "version 2" in message and "version 1" in message
    assert "trailing" in read_error(tmp_path, blob + b"garbage")
    missing = tmp_path / "missing.grmw"
    with pytest.raises(grammar.FileFormatError, match="cannot open"):
        _native.read_weight_file(str(missing))


def test_huge_declared_tensor_is_refused_without_allocating(tmp_path):
    blob = with_crc(MAGIC + u32(1) + string("k") + u32(0) + u32(1) + string("t") + u32(0xFFFFFFFF) + u32(0xFFFFFFFF))
    assert "tensor 't' declares" in read_error(tmp_path, blob)


@pytest.mark.parametrize("kind, metadata, tensors, match", [
    ("", {}, {"w": np.ones((2, 2))}, "kind is empty"),
    ("k", {}, {"w": np.array([[1.0, np.nan]], np.float32)}, "'w'.*NaN"),
    ("k", {}, {"w": np.array([[np.inf]], np.float32)}, "'w'.*infinite"),
    ("k", {}, {"w": np.ones((2, 2, 2))}, "'w'.*2-D"),
    ("k", {}, {"w": np.ones(3)}, "'w'.*2-D"),
    ("k", {}, {"": np.ones((1, 1))}, "empty"),
    ("k", {"n": 3}, {}, "metadata key 'n' must be str"),
    ("k", {1: "x"}, {}, "metadata key must be str"),
    ("k", {"": "x"}, {}, "empty"),
])
def test_write_refuses_bad_arguments(tmp_path, kind, metadata, tensors, match):
    path = tmp_path / "refused.grmw"
    with pytest.raises(ValueError, match=match) as info:
        _native.write_weight_file(str(path), kind, metadata, tensors)
    assert not isinstance(info.value, grammar.FileFormatError)
    assert not list(tmp_path.iterdir())  # neither the file nor a temporary


def test_write_to_missing_directory_raises_file_format_error(tmp_path):
    path = tmp_path / "no-such-dir" / "w.grmw"
    with pytest.raises(grammar.FileFormatError, match="cannot write"):
        _native.write_weight_file(str(path), "k", {}, {"w": np.ones((1, 1))})


def test_every_shipped_weight_file_is_where_the_package_looks(repo_root):
    # The installed package finds its weights in its own models/ folder (python/CMakeLists.txt
    # lists them); one left out of that list is missing for every user of the wheel and the add-on.
    import filecmp
    import os
    shipped = sorted(p.name for p in (repo_root / "models").glob("*.grmw"))
    assert "lifter.grmw" in shipped
    for name in shipped:
        found = os.path.join(grammar.models_dir(), name)
        assert os.path.exists(found), f"{name} is not installed with the package ({grammar.models_dir()})"
        assert filecmp.cmp(found, repo_root / "models" / name, shallow=False), f"{found} differs from models/{name}"
