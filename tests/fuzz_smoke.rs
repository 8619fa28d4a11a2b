//! A short, deterministic fuzz run for CI: every file parser gets a few thousand mutated inputs (bit flips,
//! byte overwrites, truncations, splices of two valid samples, inserted/deleted/duplicated runs, digit edits
//! in text headers, and plain random bytes) built from the samples of `fuzz/src/seeds.rs`.
//!
//! The checks are the fuzz targets' own (`fuzz/src/harness.rs`): no panic, every error names the file it was
//! given, and every accepted value is consistent. A failure prints the target, the case number and the input
//! as hex, to add to `fuzz/regressions/`. The long coverage-guided campaign is `tools/fuzz.sh` (not in CI).

#[path = "../fuzz/src/harness.rs"]
mod harness;
#[path = "../fuzz/src/seeds.rs"]
mod seeds;

use std::path::Path;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Mutated inputs per parser (on top of the seeds themselves and the checked-in regressions).
const CASES: usize = 10_000;

const INTERESTING: [u8; 8] = [0x00, 0x01, 0x7f, 0x80, 0xff, b'0', b'9', b'\n'];
const TOKENS: [&[u8]; 8] = [
    b"0",
    b"-1",
    b"4294967296",
    b"18446744073709551615",
    b"nan",
    b"inf",
    b"1e308",
    b" ",
];

/// One random edit of `v`; `others` are the samples available for splicing.
fn mutate_once(r: &mut StdRng, v: &mut Vec<u8>, others: &[Vec<u8>]) {
    let len = v.len();
    match r.random_range(0..9) {
        0 if len > 0 => {
            let i = r.random_range(0..len);
            v[i] ^= 1 << r.random_range(0..8);
        }
        1 if len > 0 => {
            let i = r.random_range(0..len);
            v[i] = if r.random_bool(0.5) {
                INTERESTING[r.random_range(0..INTERESTING.len())]
            } else {
                r.random()
            };
        }
        2 => v.truncate(r.random_range(0..=len)),
        3 => {
            let o = &others[r.random_range(0..others.len())];
            let a = r.random_range(0..=len);
            let b = r.random_range(0..=o.len());
            v.truncate(a);
            v.extend_from_slice(&o[b..]);
        }
        4 => {
            let i = r.random_range(0..=len);
            let n = r.random_range(1..=16);
            let ins: Vec<u8> = (0..n).map(|_| r.random()).collect();
            v.splice(i..i, ins);
        }
        5 if len > 0 => {
            let a = r.random_range(0..len);
            let b = (a + r.random_range(1..=64)).min(len);
            v.drain(a..b);
        }
        6 if len > 0 => {
            let a = r.random_range(0..len);
            let b = (a + r.random_range(1..=64)).min(len);
            let chunk = v[a..b].to_vec();
            let at = r.random_range(0..=len);
            v.splice(at..at, chunk);
        }
        7 => {
            // replace a number-ish token in a text part (headers, calibration values) by an edge value
            let digits: Vec<usize> = (0..len).filter(|&i| v[i].is_ascii_digit()).collect();
            if let Some(&i) = digits.get(r.random_range(0..digits.len().max(1))) {
                let mut j = i;
                while j < len && (v[j].is_ascii_digit() || v[j] == b'.' || v[j] == b'e') {
                    j += 1;
                }
                let t = TOKENS[r.random_range(0..TOKENS.len())];
                v.splice(i..j, t.iter().copied());
            }
        }
        _ => {
            let i = r.random_range(0..=len);
            let t = TOKENS[r.random_range(0..TOKENS.len())];
            v.splice(i..i, t.iter().copied());
        }
    }
}

fn case(r: &mut StdRng, samples: &[Vec<u8>]) -> Vec<u8> {
    if r.random_ratio(1, 20) {
        let n = r.random_range(0..512);
        return (0..n).map(|_| r.random()).collect();
    }
    let mut v = samples[r.random_range(0..samples.len())].clone();
    for _ in 0..r.random_range(1..=4) {
        mutate_once(r, &mut v, samples);
    }
    v
}

fn hex(v: &[u8]) -> String {
    v.iter().map(|b| format!("{b:02x}")).collect()
}

/// The checked-in crash reproducers of a target (`fuzz/regressions/<target>/*`).
fn regressions(root: &Path, target: &str) -> Vec<Vec<u8>> {
    let dir = root.join("fuzz/regressions").join(target);
    let mut files: Vec<_> = match std::fs::read_dir(&dir) {
        Ok(rd) => rd.map(|e| e.unwrap().path()).collect(),
        Err(_) => return vec![],
    };
    files.sort();
    files.iter().map(|p| std::fs::read(p).unwrap()).collect()
}

fn smoke(target: &str, seed: u64) {
    let root = seeds::repo_root(env!("CARGO_MANIFEST_DIR"));
    let samples = seeds::seeds(target, &root);
    let start = std::time::Instant::now();
    for s in samples.iter().chain(regressions(&root, target).iter()) {
        harness::check(target, s);
    }
    let mut r = StdRng::seed_from_u64(seed);
    for i in 0..CASES {
        let input = case(&mut r, &samples);
        let res = std::panic::catch_unwind(|| harness::check(target, &input));
        if let Err(p) = res {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            panic!(
                "{target}: case {i} (seed {seed}) failed: {msg}\ninput ({} bytes): {}",
                input.len(),
                hex(&input[..input.len().min(4096)])
            );
        }
    }
    eprintln!(
        "{target}: {} samples + {CASES} mutated inputs in {:.2} s",
        samples.len(),
        start.elapsed().as_secs_f64()
    );
}

#[test]
fn smoke_rgb_image() {
    smoke("rgb_image", 1);
}

#[test]
fn smoke_kitti_png() {
    smoke("kitti_png", 2);
}

#[test]
fn smoke_pfm() {
    smoke("pfm", 3);
}

#[test]
fn smoke_velodyne() {
    smoke("velodyne", 4);
}

#[test]
fn smoke_object_calib() {
    smoke("object_calib", 5);
}

#[test]
fn smoke_raw_calib() {
    smoke("raw_calib", 6);
}

#[test]
fn smoke_ply() {
    smoke("ply", 7);
}

#[test]
fn smoke_safetensors() {
    smoke("safetensors", 8);
}

#[test]
fn every_target_has_a_smoke_test_and_seeds() {
    // each parser the harness knows has seeds, a `smoke("<target>", ..)` test above, a fuzz target file
    // that calls its check, and a [[bin]] in the fuzz crate (and nothing else is registered there)
    let root = seeds::repo_root(env!("CARGO_MANIFEST_DIR"));
    let this = include_str!("fuzz_smoke.rs");
    let manifest = std::fs::read_to_string(root.join("fuzz/Cargo.toml")).unwrap();
    let bins: Vec<&str> = manifest
        .lines()
        .filter_map(|l| l.strip_prefix("name = \""))
        .filter_map(|l| l.strip_suffix('"'))
        .filter(|n| *n != "ccvnorm-fuzz")
        .collect();
    let mut sorted: Vec<&str> = harness::TARGETS.to_vec();
    sorted.sort();
    let mut bins_sorted = bins.clone();
    bins_sorted.sort();
    assert_eq!(
        bins_sorted, sorted,
        "fuzz/Cargo.toml [[bin]]s vs harness::TARGETS"
    );
    for t in harness::TARGETS {
        assert!(!seeds::seeds(t, &root).is_empty(), "{t}: no seeds");
        let call = format!("smoke(\"{t}\", ");
        assert_eq!(this.matches(&call).count(), 1, "{t}: no smoke test");
        let target = std::fs::read_to_string(root.join(format!("fuzz/fuzz_targets/{t}.rs")))
            .unwrap_or_else(|e| panic!("{t}: fuzz target file: {e}"));
        assert!(
            target.contains(&format!("harness::check_{t}(data)")),
            "fuzz/fuzz_targets/{t}.rs does not run check_{t}"
        );
    }
}
