#!/usr/bin/env bash
# The network-size sweep behind docs/MODEL.md: the GraMMaR variant at three sizes, the same data,
# seed and number of epochs, validation loss after each. Logs and weights go to build/sweep/.
# Usage: bash scripts/size_sweep.sh [epochs]   (about 15 minutes on two cores at 10 epochs)
set -euo pipefail
cd "$(dirname "$0")/.."
epochs=${1:-10}
mkdir -p build/sweep
for size in small medium large; do
  grammar train --variant grammar --size "$size" --epochs "$epochs" --seed 1 \
    --out "build/sweep/grammar_$size.grmw" 2>&1 | tee "build/sweep/grammar_$size.log"
done
