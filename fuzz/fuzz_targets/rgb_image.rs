//! libFuzzer target: see `ccvnorm_fuzz::harness::check_rgb_image` for what counts as a crash. Any panic is one:
//! the readers catch none (no decoder path depends on unwinding).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    ccvnorm_fuzz::harness::check_rgb_image(data);
});
