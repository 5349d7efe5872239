"""Figures for checking retargeted motion by eye.

``plot_rig_frames`` draws, for each converted clip, a front view and a side view of a few frames
spread over the clip, so that a wrong axis, a mirrored rig or a misplaced floor shows at a glance.

    python -m grammar.figures docs/retarget_rigs.png [--data-dir build/data/raw]

builds the figure for the four BVH rigs the retargeting supports (Bandai Namco, CMU DAZ, CMU
3dsMax, CMU MotionBuilder), unpacking the sample takes from the shared data archives first.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tarfile
from typing import Iterable, Sequence

import numpy as np

from . import _native

JOINT_NAMES = _native.JOINT_NAMES
PARENTS = _native.PARENTS
CONTACT_JOINTS = _native.CONTACT_JOINTS

LEFT_COLOUR = "tab:blue"
RIGHT_COLOUR = "tab:red"
CENTRE_COLOUR = "0.35"
CONTACT_COLOUR = "limegreen"

_J = {name: i for i, name in enumerate(JOINT_NAMES)}


def _side(joint: int) -> str:
    name = JOINT_NAMES[joint]
    return "left" if name.startswith("left_") else "right" if name.startswith("right_") else "centre"


def facing(joints: np.ndarray) -> np.ndarray:
    """Per-frame unit facing direction in the ground plane, T x 3 (z = 0).

    With z up, ``(left_hip - right_hip) x up`` points the way the person faces (toes in front);
    ``up x (left_hip - right_hip)`` would point backwards."""
    across = joints[:, _J["left_hip"]] - joints[:, _J["right_hip"]]
    fwd = np.cross(across, np.array([0.0, 0.0, 1.0]))
    fwd[:, 2] = 0.0
    return fwd / np.maximum(np.linalg.norm(fwd, axis=1, keepdims=True), 1e-9)


def face_viewer(joints: np.ndarray) -> np.ndarray:
    """Rotates the clip about z so that its average facing is -y (towards a viewer looking along +y).

    Then, with x to the right of the picture and z up, the person's left is on the viewer's right
    in the x-z plane, and -y is the person's forward direction."""
    f = facing(joints).sum(axis=0)
    angle = np.arctan2(f[1], f[0])          # current average facing
    rot = -np.pi / 2 - angle                # turn it onto -y
    c, s = np.cos(rot), np.sin(rot)
    r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return joints @ r.T


def _frame_indices(n_frames: int, count: int) -> np.ndarray:
    count = max(1, min(count, n_frames))
    return np.unique(np.linspace(0, n_frames - 1, count).round().astype(int))


def draw_view(ax, poses: Sequence[np.ndarray], contacts: Sequence[np.ndarray], labels: Sequence[str],
               horizontal, title: str, xlabel: str) -> None:
    """Draws poses (each 22 x 3) side by side; ``horizontal(pose)`` gives the plotted horizontal
    coordinate per joint (22,), centred on the pelvis by the caller. ``labels`` go above each pose."""
    coords = [horizontal(p) for p in poses]
    widths = [h.max() - h.min() for h in coords]
    spacing = max(max(widths) + 0.35, 0.9)
    top = max(float(p[:, 2].max()) for p in poses) + 0.04
    for k, (pose, h, contact, label) in enumerate(zip(poses, coords, contacts, labels)):
        x = h + k * spacing
        z = pose[:, 2]
        for j, parent in enumerate(PARENTS):
            if parent < 0:
                continue
            side = _side(j)
            colour = {"left": LEFT_COLOUR, "right": RIGHT_COLOUR}.get(side, CENTRE_COLOUR)
            ax.plot([x[parent], x[j]], [z[parent], z[j]], color=colour, lw=2.0, solid_capstyle="round",
                    zorder=3 if side == "centre" else 2)
        ax.scatter(x, z, s=6, color="k", zorder=4)
        ax.scatter(x[_J["head"]], z[_J["head"]], s=40, facecolor="none", edgecolor="k", zorder=4)
        on = [CONTACT_JOINTS[i] for i in np.flatnonzero(contact)]
        if on:
            ax.scatter(x[on], z[on], s=70, facecolor="none", edgecolor=CONTACT_COLOUR, lw=2.0, zorder=5)
        ax.text(k * spacing, top, label, ha="center", va="bottom", fontsize=7, color="0.3")
    ax.axhline(0.0, color="k", lw=1.0, zorder=1)
    ax.set_ylim(min(-0.05, min(float(p[:, 2].min()) for p in poses) - 0.03), top + 0.2)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("z (m)")
    ax.grid(True, lw=0.3, alpha=0.5)


def plot_rig_frames(clips: Sequence[tuple[str, object]], path: str | os.PathLike, frames_per_clip: int = 4):
    """Writes a PNG with one row per ``(title, CaptureClip)``: a front view and a side view of
    ``frames_per_clip`` frames spread over the clip.

    Front view: the clip is turned so that its average facing points at the viewer; x to the right,
    z up, so the person's left (blue) appears on the viewer's right. Side view: forward (-y after
    the turn) to the right, i.e. seen from the person's right side. Each frame is centred on its
    pelvis and offset sideways and labelled with its frame index and its own heading relative to
    the clip's average (a frame at ±180° faces away, so its sides swap in the front view). Joints
    whose contact label is 1 are ringed in green, the ground z = 0 is the black line. Returns the
    matplotlib figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    clips = list(clips)
    fig, axes = plt.subplots(len(clips), 2, figsize=(16, 3.6 * len(clips)), squeeze=False,
                             gridspec_kw={"width_ratios": [1, 1.25]})
    for row, (title, capture) in enumerate(clips):
        joints = np.asarray(capture.clip.joints, dtype=float)
        contacts = np.asarray(capture.contacts)
        turned = face_viewer(joints)
        idx = _frame_indices(len(turned), frames_per_clip)
        poses = [turned[i] - np.array([turned[i, 0, 0], turned[i, 0, 1], 0.0]) for i in idx]
        cts = [contacts[i] for i in idx]
        # Each frame's own heading relative to the clip's average (0: facing the viewer, ±180: away).
        f = facing(turned[idx])
        yaw = (np.degrees(np.arctan2(f[:, 1], f[:, 0])) + 90.0 + 180.0) % 360.0 - 180.0
        labels = [f"frame {i}\nheading {a:+.0f}°" for i, a in zip(idx, yaw)]
        rig = getattr(capture, "rig", "")
        name = title if (not rig or rig in title) else f"{title} ({rig})"
        draw_view(axes[row, 0], poses, cts, labels, lambda p: p[:, 0],
                   f"{name}: front (average facing towards viewer)", "x (m), viewer's right →")
        draw_view(axes[row, 1], poses, cts, labels, lambda p: -p[:, 1],
                   f"{name}: side (seen from the person's right)", "forward (m) →")
    handles = [Line2D([], [], color=LEFT_COLOUR, lw=2, label="left"),
               Line2D([], [], color=RIGHT_COLOUR, lw=2, label="right"),
               Line2D([], [], color=CENTRE_COLOUR, lw=2, label="spine / head"),
               Line2D([], [], ls="none", marker="o", markerfacecolor="none", markeredgecolor=CONTACT_COLOUR,
                      markeredgewidth=2, markersize=9, label="contact = 1"),
               Line2D([], [], color="k", lw=1, label="ground z = 0")]
    fig.legend(handles=handles, loc="upper center", ncol=len(handles), frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / (3.6 * len(clips))))
    from .atomic import atomic_write
    atomic_write(path, lambda f: fig.savefig(f, dpi=110, format=os.path.splitext(path)[1][1:] or "png"))
    plt.close(fig)
    return fig


# ---------------------------------------------------------------------------------------------
# The four rigs' sample takes.

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]

# (title, archive in the shared data folder or None for a system file, path of the take)
SAMPLES = (
    ("Bandai Namco: walk_normal_001", "bandai-namco-1.tar.xz",
     "Bandai-Namco-Research-Motiondataset-1/data/dataset-1_walk_normal_001.bvh"),
    ("CMU DAZ: salsa/01", "cmu-acrnn-dance-martial.tar.xz",
     "cmu-acrnn-dance-martial/train_data_bvh/salsa/01.bvh"),
    ("CMU 3dsMax: 131_01", "cmu-131-bvh11.tar.xz", "cmu-131-bvh11/resources/131_01.bvh"),
    ("CMU MotionBuilder: 01_01", None, "/usr/share/assimp/models/BVH/01_01.bvh"),
)


def shared_data_dir() -> pathlib.Path:
    """Where the read-only data archives live: $GRAMMAR_SHARED_DATA, else ../shared/data."""
    env = os.environ.get("GRAMMAR_SHARED_DATA")
    return pathlib.Path(env) if env else REPO_ROOT.parent / "shared" / "data"


def unpack(archive: pathlib.Path, members: Iterable[str], dest: pathlib.Path) -> list[pathlib.Path]:
    """Extracts the named members of a tar archive into ``dest`` unless they are already there.
    Returns their paths. Idempotent: a second call reads nothing."""
    members = list(members)
    out = [dest / m for m in members]
    missing = [m for m, p in zip(members, out) if not p.is_file()]
    if missing:
        dest.mkdir(parents=True, exist_ok=True)
        with tarfile.open(archive) as tar:
            infos = []
            for m in missing:
                try:
                    infos.append(tar.getmember(m))
                except KeyError:
                    raise FileNotFoundError(f"{m} not in {archive}") from None
            kwargs = {"filter": "data"} if hasattr(tarfile, "data_filter") else {}
            tar.extractall(dest, members=infos, **kwargs)
    return out


def sample_paths(data_dir: pathlib.Path, archives: pathlib.Path) -> list[tuple[str, pathlib.Path]]:
    out = []
    for title, archive, member in SAMPLES:
        if archive is None:
            out.append((title, pathlib.Path(member)))
        else:
            out.append((title, unpack(archives / archive, [member], data_dir)[0]))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m grammar.figures", description=__doc__.split("\n\n")[0])
    parser.add_argument("output", help="PNG to write, e.g. docs/retarget_rigs.png")
    parser.add_argument("--data-dir", type=pathlib.Path, default=REPO_ROOT / "build" / "data" / "raw",
                        help="where the sample takes are unpacked (default: build/data/raw in the repo)")
    parser.add_argument("--archives", type=pathlib.Path, default=None,
                        help="folder holding the .tar.xz archives (default: $GRAMMAR_SHARED_DATA or ../shared/data)")
    parser.add_argument("--frames", type=int, default=4, help="frames per clip (default 4)")
    parser.add_argument("--bvh", action="append", default=[],
                        help="draw this BVH file instead of the four sample rigs (repeatable)")
    args = parser.parse_args(argv)

    from .mocap import convert_bvh

    clips = []
    paths = [(os.path.basename(p), p) for p in args.bvh] or sample_paths(args.data_dir, args.archives or shared_data_dir())
    for title, path in paths:
        capture = convert_bvh(str(path))
        clips.append((f"{title} [{capture.rig}]", capture))
    out = pathlib.Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    plot_rig_frames(clips, out, frames_per_clip=args.frames)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
