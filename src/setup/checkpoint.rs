//! Checkpoints: the complete solver state (bodies, spheres, neighbour list with contact springs,
//! forces of the last evaluation, step count) plus the configuration, so that a resumed run
//! continues bit-identically.
//!
//! A checkpoint directory holds `state.bin` and, for people, `config.toml`. `state.bin` is:
//!
//! | bytes | what |
//! |---|---|
//! | 8 | magic `GRANFLOW` |
//! | 4 | format version (u32 LE), [`FORMAT_VERSION`] (version 2 is read too) |
//! | 4 | engine bits version (u32 LE), [`crate::setup::chute::ENGINE_BITS_VERSION`] |
//! | 8 | payload length n (u64 LE) |
//! | n | payload: postcard encoding of the configuration's TOML text, the [`SolverState`] and (format 3) the list's rebuild reference ([`BuildDrift`]) |
//! | 4 | CRC-32 (u32 LE) of everything before it |
//!
//! A checkpoint of another format or engine version, a damaged file (any flipped bit, a
//! truncation) or a `config.toml` that no longer matches the one inside is refused, with a
//! message that says which. Files are written to a temporary name, synced and renamed, so a crash
//! while writing leaves the previous checkpoint intact.

use crate::config::{Config, ConfigError};
use crate::engine::rebuild::BuildDrift;
use crate::engine::solver::SolverState;
use std::io::Write;
use std::path::Path;

/// Magic at the head of `state.bin`.
const MAGIC: &[u8; 8] = b"GRANFLOW";

/// Version of the layout above and of the payload's encoding. 3: the list's rebuild reference
/// after the state. A checkpoint of format 2 is read with the displacement rule, the rule that
/// wrote it, so that it continues bit for bit.
pub const FORMAT_VERSION: u32 = 3;

/// The format versions this granflow reads.
const READABLE: [u32; 2] = [2, 3];

/// Header bytes before the payload.
const HEADER: usize = 24;

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("checkpoint {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("checkpoint {path}: {msg}")]
    Format { path: String, msg: String },
    #[error(transparent)]
    Config(#[from] ConfigError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |e| CheckpointError::Io {
        path: path.display().to_string(),
        source: e,
    }
}

fn format_err(path: &Path, msg: impl Into<String>) -> CheckpointError {
    CheckpointError::Format {
        path: path.display().to_string(),
        msg: msg.into(),
    }
}

/// The checksummed payload.
#[derive(serde::Serialize, serde::Deserialize)]
struct Payload {
    config_toml: String,
    state: SolverState,
    drift: BuildDrift,
}

/// The payload of format 2 (no rebuild reference: the displacement rule).
#[derive(serde::Serialize, serde::Deserialize)]
struct PayloadV2 {
    config_toml: String,
    state: SolverState,
}

/// The exact bytes of a state (postcard), its list's rebuild reference included: for
/// bit-identity comparisons.
pub fn state_bytes(state: &SolverState) -> Vec<u8> {
    postcard::to_stdvec(&(state, state.nlist.drift())).expect("a state serialises")
}

/// The bytes of `state.bin` for `cfg` and `state`.
pub fn encode(cfg: &Config, state: &SolverState) -> Vec<u8> {
    let payload = Payload {
        config_toml: cfg.to_toml(),
        state: state.clone(),
        drift: state.nlist.drift().clone(),
    };
    let body = postcard::to_stdvec(&payload).expect("a state serialises");
    sealed(FORMAT_VERSION, &body)
}

/// `body` behind the header of format `version` and this engine's bits version, with the
/// checksum after it.
fn sealed(version: u32, body: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER + body.len() + 4);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&crate::setup::chute::ENGINE_BITS_VERSION.to_le_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// Decode `state.bin`'s bytes (`path` names the file in messages): the seal (magic, length,
/// checksum) first, then the versions, then the payload.
pub fn decode(path: &Path, bytes: &[u8]) -> Result<(Config, SolverState), CheckpointError> {
    let end = sealed_payload_end(path, bytes)?;
    check_versions(path, bytes)?;
    let payload = &bytes[HEADER..end];
    let p = if u32_at(bytes, 8) == 2 {
        let p: PayloadV2 = take_all(path, payload)?;
        let n = p.state.nlist.x_build().len();
        Payload {
            config_toml: p.config_toml,
            state: p.state,
            drift: BuildDrift::displacement(n),
        }
    } else {
        take_all(path, payload)?
    };
    let mut state = p.state;
    state
        .check()
        .map_err(|e| format_err(path, format!("inconsistent state: {e}")))?;
    if p.drift.u.len() != state.nlist.x_build().len() || !p.drift.is_sound(state.step) {
        return Err(format_err(
            path,
            "inconsistent state: the list's rebuild reference does not match its spheres or holds \
             non-finite or negative bounds",
        ));
    }
    state.nlist.set_drift(p.drift);
    let cfg = Config::from_toml(&p.config_toml)?;
    Ok((cfg, state))
}

/// The whole of `bytes` as one postcard value.
fn take_all<T: serde::de::DeserializeOwned>(
    path: &Path,
    bytes: &[u8],
) -> Result<T, CheckpointError> {
    let (p, rest): (T, _) = postcard::take_from_bytes(bytes)
        .map_err(|e| format_err(path, format!("undecodable state: {e}")))?;
    if !rest.is_empty() {
        return Err(format_err(
            path,
            format!("undecodable state: {} bytes after the state", rest.len()),
        ));
    }
    Ok(p)
}

/// The u32 (LE) at byte `k` of `bytes`.
fn u32_at(bytes: &[u8], k: usize) -> u32 {
    u32::from_le_bytes(bytes[k..k + 4].try_into().unwrap())
}

/// The end of the payload (`HEADER + n`) once the magic, the payload length n and the CRC-32 of
/// everything before the checksum all hold; else the damage. The checksum comes before the
/// versions: a flipped bit in the version fields is damage, not another version.
fn sealed_payload_end(path: &Path, bytes: &[u8]) -> Result<usize, CheckpointError> {
    if bytes.len() < HEADER + 4 || &bytes[..8] != MAGIC {
        return Err(format_err(
            path,
            "not a granflow checkpoint (no GRANFLOW magic)",
        ));
    }
    let version = u32_at(bytes, 8);
    let n = u64::from_le_bytes(bytes[16..24].try_into().unwrap());
    let end = usize::try_from(n)
        .ok()
        .and_then(|n| n.checked_add(HEADER))
        .filter(|&e| e.checked_add(4) == Some(bytes.len()));
    let Some(end) = end else {
        return Err(format_err(
            path,
            format!(
                "damaged: the header says {n} payload bytes, the file has {} (truncated or \
                 overwritten){}",
                bytes.len().saturating_sub(HEADER + 4),
                other_version_note(version)
            ),
        ));
    };
    let stored = u32_at(bytes, end);
    if crc32fast::hash(&bytes[..end]) != stored {
        return Err(format_err(
            path,
            format!(
                "damaged: the CRC-32 checksum does not match (a changed byte or bit); the state \
                 cannot be trusted{}",
                other_version_note(version)
            ),
        ));
    }
    Ok(end)
}

/// For a damage message: that the file may instead be of another format `version` (nothing when
/// the header names this one).
fn other_version_note(version: u32) -> String {
    if READABLE.contains(&version) {
        String::new()
    } else {
        format!(
            " (or a checkpoint of format version {version}: this granflow reads versions \
             2 and {FORMAT_VERSION})"
        )
    }
}

/// The header's format version is one this granflow reads and its engine bits version this
/// engine's (else the trajectory would not continue bit for bit).
fn check_versions(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let version = u32_at(bytes, 8);
    if !READABLE.contains(&version) {
        return Err(format_err(
            path,
            format!(
                "checkpoint format version {version}; this granflow reads versions 2 and \
                 {FORMAT_VERSION} (resume it with the granflow that wrote it)"
            ),
        ));
    }
    let engine = u32_at(bytes, 12);
    if engine != crate::setup::chute::ENGINE_BITS_VERSION {
        return Err(format_err(
            path,
            format!(
                "written by engine bits version {engine}, this granflow is version {}: it would \
                 not continue the trajectory bit for bit (resume it with the granflow that \
                 wrote it)",
                crate::setup::chute::ENGINE_BITS_VERSION
            ),
        ));
    }
    Ok(())
}

/// Write `state` and `cfg` into `dir` (created if needed).
pub fn save(dir: &Path, cfg: &Config, state: &SolverState) -> Result<(), CheckpointError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let cpath = dir.join("config.toml");
    let text = cfg.to_toml();
    if std::fs::read_to_string(&cpath).is_ok_and(|t| t != text) {
        // another configuration than the last checkpoint's (a list changed on resuming, a
        // lengthened stage): its old copy goes first, so that a kill between the two files
        // leaves none (which `load` accepts), never one that differs from state.bin
        std::fs::remove_file(&cpath).map_err(io(&cpath))?;
    }
    let spath = dir.join("state.bin");
    write_synced(&dir.join("state.bin.tmp"), &spath, &encode(cfg, state))?;
    write_synced(&dir.join("config.toml.tmp"), &cpath, text.as_bytes())?;
    Ok(())
}

/// Write `bytes` to `tmp`, sync it, and rename it to `path`.
fn write_synced(tmp: &Path, path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let mut f = std::fs::File::create(tmp).map_err(io(tmp))?;
    f.write_all(bytes).map_err(io(tmp))?;
    f.sync_all().map_err(io(tmp))?;
    std::fs::rename(tmp, path).map_err(io(path))
}

/// Read a checkpoint directory. Its `config.toml` (the copy for people) must still be the
/// configuration inside `state.bin`.
pub fn load(dir: &Path) -> Result<(Config, SolverState), CheckpointError> {
    let spath = dir.join("state.bin");
    let bytes = std::fs::read(&spath).map_err(io(&spath))?;
    let (cfg, state) = decode(&spath, &bytes)?;
    let cpath = dir.join("config.toml");
    if let Ok(text) = std::fs::read_to_string(&cpath) {
        if Config::from_toml(&text).ok().as_ref() != Some(&cfg) {
            return Err(format_err(
                &cpath,
                "differs from the configuration inside state.bin (edited?); a checkpoint \
                 continues only with the configuration it was written with",
            ));
        }
    }
    Ok((cfg, state))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> (Config, SolverState) {
        sample_under(crate::config::RebuildRule::Flow)
    }

    fn sample_under(rule: crate::config::RebuildRule) -> (Config, SolverState) {
        let mut cfg = Config::default();
        cfg.neighbor.rebuild = rule;
        cfg.chute.base = crate::config::BaseKind::Flat;
        cfg.chute.lx = 6.0;
        cfg.chute.lz = 6.0;
        cfg.species[0].count = 30;
        let sys = crate::setup::chute::build_system(&cfg).unwrap();
        let mut s = crate::engine::solver::Solver::new(cfg.clone(), sys).unwrap();
        for _ in 0..200 {
            s.step().unwrap();
        }
        (cfg, s.st.clone())
    }

    #[test]
    fn round_trip_is_exact() {
        let (cfg, st) = sample();
        let bytes = encode(&cfg, &st);
        let (c2, s2) = decode(Path::new("x"), &bytes).unwrap();
        assert_eq!(c2, cfg);
        assert_eq!(state_bytes(&s2), state_bytes(&st));
        // the flow rule's reference travels beside the state
        assert_eq!(s2.nlist.drift(), st.nlist.drift());
        assert!(st.nlist.drift().u.iter().any(|&u| u != 0.0));
    }

    /// A rebuild reference that could never fire (a NaN or negative bound, a build after the
    /// state's step) is refused: the list would silently stop being exact.
    #[test]
    fn an_unsound_rebuild_reference_is_refused() {
        let (cfg, st) = sample();
        let spoil: [fn(&mut crate::engine::rebuild::BuildDrift); 4] = [
            |d| d.shear_bound = f64::NAN,
            |d| d.frozen_speed = -1.0,
            |d| d.u[0] = f64::INFINITY,
            |d| d.step = u64::MAX,
        ];
        for f in spoil {
            let mut bad = st.clone();
            f(&mut bad.nlist.drift);
            let e = decode(Path::new("x"), &encode(&cfg, &bad))
                .unwrap_err()
                .to_string();
            assert!(e.contains("rebuild reference"), "{e}");
        }
    }

    /// A checkpoint of format 2 (no rebuild reference, a configuration from before
    /// `neighbor.rebuild`) goes on under the displacement rule that wrote it, bit for bit.
    #[test]
    fn a_format_2_checkpoint_continues_bit_for_bit_under_the_displacement_rule() {
        use crate::config::RebuildRule;
        use crate::engine::solver::Solver;
        let (cfg, st) = sample_under(RebuildRule::Displacement);
        let go_on = |c: Config, s: SolverState| {
            let mut s = Solver::from_state(c, s).unwrap();
            for _ in 0..5_000 {
                s.step().unwrap();
            }
            (state_bytes(&s.st), s.st.nlist.builds)
        };
        let reference = go_on(cfg.clone(), st.clone());
        // the bytes an older granflow wrote: format 2, its TOML without the field
        let old_toml: String = cfg
            .to_toml()
            .lines()
            .filter(|l| !l.starts_with("rebuild ="))
            .map(|l| format!("{l}\n"))
            .collect();
        let body = postcard::to_stdvec(&PayloadV2 {
            config_toml: old_toml,
            state: st.clone(),
        })
        .unwrap();
        let (c2, s2) = decode(Path::new("x"), &sealed(2, &body)).unwrap();
        assert_eq!(
            c2.neighbor.rebuild,
            RebuildRule::Flow,
            "the field's default"
        );
        assert_eq!(s2.nlist.drift().rule, RebuildRule::Displacement);
        // the flow rule would have rebuilt elsewhere: the test tells the rules apart
        let mut as_flow = s2.clone();
        as_flow.nlist.drift.rule = RebuildRule::Flow;
        let other = go_on(c2.clone(), as_flow);
        let resumed = go_on(c2, s2);
        assert!(
            reference.1 > st.nlist.builds,
            "no rebuild in the 5 000 steps"
        );
        assert!(resumed == reference, "not the same bits");
        assert!(
            other != reference,
            "the flow rule gave the same bits: no test"
        );
    }

    #[test]
    fn every_flipped_bit_and_truncation_is_refused() {
        let (cfg, st) = sample();
        let bytes = encode(&cfg, &st);
        // every bit of the header, and bits spread over the payload and the checksum
        let n = bytes.len();
        let mut places: Vec<usize> = (0..HEADER).collect();
        places.extend((HEADER..n).step_by(97));
        places.extend(n - 4..n);
        for &k in &places {
            for bit in [0, 3, 7] {
                let mut b = bytes.clone();
                b[k] ^= 1 << bit;
                let e = decode(Path::new("x"), &b).unwrap_err().to_string();
                // the checksum is checked before the versions: damage is named as such
                assert!(
                    e.contains("damaged") || (k < 8 && e.contains("magic")),
                    "byte {k} bit {bit}: {e}"
                );
            }
        }
        for len in [0, 7, HEADER, n / 2, n - 1] {
            assert!(
                decode(Path::new("x"), &bytes[..len]).is_err(),
                "truncated to {len}"
            );
        }
    }

    #[test]
    fn another_version_or_engine_is_refused_by_name() {
        let (cfg, st) = sample();
        let reseal = |b: &mut Vec<u8>| {
            let end = b.len() - 4;
            let crc = crc32fast::hash(&b[..end]);
            b[end..].copy_from_slice(&crc.to_le_bytes());
        };
        // another format version, with a valid checksum
        let mut b = encode(&cfg, &st);
        b[8..12].copy_from_slice(&1u32.to_le_bytes());
        reseal(&mut b);
        let e = decode(Path::new("x"), &b).unwrap_err().to_string();
        assert!(
            e.contains("format version 1") && !e.contains("damaged"),
            "{e}"
        );
        // ... and without one: damaged, and the other version is mentioned
        let mut b = encode(&cfg, &st);
        b[8..12].copy_from_slice(&1u32.to_le_bytes());
        let e = decode(Path::new("x"), &b).unwrap_err().to_string();
        assert!(
            e.contains("damaged") && e.contains("format version 1"),
            "{e}"
        );
        // another engine, with a valid checksum
        let mut b = encode(&cfg, &st);
        b[12..16].copy_from_slice(&(crate::setup::chute::ENGINE_BITS_VERSION + 1).to_le_bytes());
        reseal(&mut b);
        let e = decode(Path::new("x"), &b).unwrap_err().to_string();
        assert!(e.contains("engine bits version"), "{e}");
    }

    /// Bytes after the state inside a well-sealed payload are refused, not ignored.
    #[test]
    fn trailing_bytes_after_the_state_are_refused() {
        let (cfg, st) = sample();
        let b = encode(&cfg, &st);
        let n = u64::from_le_bytes(b[16..24].try_into().unwrap()) as usize;
        let mut c = b[..HEADER + n].to_vec();
        c.extend_from_slice(&[0, 0, 0]);
        c[16..24].copy_from_slice(&((n + 3) as u64).to_le_bytes());
        let crc = crc32fast::hash(&c);
        c.extend_from_slice(&crc.to_le_bytes());
        let e = decode(Path::new("x"), &c).unwrap_err().to_string();
        assert!(e.contains("3 bytes after the state"), "{e}");
    }

    #[test]
    fn an_edited_config_copy_is_refused() {
        let (cfg, st) = sample();
        let dir = tempfile::tempdir().unwrap();
        save(dir.path(), &cfg, &st).unwrap();
        assert!(load(dir.path()).is_ok());
        let p = dir.path().join("config.toml");
        let t = std::fs::read_to_string(&p).unwrap();
        std::fs::write(&p, t.replace("angle_deg = 24.0", "angle_deg = 25.0")).unwrap();
        let e = load(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("differs from the configuration inside state.bin"),
            "{e}"
        );
    }
}
