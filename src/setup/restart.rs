//! A new run from a saved state (`init.mode = "checkpoint"`), as LAMMPS's `read_restart`
//! followed by new fixes: the bodies, the base, the velocities and the contact springs of a
//! run's or a study stage's checkpoint, continued at the new configuration's angle, contact
//! law, time step and outputs, with the time counted from 0.
//!
//! The species, the box and the base are the checkpoint's: its bodies are made of them. A
//! configuration may leave them out; `[[species]]` other than the built-in default's, and
//! `chute.lx`, `lz`, `base`, `base_thickness`, `base_lambda`, `base_diameter` and `base_seed`
//! other than their defaults, must be the checkpoint's (anything else is refused, naming the
//! field). A value equal to the default cannot be told from one left out: it is replaced by the
//! checkpoint's. The merged configuration is what the run writes to its
//! `config.toml` and what `granflow check` prints.

use std::path::{Path, PathBuf};

use crate::config::{ChuteConfig, Config, ConfigError, InitMode};
use crate::engine::solver::SolverState;
use crate::setup::checkpoint::{self, CheckpointError};

/// Why a checkpoint start cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("init.checkpoint = {path:?}: {source}")]
    Checkpoint {
        path: String,
        source: CheckpointError,
    },
}

/// The checkpoint directory `init.checkpoint` names: the path itself, or its `checkpoint/`
/// (a run or stage directory was given).
pub fn checkpoint_dir(given: &str) -> PathBuf {
    let p = Path::new(given);
    let inner = p.join("checkpoint");
    if inner.join("state.bin").is_file() {
        inner
    } else {
        p.to_path_buf()
    }
}

/// `cfg` with its species, box and base taken from the checkpoint it starts from (unchanged
/// when `init.mode` is not "checkpoint"); validated.
pub fn resolved(cfg: Config) -> Result<Config, StartError> {
    if cfg.init.mode != InitMode::Checkpoint {
        return Ok(cfg);
    }
    Ok(start_state(cfg)?.0)
}

/// The merged configuration and the saved state, its step count reset to 0, of a checkpoint
/// start (`init.mode = "checkpoint"`). The neighbour list takes the new configuration's skin
/// at its first build (which carries the springs over).
pub fn start_state(mut cfg: Config) -> Result<(Config, SolverState), StartError> {
    if cfg.init.checkpoint.is_empty() {
        cfg.validate()?; // names init.checkpoint
    }
    // absolute, so that the run's config.toml names the same state wherever it is read from
    let given = Path::new(&cfg.init.checkpoint);
    if given.is_relative() {
        if let Ok(full) = std::path::absolute(given) {
            cfg.init.checkpoint = full.display().to_string();
        }
    }
    let dir = checkpoint_dir(&cfg.init.checkpoint);
    let (saved, mut st) = checkpoint::load(&dir).map_err(|source| StartError::Checkpoint {
        path: cfg.init.checkpoint.clone(),
        source,
    })?;
    let merged = merge(cfg, &saved)?;
    // without the data-file check: a base read from a LAMMPS data file is in the state, and the
    // file may have moved since
    merged.validate_resumed()?;
    st.step = 0;
    st.nlist.skin = merged.neighbor.skin;
    Ok((merged, st))
}

/// Whether two states hold the same bodies in the same places with the same velocities, bit
/// for bit: a checkpoint start resumed at its step 0 is made again from its source, which must
/// still be the state it started from.
pub fn same_bodies(a: &SolverState, b: &SolverState) -> bool {
    let (x, y) = (&a.sys.bodies, &b.sys.bodies);
    x.id == y.id && x.x == y.x && x.q == y.q && x.v == y.v && x.l == y.l
}

/// `cfg` with the species and the chute's geometry of `saved` (the configuration the state was
/// written with); refused where `cfg` gives them otherwise (a value other than its default).
fn merge(mut cfg: Config, saved: &Config) -> Result<Config, StartError> {
    let given = cfg.species != crate::config::default_species();
    if given && cfg.species != saved.species {
        return Err(ConfigError::Invalid(format!(
            "[[species]] differ from those of the checkpoint {:?} (its bodies are made of them); \
             leave [[species]] out to take the checkpoint's: {}",
            cfg.init.checkpoint,
            species_line(saved)
        ))
        .into());
    }
    let (mine, theirs, def) = (&cfg.chute, &saved.chute, ChuteConfig::default());
    for (field, given, theirs, def) in [
        ("chute.lx", mine.lx, theirs.lx, def.lx),
        ("chute.lz", mine.lz, theirs.lz, def.lz),
        (
            "chute.base_thickness",
            mine.base_thickness,
            theirs.base_thickness,
            def.base_thickness,
        ),
        (
            "chute.base_lambda",
            mine.base_lambda,
            theirs.base_lambda,
            def.base_lambda,
        ),
        (
            "chute.base_diameter",
            mine.base_diameter,
            theirs.base_diameter,
            def.base_diameter,
        ),
        (
            "chute.base_seed",
            mine.base_seed as f64,
            theirs.base_seed as f64,
            def.base_seed as f64,
        ),
    ] {
        if given != theirs && given != def {
            return Err(crate::config::range_err(
                field,
                given,
                &format!("the checkpoint's, {theirs} (or leave it out)"),
            )
            .into());
        }
    }
    if mine.base != theirs.base && mine.base != def.base {
        return Err(crate::config::range_err(
            "chute.base",
            format!("{:?}", mine.base),
            &format!("the checkpoint's, {:?} (or leave it out)", theirs.base),
        )
        .into());
    }
    cfg.species = saved.species.clone();
    let (mine, theirs) = (&mut cfg.chute, &saved.chute);
    mine.lx = theirs.lx;
    mine.lz = theirs.lz;
    mine.base = theirs.base;
    mine.base_thickness = theirs.base_thickness;
    mine.base_lambda = theirs.base_lambda;
    mine.base_diameter = theirs.base_diameter;
    mine.base_seed = theirs.base_seed;
    // (the base cache is not read: the base is in the state)
    mine.base_cache = theirs.base_cache.clone();
    cfg.init.data_file = saved.init.data_file.clone();
    Ok(cfg)
}

/// The species of `cfg` in a line: `A: 1470 sphere d = 1, B: ...`.
fn species_line(cfg: &Config) -> String {
    cfg.species
        .iter()
        .map(|s| {
            format!(
                "{}: {} {:?} d = {} lambda = {}",
                s.name, s.count, s.shape, s.diameter, s.lambda
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}
