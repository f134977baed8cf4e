//! Entry points of the readers of untrusted files, shared by the fuzz targets (`fuzz/`, on
//! nightly with cargo-fuzz) and the deterministic mutation pass of `cargo test`
//! (`tests/reader_mutation.rs`). Each takes raw bytes, reads them as a user's file would be
//! read, and must return (an error is fine) without a panic, a hang or an unbounded allocation.

use std::path::{Path, PathBuf};

/// A recording: open it, then read every message to the end (as `replay` does), and `info`.
pub fn mcap(data: &[u8]) {
    let path = scratch_file("mcap");
    if std::fs::write(&path, data).is_err() {
        return;
    }
    if let Ok(mut rec) = crate::record::reader::open(&path) {
        for m in rec.messages() {
            if m.is_err() {
                break;
            }
        }
    }
    let _ = crate::record::reader::info(&path);
}

/// A configuration file: parse it and run `check`'s validation.
pub fn config_toml(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(cfg) = crate::config::Config::from_toml(text) {
        let _ = cfg.validate();
    }
}

/// A LAMMPS data file (`atom_style sphere`).
pub fn lammps_data(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = crate::setup::lammps_data::DataFile::parse(text, "fuzz.data");
}

/// A checkpoint's `state.bin`: decode it and build the solver a resume would build.
pub fn checkpoint(data: &[u8]) {
    let Ok((cfg, st)) = crate::setup::checkpoint::decode(Path::new("fuzz/state.bin"), data) else {
        return;
    };
    if cfg.validate_resumed().is_err() {
        return;
    }
    let _ = crate::engine::solver::Solver::from_state(cfg, st);
}

/// As [`checkpoint`], with the checksum recomputed over the mutated bytes first, so that the
/// mutations reach the payload's decoder and the state checks behind it (a file written by a
/// faulty program, not only a damaged one).
pub fn checkpoint_resealed(data: &[u8]) {
    let mut b = data.to_vec();
    if b.len() >= 28 {
        let end = b.len() - 4;
        let crc = crc32fast::hash(&b[..end]);
        b[end..].copy_from_slice(&crc.to_le_bytes());
    }
    checkpoint(&b)
}

/// A sweep file (relative `config` paths start from the current directory).
pub fn sweep(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ =
        crate::study::sweep::Sweep::from_toml(text, Path::new("fuzz-sweep.toml"), Path::new("."));
}

/// A reader's entry point.
pub type Target = fn(&[u8]);

/// Every entry point by name.
pub const TARGETS: [(&str, Target); 6] = [
    ("mcap", mcap),
    ("config_toml", config_toml),
    ("lammps_data", lammps_data),
    ("checkpoint", checkpoint),
    ("checkpoint_resealed", checkpoint_resealed),
    ("sweep", sweep),
];

/// A file of this process and thread in the temporary directory (in memory where `/dev/shm`
/// exists), reused by every call.
fn scratch_file(ext: &str) -> PathBuf {
    let dir = Path::new("/dev/shm");
    let dir = if dir.is_dir() {
        dir.to_path_buf()
    } else {
        std::env::temp_dir()
    };
    let tid = format!("{:?}", std::thread::current().id());
    let tid: String = tid.chars().filter(|c| c.is_ascii_digit()).collect();
    dir.join(format!("granflow-fuzz-{}-{tid}.{ext}", std::process::id()))
}
