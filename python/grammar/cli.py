"""The `grammar` command line. Exit codes: 0 success, 1 bad input or failed job, 2 usage error."""
from __future__ import annotations

import argparse
import os
import shlex
import sys
import warnings

from . import _native
from . import lifter as grammar_lifter


def _cmd_data_build(args) -> int:
    from . import data
    from .atomic import atomic_write, check_output_path
    if args.report:
        check_output_path(args.report, what="--report")
    summary = data.build(args.out, data_dir=args.data, force=args.force, workers=args.workers)
    if args.report:
        text = data.report(summary, "grammar data build" + f" --out {args.out} --report {args.report}") + _report_tail()
        atomic_write(args.report, lambda f: f.write(text), mode="w")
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
    from . import limits
    from .atomic import atomic_write, check_output_path
    from .mocap import convert_bvh
    check_output_path(args.out)
    out = check_output_path(args.out if args.out.endswith(".npz") else args.out + ".npz", ".npz")
    fps = 0.0 if args.fps is None else limits.check_fps(args.fps, "--fps")
    cap = convert_bvh(args.bvh, fps=fps)
    c = cap.clip
    atomic_write(out, lambda f: np.savez(
        f, trans=c.trans, root_orient=c.rotations[:, 0], pose_body=c.rotations[:, 1:].reshape(len(c), 63),
        joints=c.joints, contacts=cap.contacts.astype(np.float32), offsets=c.offsets, fps=c.fps,
        ground=np.array([0.0, 0.0, 1.0, 0.0]), joint_names=np.array(_native.JOINT_NAMES)))
    print(f"{args.bvh}: rig {cap.rig}, {len(c)} frames at {c.fps:g} Hz, mean retarget error "
          f"{100 * cap.fk_error.mean():.2f} cm -> {out}")
    return 0


def _cmd_train_lifter(args) -> int:
    from . import lifter_train
    _native.set_num_threads(args.threads or 1)
    if not os.path.exists(args.data):
        raise ValueError(f"{args.data}: no such data set; run `grammar data build` first")
    weights = {}
    for item in args.loss_weight:
        key, _, value = item.partition("=")
        try:
            weights[key] = float(value)
        except ValueError:
            raise ValueError(f"--loss-weight {item!r}: expected NAME=NUMBER, e.g. up=1000") from None
    s = lifter_train.train_lifter(args.data, args.out, epochs=args.epochs, seed=args.seed, resume=args.resume,
                                  max_clips=args.max_clips, command="grammar " + shlex.join(args.argv),
                                  learning_rate=args.learning_rate, init_from=args.init_from, loss_weights=weights,
                                  seated_share=args.seated, near_share=args.near)
    print(f"{args.out}: {s['epochs']} epochs in {s['elapsed'] / 60:.1f} min, best validation loss "
          f"{s['best_validation']:.3f}")
    return 0


def _cmd_train(args) -> int:
    from . import train
    if args.threads:
        _native.set_num_threads(args.threads)
    if not os.path.exists(args.data):
        raise ValueError(f"{args.data}: no such data set; run `grammar data build` first")
    settings = train.recipe(args.augment)
    sets = train.load_splits(args.data, max_clips=args.max_clips, recipe_settings=settings)
    command = "grammar " + shlex.join(args.argv)
    overrides = {}
    if args.windows_per_epoch:
        overrides["windows_per_epoch"] = args.windows_per_epoch
    if args.rollout_steps:
        overrides["rollout_steps"] = args.rollout_steps
    if args.learning_rate:
        overrides["learning_rate"] = args.learning_rate
    summary = train.train(sets, args.out, variant=args.variant, size=args.size, epochs=args.epochs, seed=args.seed,
                          resume=args.resume, command=command, init=args.init, recipe_settings=settings,
                          **overrides)
    v = summary.get("validation", {})
    print(f"{args.out}: {summary['architecture']}, {summary['epochs']} epochs in "
          f"{summary['train_seconds'] / 60:.1f} min, best rollout validation loss "
          f"{summary.get('validation_rollout', {}).get('total', float('nan')):.3f} "
          f"(epoch {summary.get('best_epoch')})")
    return 0


def _cmd_sample(args) -> int:
    from . import rollout
    from .atomic import check_output_path
    check_output_path(args.out)
    out = rollout.sample_to_file(args.model, args.out, seconds=args.seconds, seed=args.seed, start=args.start,
                                data=args.data, count=args.count, temperature=args.temperature)
    print(f"wrote {out}")
    return 0


def _parse_ground(text: str):
    if text == "estimate":
        return text
    try:
        g = [float(v) for v in text.split(",")]
    except ValueError:
        g = []
    if len(g) != 4:
        raise ValueError(f"--ground must be four numbers nx,ny,nz,d or 'estimate', got {text!r}")
    return g


def _numbers(text: str | None, count: int, what: str):
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != count:
        raise ValueError(f"{what} must be {count} numbers separated by commas, got {text!r}")
    return values


def _detect_progress(quiet: bool, what: str):
    """A progress line on stderr at most twice a second (frame i of n)."""
    import time
    state = {"last": 0.0}

    def report(r: dict) -> bool:
        now = time.time()
        if not quiet and (now - state["last"] > 0.5 or r.get("frame") == r.get("frames")):
            state["last"] = now
            n = r.get("frames")
            shown = f"{100 * r['frame'] / n:3.0f}% frame {r['frame']} of {n}" if n else f"frame {r['frame']}"
            print(f"{what}: {shown}", file=sys.stderr, flush=True)
        return True
    return report


def _detect_person(text: str):
    if text == "auto":
        return "auto"
    if not text.isdigit():
        raise ValueError(f"--person must be auto or a whole number, 0 or more, got {text!r}")
    return int(text)


def _cmd_batch_fit(args) -> int:
    from . import batch
    options = {k: v for k, v in dict(prior=args.prior, quality=args.quality, seed=args.seed, fps=args.fps,
                                     height=args.height, person=args.person,
                                     intrinsics=_numbers(args.intrinsics, 4, "--intrinsics"),
                                     image_size=_numbers(args.image_size, 2, "--image-size"),
                                     ground=_parse_ground(args.ground) if args.ground else None).items() if v is not None}
    if not args.inputs and not args.manifest:
        raise ValueError("give the takes: files, folders or globs, or --manifest")
    items = batch.collect(args.inputs, args.out, format=args.format, manifest=args.manifest, **options)
    if not items:
        raise ValueError(f"no takes found in {', '.join(args.inputs)}")
    os.makedirs(args.out, exist_ok=True)
    shown = {"dashboard": False}

    def progress(p: dict) -> None:
        if args.quiet:
            return
        if not shown["dashboard"]:
            print(f"batch: Dask dashboard {p['dashboard']}", file=sys.stderr, flush=True)
            shown["dashboard"] = True
        print(f"batch: {p['done']} of {p['total']} done ({p['failed']} failed), {p['running']} to go",
              file=sys.stderr, flush=True)

    records = batch.fit(items, scheduler=args.scheduler, workers=args.workers,
                        threads_per_worker=args.threads_per_worker, retries=args.retries, progress=progress,
                        summary_dir=args.out)
    counts = {s: sum(r["status"] == s for r in records) for s in ("done", "skipped", "failed")}
    print(f"wrote {args.out}: {counts['done']} fitted, {counts['skipped']} unchanged, {counts['failed']} failed "
          f"(summary.csv, summary.json)")
    for r in records:
        if r["status"] == "failed":
            print(f"batch: {r['input']}: {r['error']}", file=sys.stderr)
    return 1 if counts["failed"] else 0


def _cmd_detect(args) -> int:
    from .atomic import check_output_path
    from .detector import detect
    check_output_path(args.out, ".json")
    kp = detect(args.video, out=args.out, person=_detect_person(args.person), every=args.every, start=args.start,
                end=args.end, threads=args.threads, progress=_detect_progress(args.quiet, "detect"))
    found = int((kp.confidence > 0).any(axis=1).sum())
    print(f"wrote {args.out}: {kp.num_frames} frames at {kp.fps:g} fps, {kp.image_size[0]} x {kp.image_size[1]}, "
          f"a person in {found} of them")
    return 0


def _cmd_fit(args) -> int:
    import time
    from . import api, batch, limits
    from .atomic import check_output_path
    if sum(x is not None for x in (args.joints3d, args.keypoints2d, args.video)) != 1:
        raise ValueError("give one track: --joints3d (3D joints), --keypoints2d (2D keypoints, with --format) "
                         "or --video (a video file: keypoints are detected first)")
    check_output_path(args.out, ".npz")  # before the fit, not after it
    if args.fps is not None:
        limits.check_fps(args.fps, "--fps")
    options = api.fit_options(args.quality, keypoints=args.joints3d is None)
    state = {"last": 0.0}

    def progress(r: dict) -> bool:
        now = time.time()
        if now - state["last"] > 0.5 and not args.quiet:
            state["last"] = now
            print(f"fit: {100 * api.progress_fraction(r, options):3.0f}% {api.describe_progress(r)}",
                  file=sys.stderr, flush=True)
        return True

    def say(text: str) -> None:
        if not args.quiet:
            print(text, file=sys.stderr, flush=True)

    given = dict(prior=args.prior, quality=args.quality, seed=args.seed, fps=args.fps, height=args.height,
                 person=args.person, intrinsics=_numbers(args.intrinsics, 4, "--intrinsics"))
    if args.video is not None:
        if args.format or args.image_size or args.camera is not None:
            raise ValueError("--format, --image-size and --camera are for --keypoints2d; --video knows its own")
        item = batch.Item(args.video, args.out, "video", given)
    elif args.keypoints2d is not None:
        from .io.keypoints import check_image_size
        if args.format is None:
            raise ValueError("--keypoints2d needs --format (openpose, openpose25b, openpose18, coco17 or mediapipe)")
        size = check_image_size(_numbers(args.image_size, 2, "--image-size"), "--image-size")
        item = batch.Item(args.keypoints2d, args.out, args.format, dict(given, camera=args.camera, image_size=size))
    else:
        if args.format or args.intrinsics or args.image_size or args.height or args.person is not None:
            raise ValueError("--format, --intrinsics, --image-size, --height and --person are for --keypoints2d "
                             "or --video")
        item = batch.Item(args.joints3d, args.out, "joints3d", dict(given, ground=_parse_ground(args.ground)))
    with warnings.catch_warnings():  # the API's warning of a seated person: said once, below
        warnings.filterwarnings("ignore", message=grammar_lifter.SEATED_NOTE_START, category=RuntimeWarning)
        result = batch.fit_item(item, progress=progress, say=say)
    result.save(args.out)
    t = result.timings
    print(f"wrote {args.out}: {result.num_frames} frames in {t.get('total', 0):.1f} s "
          f"(initialiser {t.get('initialiser', 0):.1f} s)")
    # What became of the prior, even with --quiet: a fallback changes what the file holds.
    print(f"fit: {result.prior_summary()}", file=sys.stderr)
    if result.lifter is not None:
        print(f"fit: 2D initialiser and first ground {'without a lifter' if result.lifter == 'none' else 'lifted by ' + result.lifter}",
              file=sys.stderr)
    if result.focal is not None and result.focal != "given":
        if result.focal == "lifter":
            how = "chosen by the lifter's reprojection"
        elif result.lifter == "none":
            how = "the image's larger side (no lifter to choose one)"
        else:
            how = "the image's larger side (too few keypoints for the lifter to choose one)"
        print(f"fit: focal length {result.camera_K[0, 0]:.0f} px, {how}; give --intrinsics if you know it",
              file=sys.stderr)
    note = grammar_lifter.seated_note(result.seated_share)
    if note:
        print(f"fit: warning: {note}", file=sys.stderr)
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
    c.add_argument("--fps", type=float, default=None, help="the file's real frame rate, if its header is wrong")
    c.set_defaults(func=_cmd_data_convert)
    t = sub.add_parser("train", help="train the motion model (GraMMaR or the HuMoR baseline) on the data set")
    t.add_argument("--data", default="build/data/motion_v1.grmd", help="data set file (grammar data build)")
    t.add_argument("--out", required=True, help="weight file to write (.grmw); .ckpt, .csv, .png next to it")
    t.add_argument("--variant", choices=("grammar", "humor"), default="grammar")
    t.add_argument("--size", choices=("small", "medium", "large"), default="medium")
    t.add_argument("--epochs", type=int, default=30)
    t.add_argument("--seed", type=int, default=1)
    t.add_argument("--resume", action="store_true", help="continue from OUT's checkpoint if there is one")
    t.add_argument("--threads", type=int, default=0, help="threads (default: all cores)")
    t.add_argument("--max-clips", type=int, default=None, help="use only the first N clips of each split")
    t.add_argument("--windows-per-epoch", type=int, default=0, help="sequences per epoch (default: all data)")
    t.add_argument("--rollout-steps", type=int, default=0, help="transitions per training sequence (default 10)")
    t.add_argument("--learning-rate", type=float, default=0.0, help="Adam's initial learning rate (default 1e-3)")
    t.add_argument("--init", default=None,
                   help="fine-tune these weights (variant and size from the file), rolling out from the first epoch")
    t.add_argument("--augment", default="all",
                   help="the recipe's parts, comma-separated: mirror, skeleton (body proportions and rig), speed, "
                        "noise (conditioning noise), cmu (CMU clips weighted up); 'all' (default) or 'none'")
    t.set_defaults(func=_cmd_train)
    tl = sub.add_parser("train-lifter", help="train the 2D-to-3D lifter on the data set's training split, seen "
                                            "by random cameras as detectors see it")
    tl.add_argument("--data", default="build/data/motion_v1.grmd", help="data set file (grammar data build)")
    tl.add_argument("--out", required=True, help="weight file to write (.grmw); .ckpt and .csv next to it")
    tl.add_argument("--epochs", type=int, default=30)
    tl.add_argument("--seed", type=int, default=1)
    tl.add_argument("--resume", action="store_true", help="continue from OUT's checkpoint if there is one")
    tl.add_argument("--threads", type=int, default=1, help="threads of the network (default 1; one more draws "
                                                           "the next epoch's data)")
    tl.add_argument("--max-clips", type=int, default=None, help="use only the first N clips of each split")
    tl.add_argument("--learning-rate", type=float, default=1e-3, help="Adam's first learning rate, decayed to a "
                                                                       "twentieth (default 1e-3)")
    tl.add_argument("--init-from", default=None, help="a lifter weight file to start from (a second stage)")
    tl.add_argument("--loss-weight", action="append", default=[], metavar="NAME=W",
                    help="a loss weight other than 100: joints, depth, up or contacts (repeatable)")
    tl.add_argument("--seated", type=float, default=0.0, metavar="SHARE",
                    help="the share of training clips re-posed seated, 0 to 1 (default 0; docs/MODEL.md \"Seated bodies\")")
    tl.add_argument("--near", type=float, default=0.0, metavar="SHARE",
                    help="the share of training sequences seen by near cameras in portrait, as webcams and phones "
                         "stand, 0 to 1 (default 0)")
    tl.set_defaults(func=_cmd_train_lifter)
    s = sub.add_parser("sample", help="generate motion by sampling a model's conditional priors")
    s.add_argument("model", help="weight file (.grmw)")
    s.add_argument("--out", required=True, help=".npz to write")
    s.add_argument("--seconds", type=float, default=5.0)
    s.add_argument("--count", type=int, default=1, help="how many motions (from different initial states)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--temperature", type=float, default=0.0,
                   help="scale of the priors' standard deviations (default 0: their means, the most likely "
                        "motion; above 0 motions vary and drift within seconds)")
    s.add_argument("--start", default=None, help="initial state: a .npz from `grammar data convert` (first frame)")
    s.add_argument("--data", default="build/data/motion_v1.grmd",
                   help="data set to take initial states from when --start is not given (test split)")
    s.set_defaults(func=_cmd_sample)
    f = sub.add_parser("fit", help="fit clean, ground-aware motion to a track of 3D joints or 2D keypoints")
    f.add_argument("--joints3d", help=".npz or .csv with joints (T x 22 x 3, metres, z up; NaN = missing)")
    f.add_argument("--keypoints2d", help="2D keypoints from a static camera (a folder of OpenPose JSON, a COCO or "
                                         "MMPose JSON file, MediaPipe JSON or caliscope CSV); the ground is found")
    f.add_argument("--video", help="a video file from a static camera: MediaPipe finds the keypoints first "
                                   "(grammar detect), then the fit runs as for --keypoints2d")
    f.add_argument("--format", choices=("openpose", "openpose25b", "openpose18", "coco17", "mediapipe"),
                   help="layout of --keypoints2d")
    f.add_argument("--intrinsics", help="camera fx,fy,cx,cy in pixels (default: from --image-size)")
    f.add_argument("--image-size", help="W,H in pixels: without --intrinsics, the principal point at the centre and the "
                        "focal length picked by the lifter (the larger side without one)")
    f.add_argument("--fps", type=float, default=None, help="the track's frame rate (default: the file's, else 30)")
    f.add_argument("--height", type=float, default=None,
                   help="the person's height in metres: sets the scale (default: the training data's mean body)")
    f.add_argument("--person", type=int, default=None, help="with several people per frame: --keypoints2d, this one's index in the file; "
                        "--video, the K-th from the left (grammar detect --person)")
    f.add_argument("--camera", type=int, default=None, help="caliscope CSV: the camera (port) to read")
    f.add_argument("--ground", default="0,0,1,0",
                   help="3D joints: the ground plane nx,ny,nz,d with n.p + d = 0 (default z = 0), or 'estimate' "
                        "for a level floor found under the track")
    f.add_argument("--quality", choices=("draft", "standard", "high"), default="standard",
                   help="optimiser effort: draft is faster (about 2x on 3D joints), high runs more iterations on "
                        "2D keypoints and video, and on 3D joints fits the track and its mirror image and "
                        "averages them, in about 2.5x the time (default standard)")
    f.add_argument("--prior", choices=("grammar", "humor", "none"), default="grammar",
                   help="motion prior: GraMMaR, the HuMoR baseline, or none (the initialiser alone)")
    f.add_argument("--seed", type=int, default=0, help="recorded; the fit is deterministic")
    f.add_argument("--out", required=True, help=".npz to write (DESIGN.md's result fields)")
    f.add_argument("--quiet", action="store_true", help="no progress on stderr")
    f.set_defaults(func=_cmd_fit)
    dt = sub.add_parser("detect", help="2D keypoints from a video file, offline (MediaPipe Pose, one person)")
    dt.add_argument("video", help="a video file OpenCV reads (mp4, mov, avi, webm); a rotation flag is applied")
    dt.add_argument("--out", required=True, help=".json to write: MediaPipe's 33 landmarks per frame, in pixels "
                                                 "(grammar fit --keypoints2d FILE --format mediapipe reads it)")
    dt.add_argument("--person", default="auto",
                    help="auto (the largest person first seen, then followed), or K: the K-th from the left (0 the "
                         "leftmost) in the first frame with K + 1 people")
    dt.add_argument("--every", type=int, default=1, help="every N-th frame (the keypoints' rate is the video's / N)")
    dt.add_argument("--start", type=int, default=0, help="first frame")
    dt.add_argument("--end", type=int, default=None, help="frame to stop before (default: the end)")
    dt.add_argument("--threads", type=int, default=None,
                    help="the networks' threads (default: OMP_NUM_THREADS, else the cores, at most 2)")
    dt.add_argument("--quiet", action="store_true", help="no progress on stderr")
    dt.set_defaults(func=_cmd_detect)
    b = sub.add_parser("batch", help="many takes at once on Dask").add_subparsers(dest="batch_command", required=True)
    bf = b.add_parser("fit", help="fit a folder of takes, one Dask task each (grammar.batch)")
    bf.add_argument("inputs", nargs="*", help="3D tracks, 2D keypoint files or OpenPose folders, videos; "
                                              "folders (their takes) and globs")
    bf.add_argument("--out", required=True, help="folder for <take>.npz, summary.csv and summary.json")
    bf.add_argument("--manifest", help="CSV or JSON rows: input, and per take format, output, fps, intrinsics, "
                                       "image_size, height, ground, prior, quality, seed, person, camera")
    bf.add_argument("--scheduler", default="local",
                    help="local (a cluster on this machine) or a scheduler's address, tcp://HOST:PORT")
    bf.add_argument("--workers", type=int, default=None, help="local worker processes (default: cores / threads)")
    bf.add_argument("--threads-per-worker", type=int, default=1, help="threads of each local worker's fits")
    bf.add_argument("--retries", type=int, default=1, help="reruns of a take whose fit fails")
    bf.add_argument("--format", choices=("openpose", "openpose25b", "openpose18", "coco17", "mediapipe"),
                    help="layout of 2D keypoint inputs (3D tracks and videos are recognised)")
    for name in ("intrinsics", "image-size", "ground"):
        bf.add_argument(f"--{name}", default=None, help=f"as grammar fit --{name}")
    bf.add_argument("--fps", type=float, default=None, help="as grammar fit --fps")
    bf.add_argument("--height", type=float, default=None, help="as grammar fit --height")
    bf.add_argument("--person", type=int, default=None, help="as grammar fit --person")
    bf.add_argument("--quality", choices=("draft", "standard", "high"), default="standard")
    bf.add_argument("--prior", choices=("grammar", "humor", "none"), default="grammar")
    bf.add_argument("--seed", type=int, default=0)
    bf.add_argument("--quiet", action="store_true", help="no progress on stderr")
    bf.set_defaults(func=_cmd_batch_fit)
    e = sub.add_parser("eval", help="evaluations").add_subparsers(dest="eval_command", required=True)
    e.add_parser("noisy", help="the noisy-joints benchmark on the test split (paper Tables 1-2); "
                               "`grammar eval noisy --help` for its options", add_help=False)
    e.add_parser("video", help="the 2D-keypoints benchmark, ground unknown (paper Table 3); "
                               "`grammar eval video --help` for its options", add_help=False)
    e.add_parser("caliscope", help="the four real caliscope views fitted one by one and compared; "
                                   "`grammar eval caliscope --help` for its options", add_help=False)
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:2] == ["eval", "noisy"]:  # its own argument parser (grammar.eval.noisy)
        from .eval import noisy
        return noisy.main(argv[2:])
    if argv[:2] == ["eval", "video"]:
        from .eval import video
        return video.main(argv[2:])
    if argv[:2] == ["eval", "caliscope"]:
        from .eval import caliscope
        return caliscope.main(argv[2:])
    args = parser().parse_args(argv)
    args.argv = argv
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
