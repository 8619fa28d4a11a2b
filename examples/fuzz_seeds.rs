//! Writes the seed corpora of the long fuzz campaign (tools/fuzz.sh): `DIR/<target>/seed-N`.
//! cargo run --release --example fuzz_seeds -- DIR

#[path = "../fuzz/src/harness.rs"]
mod harness;
#[path = "../fuzz/src/seeds.rs"]
mod seeds;

fn main() -> std::io::Result<()> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).expect("usage: fuzz_seeds DIR"));
    let root = seeds::repo_root(env!("CARGO_MANIFEST_DIR"));
    for t in harness::TARGETS {
        let d = dir.join(t);
        std::fs::create_dir_all(&d)?;
        let samples = seeds::seeds(t, &root);
        for (i, s) in samples.iter().enumerate() {
            std::fs::write(d.join(format!("seed-{i}")), s)?;
        }
        eprintln!("{t}: {} seeds in {}", samples.len(), d.display());
    }
    Ok(())
}
