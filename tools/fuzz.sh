#!/usr/bin/env bash
# The long fuzz campaign over ccvnorm's file parsers (not run in CI; CI runs the short tests/fuzz_smoke.rs).
#
#   tools/fuzz.sh                 # every target, RUNS inputs each, one fuzzer process at a time
#   tools/fuzz.sh pfm ply         # only these targets
#   RUNS=200000 tools/fuzz.sh     # a shorter campaign
#
# Targets (fuzz/fuzz_targets/, checks in fuzz/src/harness.rs) and the documented count per target:
#
#   target        parser                                                  inputs per campaign
#   rgb_image     io::decode_rgb (PNG/JPEG; PNGs also with fixed CRCs)    1,000,000
#   kitti_png     io::decode_kitti_png (16-bit PNG; also with fixed CRCs) 1,000,000
#   pfm           io::decode_pfm_raw + io::pfm_to_disp                    1,000,000
#   velodyne      io::decode_velodyne                                     1,000,000
#   object_calib  io::parse_object_calib                                  1,000,000
#   raw_calib     io::parse_raw_calib (cam text, NUL, velo text)          1,000,000
#   ply           io::parse_ply_header + io::decode_ply                   1,000,000
#   safetensors   SafetensorsFile::open (tmpfs file) + tensorfile::read_f32 + weights::load   1,000,000
#
# A crash is any panic (debug assertions on, so integer overflow too), an error that does not name the file,
# an inconsistent accepted value, a timeout (> TIMEOUT s for one input) or more than RSS_MB of memory.
# Reproducers land in fuzz/artifacts/<target>/; copy them to fuzz/regressions/<target>/ once fixed, where
# tests/fuzz_smoke.rs replays them in CI. Per-target logs and a summary are written to fuzz/logs/.
#
# Needs: a nightly toolchain (libFuzzer's coverage instrumentation uses -Zsanitizer options) and cargo-fuzz
# (installed from crates.io when missing). Builds without a sanitizer (`-s none`: the parsers are safe Rust,
# and AddressSanitizer would halve the speed) and with debug assertions (`-a`).
set -euo pipefail

cd "$(dirname "$0")/.."
ROOT=$PWD
RUNS=${RUNS:-1000000}
TIMEOUT=${TIMEOUT:-10}
RSS_MB=${RSS_MB:-2048}
ALL=(rgb_image kitti_png pfm velodyne object_calib raw_calib ply safetensors)
TARGETS=("$@")
[ ${#TARGETS[@]} -eq 0 ] && TARGETS=("${ALL[@]}")

if ! rustup run nightly rustc --version >/dev/null 2>&1; then
    echo "fuzz.sh: needs a nightly toolchain (rustup toolchain install nightly)" >&2
    exit 2
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
    cargo install cargo-fuzz
fi

# Seed corpora from the repository's samples (fuzz/src/seeds.rs), through the smoke test's writer.
nice -n 10 cargo run --release --example fuzz_seeds -- "$ROOT/fuzz/corpus"

# The checked-in reproducers of past crashes join the corpora, so the campaign starts from them too.
for t in "${ALL[@]}"; do
    if [ -d "fuzz/regressions/$t" ]; then
        cp fuzz/regressions/"$t"/* "fuzz/corpus/$t/"
    fi
done

FLAGS=(-s none -a -O)
(cd fuzz && nice -n 10 cargo +nightly fuzz build "${FLAGS[@]}")

mkdir -p fuzz/logs
SUMMARY=fuzz/logs/summary.txt
: >"$SUMMARY"
failed=0
for t in "${TARGETS[@]}"; do
    log=fuzz/logs/$t.log
    echo "== $t: $RUNS inputs (log: $log)"
    set +e
    (cd fuzz && nice -n 10 cargo +nightly fuzz run "${FLAGS[@]}" "$t" "corpus/$t" -- \
        -runs="$RUNS" -jobs=1 -workers=1 -timeout="$TIMEOUT" -rss_limit_mb="$RSS_MB" \
        -print_final_stats=1) >"$log" 2>&1
    rc=$?
    set -e
    execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1)
    crashes=$(find "fuzz/artifacts/$t" -type f 2>/dev/null | wc -l)
    echo "$t: rc=$rc inputs=${execs:-?} artifacts=$crashes" | tee -a "$SUMMARY"
    if [ "$rc" -ne 0 ]; then
        failed=1
        grep -m5 -E 'panicked|ERROR|SUMMARY|Test unit written' "$log" || true
    fi
done
echo "summary: $SUMMARY"
exit $failed
