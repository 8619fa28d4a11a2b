#!/usr/bin/env bash
# One prepared command for a few minutes on a GPU machine: trains the full model (Input Fusion + hierarchical
# CCVNorm) and the GC-Net baseline the same way, concurrently on the one GPU, at the authors' widths
# (32/32/64/128), on frames that tools/train/synth.py makes on the machine's CPU cores (7 worker processes per
# run), for MINUTES minutes of training each (default 8). Each run resumes from
# tools/train/checkpoints/gpu_<variant>.ckpt when the repository has one (commit what comes back, see below).
#
#   tools/train/gpu_train.sh OUTDIR [MINUTES]
#
# OUTDIR receives report.md (what ran, s/iteration, held-out errors over time) and results.tar (each run's
# checkpoint, logs, held-out CSV and best-on-held-out weights), split into results.tar.part-aa, -ab, ... when it
# is larger than 15 MiB (the device tool brings back at most 8 files of 16 MiB). Back here:
#
#   tools/train/gpu_import.sh DIR_WITH_THE_PARTS     # -> tools/train/checkpoints/gpu_*.{ckpt,log.csv,val.csv}
#
# GPU_TRAIN_TINY=1 runs the same steps on the CPU with tiny widths and crops for a few iterations (how the
# script is tested on a machine without a GPU).
set -euo pipefail
OUT=${1:?usage: tools/train/gpu_train.sh OUTDIR [MINUTES]}
MIN=${2:-8}
cd "$(dirname "$0")/../.."
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
WORK=$(mktemp -d /tmp/gpu_train.XXXXXX)
export PYTHONUNBUFFERED=1
REPORT="$OUT/report.md"
{
  echo "# gpu_train.sh report"
  echo
  echo "- date: $(date -u +%FT%TZ), commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
  python3 -c "import torch, numpy; print('- torch', torch.__version__, '| cuda', torch.cuda.is_available(), '|', torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'no GPU')" 2>&1 || echo "- torch: not importable"
  echo "- cpu cores: $(nproc)"
} > "$REPORT"

if [[ "${GPU_TRAIN_TINY:-0}" == 1 ]]; then
  DEV=cpu
  ARGS=(--F 4 --c1 4 --c2 4 --c3 4 --crop 64 128 --crops-per-frame 2 --workers 1 --max-iters 6 --val-every 3
        --thin-from 0:0.5 --spec-from 0:0.5 --expose-from 0:0.5 --camo-from 0:0.3 --blur-from 0:0.3 --heldout-max 2)
else
  if ! python3 -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
    echo "- **no CUDA device: nothing trained**" >> "$REPORT"
    echo "no CUDA device (see $REPORT)" >&2
    exit 1
  fi
  DEV=cuda
  ARGS=(--F 32 --c1 32 --c2 64 --c3 128 --crop 256 512 --crops-per-frame 1 --workers 7 --val-every 200
        --thin-from 0:0.5 --spec-from 0:0.5 --expose-from 0:0.5 --camo-from 0:0.3 --blur-from 0:0.3)
fi
echo "- device $DEV, $MIN min per run, args: ${ARGS[*]}" >> "$REPORT"

pids=()
for v in categorical_hier gcnet; do
  ck="$WORK/gpu_$v.ckpt"
  if [[ -f "tools/train/checkpoints/gpu_$v.ckpt" && "${GPU_TRAIN_TINY:-0}" != 1 ]]; then
    cp "tools/train/checkpoints/gpu_$v.ckpt" "$ck"
    for f in tools/train/checkpoints/gpu_$v.log.csv tools/train/checkpoints/gpu_$v.val*.csv; do
      [[ -f "$f" ]] && cp "$f" "$WORK/"
    done
  fi
  # the budget is this call's minutes on top of what the checkpoint already holds
  prev=$(python3 -c "import torch,os,sys; p=sys.argv[1]; print(torch.load(p,map_location='cpu',weights_only=True)['train_seconds']/60 if os.path.exists(p) else 0)" "$ck")
  budget=$(python3 -c "import sys; print(float(sys.argv[1]) + float(sys.argv[2]))" "$prev" "$MIN")
  # SIGTERM after MINUTES + 1 min (train.py then saves and stops after the iteration in progress), SIGKILL
  # 20 s later: with the default 8 min the whole call stays under the device tool's 10-minute limit
  limit=$(python3 -c "import sys; print(int(float(sys.argv[1]) * 60 + 60))" "$MIN")
  timeout -k 20 "$limit" python3 tools/train/train.py --run "gpu_$v" --variant "$v" --device "$DEV" \
      --threads 2 --minutes "$budget" --ckpt "$ck" "${ARGS[@]}" > "$WORK/gpu_$v.stdout" 2>&1 &
  pids+=($!)
done
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=$?; done

{
  echo
  for v in categorical_hier gcnet; do
    echo "## $v"
    echo
    echo '```'
    grep -E "resumed|initialised|held-out|checkpoint|Error|error" "$WORK/gpu_$v.stdout" | tail -n 20 || true
    tail -n 3 "$WORK/gpu_$v.stdout" || true
    echo '```'
    echo
  done
  echo "exit status of the runs: $rc"
} >> "$REPORT"

# what comes back: checkpoints, logs, held-out CSVs, best weights
files=()
for v in categorical_hier gcnet; do
  for p in "$WORK/gpu_$v.ckpt" "$WORK/gpu_$v.log.csv" "$WORK"/gpu_$v.val*.csv "$WORK/gpu_$v.stdout"; do
    [[ -f "$p" ]] && files+=("$(basename "$p")")
  done
  if [[ -f "$WORK/gpu_$v.history/best.safetensors" ]]; then
    cp "$WORK/gpu_$v.history/best.safetensors" "$WORK/gpu_$v.best.safetensors"
    files+=("gpu_$v.best.safetensors")
  fi
done
tar -C "$WORK" -cf "$OUT/results.tar" "${files[@]}"
if [[ $(stat -c %s "$OUT/results.tar") -gt $((15 * 1024 * 1024)) ]]; then
  split -b 15M "$OUT/results.tar" "$OUT/results.tar.part-"
  rm "$OUT/results.tar"
fi
ls -la "$OUT" >> "$REPORT"
exit "$rc"
