#!/usr/bin/env bash
# Sets up the machine and runs the default job: the shipped KITTI frame with the shipped full model,
# outputs in out/demo/. Extra arguments go to `ccvnorm demo` (e.g. --device gpu, --crop 1216x352).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
# lavapipe when no other Vulkan driver is configured; a real GPU's driver is picked up as usual
if [ -z "${VK_DRIVER_FILES:-}" ] && [ -z "${VK_ICD_FILENAMES:-}" ] && ! ls /usr/share/vulkan/icd.d/nvidia* >/dev/null 2>&1; then
  export VK_DRIVER_FILES=/usr/share/vulkan/icd.d/lvp_icd.json
fi
exec cargo run --release --locked -- demo "$@"
