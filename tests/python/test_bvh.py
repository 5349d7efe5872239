"""The BVH reader through the bindings: a real CMU file, a hand-checked inline file, malformed
input (each error a grammar.FileFormatError naming the file and line) and rig detection."""
# Tolerances: 1e-12 for double rounding of positions and rotations built from degrees (values up
# to 100 cm, 2.2e-16 relative); 1e-9 for bone lengths (a norm of such differences); 0.01 Hz on
# 120 Hz, the file's frame time printed to 7 digits (0.0083333 s); allclose's default 1e-7 where
# a value is read straight from the file.
from __future__ import annotations

import pathlib
import re

import numpy as np
import pytest

import grammar

# Line numbers matter: the error tests refer to them.
TWO_JOINTS = (
    "HIERARCHY\n"                                                                  # 1
    "ROOT A\n"                                                                     # 2
    "{\n"                                                                          # 3
    "  OFFSET 1 2 3\n"                                                             # 4
    "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"   # 5
    "  JOINT B\n"                                                                  # 6
    "  {\n"                                                                        # 7
    "    OFFSET 0 1 0\n"                                                           # 8
    "    CHANNELS 3 Zrotation Xrotation Yrotation\n"                               # 9
    "    End Site\n"                                                               # 10
    "    {\n"                                                                      # 11
    "      OFFSET 1 0 0\n"                                                         # 12
    "    }\n"                                                                      # 13
    "  }\n"                                                                        # 14
    "}\n"                                                                          # 15
    "MOTION\n"                                                                     # 16
    "Frames: 2\n"                                                                  # 17
    "Frame Time: 0.04\n"                                                           # 18
    "10 20 30 90 0 0 0 0 0\n"                                                      # 19
    "1 2 3 0 90 0 30 0 0\n"                                                        # 20
)


def replaced(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


# (name, malformed text, line of the error, parts of the message)
MALFORMED = [
    ("truncated motion", TWO_JOINTS.rsplit("1 2 3 0 90", 1)[0], 20,
     ["truncated motion", "expected 2 frames of 9 values", "after 1 complete frames"]),
    ("truncated mid-frame", TWO_JOINTS[:-8], 20, ["truncated motion", "after 1 complete frames"]),
    ("wrong channel count", replaced(TWO_JOINTS, "CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Xrotation"),
     9, ["CHANNELS of joint 'B' declares 3 channels but 2 names follow"]),
    ("channel count over 6", replaced(TWO_JOINTS, "CHANNELS 3 Zrotation", "CHANNELS 7 Zrotation"), 9,
     ["channel count from 0 to 6", "'7'"]),
    ("NaN value", replaced(TWO_JOINTS, "1 2 3 0 90", "1 2 nan 0 90"), 20,
     ["NaN, infinite or out-of-range value 'nan'", "frame 1", "joint 'A' channel Zposition"]),
    ("infinite value", replaced(TWO_JOINTS, "0 0 0 0 0\n1 2", "0 0 0 0 inf\n1 2"), 19,
     ["'inf'", "frame 0", "joint 'B' channel Yrotation"]),
    ("not a number", replaced(TWO_JOINTS, "1 2 3 0 90", "1 2 3 zero 90"), 20,
     ["expected a number for frame 1", "joint 'A' channel Zrotation", "'zero'"]),
    ("bad frame time", replaced(TWO_JOINTS, "Frame Time: 0.04", "Frame Time: -0.04"), 18,
     ["expected a positive Frame Time", "'-0.04'"]),
    ("unknown channel", replaced(TWO_JOINTS, "Zrotation Xrotation Yrotation\n    End", "Zrotation Xrotation Wrotation\n    End"), 9,
     ["unknown channel name 'Wrotation' in joint 'B'"]),
    ("missing brace", replaced(TWO_JOINTS, "  }\n}\n", "  }\n"), 15, ["unbalanced braces", "got 'MOTION'"]),
    ("not a BVH file", "hello\n" + TWO_JOINTS, 1, ["expected HIERARCHY", "'hello'"]),
    ("bad offset", replaced(TWO_JOINTS, "OFFSET 0 1 0", "OFFSET 0 nan 0"), 8, ["expected 3 finite numbers after OFFSET"]),
]


# --- the inline file ----------------------------------------------------------------------------

def test_parse_inline_file():
    m = grammar.parse_bvh(TWO_JOINTS, "two.bvh")
    assert m.source == "two.bvh"
    assert m.joint_names == ["A", "B", "B_end"]
    assert m.parents == [-1, 0, 1]
    assert m.channels == [["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"],
                          ["Zrotation", "Xrotation", "Yrotation"], []]
    np.testing.assert_array_equal(m.offsets, [[1, 2, 3], [0, 1, 0], [1, 0, 0]])
    assert m.num_frames == 2
    assert m.frame_time == 0.04
    np.testing.assert_array_equal(m.frames, [[10, 20, 30, 90, 0, 0, 0, 0, 0], [1, 2, 3, 0, 90, 0, 30, 0, 0]])
    assert m.find("B") == 1 and m.find("nope") == -1
    assert grammar.parse_bvh(TWO_JOINTS).source == "<string>"


def test_bvh_forward_kinematics_inline_by_hand():
    """Position channels replace the OFFSET; rotations multiply in the listed order (degrees)."""
    pos, rot = grammar.bvh_forward_kinematics(grammar.parse_bvh(TWO_JOINTS, "two.bvh"))
    assert pos.shape == (2, 3, 3) and rot.shape == (2, 3, 3, 3)
    # Frame 0: root at (10, 20, 30) turned 90 degrees about z, so B's offset (0, 1, 0) becomes (-1, 0, 0).
    np.testing.assert_allclose(pos[0], [[10, 20, 30], [9, 20, 30], [9, 21, 30]], atol=1e-12)
    # Frame 1: root turned 90 degrees about x, B 30 degrees about z: the End Site (1, 0, 0) goes to
    # Rx(90) Rz(30) (1, 0, 0) = (cos 30, 0, sin 30) from B.
    c30, s30 = np.cos(np.radians(30)), np.sin(np.radians(30))
    np.testing.assert_allclose(pos[1], [[1, 2, 3], [1, 2, 4], [1 + c30, 2, 4 + s30]], atol=1e-12)
    np.testing.assert_allclose(rot[1, 0], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)


def test_text_after_declared_frames_is_ignored():
    m = grammar.parse_bvh(TWO_JOINTS + "7 7 7 7 7 7 7 7 7\n", "extra.bvh")
    assert m.num_frames == 2


# --- the CMU file -------------------------------------------------------------------------------

def header_of(path):
    text = pathlib.Path(path).read_text()
    frames = int(re.search(r"Frames:\s*(\d+)", text).group(1))
    frame_time = float(re.search(r"Frame Time:\s*([0-9.eE+-]+)", text).group(1))
    joints = re.findall(r"^\s*(?:ROOT|JOINT)\s+(\S+)", text, re.M)
    channels = sum(int(n) for n in re.findall(r"CHANNELS\s+(\d+)", text))
    end_sites = len(re.findall(r"End Site", text))
    return frames, frame_time, joints, channels, end_sites


def test_read_cmu_01_01_matches_header(cmu_01_01_path, cmu_01_01_motion):
    m = cmu_01_01_motion
    frames, frame_time, joints, channels, end_sites = header_of(cmu_01_01_path)
    assert m.source == str(cmu_01_01_path)
    assert m.num_frames == frames == 2752
    assert m.frame_time == pytest.approx(frame_time, abs=1e-12)
    assert 1.0 / m.frame_time == pytest.approx(120.0, abs=0.01)
    assert m.frames.shape == (frames, channels)
    named = [n for n in m.joint_names if not n.endswith("_end")]
    assert named == joints
    assert len(m.joint_names) == len(joints) + end_sites
    for name in ("Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "Spine", "Spine1",
                 "Neck", "Head", "LeftArm", "RightHand"):
        assert name in m.joint_names, name
    assert m.joint_names[0] == "Hips" and m.parents[0] == -1
    assert all(0 <= p < j for j, p in enumerate(m.parents) if j > 0)
    assert m.channels[0] == ["Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"]
    assert m.offsets.shape == (len(m.joint_names), 3)
    # The first data row is the file's first frame line.
    first = pathlib.Path(cmu_01_01_path).read_text().split("Frame Time:")[1].split("\n")[1].split()
    np.testing.assert_allclose(m.frames[0], [float(v) for v in first])


def test_bvh_forward_kinematics_shapes_cmu(cmu_01_01_motion):
    m = cmu_01_01_motion
    pos, rot = grammar.bvh_forward_kinematics(m)
    F, J = m.num_frames, len(m.joint_names)
    assert pos.shape == (F, J, 3)
    assert rot.shape == (F, J, 3, 3)
    assert np.all(np.isfinite(pos))
    np.testing.assert_allclose(pos[:, 0], m.frames[:, :3])  # the root's position channels
    t = np.arange(0, F, 97)
    RtR = np.einsum("fjab,fjac->fjbc", rot[t], rot[t])
    np.testing.assert_allclose(RtR, np.broadcast_to(np.eye(3), RtR.shape), atol=1e-12)
    # bones keep their OFFSET lengths in every frame (no position channels below the root)
    for j in range(1, J):
        p = m.parents[j]
        lengths = np.linalg.norm(pos[t, j] - pos[t, p], axis=-1)
        np.testing.assert_allclose(lengths, np.linalg.norm(m.offsets[j]), atol=1e-9)


# --- malformed input ----------------------------------------------------------------------------

def test_file_format_error_is_value_error():
    assert issubclass(grammar.FileFormatError, ValueError)


@pytest.mark.parametrize("name, text, line, parts", MALFORMED, ids=[c[0] for c in MALFORMED])
def test_parse_bvh_malformed(name, text, line, parts):
    with pytest.raises(grammar.FileFormatError) as info:
        grammar.parse_bvh(text, "test.bvh")
    msg = str(info.value)
    assert msg.startswith(f"test.bvh:{line}: "), msg
    for part in parts:
        assert part in msg, msg


@pytest.mark.parametrize("name, text, line, parts",
                         [c for c in MALFORMED if c[0] in ("truncated motion", "wrong channel count", "NaN value")],
                         ids=["truncated motion", "wrong channel count", "NaN value"])
def test_read_bvh_malformed_file_names_file_and_line(tmp_path, name, text, line, parts):
    path = tmp_path / "bad file.bvh"
    path.write_text(text)
    with pytest.raises(grammar.FileFormatError) as info:
        grammar.read_bvh(str(path))
    msg = str(info.value)
    assert msg.startswith(f"{path}:{line}: "), msg
    for part in parts:
        assert part in msg, msg


def test_read_bvh_crlf_line_numbers(tmp_path):
    path = tmp_path / "crlf.bvh"
    path.write_bytes(replaced(TWO_JOINTS, "1 2 3 0 90", "1 2 nan 0 90").replace("\n", "\r\n").encode())
    with pytest.raises(grammar.FileFormatError, match=re.escape(f"{path}:20: ")):
        grammar.read_bvh(str(path))


def test_read_bvh_nonexistent_path(tmp_path):
    path = tmp_path / "no such file.bvh"
    with pytest.raises(grammar.FileFormatError) as info:
        grammar.read_bvh(str(path))
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    assert "cannot open" in msg and "No such file" in msg, msg


def test_read_bvh_directory(tmp_path):
    with pytest.raises(grammar.FileFormatError, match=re.escape(str(tmp_path))):
        grammar.read_bvh(str(tmp_path))


def test_read_bvh_round_trips_file_text(tmp_path):
    path = tmp_path / "two.bvh"
    path.write_text(TWO_JOINTS)
    a = grammar.read_bvh(str(path))
    b = grammar.parse_bvh(TWO_JOINTS, str(path))
    assert a.source == b.source == str(path)
    np.testing.assert_array_equal(a.frames, b.frames)


# --- rig detection ------------------------------------------------------------------------------

def test_detect_rig_unknown_inline():
    with pytest.raises(grammar.FileFormatError) as info:
        grammar.detect_rig(grammar.parse_bvh(TWO_JOINTS, "two.bvh"))
    msg = str(info.value)
    assert msg.startswith("two.bvh: "), msg
    assert "unknown rig" in msg, msg
    for rig in ("bandai_namco", "cmu_daz", "cmu_3dsmax", "cmu_motionbuilder"):
        assert rig in msg, msg


def test_detect_rig_unknown_real_file(boxing_toes_path):
    motion = grammar.read_bvh(str(boxing_toes_path))
    with pytest.raises(grammar.FileFormatError, match="unknown rig"):
        grammar.detect_rig(motion)
    with pytest.raises(grammar.FileFormatError, match="unknown rig"):
        grammar.retarget_bvh(motion)


def test_detect_rig_known(cmu_01_01_motion, bandai_fixture_path):
    assert grammar.detect_rig(cmu_01_01_motion) == "cmu_motionbuilder"
    assert grammar.detect_rig(grammar.read_bvh(str(bandai_fixture_path))) == "bandai_namco"
