#!/usr/bin/env bash
# Sets up the machine (lavapipe from bookworm-backports when no GPU driver is there) and runs the
# whole test suite in the optimized profile: the Rust tests, then (without extra arguments) the Python
# package's suite in a fresh virtual environment (tools/test_python.sh). Usage: tools/test.sh [extra cargo test args]
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
export VK_DRIVER_FILES="${VK_DRIVER_FILES:-/usr/share/vulkan/icd.d/lvp_icd.json}"
cargo test --release --locked "$@"
if [ "$#" -eq 0 ]; then
  bash tools/test_python.sh
fi
