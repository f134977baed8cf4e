#![allow(dead_code)]
//! Small systems built by hand for the physics tests.

use granflow::body::Species;
use granflow::config::{BaseKind, Config, SpeciesConfig};
use granflow::shape::ClumpTemplate;
use granflow::solver::Solver;
use granflow::state::{SimBox, System};

/// Where the tests cache their bumpy bases (shared by all test binaries, per machine).
pub fn test_cache() -> String {
    std::env::temp_dir()
        .join("granflow-test-cache")
        .display()
        .to_string()
}

pub fn sphere_species(name: &str, d: f64) -> SpeciesConfig {
    SpeciesConfig::sphere(name, d, 0)
}

pub fn dumbbell_species(name: &str, d: f64, lambda: f64) -> SpeciesConfig {
    SpeciesConfig::dumbbell(name, d, lambda, 0)
}

/// A config with no base, no gravity and no plate, in a `l` × `l` box.
pub fn empty_config(species: Vec<SpeciesConfig>, l: f64) -> Config {
    let mut cfg = Config {
        species,
        ..Default::default()
    };
    cfg.chute.base = BaseKind::Flat;
    cfg.chute.wall = false;
    cfg.chute.gravity = 0.0;
    cfg.chute.lx = l;
    cfg.chute.lz = l;
    cfg
}

/// The species of `cfg`, plus a frozen unit sphere species (last).
pub fn system_with_frozen(cfg: &Config, frozen_d: f64) -> System {
    let mut sp: Vec<Species> = cfg
        .species
        .iter()
        .map(|s| Species::from_config(s).unwrap())
        .collect();
    sp.push(
        Species::from_template(
            "frozen",
            ClumpTemplate::sphere(frozen_d),
            6.0 / std::f64::consts::PI,
            true,
            frozen_d,
        )
        .unwrap(),
    );
    System::new(
        sp,
        SimBox {
            lx: cfg.chute.lx,
            lz: cfg.chute.lz,
        },
    )
}

pub fn run(solver: &mut Solver, steps: u64) {
    for _ in 0..steps {
        solver.step().unwrap();
    }
}
