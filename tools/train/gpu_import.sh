#!/usr/bin/env bash
# Puts what tools/train/gpu_train.sh brought back (results.tar or results.tar.part-*) into
# tools/train/checkpoints/, so that the next run resumes from it once it is committed:
#   authors mode: gpu_<variant>.ckpt, .log.csv, every held-out log .val*.csv, .best.safetensors;
#   continue mode: full.ckpt / gcnet.ckpt with their logs and held-out CSVs (which replace the CPU runs' own:
#   they are those files with the GPU's iterations appended), and the snapshots in full.history/, gcnet.history/.
# A continue-mode import refuses while a CPU run of the same name is training (it would overwrite the checkpoint
# again); stop it first (SIGTERM: it saves and exits) and resume it afterwards.
#
# A tiny test's results (GPU_TRAIN_TINY=1) are refused too: their held-out logs hold one-frame validations that
# the stopping rule must never see. GPU_IMPORT_DEST=DIR imports into another folder instead (how the script is
# tested; neither check applies there).
#
#   tools/train/gpu_import.sh DIR
set -euo pipefail
DIR=${1:?usage: tools/train/gpu_import.sh DIR}
REPO_DEST="$(cd "$(dirname "$0")" && pwd)/checkpoints"
DEST=${GPU_IMPORT_DEST:-$REPO_DEST}
mkdir -p "$DEST"
TAR=$(mktemp /tmp/gpu_import.XXXXXX.tar)
trap 'rm -f "$TAR"' EXIT
if [[ -f "$DIR/results.tar" ]]; then
  cp "$DIR/results.tar" "$TAR"
else
  parts=("$DIR"/results.tar.part-*)
  [[ -e "${parts[0]}" ]] || { echo "$DIR: no results.tar or results.tar.part-*" >&2; exit 1; }
  cat "${parts[@]}" > "$TAR"
fi
tar -tf "$TAR" > /dev/null || { echo "$DIR: the results archive is incomplete or corrupt" >&2; exit 1; }
if [[ "$DEST" == "$REPO_DEST" ]]; then
  mode=$(tar -xOf "$TAR" mode 2>/dev/null || echo authors)
  if [[ "$mode" == *tiny* ]]; then
    echo "$DIR: results of a tiny test run (GPU_TRAIN_TINY=1, mode '$mode'): not imported" >&2
    exit 1
  fi
  for run in full gcnet; do
    if tar -tf "$TAR" | grep -qx "$run.ckpt" && pgrep -f "train.py --run $run( |$)" > /dev/null; then
      echo "a CPU run '$run' is training (pgrep -f 'train.py --run $run'): stop it before importing its GPU iterations" >&2
      exit 1
    fi
  done
fi
tar -C "$DEST" -xf "$TAR" --exclude mode
tar -tf "$TAR" | grep -vx mode
