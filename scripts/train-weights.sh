#!/usr/bin/env bash
# Train the shipped weights: every method of the paper with the `quick` preset and seed 0, one after the other,
# each resumed from its last checkpoint if its run directory exists. Finished runs are copied to weights/<name>.
# Every run uses NPROC data-parallel ranks (default 2, one per core, 16 episodes each), as the shipped fly360 did:
#   NPROC=1 scripts/train-weights.sh       # one process, half as many episodes per iteration (not benchmarked)
#   scripts/train-weights.sh                 # all of them
#   scripts/train-weights.sh zhang2025-cnn   # only the named ones
#   PRESET=distill scripts/train-weights.sh  # the oracle taught to each depth method (one process on both cores;
#                                            # runs/<name>-distill; fly360-joint, an RGB network, is skipped)
# Runs land in runs/<name> (log in runs/<name>.log); `fly360 plot runs/<name>` draws a run's curves.
set -euo pipefail
cd "$(dirname "$0")/.."
command -v fly360 >/dev/null || { echo "fly360 not found: activate the project's venv (. .venv/bin/activate)" >&2; exit 1; }

# name  method  yaw   (multi-view inputs train with fixed random yaw, forward-view baselines with free yaw)
RUNS="fly360 fly360 fixed-random
zhang2025-cnn zhang2025-cnn free
fly360-free-yaw fly360 free
fly360-planar fly360-planar fixed-random
cube6 cube6 fixed-random
fisheye4 fisheye4 fixed-random
vit-lstm vit-lstm free
fly360-joint fly360-joint fixed-random"

nproc=${NPROC:-2}
[[ "$nproc" =~ ^[1-9][0-9]*$ ]] || { echo "NPROC must be a positive integer, got '$nproc'" >&2; exit 1; }
preset=${PRESET:-quick}
[[ "$preset" == quick || "$preset" == distill ]] || { echo "PRESET must be quick or distill, got '$preset'" >&2; exit 1; }
if [[ "$preset" == distill ]]; then
  train() { fly360 train --no-progress "$@"; }  # the distill trainer is one process
else
  train() { torchrun --standalone --nproc_per_node "$nproc" -m fly360.cli train "$@"; }
fi

want=" $* "
while read -r name method yaw; do
  if [[ $# -gt 0 && "$want" != *" $name "* ]]; then continue; fi
  if [[ "$preset" == distill && "$name" == fly360-joint ]]; then continue; fi
  run="runs/$name"
  if [[ "$preset" == distill ]]; then run="runs/$name-distill"; fi
  if [[ -f "$run/checkpoint/trainer.json" ]]; then
    train --out "$run" --resume >>"$run.log" 2>&1
  else
    train --method "$method" --preset "$preset" --yaw "$yaw" --seed 0 --out "$run" >>"$run.log" 2>&1
  fi
  mkdir -p weights
  fly360 ship "$run" --out "weights/$name" --force
  echo "$(date -u +%FT%TZ) $name done -> weights/$name"
done <<<"$RUNS"
