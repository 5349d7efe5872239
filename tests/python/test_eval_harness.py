"""The benchmarks' partial results (grammar.eval.harness): a run stopped part-way keeps the clips
it finished, up to the line it was writing, for a run of the same settings, and none for others."""
from __future__ import annotations

import json

from grammar.eval import harness


def test_an_interrupted_run_keeps_its_finished_clips_for_the_same_settings(tmp_path):
    prefix = str(tmp_path / "eval")
    settings = dict(benchmark="noisy", every=4, seed=0, options={}, models="")
    clips = [dict(name="a", rows={"x": 1.5}), dict(name="b", rows={"x": 2.5})]
    with open(prefix + ".partial.jsonl", "w") as f:
        f.write("".join(json.dumps(x) + "\n" for x in [settings] + clips) + '{"name": "c", "ro')
    assert harness._finished(prefix, settings) == clips
    # The cut line is gone: the file holds the settings and the finished clips again.
    with open(prefix + ".partial.jsonl") as f:
        assert [json.loads(line) for line in f] == [settings] + clips
    assert harness._finished(prefix, dict(settings, seed=1)) == []
    assert harness._finished(prefix, settings) == []  # the other run started the file anew
