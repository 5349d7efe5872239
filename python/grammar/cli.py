"""The `grammar` command line. Exit codes: 0 success, 1 bad input or failed job, 2 usage error."""
from __future__ import annotations

import argparse
import os
import sys

from . import _native


def _cmd_data_build(args) -> int:
    from . import data
    summary = data.build(args.out, data_dir=args.data, force=args.force, workers=args.workers)
    if args.report:
        os.makedirs(os.path.dirname(os.path.abspath(args.report)), exist_ok=True)
        with open(args.report, "w") as f:
            f.write(data.report(summary, "grammar data build" +
                                f" --out {args.out} --report {args.report}") + _report_tail())
        print(f"wrote {args.report}", file=sys.stderr)
    for split, s in summary["splits"].items():
        print(f"{split}: {s['clips']} clips, {s['frames']} frames, {s['hours']:.2f} h")
    if summary["failures"]:
        print(f"{len(summary['failures'])} files failed; see summary.json", file=sys.stderr)
        return 1
    return 0


def _report_tail() -> str:
    path = os.path.join(os.path.dirname(__file__), "data_report_notes.md")
    if not os.path.exists(path):
        return ""
    with open(path) as f:
        return "\n" + f.read()


def _cmd_data_convert(args) -> int:
    import numpy as np
    from .mocap import convert_bvh
    cap = convert_bvh(args.bvh, fps=args.fps)
    out = args.out if args.out.endswith(".npz") else args.out + ".npz"  # np.savez would add it
    c = cap.clip
    np.savez(out, trans=c.trans, root_orient=c.rotations[:, 0], pose_body=c.rotations[:, 1:].reshape(len(c), 63),
             joints=c.joints, contacts=cap.contacts.astype(np.float32), offsets=c.offsets, fps=c.fps,
             ground=np.array([0.0, 0.0, 1.0, 0.0]), joint_names=np.array(_native.JOINT_NAMES))
    print(f"{args.bvh}: rig {cap.rig}, {len(c)} frames at {c.fps:g} Hz, mean retarget error "
          f"{100 * cap.fk_error.mean():.2f} cm -> {out}")
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="grammar", description="Ground-aware 3D human motion (GraMMaR).")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("data", help="motion capture data").add_subparsers(dest="data_command", required=True)
    b = d.add_parser("build", help="convert shared/data into the training data set")
    b.add_argument("--data", default=None, help="folder with the archives (default: ../shared/data)")
    b.add_argument("--out", default="build/data", help="output folder (default: build/data)")
    b.add_argument("--report", default=None, help="also write the Markdown report here")
    b.add_argument("--force", action="store_true", help="rebuild even if the data set is up to date")
    b.add_argument("--workers", type=int, default=2)
    b.set_defaults(func=_cmd_data_build)
    c = d.add_parser("convert", help="retarget one BVH file to an SMPL-22 .npz at 30 Hz, floor at z = 0")
    c.add_argument("bvh")
    c.add_argument("--out", required=True)
    c.add_argument("--fps", type=float, default=0.0, help="the file's real frame rate, if its header is wrong")
    c.set_defaults(func=_cmd_data_convert)
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, OSError) as e:  # bad input: a message, not a traceback
        print(f"grammar: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("grammar: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
