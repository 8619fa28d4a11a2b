//! libFuzzer target: see `ccvnorm_fuzz::harness::check_pfm` for what counts as a crash.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    ccvnorm_fuzz::harness::check_pfm(data);
});
