#!/usr/bin/env bash
# Sets up the machine (lavapipe from bookworm-backports when no GPU driver is there) and runs the
# whole test suite in the optimized profile. Usage: tools/test.sh [extra cargo test args]
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
export VK_DRIVER_FILES="${VK_DRIVER_FILES:-/usr/share/vulkan/icd.d/lvp_icd.json}"
exec cargo test --release --locked "$@"
