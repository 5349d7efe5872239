#!/usr/bin/env bash
# Trains the two shipped models, GraMMaR and the HuMoR baseline, side by side with one thread
# each (two cores), on the training split of build/data/motion_v1.grmd (`grammar data build`):
#   stage 1: 100 epochs from scratch, 10-step rollouts (about 60 min), into build/stage1/;
#   stage 2: 25 epochs of fine-tuning on 30-step rollouts (about 15 min), into models/.
# Writes {grammar,humor}.{grmw,csv,png,log} and checkpoints (.ckpt, not committed).
# Resumable: run it again after an interruption and each run continues from its checkpoint.
# These are the shipped weights, trained on the clips as captured (--augment none); the recipe that
# augments them (docs/MODEL.md, "Generalisation") is scripts/train_robust.sh.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
mkdir -p build/stage1 models
for variant in grammar humor; do
  (
    grammar train --variant "$variant" --size medium --epochs 100 --seed 1 --threads 1 --resume --augment none \
      --out "build/stage1/$variant.grmw" >> "build/stage1/$variant.log" 2>&1
    grammar train --init "build/stage1/$variant.grmw" --epochs 25 --rollout-steps 30 --learning-rate 3e-4 \
      --seed 2 --threads 1 --resume --augment none --out "models/$variant.grmw" >> "models/$variant.log" 2>&1
  ) &
done
wait
