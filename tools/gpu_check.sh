#!/usr/bin/env bash
# One-command device check: build, the kernel and model tests on the device, the e2e bench with the
# authors' widths (f32 and f16 storage, default and tuned), and the PyTorch peer on the same weights;
# writes OUTDIR/report.md plus every step's raw output under OUTDIR/raw/.
#
#   tools/gpu_check.sh OUTDIR
#
# With an NVIDIA GPU (nvidia-smi lists one): the GPU adapter (CCVNORM_DEVICE=gpu), frames of 352x1216,
# the PyTorch CUDA peer, the whole run budgeted to 8 minutes. Without: lavapipe (Vulkan on the CPU,
# CCVNORM_DEVICE=cpu), frames of 128x256, the PyTorch CPU peer, the same steps with a larger budget.
# Every step runs under `timeout` (a hung driver becomes a timed-out step, not a hung script); its exit
# status, time and the device errors in its output (wgpu validation errors, device loss, out of memory,
# panics) go into the report. The script itself exits 0 when it wrote the report, whatever the steps
# did; the report's first table says which steps passed.
#
# Environment: GPU_CHECK_MODE=gpu|cpu (default: gpu if nvidia-smi lists a GPU), GPU_CHECK_BUDGET_S
# (whole run; default 480 on a GPU, 5400 on lavapipe), GPU_CHECK_SIZE=HxW, GPU_CHECK_FRAMES (e2e
# frames per model; default 5 on a GPU, 2 on lavapipe), GPU_CHECK_OFFLINE=1 (cargo --offline),
# GPU_CHECK_PYTHON (default: tools/.venv/bin/python if present, else python3).
set -uo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
if [ $# -ne 1 ]; then
    echo "usage: tools/gpu_check.sh OUTDIR" >&2
    exit 2
fi
OUT=$1
mkdir -p "$OUT/raw" || { echo "gpu_check: cannot create $OUT/raw" >&2; exit 2; }
OUT=$(cd "$OUT" && pwd)
START=$(date +%s)

if [ -z "${GPU_CHECK_MODE:-}" ]; then
    if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L 2>/dev/null | grep -q '^GPU'; then
        GPU_CHECK_MODE=gpu
    else
        GPU_CHECK_MODE=cpu
    fi
fi
case $GPU_CHECK_MODE in
gpu)
    DEV=gpu; PEER_DEV=cuda; SIZE=${GPU_CHECK_SIZE:-352x1216}; FRAMES=${GPU_CHECK_FRAMES:-5}
    BUDGET=${GPU_CHECK_BUDGET_S:-480}
    ;;
cpu)
    DEV=cpu; PEER_DEV=cpu; SIZE=${GPU_CHECK_SIZE:-128x256}; FRAMES=${GPU_CHECK_FRAMES:-2}
    BUDGET=${GPU_CHECK_BUDGET_S:-5400}
    export VK_DRIVER_FILES=${VK_DRIVER_FILES:-/usr/share/vulkan/icd.d/lvp_icd.json}
    ;;
*)
    echo "gpu_check: GPU_CHECK_MODE must be gpu or cpu, not '$GPU_CHECK_MODE'" >&2
    exit 2
    ;;
esac
export CCVNORM_DEVICE=$DEV
export CARGO_TERM_COLOR=never
export RUST_BACKTRACE=1
OFFLINE=()
[ "${GPU_CHECK_OFFLINE:-0}" = 1 ] && OFFLINE=(--offline)
WEIGHTS=tests/fixtures/categorical_hier/weights.safetensors   # the authors' widths 32/32/64/128
PY=${GPU_CHECK_PYTHON:-}
if [ -z "$PY" ]; then
    if [ -x tools/.venv/bin/python ]; then PY=tools/.venv/bin/python; else PY=python3; fi
fi

STEPS=()   # "name|status|seconds|log"
left() { echo $((BUDGET - ($(date +%s) - START))); }

# step NAME SHARE_OF_BUDGET_PERCENT CMD...: runs CMD with a timeout of that share of the budget
# (capped by what is left), output to raw/NAME.log
step() {
    local name=$1 share=$2
    shift 2
    local log="$OUT/raw/$name.log" lim rem t0 rc status
    rem=$(left)
    lim=$((BUDGET * share / 100))
    [ "$lim" -gt "$rem" ] && lim=$rem
    if [ "$lim" -lt 5 ]; then
        echo "skipped: the budget of ${BUDGET} s was spent" >"$log"
        STEPS+=("$name|skipped (budget spent)|0|$log")
        return 1
    fi
    echo "== $name (timeout ${lim} s): $*" | tee "$log" >&2
    t0=$(date +%s)
    timeout -k 15 "$lim" "$@" >>"$log" 2>&1
    rc=$?
    case $rc in
    0) status=ok ;;
    124 | 137) status="TIMED OUT after ${lim} s" ;;
    *) status="FAILED (exit $rc)" ;;
    esac
    STEPS+=("$name|$status|$(($(date +%s) - t0))|$log")
    echo "   $status" >&2
    [ $rc -eq 0 ]
}

{
    echo "date: $(date -u '+%Y-%m-%d %H:%M:%S UTC')"
    echo "commit: $(git rev-parse --short HEAD 2>/dev/null || echo unknown) $(git status --porcelain 2>/dev/null | grep -q . && echo '(dirty)')"
    echo "mode: $GPU_CHECK_MODE (CCVNORM_DEVICE=$DEV, frames $SIZE, budget $BUDGET s)"
    uname -a
    nproc
    command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi
    command -v vulkaninfo >/dev/null 2>&1 && vulkaninfo --summary 2>/dev/null | head -40
} >"$OUT/raw/machine.log" 2>&1

# build everything the later steps run (tests, benches, the stream example, the binary)
step build 45 cargo build --release --locked "${OFFLINE[@]}" --bins --examples --benches --tests
step devices 2 target/release/ccvnorm devices
# the kernel tests (every kernel against its CPU reference) and the model tests (fixtures), on the device
step test-kernels 15 cargo test --release --locked "${OFFLINE[@]}" --test kernels --test winograd
step test-model 15 cargo test --release --locked "${OFFLINE[@]}" --test model
# e2e: f32 and f16 storage, default plans first (their numbers stand even if tuning runs out of
# time), then CCVNORM_TUNE=1: the default plans again, the tuning, the tuned plans
E2E_MODELS=("$WEIGHTS" "$WEIGHTS:f16")
step e2e-default 10 cargo bench --locked "${OFFLINE[@]}" --bench e2e -- "$SIZE" "$FRAMES" "${E2E_MODELS[@]}"
step e2e-tuned 25 env CCVNORM_TUNE=1 cargo bench --locked "${OFFLINE[@]}" --bench e2e -- "$SIZE" "$FRAMES" "${E2E_MODELS[@]}"
# the PyTorch peer on the same weights and device kind (CUDA on a GPU machine)
if "$PY" -c 'import torch' >/dev/null 2>&1; then
    step peer 20 "$PY" tools/bench_peer.py --weights "$WEIGHTS" --size "$SIZE" --device "$PEER_DEV" \
        --repeats 3 --json "$OUT/raw/peer.json"
else
    echo "skipped: $PY cannot import torch" >"$OUT/raw/peer.log"
    STEPS+=("peer|skipped (no torch for $PY)|0|$OUT/raw/peer.log")
fi

# ---- report ----
R=$OUT/report.md
{
    echo "# ccvnorm device check"
    echo
    echo "- $(head -1 "$OUT/raw/machine.log")"
    sed -n 2,3p "$OUT/raw/machine.log" | sed 's/^/- /'
    echo "- adapters: $(sed -n 2p "$OUT/raw/devices.log" 2>/dev/null) $(grep -cE '^[^ =]' "$OUT/raw/devices.log" 2>/dev/null) listed (raw/devices.log)"
    echo "- total: $(($(date +%s) - START)) s of the $BUDGET s budget"
    echo
    echo "| step | result | seconds | raw output |"
    echo "| --- | --- | --- | --- |"
    for s in "${STEPS[@]}"; do
        IFS='|' read -r n st sec log <<<"$s"
        echo "| $n | $st | $sec | raw/$(basename "$log") |"
    done
    echo
    echo "## Device errors"
    echo
    echo "Lines of every step's output that report a wgpu validation error, a lost device, out of"
    echo "memory, a panic or a failed test (first 40):"
    echo
    echo '```'
    { grep -HniE 'validation error|validation:|device lost|lost device|DeviceLost|out of memory|OutOfMemory|panicked' \
        "$OUT"/raw/*.log 2>/dev/null; grep -HnE 'FAILED|^error|TIMED OUT|failures:' "$OUT"/raw/*.log 2>/dev/null; } |
        sed "s|$OUT/raw/||" | grep -vE '^(machine|devices)\.log' | sort -t: -k1,1 -k2,2n -u | head -40 || true
    echo '```'
    echo
    echo "## Tests"
    echo
    echo '```'
    grep -hE '^test result:|^     Running' "$OUT"/raw/test-*.log 2>/dev/null || echo "(no test output)"
    echo '```'
    echo
    echo "## End to end ($SIZE, authors' widths, $FRAMES frames per model)"
    echo
    echo '```'
    for e in e2e-default e2e-tuned; do
        echo "$e:"
        grep -hE '^device:|^model|GMAC|safetensors|^ratio|^tuned|^f16/f32' "$OUT/raw/$e.log" 2>/dev/null || echo "(no e2e output)"
    done
    echo '```'
    echo
    echo "## PyTorch peer (--device $PEER_DEV)"
    echo
    echo '```'
    sed -n '/^size\|^ *size\|variant/,$p' "$OUT/raw/peer.log" 2>/dev/null | tail -30
    [ -s "$OUT/raw/peer.log" ] || echo "(no peer output)"
    echo '```'
} >"$R"
echo "gpu_check: wrote $R" >&2
exit 0
