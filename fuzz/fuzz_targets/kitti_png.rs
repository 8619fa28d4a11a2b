//! libFuzzer target: see `ccvnorm_fuzz::harness::check_kitti_png` for what counts as a crash. Panics inside the
//! image decoder crates are caught by the reader (and so tolerated here); any other panic is a crash.
#![no_main]

libfuzzer_sys::fuzz_target!(
    init: ccvnorm_fuzz::harness::tolerate_caught_decoder_panics(),
    |data: &[u8]| {
        ccvnorm_fuzz::harness::check_kitti_png(data);
    }
);
