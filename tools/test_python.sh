#!/usr/bin/env bash
# The Python package's suite (tests/python) in a fresh virtual environment: `pip install .` (maturin builds
# python/ against the checkout), then pytest. Run after tools/test.sh (it uses that run's release binary
# for the CLI comparisons and lavapipe from tools/setup.sh). Usage: tools/test_python.sh [pytest args]
set -euo pipefail
cd "$(dirname "$0")/.."
export VK_DRIVER_FILES="${VK_DRIVER_FILES:-/usr/share/vulkan/icd.d/lvp_icd.json}"
[ -x target/release/ccvnorm ] || cargo build --release --locked --bin ccvnorm
venv="$(mktemp -d)/venv"
python3 -m venv "$venv"
"$venv/bin/pip" install --quiet --upgrade pip
"$venv/bin/pip" install --quiet ".[test]"
# run from outside the checkout so `import ccvnorm` is the installed package, not python/ccvnorm
cd tests/python
CCVNORM_BIN="$OLDPWD/target/release/ccvnorm" "$venv/bin/python" -m pytest -q "$@" .
