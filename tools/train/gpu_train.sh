#!/usr/bin/env bash
# One prepared command for a few minutes on a GPU machine. Two modes, both training the full model (Input Fusion +
# hierarchical CCVNorm) and the GC-Net baseline the same way, concurrently on the one GPU, on frames that
# tools/train/synth.py makes on the machine's CPU cores (7 worker processes per run), for MINUTES minutes of
# training each (default 8):
#
#   continue  the shipped runs themselves: resumes tools/train/checkpoints/full.ckpt and gcnet.ckpt (the CPU runs'
#             checkpoints, at the shipped widths) with their schedule, so every iteration is one the CPU runs
#             would have made next (frames and crops are seeded by the global step), validated every 500
#             iterations on the same held-out sets, so that ship.py can choose among the snapshots as before.
#             Stop the CPU runs first (their checkpoint is what travels) and resume them from what comes back.
#   authors   (the default) a separate run at the authors' widths (32/32/64/128) on 256x512 crops, resumed from
#             tools/train/checkpoints/gpu_<variant>.ckpt when the repository has one.
#
#   tools/train/gpu_train.sh OUTDIR [MINUTES] [authors|continue]
#
# OUTDIR receives report.md (what ran, s/iteration, held-out errors) and results.tar (each run's checkpoint, logs,
# held-out CSVs and weights: in continue mode the snapshots, as many as fit, always the lowest-scoring one and the
# last; in authors mode the best-on-held-out weights), split into results.tar.part-aa, -ab, ... when it is larger
# than 15 MiB (the device tool brings back at most 8 files of 16 MiB, 64 MiB in all). Back here:
#
#   tools/train/gpu_import.sh DIR_WITH_THE_PARTS     # -> tools/train/checkpoints/
#
# GPU_TRAIN_TINY=1 runs the same steps on the CPU for a few iterations (authors mode: tiny widths and crops;
# continue mode: the real checkpoints, 4 iterations, validation every 2 on one frame per set): how the script is
# tested on a machine without a GPU.
set -euo pipefail
OUT=${1:?usage: tools/train/gpu_train.sh OUTDIR [MINUTES] [authors|continue]}
MIN=${2:-8}
MODE=${3:-authors}
[[ "$MODE" == authors || "$MODE" == continue ]] || { echo "mode must be authors or continue, not $MODE" >&2; exit 2; }
TINY=${GPU_TRAIN_TINY:-0}
cd "$(dirname "$0")/../.."
CK=tools/train/checkpoints
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
WORK=$(mktemp -d /tmp/gpu_train.XXXXXX)
export PYTHONUNBUFFERED=1
REPORT="$OUT/report.md"
{
  echo "# gpu_train.sh report"
  echo
  echo "- date: $(date -u +%FT%TZ), commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown), mode $MODE"
  python3 -c "import torch, numpy; print('- torch', torch.__version__, '| cuda', torch.cuda.is_available(), '|', torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'no GPU')" 2>&1 || echo "- torch: not importable"
  echo "- cpu cores: $(nproc)"
} > "$REPORT"

if [[ "$TINY" == 1 ]]; then
  DEV=cpu
  WORKERS=1
else
  if ! python3 -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
    echo "- **no CUDA device: nothing trained**" >> "$REPORT"
    echo "no CUDA device (see $REPORT)" >&2
    exit 1
  fi
  DEV=cuda
  WORKERS=7
fi

# run name, variant; the run's files are $WORK/<name>.{ckpt,log.csv,val*.csv,history/}
if [[ "$MODE" == continue ]]; then
  RUNS=(full:categorical_hier gcnet:gcnet)
  # the CPU runs' schedule (weights/README.md, "Training"); train.py refuses a checkpoint trained on another one
  ARGS=(--lr-drop 22000:1e-4 --lr-drop 30500:3e-5 --crop-from 24000:128x256 --thin-from 26200:0.5
        --spec-from 33600:0.5 --expose-from 33600:0.5 --camo-from 40600:0.3 --blur-from 40600:0.3 --amp auto)
  for r in "${RUNS[@]}"; do
    [[ -f "$CK/${r%%:*}.ckpt" ]] || { echo "$CK/${r%%:*}.ckpt: no checkpoint to continue" >&2; exit 1; }
  done
  if [[ "$TINY" == 1 ]]; then
    ARGS+=(--val-every 2 --heldout-max 1)
  else
    ARGS+=(--val-every 500)
  fi
else
  RUNS=(gpu_categorical_hier:categorical_hier gpu_gcnet:gcnet)
  ARGS=(--thin-from 0:0.5 --spec-from 0:0.5 --expose-from 0:0.5 --camo-from 0:0.3 --blur-from 0:0.3)
  if [[ "$TINY" == 1 ]]; then
    ARGS+=(--F 4 --c1 4 --c2 4 --c3 4 --crop 64 128 --crops-per-frame 2 --max-iters 6 --val-every 3 --heldout-max 2)
  else
    ARGS+=(--F 32 --c1 32 --c2 64 --c3 128 --crop 256 512 --crops-per-frame 1 --val-every 200)
  fi
fi
echo "- device $DEV, $MIN min per run, $WORKERS frame workers per run, args: ${ARGS[*]}" >> "$REPORT"

pids=()
for r in "${RUNS[@]}"; do
  name=${r%%:*} v=${r##*:}
  ck="$WORK/$name.ckpt"
  # authors mode from scratch in the tiny test; everything else resumes what the repository holds
  if [[ -f "$CK/$name.ckpt" && ( "$MODE" == continue || "$TINY" != 1 ) ]]; then
    cp "$CK/$name.ckpt" "$ck"
    for f in "$CK/$name.log.csv" "$CK/$name".val*.csv; do
      [[ -f "$f" ]] && cp "$f" "$WORK/"
    done
  fi
  # the checkpoint's step, and the budget: this call's minutes on top of the training time it already holds
  read -r start budget < <(python3 -c "import torch,os,sys; p=sys.argv[1]; st=torch.load(p,map_location='cpu',weights_only=True) if os.path.exists(p) else {}; print(st.get('global_step', 0), st.get('train_seconds', 0.0)/60 + float(sys.argv[2]))" "$ck" "$MIN")
  [[ -n "${budget:-}" ]] || { echo "$ck: cannot read the checkpoint's step" >&2; exit 1; }
  echo "$start" > "$WORK/$name.start"
  extra=()
  if [[ "$MODE" == continue && "$TINY" == 1 ]]; then extra=(--max-iters $((start + 4))); fi
  # SIGTERM after MINUTES + 1 min (train.py then saves and stops after the iteration in progress), SIGKILL
  # 20 s later: with the default 8 min the whole call stays under the device tool's 10-minute limit
  limit=$(python3 -c "import sys; print(int(float(sys.argv[1]) * 60 + 60))" "$MIN")
  # the tiny test on a busy CPU: its validations alone can outlast the budget, and it is not on a clock
  if [[ "$TINY" == 1 ]]; then limit=$((limit + 900)); fi
  timeout -k 20 "$limit" python3 tools/train/train.py --run "$name" --variant "$v" --device "$DEV" \
      --threads 2 --workers "$WORKERS" --minutes "$budget" --ckpt "$ck" "${ARGS[@]}" "${extra[@]}" \
      > "$WORK/$name.stdout" 2>&1 &
  pids+=($!)
done
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=$?; done

{
  echo
  for r in "${RUNS[@]}"; do
    name=${r%%:*}
    echo "## $name"
    echo
    echo '```'
    grep -E "resumed|initialised|held-out|checkpoint|Error|error" "$WORK/$name.stdout" | tail -n 30 || true
    tail -n 3 "$WORK/$name.stdout" | grep -vE "resumed|initialised|held-out|checkpoint|Error|error" || true
    echo '```'
    echo
    python3 - "$WORK/$name.ckpt" "$(cat "$WORK/$name.start")" "$WORK/$name.log.csv" <<'EOF' || true
import csv, os, sys
import torch
ck, start, log = sys.argv[1], int(sys.argv[2]), sys.argv[3]
if os.path.exists(ck):
    st = torch.load(ck, map_location="cpu", weights_only=True)
    rows = [r for r in csv.DictReader(open(log)) if int(r["step"]) > start] if os.path.exists(log) else []
    spi = ("%.3f s/iteration of step time" % (sum(float(r["s_per_iter"]) for r in rows) / len(rows)) if rows
           else "too few iterations for a logged rate")
    print("- steps %d -> %d (%d iterations), %s" % (start, st["global_step"], st["global_step"] - start, spi))
EOF
  done
  echo
  echo "exit status of the runs: $rc"
} >> "$REPORT"

# what comes back: checkpoints, logs, held-out CSVs, weights, within the device tool's 64 MiB; "mode" says what
# made them (gpu_import.sh refuses a tiny test's results, whose held-out logs hold one-frame validations)
echo "$MODE$([[ "$TINY" == 1 ]] && echo " tiny")" > "$WORK/mode"
files=(mode)
for r in "${RUNS[@]}"; do
  name=${r%%:*}
  for p in "$WORK/$name.ckpt" "$WORK/$name.log.csv" "$WORK/$name".val*.csv "$WORK/$name.stdout"; do
    [[ -f "$p" ]] && files+=("$(basename "$p")")
  done
done
if [[ "$MODE" == continue ]]; then
  # this call's snapshots, per run: the lowest-scoring one and the last validation (raw and average), then
  # evenly spaced validations as long as the whole stays under 56 MiB
  mapfile -t snaps < <(python3 - "$WORK" "${RUNS[@]}" <<'EOF'
import glob, os, re, sys
from safetensors import safe_open
work, runs = sys.argv[1], [r.split(":")[0] for r in sys.argv[2:]]
fixed = sum(os.path.getsize(p) for n in runs for p in glob.glob(os.path.join(work, n + ".*")) if os.path.isfile(p))
per_run = (56 * 2**20 - fixed) // len(runs)
for n in runs:
    start = int(open(os.path.join(work, n + ".start")).read())
    by_step = {}
    for p in glob.glob(os.path.join(work, n + ".history", "step-*.safetensors")):
        m = re.fullmatch(r"step-(\d+)(-ema)?\.safetensors", os.path.basename(p))
        if m and int(m.group(1)) >= start:  # >=: a validation made up at the resumed step is this call's
            by_step.setdefault(int(m.group(1)), []).append(p)
    if not by_step:
        continue
    def score(p):
        with safe_open(p, "pt") as f:
            return float((f.metadata() or {}).get("heldout_score", "inf"))
    steps = sorted(by_step)
    best = min((score(p), p) for s in steps for p in by_step[s])[1]
    keep, size = [], 0
    def take(paths):
        global size
        for p in paths:
            if p not in keep and size + os.path.getsize(p) <= per_run:
                keep.append(p)
                size += os.path.getsize(p)
    take([best])
    take(by_step[steps[-1]])
    k = 1
    while k < len(steps) and sum(os.path.getsize(p) for p in by_step[steps[0]]) * len(steps[::k]) > per_run:
        k *= 2
    for s in steps[::-1][::k]:
        take(by_step[s])
    for p in sorted(keep):
        print(os.path.relpath(p, work))
EOF
)
  files+=("${snaps[@]}")
  printf -- '- snapshots brought back: %s\n' "${snaps[@]}" >> "$REPORT"
else
  for r in "${RUNS[@]}"; do
    name=${r%%:*}
    if [[ -f "$WORK/$name.history/best.safetensors" ]]; then
      cp "$WORK/$name.history/best.safetensors" "$WORK/$name.best.safetensors"
      files+=("$name.best.safetensors")
    fi
  done
fi
tar -C "$WORK" -cf "$OUT/results.tar" "${files[@]}"
if [[ $(stat -c %s "$OUT/results.tar") -gt $((15 * 1024 * 1024)) ]]; then
  split -b 15M "$OUT/results.tar" "$OUT/results.tar.part-"
  rm "$OUT/results.tar"
fi
ls -la "$OUT" >> "$REPORT"
exit "$rc"
