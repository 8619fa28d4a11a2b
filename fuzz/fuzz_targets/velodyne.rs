//! libFuzzer target: see `ccvnorm_fuzz::harness::check_velodyne` for what counts as a crash.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    ccvnorm_fuzz::harness::check_velodyne(data);
});
