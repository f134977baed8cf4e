#![allow(dead_code)]
//! Small systems built by hand for the physics tests.

use granflow::config::{BaseKind, Config, SpeciesConfig};
use granflow::engine::solver::Solver;
use granflow::engine::state::{SimBox, System};
use granflow::geometry::body::Species;
use granflow::geometry::shape::ClumpTemplate;

/// The base cache of one test: inside that test's own temporary directory, so that every test
/// pours its base cold, as on a fresh machine, whatever ran before it.
pub fn test_cache(dir: &std::path::Path) -> String {
    dir.join("base-cache").display().to_string()
}

/// Whether `python3` can import `modules`. Where it cannot, a check that needs them is skipped
/// with a note, unless `GRANFLOW_REQUIRE_READERS=1` (set by `.ci/run`, which installs them): then
/// their absence fails the test.
pub fn python_has(modules: &[&str]) -> bool {
    let ok = std::process::Command::new("python3")
        .arg("-c")
        .arg(format!("import {}", modules.join(", ")))
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        let required = std::env::var("GRANFLOW_REQUIRE_READERS").is_ok_and(|v| v == "1");
        assert!(
            !required,
            "GRANFLOW_REQUIRE_READERS=1 but python3 cannot import {modules:?}"
        );
        eprintln!(
            "note: skipping the independent Python check (python3 cannot import {modules:?}; \
             the pip line of .ci/run installs them)"
        );
    }
    ok
}

/// 150 unit spheres and 100 dumbbells (λ = 1.4, d = 0.86) on the default bumpy base in a
/// 6 × 6 box, `duration` time units, the base cached in `dir` (poured cold by each test).
pub fn small_mixture(dir: &std::path::Path, duration: f64) -> Config {
    let mut cfg = Config::default();
    cfg.chute.base_cache = test_cache(dir);
    cfg.chute.lx = 6.0;
    cfg.chute.lz = 6.0;
    cfg.run.duration = duration;
    cfg.species = vec![
        SpeciesConfig::sphere("A", 1.0, 150),
        SpeciesConfig::dumbbell("B", 0.86, 1.4, 100),
    ];
    cfg
}

/// `cfg` written as `dir/config.toml`; its path.
pub fn write_config(dir: &std::path::Path, cfg: &Config) -> std::path::PathBuf {
    let toml = dir.join("config.toml");
    std::fs::write(&toml, cfg.to_toml()).unwrap();
    toml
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
