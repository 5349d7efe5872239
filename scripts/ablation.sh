#!/usr/bin/env bash
# The augmentation ablation of docs/MODEL.md: each part of the training recipe alone, none and all,
# as short fine-tunes of the GraMMaR weights that shipped before the recipe (commit b7ee6cc, trained
# on the clips as captured), same seed, same number of updates; then the validation rollouts per
# data source of every variant (python -m grammar.source_report). Two runs at a time, one thread
# each. Writes build/ablation/*.grmw, build/ablation/sources.json and prints the table.
#   bash scripts/ablation.sh [EPOCHS] [WINDOWS_PER_EPOCH]     (default 4 x 2500)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
epochs=${1:-4}
windows=${2:-2500}
mkdir -p build/ablation
git show b7ee6cc:models/grammar.grmw > build/ablation/base.grmw
parts=(none mirror skeleton speed noise cmu all)
run() {
  grammar train --init build/ablation/base.grmw --augment "$1" --epochs "$epochs" --windows-per-epoch "$windows" \
    --rollout-steps 30 --learning-rate 3e-4 --seed 3 --threads 1 --resume --out "build/ablation/$1.grmw" \
    > "build/ablation/$1.log" 2>&1
}
for ((k = 0; k < ${#parts[@]}; k += 2)); do
  run "${parts[k]}" &
  if ((k + 1 < ${#parts[@]})); then run "${parts[k + 1]}" & fi
  wait
done
columns=("before=build/ablation/base.grmw")
for p in "${parts[@]}"; do columns+=("$p=build/ablation/$p.grmw"); done
python3 -m grammar.source_report "${columns[@]}" --json build/ablation/sources.json
