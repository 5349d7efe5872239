"""The motion data set file: SMPL-22 clips at 30 Hz with contacts, in one versioned binary file.

Layout (little endian), version 1:

    header   magic b"GRMMDATA", u32 version, u32 clip count, u64 frame count, f32 fps, u32 0
    clips    clip count records of CLIP_RECORD (see below), in file order
    arrays   each starting at a multiple of 64 bytes, frame-major over all clips:
             trans f32 N x 3, rotations f32 N x 66 (axis-angle, root first), joints f32 N x 66,
             contacts u8 N x 9
    trailer  u32 CRC-32 of every byte before it

A clip record: name (96 bytes, UTF-8, zero padded), split u8 (0 train, 1 val, 2 test), rig u8,
2 pad bytes, frames u32, first frame u64, floor offset f32 (m the capture was moved up), unit f32
(metres per file unit), source fps f32, then the bone offsets f32 22 x 3.
"""
from __future__ import annotations

import dataclasses
import os
import struct
import zlib

import numpy as np

MAGIC = b"GRMMDATA"
VERSION = 1
SPLITS = ("train", "val", "test")
RIGS = ("bandai_namco", "cmu_daz", "cmu_3dsmax", "cmu_motionbuilder")
_HEADER = struct.Struct("<8sIIQfI")
_CLIP = struct.Struct("<96sBB2xIQfff66f")
_ALIGN = 64


@dataclasses.dataclass
class ClipInfo:
    name: str
    split: str
    rig: str
    frames: int
    start: int
    floor_offset: float
    unit: float
    source_fps: float
    offsets: np.ndarray  # 22 x 3


@dataclasses.dataclass
class MotionDataset:
    fps: float
    clips: list[ClipInfo]
    trans: np.ndarray      # N x 3 float32
    rotations: np.ndarray  # N x 22 x 3 float32
    joints: np.ndarray     # N x 22 x 3 float32
    contacts: np.ndarray   # N x 9 uint8

    def clip_arrays(self, i: int) -> dict:
        c = self.clips[i]
        s = slice(c.start, c.start + c.frames)
        return dict(trans=self.trans[s], rotations=self.rotations[s], joints=self.joints[s], contacts=self.contacts[s])


def motion_clip(data: MotionDataset, i: int):
    """Clip i of a data set as a grammar.MotionClip (joints recomputed by FK, float64)."""
    from . import _native  # the file format itself needs no native code
    c, a = data.clips[i], data.clip_arrays(i)
    return _native.MotionClip(data.fps, c.offsets.astype(np.float64), a["trans"].astype(np.float64),
                              a["rotations"].astype(np.float64))


def _pad(n: int) -> int:
    return (-n) % _ALIGN


def write(path: str, fps: float, clips: list[ClipInfo], trans, rotations, joints, contacts) -> None:
    """Writes a data set atomically (a temporary file renamed into place)."""
    n = len(trans)
    for c in clips:
        if c.start < 0 or c.frames < 0 or c.start + c.frames > n:
            raise ValueError(f"clip {c.name!r} covers frames {c.start}..{c.start + c.frames} of {n}")
    arrays = [np.ascontiguousarray(trans, np.float32).reshape(n, 3),
              np.ascontiguousarray(rotations, np.float32).reshape(n, 66),
              np.ascontiguousarray(joints, np.float32).reshape(n, 66),
              np.ascontiguousarray(contacts, np.uint8).reshape(n, 9)]
    parts = [_HEADER.pack(MAGIC, VERSION, len(clips), n, fps, 0)]
    for c in clips:
        name = c.name.encode("utf-8")
        if len(name) > 95:
            raise ValueError(f"clip name longer than 95 bytes: {c.name!r}")
        parts.append(_CLIP.pack(name, SPLITS.index(c.split), RIGS.index(c.rig), c.frames, c.start,
                                c.floor_offset, c.unit, c.source_fps, *np.asarray(c.offsets, np.float32).ravel()))
    blob = bytearray(b"".join(parts))
    for a in arrays:
        blob += b"\0" * _pad(len(blob))
        blob += a.tobytes()
    blob += struct.pack("<I", zlib.crc32(blob))
    from .atomic import atomic_write
    atomic_write(path, lambda f: f.write(blob))


def read(path: str) -> MotionDataset:
    """Reads a data set. Raises ValueError naming the file and what is wrong with it."""
    with open(path, "rb") as f:
        blob = f.read()
    def fail(what):
        raise ValueError(f"{path}: {what}")
    if len(blob) < _HEADER.size + 4:
        fail(f"too short for a data set ({len(blob)} bytes)")
    magic, version, nclips, n, fps, _ = _HEADER.unpack_from(blob, 0)
    if magic != MAGIC:
        fail(f"not a GraMMaR data set (magic {magic!r})")
    if version != VERSION:
        fail(f"data set version {version}, this reader reads version {VERSION}: rebuild with `grammar data build`")
    (crc,) = struct.unpack_from("<I", blob, len(blob) - 4)
    if zlib.crc32(blob[:-4]) != crc:
        fail("checksum mismatch: the file is corrupt or truncated")
    at = _HEADER.size
    if at + nclips * _CLIP.size > len(blob) - 4:
        fail(f"header claims {nclips} clips, more than the file holds")
    clips = []
    for i in range(nclips):
        rec = _CLIP.unpack_from(blob, at)
        at += _CLIP.size
        try:
            name = rec[0].rstrip(b"\0").decode("utf-8")
            split, rig = SPLITS[rec[1]], RIGS[rec[2]]
        except (UnicodeDecodeError, IndexError):
            fail(f"clip record {i} has a bad name, split ({rec[1]}) or rig ({rec[2]})")
        if rec[4] + rec[3] > n:
            fail(f"clip {name!r} covers frames {rec[4]}..{rec[4] + rec[3]} of a {n}-frame data set")
        clips.append(ClipInfo(name, split, rig, rec[3], rec[4], rec[5], rec[6], rec[7],
                              np.array(rec[8:], np.float64).reshape(22, 3)))
    out = []
    for dtype, width in ((np.float32, 3), (np.float32, 66), (np.float32, 66), (np.uint8, 9)):
        at += _pad(at)
        size = n * width * np.dtype(dtype).itemsize
        if at + size > len(blob) - 4:
            fail("arrays run past the end of the file")
        out.append(np.frombuffer(blob, dtype, n * width, at).reshape(n, width))
        at += size
    return MotionDataset(fps, clips, out[0], out[1].reshape(n, 22, 3), out[2].reshape(n, 22, 3), out[3])
