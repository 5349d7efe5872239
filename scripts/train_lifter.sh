#!/usr/bin/env bash
# Trains the shipped 2D-to-3D lifters (issue 15; docs/MODEL.md "Lifter") into build/lifter/: one
# recipe, seeds 1 and 2 (a fit averages the two), each 50 epochs of the training split seen by
# random cameras, the network on one core and the next epoch's data drawn on the other (about an
# hour each). Each epoch is checkpointed; run it again to resume. When it is done, compare with
# `grammar eval video` before copying build/lifter/lifter{,_2}.{grmw,md,csv} into models/.
# GRAMMAR=PATH picks the grammar command (default: the one on PATH).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
GRAMMAR=${GRAMMAR:-grammar}
mkdir -p build/lifter
for seed in 1 2; do
  name=lifter$([ "$seed" = 1 ] || echo "_$seed")
  OMP_NUM_THREADS=1 "$GRAMMAR" train-lifter --epochs 50 --seed "$seed" --threads 1 --resume \
    --out "build/lifter/$name.grmw" >> "build/lifter/$name.log" 2>&1
done
