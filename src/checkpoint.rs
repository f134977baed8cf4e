//! Checkpoints: the complete solver state (bodies, spheres, neighbour list with contact springs,
//! forces of the last evaluation, step count) plus the configuration, so that a resumed run
//! continues bit-identically.
//!
//! A checkpoint directory holds `config.toml` and `state.bin` (bincode). Files are written to a
//! temporary name and renamed, so a crash while writing leaves the previous checkpoint intact.

use crate::config::{Config, ConfigError};
use crate::solver::SolverState;
use std::io::{BufReader, BufWriter, Write};
use std::path::Path;

/// Magic and version at the head of `state.bin`.
const MAGIC: &[u8; 8] = b"GFCKPT01";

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

/// Write `state` and `cfg` into `dir` (created if needed).
pub fn save(dir: &Path, cfg: &Config, state: &SolverState) -> Result<(), CheckpointError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let cpath = dir.join("config.toml");
    let tmp = dir.join("config.toml.tmp");
    std::fs::write(&tmp, cfg.to_toml()).map_err(io(&tmp))?;
    std::fs::rename(&tmp, &cpath).map_err(io(&cpath))?;
    let spath = dir.join("state.bin");
    let tmp = dir.join("state.bin.tmp");
    {
        let f = std::fs::File::create(&tmp).map_err(io(&tmp))?;
        let mut w = BufWriter::new(f);
        w.write_all(MAGIC).map_err(io(&tmp))?;
        bincode::serialize_into(&mut w, state).map_err(|e| CheckpointError::Format {
            path: tmp.display().to_string(),
            msg: e.to_string(),
        })?;
        let f = w.into_inner().map_err(|e| io(&tmp)(e.into_error()))?;
        f.sync_all().map_err(io(&tmp))?;
    }
    std::fs::rename(&tmp, &spath).map_err(io(&spath))?;
    Ok(())
}

/// Read a checkpoint directory.
pub fn load(dir: &Path) -> Result<(Config, SolverState), CheckpointError> {
    let cfg = Config::from_file(&dir.join("config.toml"))?;
    let spath = dir.join("state.bin");
    let f = std::fs::File::open(&spath).map_err(io(&spath))?;
    let mut r = BufReader::new(f);
    let mut magic = [0u8; 8];
    std::io::Read::read_exact(&mut r, &mut magic).map_err(io(&spath))?;
    if &magic != MAGIC {
        return Err(CheckpointError::Format {
            path: spath.display().to_string(),
            msg: "not a granflow checkpoint (bad magic or version)".into(),
        });
    }
    let state: SolverState =
        bincode::deserialize_from(&mut r).map_err(|e| CheckpointError::Format {
            path: spath.display().to_string(),
            msg: format!("corrupt state: {e}"),
        })?;
    Ok((cfg, state))
}
