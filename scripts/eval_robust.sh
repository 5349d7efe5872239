#!/usr/bin/env bash
# Evaluates the models scripts/train_robust.sh trains (build/robust/), once it has finished, against
# the shipped ones, for issue 14's tables (docs/MODEL.md, docs/RESULTS.md), quickest first: the
# per-source rollout losses, 4 samples of 5 s at temperature 0.5 from CMU 01_01's start,
# `grammar eval noisy --every 4` (as RESULTS.md's shipped rows), the model report and
# `grammar eval video --every 16`. Each step writes under build/robust_eval/ and is skipped when its
# output exists, so a run cut short by the end of a session resumes where it stopped.
# GRAMMAR=PATH picks the grammar command (default: the one on PATH).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
GRAMMAR=${GRAMMAR:-grammar}
PY=${PY:-python3}
while pgrep -f "train_robust.sh|grammar train .*build/robust" > /dev/null; do sleep 60; done
for m in grammar humor; do
  [ -f "build/robust/$m.grmw" ] || { echo "eval_robust: build/robust/$m.grmw is missing: run scripts/train_robust.sh" >&2; exit 1; }
done
out=build/robust_eval
models=$out/models
mkdir -p "$models"
cp models/pose_prior.grmw "$models/"
cp build/robust/grammar.grmw build/robust/humor.grmw "$models/"
# No lifter in $models: the rows compare with RESULTS.md's, which predate it.
step() {  # step NAME OUTPUT COMMAND...: runs COMMAND unless OUTPUT exists
  local name=$1 output=$2; shift 2
  if [ -e "$output" ]; then echo "eval_robust: $name: done before ($output)"; return; fi
  echo "eval_robust: $name: $(date -u +%H:%M:%S)"
  "$@"
}
step sources "$out/sources.json" env PYTHONPATH=python GRAMMAR_MODELS=models OMP_NUM_THREADS=1 "$PY" -m grammar.source_report \
  "GraMMaR shipped=models/grammar.grmw" "GraMMaR robust=$models/grammar.grmw" "HuMoR shipped=models/humor.grmw" \
  "HuMoR robust=$models/humor.grmw" --json "$out/sources.json"
[ -f "$out/cmu_01_01.npz" ] || env PYTHONPATH=python "$PY" -m grammar.cli data convert examples/cmu_01_01_walk.bvh --out "$out/cmu_01_01.npz"
step samples "$out/samples_cmu_01_01.json" env PYTHONPATH=python "$PY" -m grammar.eval.evaluate models/grammar.grmw \
  "$models/grammar.grmw" models/humor.grmw "$models/humor.grmw" --start "$out/cmu_01_01.npz" --json "$out/samples_cmu_01_01.json"
step noisy "$out/noisy.json" env GRAMMAR_MODELS="$models" "$GRAMMAR" eval noisy --every 4 --out "$out/noisy"
step report "$out/model_metrics.json" env PYTHONPATH=python "$PY" -m grammar.model_report "$models/grammar.grmw" \
  "$models/humor.grmw" --json "$out/model_metrics.json"
step video "$out/video.json" env GRAMMAR_MODELS="$models" "$GRAMMAR" eval video --every 16 --out "$out/video"
echo "eval_robust: finished $(date -u +%H:%M:%S)"
