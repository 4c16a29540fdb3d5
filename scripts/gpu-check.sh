#!/usr/bin/env bash
# The GPU path in one short run, for a machine lent with a CUDA GPU and no network (about 5 minutes on an
# H100, never timed: no GPU has been lent yet). Nothing is installed: the package runs from src/ on the
# machine's own torch, numba, numpy, safetensors, tqdm and matplotlib. Each step's output lands in
# $OUT/<step>.txt (default runs/gpu-check), and the last line of train_step.txt is benchmarks/train_step.py's
# JSON; the exit status is non-zero if any step failed, and every step runs regardless.
#   1. env         torch, CUDA and the GPU it sees
#   2. tests       the tests that take the CUDA path (skipped without a GPU elsewhere)
#   3. tiny        `fly360 train --preset tiny` end to end on the GPU with the torch ray caster
#   4. train_step  throughput and shares of both presets on the GPU; the paper preset's peak memory with
#                  gradient checkpointing at its full batch, and its full schedule's wall-clock extrapolated
# PAPER_BATCH and PAPER_STEPS set step 4's paper iteration (default 64 x 60). DEVICE=cpu runs the same steps
# on the CPU, a check of the script itself: `DEVICE=cpu PAPER_BATCH=2 PAPER_STEPS=4 scripts/gpu-check.sh`.
set -uo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-runs/gpu-check}
device=${DEVICE:-cuda}
py=${PYTHON:-python3}
mkdir -p "$out"
export PYTHONUNBUFFERED=1 PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
failed=0

step() {
  local name=$1
  shift
  echo "== $name: $*"
  "$@" 2>&1 | tee "$out/$name.txt"
  local rc=${PIPESTATUS[0]}
  echo "== $name: exit $rc"
  [[ $rc == 0 ]] || failed=1
}

step env "$py" -c "import torch; ok = torch.cuda.is_available(); print(torch.__version__, 'cuda', torch.version.cuda, \
'available', ok, torch.cuda.get_device_name() if ok else '-')"
step tests "$py" -m pytest -q -p no:cacheprovider tests/test_distance.py tests/test_sim_dynamics.py tests/test_train.py \
  -k "cuda or device"
step tiny "$py" -m fly360.cli train --method fly360 --preset tiny --device "$device" --set render_backend=torch \
  --out "$scratch/tiny" --no-progress
step train_step "$py" benchmarks/train_step.py --device "$device" --iterations 2 \
  --paper-batch "${PAPER_BATCH:-64}" --paper-steps "${PAPER_STEPS:-60}"
exit $failed
