#!/usr/bin/env bash
# The GPU check, for the day a machine with a GPU is at hand: under 10 minutes on one GPU and 16 cores,
# everything under one folder (default outputs/gpu_check):
#   1. the CUDA tests (the policy and the packed encoder on CUDA against the CPU; they skip elsewhere);
#   2. scripts/bench_policy.py, whose CUDA rows are inference and training at batch 64 and 256;
#   3. landmark demonstrations generated on the machine's cores, a short lerobot-train on CUDA with
#      mixed precision (--policy.use_amp=true), and lerobot-eval of that checkpoint on CUDA.
#
#   bash scripts/gpu_check.sh [OUT]
#
# Each stage's log is OUT/<stage>.log and OUT/summary.txt lists the stages with their wall times; the
# script stops at the first stage that fails, naming it.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-outputs/gpu_check}
mkdir -p "$OUT"
export HF_HUB_OFFLINE=1 PYTHONUNBUFFERED=1
PY=.venv/bin/python
[ -x "$PY" ] || bash scripts/setup.sh
CORES=$(nproc)
SCENES=${GPU_CHECK_SCENES:-96}   # demonstrations: simple_train scenes, on every core
STEPS=${GPU_CHECK_STEPS:-2000}   # lerobot-train steps of 64 on CUDA
EPISODES=${GPU_CHECK_EPISODES:-16}  # lerobot-eval episodes on simple_test

"$PY" - <<'EOF'
import sys, torch
if not torch.cuda.is_available():
    sys.exit(f"gpu_check: no CUDA device (torch {torch.__version__}, built for CUDA {torch.version.cuda})")
print(f"gpu_check: {torch.cuda.get_device_name()}, torch {torch.__version__}")
EOF
nvidia-smi >"$OUT/nvidia-smi.txt" 2>&1 || true
: >"$OUT/summary.txt"

stage() {  # stage NAME COMMAND...: run, log, time; stop the script where it fails
  local name=$1; shift
  local start=$SECONDS
  echo "[gpu_check] $(date +%T) $name"
  if "$@" >"$OUT/$name.log" 2>&1; then
    echo "$name ok $((SECONDS - start)) s" | tee -a "$OUT/summary.txt"
  else
    echo "$name FAILED after $((SECONDS - start)) s: see $OUT/$name.log" | tee -a "$OUT/summary.txt"
    tail -n 30 "$OUT/$name.log"
    exit 1
  fi
}

stage tests "$PY" -m pytest -q -rs tests/test_policy.py tests/test_pointnet2.py -k cuda
stage bench "$PY" scripts/bench_policy.py --out "$OUT/bench_policy.json"
rm -rf "$OUT/demos" "$OUT/demos.genh2r" "$OUT/train" "$OUT/eval"
stage demos .venv/bin/genh2r-generate --split simple_train --planner landmark --num-scenes "$SCENES" \
  --workers "$CORES" --dart-fraction 0.5 --root "$OUT/demos" --repo-id local/demos
stage train .venv/bin/lerobot-train --dataset.repo_id=local/demos --dataset.root="$OUT/demos" \
  --policy.type=genh2r --policy.device=cuda --policy.use_amp=true --policy.push_to_hub=false \
  --steps="$STEPS" --batch_size=64 --num_workers=$((CORES / 2)) --output_dir="$OUT/train" \
  --save_freq="$STEPS" --log_freq=$((STEPS / 10)) --wandb.enable=false --seed=1000
stage eval .venv/bin/lerobot-eval --policy.path="$OUT/train/checkpoints/last/pretrained_model" \
  --policy.device=cuda --env.type=genh2r --env.split=simple_test --env.num_scenes="$EPISODES" \
  --eval.n_episodes="$EPISODES" --eval.batch_size=$((EPISODES < CORES ? EPISODES : CORES)) \
  --output_dir="$OUT/eval"
grep -h "samples/s\|p50" "$OUT/bench.log" >>"$OUT/summary.txt" || true
"$PY" -c "import json; print('eval:', json.load(open('$OUT/eval/genh2r_metrics.json'))['summary'])" \
  >>"$OUT/summary.txt" || true
echo "[gpu_check] done: $OUT/summary.txt"
cat "$OUT/summary.txt"
