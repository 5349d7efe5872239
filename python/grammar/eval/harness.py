"""What the benchmarks on the test split share: their clips (90-frame pieces of the test clips at
30 Hz) and their command line (`grammar eval NAME`: arguments, clips fitted in parallel on
grammar.batch's Dask engine with progress, PREFIX.json and PREFIX.md written). Each clip's result
is appended to PREFIX.partial.jsonl as it comes: a run stopped part-way and started again with the
same settings fits only the clips left."""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from .. import api, batch, dataset
from ..atomic import atomic_write

CLIP = 90


def test_clips(data_path: str, every: int = 1, limit: int | None = None, split: str = "test") -> list[dict]:
    """90-frame pieces of the test clips (non-overlapping), every `every`-th, at most `limit`; or of
    another split's clips (grammar.eval.sweep tries settings on the validation split's)."""
    data = dataset.read(data_path)
    pieces = []
    for i, c in enumerate(data.clips):
        if c.split != split or c.frames < CLIP:
            continue
        a = data.clip_arrays(i)
        for s in range(0, c.frames - CLIP + 1, CLIP):
            pieces.append(dict(name=f"{c.name}@{s}", joints=a["joints"][s:s + CLIP].astype(np.float64),
                               contacts=a["contacts"][s:s + CLIP].astype(np.float64)))
    pieces = pieces[::every]
    return pieces[:limit] if limit else pieces


def benchmark(argv, name: str, doc: str, fit_one, summarise, markdown, describe=None, flags=None) -> int:
    """The command line of a benchmark on the test clips (`grammar eval NAME`): its arguments, the
    clips fitted in parallel by fit_one((piece, seed, options)) with progress on stderr (plus
    describe(clip result) where given), and PREFIX.json (summary and clips) and PREFIX.md.
    flags: the benchmark's own switches, {name: help}; each one given is True in `options`
    (fit_one takes it out before fitting)."""
    p = argparse.ArgumentParser(prog=f"grammar eval {name}", description=doc.split("\n\n")[0])
    p.add_argument("--data", default="build/data/motion_v1.grmd", help="data set (grammar data build)")
    p.add_argument("--out", default=f"build/eval_{name}", help="output prefix: PREFIX.json and PREFIX.md")
    p.add_argument("--seed", type=int, default=0, help="noise seed (clip k gets seed + k)")
    p.add_argument("--every", type=int, default=1, help="use every N-th clip (1: all)")
    p.add_argument("--max-clips", type=int, default=None)
    p.add_argument("--workers", "--jobs", dest="workers", type=int, default=2,
                   help="local Dask workers fitting clips in parallel, one thread each")
    p.add_argument("--scheduler", default="local",
                   help="local, or a Dask scheduler's address tcp://HOST:PORT (grammar batch, docs/SCALING.md)")
    p.add_argument("--iterations", type=int, default=None, help="L-BFGS iterations of the full stage")
    p.add_argument("--window", type=int, default=None, help="frames per rollout window (default: the fit's)")
    p.add_argument("--overlap", type=int, default=None, help="frames shared by neighbouring windows")
    for flag, text in (flags or {}).items():
        p.add_argument(f"--{flag}", action="store_true", help=text)
    a = p.parse_args(argv)
    if not os.path.exists(a.data):
        print(f"grammar eval {name}: {a.data} not found (run `grammar data build` first)", file=sys.stderr)
        return 2
    pieces = test_clips(a.data, a.every, a.max_clips)
    if not pieces:
        print(f"grammar eval {name}: no test clips of {CLIP} frames", file=sys.stderr)
        return 2
    options = {k: v for k, v in (("iterations", a.iterations), ("window", a.window), ("overlap", a.overlap))
               if v is not None}
    options.update({flag: True for flag in (flags or {}) if getattr(a, flag)})
    jobs = [(piece, a.seed + k, options) for k, piece in enumerate(pieces)]
    settings = dict(benchmark=name, data=os.path.abspath(a.data), every=a.every, max_clips=a.max_clips, seed=a.seed,
                    options=options, models=os.environ.get("GRAMMAR_MODELS", ""), weights=_weight_files())
    per_clip = _finished(a.out, settings)
    if per_clip:
        print(f"eval {name}: {len(per_clip)} of {len(jobs)} clips done before ({a.out}.partial.jsonl)",
              file=sys.stderr, flush=True)
    t0 = time.time()
    done = len(per_clip)
    clips = batch.map_in_order(fit_one, jobs[done:], scheduler=a.scheduler, workers=max(1, a.workers))
    with open(a.out + ".partial.jsonl", "a") as log:
        for k, r in enumerate(clips, done):
            per_clip.append(r)
            log.write(json.dumps(r) + "\n")
            log.flush()
            if describe or (k + 1) % 10 == 0 or k + 1 == len(jobs):
                el = time.time() - t0
                print(f"eval {name}: {k + 1}/{len(jobs)} clips, {el:.0f} s, eta "
                      f"{el / (k + 1 - done) * (len(jobs) - k - 1):.0f} s" + (f" | {describe(r)}" if describe else ""),
                      file=sys.stderr, flush=True)
    s = summarise(per_clip)
    s["command"] = f"grammar eval {name} " + " ".join(sys.argv[1:] if argv is None else argv)
    s["seconds"] = time.time() - t0
    write_results(a.out, dict(summary=s, clips=per_clip), markdown(s))
    os.remove(a.out + ".partial.jsonl")
    return 0


def _weight_files() -> dict:
    """{file: [size, mtime]} of the models folder's weight files: a run resumes only on the same ones."""
    folder = api.models_dir()
    names = sorted(n for n in os.listdir(folder) if n.endswith(".grmw")) if os.path.isdir(folder) else []
    stats = {n: os.stat(os.path.join(folder, n)) for n in names}
    return {n: [st.st_size, st.st_mtime_ns] for n, st in stats.items()}


def _finished(prefix: str, settings: dict) -> list[dict]:
    """The clip results an interrupted run of the same settings left in PREFIX.partial.jsonl (its
    first line holds the settings), in order, up to a line cut short; the file is started anew
    with them, so a run of other settings starts from none."""
    path = prefix + ".partial.jsonl"
    decoded = []
    if os.path.exists(path):
        with open(path) as f:
            for line in f:
                try:
                    decoded.append(json.loads(line))
                except json.JSONDecodeError:  # the line being written when the run stopped
                    break
    results = decoded[1:] if decoded and decoded[0] == settings else []
    _rewrite(path, settings, results)
    return results


def _rewrite(path: str, settings: dict, results: list[dict]) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    atomic_write(path, lambda f: f.write("".join(json.dumps(x) + "\n" for x in [settings] + results)), mode="w")


def write_results(prefix: str, record: dict, md: str) -> None:
    """PREFIX.json and PREFIX.md, and the Markdown on stdout."""
    atomic_write(prefix + ".json", lambda f: json.dump(record, f, indent=1), mode="w")
    atomic_write(prefix + ".md", lambda f: f.write(md), mode="w")
    print(md)
