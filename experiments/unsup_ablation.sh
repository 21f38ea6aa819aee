#!/usr/bin/env bash
# Loss-term ablation of the unsupervised FAUST_r run (issue #13), on the validation split.
#
# Each run is faust_unsup_mirror.py with one term's weight set to 0, on the same data, seed
# and 1,000-step schedule, stopped at step 250 and scored there on the 8 validation pairs
# (tr_reg_070-079; raw maps). The full loss at step 250 is the step-250 validation of the
# committed run benchmarks/runs/faust_unsup_mirror (same schedule, same learning rate), and
# "none" re-runs it as a check. Each run checkpoints every 50 steps: re-running this script
# resumes an interrupted run and skips finished ones. Render the table with
#   python benchmarks/report_unsupervised.py
# Usage: bash experiments/unsup_ablation.sh [term ...]   (default: every term, then none)
#        SEED=1 bash experiments/unsup_ablation.sh none   (the full loss with another seed: the
#        spread between seeds is the yardstick for the differences above)
set -euo pipefail
cd "$(dirname "$0")/.."
terms=("$@")
[ ${#terms[@]} -gt 0 ] || terms=(orientation coupling consistency involution bijectivity orthogonality none)
seed=${SEED:-0}
suffix=""; [ "$seed" = 0 ] || suffix="_seed$seed"
for t in "${terms[@]}"; do
  wd=benchmarks/runs/faust_unsup_ablation/without_$t$suffix
  if [ -f "$wd/history.jsonl" ] && grep -q '"step": 250, "val"' "$wd/history.jsonl"; then
    echo "[ablation] without $t: done"; continue
  fi
  echo "[ablation] without $t: training to step 250"
  python experiments/train.py --config "experiments/configs/faust_unsup_ablation.py:$t" \
    --workdir "$wd" --seed "$seed" --stop_at 250 --val_every 250 --ckpt_every 50
done
