#!/usr/bin/env bash
# Puts what tools/train/gpu_train.sh brought back (results.tar or results.tar.part-*) into
# tools/train/checkpoints/ (gpu_<variant>.ckpt, .log.csv, every held-out log .val*.csv, .best.safetensors), so that the
# next GPU run
# resumes from it once it is committed.
#
#   tools/train/gpu_import.sh DIR
set -euo pipefail
DIR=${1:?usage: tools/train/gpu_import.sh DIR}
DEST="$(cd "$(dirname "$0")" && pwd)/checkpoints"
mkdir -p "$DEST"
if [[ -f "$DIR/results.tar" ]]; then
  tar -C "$DEST" -xf "$DIR/results.tar"
else
  parts=("$DIR"/results.tar.part-*)
  [[ -e "${parts[0]}" ]] || { echo "$DIR: no results.tar or results.tar.part-*" >&2; exit 1; }
  cat "${parts[@]}" | tar -C "$DEST" -xf -
fi
ls -la "$DEST"
