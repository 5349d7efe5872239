#!/usr/bin/env bash
# Trains the shipped 2D-to-3D lifter (issue 15; docs/MODEL.md "Lifter") into build/lifter/: 50 epochs
# of the training split seen by random cameras, the network on one core and the next epoch's data
# drawn on the other. Each epoch is checkpointed; run it again to resume. When it is done, compare
# with `grammar eval video` before copying build/lifter/lifter.{grmw,md,csv} into models/.
# GRAMMAR=PATH picks the grammar command (default: the one on PATH).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
GRAMMAR=${GRAMMAR:-grammar}
mkdir -p build/lifter
OMP_NUM_THREADS=1 "$GRAMMAR" train-lifter --epochs 50 --seed 1 --threads 1 --resume --out build/lifter/lifter.grmw \
  >> build/lifter/lifter.log 2>&1
