"""Writes the seed corpus of every fuzz target into tests/fuzz/corpus/<target>/ (run from anywhere).

Each seed is small: a real file cut short (CMU 01_01's BVH and OpenPose frames from examples/), a
hand-made file for a variant the readers accept (CRLF, End Sites, both COCO kinds...), or a valid
file truncated or corrupted. Regression seeds (inputs that once crashed a reader) are added by
hand with a name saying so and are not touched here.
"""
from __future__ import annotations

import io
import json
import pathlib
import struct
import zlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
CORPUS = ROOT / "tests" / "fuzz" / "corpus"


def write(target: str, name: str, data: bytes | str) -> None:
    folder = CORPUS / target
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_bytes(data.encode() if isinstance(data, str) else data)


def bvh_seeds() -> None:
    text = (ROOT / "examples" / "cmu_01_01_walk.bvh").read_text()
    head, motion = text.split("MOTION", 1)
    lines = motion.strip().splitlines()
    write("bvh", "cmu_01_01_3frames.bvh", head + "MOTION\nFrames: 3\n" + "\n".join(lines[2:5]) + "\n")
    write("bvh", "cmu_01_01_truncated.bvh", head + "MOTION\nFrames: 3\n" + "\n".join(lines[2:4]) + "\n")
    tiny = ("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
            "  JOINT Left Leg\n  {\n    OFFSET 1 -2 0.5\n    CHANNELS 3 Xrotation Yrotation Zrotation\n"
            "    End Site\n    {\n      OFFSET 0 -1 0\n    }\n  }\n}\nMOTION\nFrames: 2\nFrame Time: 0.033333\n"
            "0 1 2 10 20 30 5 6 7\n1 2 3 -10 -20 -30 +5 6e1 .7\n")
    write("bvh", "tiny_end_site.bvh", tiny)
    write("bvh", "tiny_crlf_lowercase_bom.bvh", "\ufeff" + tiny.lower().replace("left leg", "L").replace("\n", "\r\n")
          .replace("frame time:", "Frame  Time :"))
    write("bvh", "position_channels_on_a_joint.bvh",
          "HIERARCHY\nROOT R\n{\nOFFSET 0 0 0\nCHANNELS 3 Zrotation Xrotation Yrotation\nJOINT J\n{\nOFFSET 0 1 0\n"
          "CHANNELS 6 Zrotation Yposition Xrotation Xposition Yrotation Zposition\nJOINT K\n{\nOFFSET 0 1 0\n"
          "CHANNELS 0\nEnd Site\n{\nOFFSET 0 1 0\n}\n}\n}\n}\nMOTION\nFrames: 1\nFrame Time: 1e-2\n1 2 3 4 5 6 7 8 9\n")


def weight_file(kind: str, metadata: list, tensors: list) -> bytes:
    def string(s: str) -> bytes:
        b = s.encode()
        return struct.pack("<I", len(b)) + b
    out = b"GRMMWGHT" + struct.pack("<I", 1) + string(kind) + struct.pack("<I", len(metadata))
    for k, v in metadata:
        out += string(k) + string(v)
    out += struct.pack("<I", len(tensors))
    for name, m in tensors:
        m = np.asarray(m, dtype="<f4")
        out += string(name) + struct.pack("<II", *m.shape) + m.tobytes(order="F")
    return out + struct.pack("<I", zlib.crc32(out))


def weights_seeds() -> None:
    tiny = weight_file("grammar-test", [("latent", "4"), ("note", "")],
                       [("enc.w0", np.arange(6).reshape(2, 3) * 0.5), ("enc.b0", [[1.0]]), ("empty", np.zeros((0, 3)))])
    write("weights", "tiny.grmw", tiny)
    write("weights", "nothing.grmw", weight_file("k", [], []))
    write("weights", "tiny_truncated.grmw", tiny[:-7])
    write("weights", "tiny_bad_checksum.grmw", tiny[:-1] + bytes([tiny[-1] ^ 1]))
    write("weights", "tiny_trailing_garbage.grmw", tiny + b"\0\0")
    huge = bytearray(weight_file("k", [], [("w", [[0.0]])]))
    huge[-12:-4] = struct.pack("<II", 1 << 31, 1 << 31)  # rows, cols of the last tensor
    write("weights", "huge_dims.grmw", bytes(huge))


def npz(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def track_seeds() -> None:
    rng = np.random.default_rng(0)
    joints = rng.normal(0, 0.5, (2, 22, 3))
    joints[1, 5] = np.nan
    write("track_npz", "joints.npz", npz(joints=joints, fps=np.array(25.0)))
    write("track_npz", "joints_66_float32.npz", npz(joints=joints.reshape(2, 66).astype(np.float32)))
    compressed = io.BytesIO()
    np.savez_compressed(compressed, joints=joints)
    write("track_npz", "joints_compressed.npz", compressed.getvalue())
    T = 2
    write("track_npz", "result.npz", npz(trans=np.zeros((T, 3)), root_orient=np.zeros((T, 3)),
                                         pose_body=np.zeros((T, 63)), offsets=rng.normal(0, 0.1, (22, 3)),
                                         fps=np.array(30.0), ground=np.array([0, 0, 1, 0.0])))
    from grammar import _native  # the joint names, as the reader wants them in a header
    header = ["frame"] + [f"{n}_{a}" for n in _native.JOINT_NAMES for a in "xyz"]
    rows = [",".join(["0"] + [f"{v:.3f}" for v in joints[0].reshape(-1)]),
            ",".join(["1"] + ["" if np.isnan(v) else f"{v:.3f}" for v in joints[1].reshape(-1)])]
    write("track_csv", "header.csv", "# fps: 25\n" + ",".join(header) + "\n" + "\n".join(rows) + "\n")
    write("track_csv", "no_header_66.csv", "\n".join(r.split(",", 1)[1] for r in rows) + "\n")
    write("track_csv", "no_header_67_crlf.csv", "\r\n".join(rows) + "\r\n")


def keypoint_seeds() -> None:
    examples = ROOT / "examples" / "cmu_01_01_openpose"
    frame = json.loads((examples / "walk_000000000000_keypoints.json").read_text())
    write("openpose", "cmu_01_01_frame0.json", (examples / "walk_000000000000_keypoints.json").read_bytes())
    person = frame["people"][0]["pose_keypoints_2d"]
    write("openpose", "two_people.json", json.dumps({"people": [{"pose_keypoints_2d": person},
                                                                {"pose_keypoints_2d": [v + 300 for v in person]}]}))
    write("openpose", "nobody.json", json.dumps({"version": 1.3, "people": []}))
    write("openpose", "coco18.json", json.dumps({"people": [{"pose_keypoints_2d": person[:54]}]}))

    xy = np.array(person).reshape(25, 3)
    coco = xy[[0, 16, 15, 18, 17, 5, 2, 6, 3, 7, 4, 12, 9, 13, 10, 14, 11]]
    write("coco", "results.json", json.dumps([{"image_id": i, "category_id": 1, "keypoints": coco.reshape(-1).tolist(),
                                               "score": 0.9} for i in (0, 1, 3)]))
    write("coco", "mmpose_frames.json", json.dumps([{"frame_id": 0, "instances": [
        {"keypoints": coco[:, :2].tolist(), "keypoint_scores": coco[:, 2].tolist()}]}, {"frame_id": 1, "instances": []}]))
    write("coco", "mmpose_instance_info.json", json.dumps({"instance_info": [[{"keypoints": coco[:, :2].tolist()}]]}))

    landmarks = [{"x": 500 + 3 * k, "y": 200 + 10 * k, "visibility": 0.9} for k in range(33)]
    write("mediapipe", "pixels.json", json.dumps([landmarks, {"landmarks": landmarks}, []]))
    write("mediapipe", "normalised.json", json.dumps([{"pose_landmarks": [{"x": 0.5, "y": 0.4, "presence": 1} for _ in range(33)]}]))

    rows = ["sync_index,port,frame_index,frame_time,point_id,img_loc_x,img_loc_y,obj_loc_x,obj_loc_y"]
    for f in range(2):
        rows += [f"{f},0,{f},{47389.9 + f / 30:.5f},{p},{500 + p},{200 + 5 * p},," for p in range(33)]
    write("caliscope", "xy_two_frames.csv", "\n".join(rows) + "\n")
    write("caliscope", "two_cameras.csv", "\n".join(rows[:3] + ["0,1,0,47389.9,0,1,2,,"]) + "\n")


if __name__ == "__main__":
    bvh_seeds()
    weights_seeds()
    track_seeds()
    keypoint_seeds()
    for folder in sorted(CORPUS.iterdir()):
        files = list(folder.iterdir())
        print(f"{folder.name}: {len(files)} files, {sum(f.stat().st_size for f in files)} bytes")
