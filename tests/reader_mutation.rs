//! A short, deterministic mutation pass over every reader of untrusted files
//! (`granflow::app::fuzzing`, the same entry points as the fuzz targets in `fuzz/`): the seed files
//! of `fuzz/seeds` with bit flips, overwritten bytes, truncations, deleted and repeated spans,
//! and every input the fuzzers ever failed on (`fuzz/regressions`). Each must be read or
//! refused without a panic. The fuzzers themselves run for millions of inputs (README
//! "Fuzzing"); this pass keeps what they found fixed in `cargo test`.

use std::path::{Path, PathBuf};

/// xorshift64*: a fixed sequence, so every run tries the same mutants.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// One mutant of `seed`.
fn mutate(seed: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut b = seed.to_vec();
    let n = b.len().max(1);
    for _ in 0..1 + rng.below(3) {
        match rng.below(6) {
            0 if !b.is_empty() => {
                let k = rng.below(b.len());
                b[k] ^= 1 << rng.below(8);
            }
            1 if !b.is_empty() => {
                let k = rng.below(b.len());
                b[k] = [0u8, 0xff, 0x7f, 0x80, b'9', b'-'][rng.below(6)];
            }
            2 => b.truncate(rng.below(n)),
            3 if !b.is_empty() => {
                let k = rng.below(b.len());
                let len = rng.below(64).min(b.len() - k);
                b.drain(k..k + len);
            }
            4 if !b.is_empty() => {
                let k = rng.below(b.len());
                let len = rng.below(32).min(b.len() - k);
                let span = b[k..k + len].to_vec();
                b.splice(
                    k..k,
                    span.iter().copied().cycle().take(len * (1 + rng.below(8))),
                );
            }
            _ if b.len() >= 8 => {
                // a length-like field: eight bytes set to a huge little-endian number
                let k = rng.below(b.len() - 7);
                b[k..k + 8].copy_from_slice(&(u64::MAX >> rng.below(40)).to_le_bytes());
            }
            _ => {}
        }
    }
    b
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .map(|e| e.path())
                .filter(|p| p.is_file())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

/// The seeds of each target (the resealed checkpoint target shares the checkpoint seeds).
fn seeds(target: &str) -> Vec<PathBuf> {
    let name = if target == "checkpoint_resealed" {
        "checkpoint"
    } else {
        target
    };
    files(&fuzz_dir().join("seeds").join(name))
}

#[test]
fn every_reader_survives_mutated_seeds_and_past_fuzzer_finds() {
    let mut tried = 0usize;
    for (target, read) in granflow::app::fuzzing::TARGETS {
        let seeds = seeds(target);
        assert!(!seeds.is_empty(), "no seeds for {target}");
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ target.len() as u64);
        for seed in &seeds {
            let bytes = std::fs::read(seed).unwrap();
            read(&bytes);
            // fewer mutants of the large seeds, whose reads take longer
            let mutants = if bytes.len() > 4096 { 150 } else { 400 };
            for _ in 0..mutants {
                read(&mutate(&bytes, &mut rng));
                tried += 1;
            }
        }
        for found in files(&fuzz_dir().join("regressions").join(target)) {
            read(&std::fs::read(&found).unwrap());
            tried += 1;
        }
    }
    assert!(tried > 2000, "{tried} inputs");
}

/// The first MCAP the fuzzer found: a metadata string whose length field claims 1.9 GB, which
/// the mcap crate would allocate before reading. It is refused as a damaged record instead.
#[test]
fn a_record_whose_lengths_exceed_it_is_refused_before_any_allocation() {
    let dir = fuzz_dir().join("regressions").join("mcap");
    let found = files(&dir);
    assert!(!found.is_empty());
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("bad.mcap");
    std::fs::copy(&found[0], &path).unwrap();
    let e = match granflow::record::reader::open(&path) {
        Ok(_) => panic!("a damaged recording opened"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("inconsistent lengths"), "{e}");
}
