#!/usr/bin/env bash
# Trains both models from scratch with the generalisation recipe (docs/MODEL.md, "Generalisation":
# mirroring, body proportions, speed, conditioning noise, CMU weighted up), by the shipped models'
# schedule and seeds, side by side with one thread each (two cores):
#   stage 1: 100 epochs from scratch, 10-step rollouts, into build/robust1/;
#   stage 2: 25 epochs of fine-tuning on 30-step rollouts, into build/robust/.
# Each epoch draws its augmented clips anew (7 s) and holds 1.24x the transitions (CMU counted 5
# times). On a 2-core 2.0 GHz Xeon an epoch took 190 s (GraMMaR) and 165 s (baseline) side by side,
# so stage 1 is about 5 h of wall time and stage 2 about 1 h more: some 3 h of both cores per model,
# the budget's limit. Resumable across sessions: run it again
# and each stage continues from its checkpoint (a finished one trains nothing more). When both are done,
# compare with python -m grammar.source_report and grammar eval noisy before copying into models/.
# Its run finished on 2026-12-18 and was compared (scripts/eval_robust.sh; docs/RESULTS.md, "This
# round"): better priors, no better fits, so its weights did not ship. Training is reproducible from
# the seeds, so running it again with the same recipe and code gives those weights again (up to the
# CPU's rounding): change the recipe first.
# GRAMMAR=PATH picks the grammar command, e.g. a venv's with a build tuned to this CPU (pip install .
# -Ccmake.define.GRAMMAR_NATIVE_ARCH=ON); on this 2-core Xeon that trained no faster side by side
# (about 3.1 updates a second for GraMMaR, 3.5 for the baseline, either build).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
GRAMMAR=${GRAMMAR:-grammar}
mkdir -p build/robust1 build/robust
for variant in grammar humor; do
  (
    "$GRAMMAR" train --variant "$variant" --size medium --epochs 100 --seed 1 --threads 1 --resume --augment all \
      --out "build/robust1/$variant.grmw" >> "build/robust1/$variant.log" 2>&1
    "$GRAMMAR" train --init "build/robust1/$variant.grmw" --epochs 25 --rollout-steps 30 --learning-rate 3e-4 \
      --seed 2 --threads 1 --resume --augment all --out "build/robust/$variant.grmw" >> "build/robust/$variant.log" 2>&1
  ) &
done
wait
