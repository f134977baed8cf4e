//! The run configuration: a TOML file whose every field has a unit, a default from the paper and an
//! allowed range. Unknown fields are refused; [`Config::validate`] checks every range and names the
//! field in its message before anything runs.
//!
//! Units throughout: length d (unit-sphere diameter), mass m (unit-sphere mass), time √(d/g),
//! force mg.

pub mod analysis;

use serde::{Deserialize, Serialize};
use std::path::Path;

/// A configuration error: which field, what it holds, what is allowed.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("config field `{field}` = {value} is out of range: allowed {allowed}")]
    Range {
        field: String,
        value: String,
        allowed: String,
    },
    #[error("config: {0}")]
    Parse(String),
    #[error("config file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("config: {0}")]
    Invalid(String),
}

pub(crate) fn range_err(field: &str, value: impl std::fmt::Display, allowed: &str) -> ConfigError {
    ConfigError::Range {
        field: field.to_string(),
        value: value.to_string(),
        allowed: allowed.to_string(),
    }
}

/// How the normal damping coefficient of a contact is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DampingMode {
    /// γ_n computed for every pair of body masses so that every pair has restitution `e`
    /// (docs/physics.md §1.2: γ_n = 2√(k_n/m_eff)(−ln e)/√(π² + ln² e)).
    Restitution,
    /// One fixed γ_n for every pair (Silbert's 50, or 51.4275 as in the LAMMPS decks);
    /// the restitution then depends on m_eff.
    FixedGamma,
}

/// `[contact]`: the L3 linear spring-dashpot + tangential history + Coulomb law.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactConfig {
    /// Normal stiffness k_n [mg/d]. Default 2e5.
    pub kn: f64,
    /// Tangential stiffness as a fraction of k_n. Default 2/7.
    pub kt_over_kn: f64,
    /// Coulomb friction coefficient μ_p. Default 0.5.
    pub friction: f64,
    /// Normal coefficient of restitution e, used when `damping = "restitution"`. Default 0.88.
    pub restitution: f64,
    /// "restitution" (default) or "fixed_gamma".
    pub damping: DampingMode,
    /// γ_n [√(g/d)] used when `damping = "fixed_gamma"`. Default 50 (Silbert).
    pub gamma_n: f64,
    /// Tangential damping γ_t [√(g/d)]. 0 in L3.
    pub gamma_t: f64,
}

impl Default for ContactConfig {
    fn default() -> Self {
        ContactConfig {
            kn: 2.0e5,
            kt_over_kn: 2.0 / 7.0,
            friction: 0.5,
            restitution: 0.88,
            damping: DampingMode::Restitution,
            gamma_n: 50.0,
            gamma_t: 0.0,
        }
    }
}

/// The shape of a species.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeKind {
    Sphere,
    Dumbbell,
    Clump,
}

/// `[[species]]`: one kind of body and how many of it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeciesConfig {
    /// A name used in outputs.
    pub name: String,
    /// "sphere", "dumbbell" or "clump".
    #[serde(default = "default_shape")]
    pub shape: ShapeKind,
    /// Component sphere diameter [d]. Default 1.
    #[serde(default = "one")]
    pub diameter: f64,
    /// Dumbbell aspect ratio λ = (length)/d ≥ 1; centres (λ−1)d apart. Default 1.
    #[serde(default = "one")]
    pub lambda: f64,
    /// For `shape = "clump"`: component spheres as [x, y, z, diameter] in the template frame [d].
    #[serde(default)]
    pub components: Vec<[f64; 4]>,
    /// Number of bodies.
    #[serde(default)]
    pub count: usize,
    /// Material density ρ_p [m/d³]. Default 6/π (unit sphere of unit mass).
    #[serde(default = "default_density")]
    pub density: f64,
}

impl SpeciesConfig {
    /// `count` spheres of diameter `d` and density 6/π.
    pub fn sphere(name: &str, d: f64, count: usize) -> SpeciesConfig {
        SpeciesConfig {
            name: name.into(),
            shape: ShapeKind::Sphere,
            diameter: d,
            lambda: 1.0,
            components: vec![],
            count,
            density: default_density(),
        }
    }

    /// `count` dumbbells of component diameter `d` and aspect ratio `lambda`, density 6/π.
    pub fn dumbbell(name: &str, d: f64, lambda: f64, count: usize) -> SpeciesConfig {
        SpeciesConfig {
            shape: ShapeKind::Dumbbell,
            lambda,
            ..SpeciesConfig::sphere(name, d, count)
        }
    }
}

fn default_shape() -> ShapeKind {
    ShapeKind::Sphere
}
fn one() -> f64 {
    1.0
}
fn default_density() -> f64 {
    6.0 / std::f64::consts::PI
}

/// What the chute's bottom is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BaseKind {
    /// A frozen slice of a poured random packing of near-spherical dumbbells, on a flat plate.
    Bumpy,
    /// Only the flat frictional plate at y = 0.
    Flat,
    /// The frozen bodies (type 1) of `init.data_file` (a LAMMPS data file).
    Lammps,
}

/// `[chute]`: box, inclination and base.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChuteConfig {
    /// Inclination β [degrees]; gravity is g(sin β, −cos β, 0).
    pub angle_deg: f64,
    /// Gravitational acceleration g [g]. Default 1.
    pub gravity: f64,
    /// Periodic length along the flow, x [d]. Default 20.
    pub lx: f64,
    /// Periodic length along the vorticity, z [d]. Default 20.
    pub lz: f64,
    /// "bumpy" (default), "flat" or "lammps".
    pub base: BaseKind,
    /// Thickness of the frozen slice [d]. Default 1.2.
    pub base_thickness: f64,
    /// Aspect ratio of the base's near-spherical dumbbells. Default 1.0005.
    pub base_lambda: f64,
    /// Component diameter of the base bodies [d]. Default 1.
    pub base_diameter: f64,
    /// Seed of the base pour.
    pub base_seed: u64,
    /// Directory where generated bases are cached.
    pub base_cache: String,
    /// A mobile body whose centre rises above this height [d] is an error. Default 500.
    pub escape_height: f64,
    /// Whether the flat plate at y = 0 exerts contact forces (the same law). Default true.
    pub wall: bool,
}

impl Default for ChuteConfig {
    fn default() -> Self {
        ChuteConfig {
            angle_deg: 24.0,
            gravity: 1.0,
            lx: 20.0,
            lz: 20.0,
            base: BaseKind::Bumpy,
            base_thickness: 1.2,
            base_lambda: 1.0005,
            base_diameter: 1.0,
            base_seed: 2001,
            base_cache: "runs/cache".to_string(),
            escape_height: 500.0,
            wall: true,
        }
    }
}

/// How the species are arranged on the starting lattice.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Arrangement {
    /// Species shuffled at random over the lattice sites.
    Random,
    /// Alternating horizontal layers of the species (homogeneous protocol); with unequal
    /// numbers the layers of the fewer species are spread evenly over the height.
    AlternatingLayers,
    /// The species in turn from the bottom up (normally graded protocol, EV: A below).
    Graded,
    /// The species in reverse order from the bottom up (graded, the last species below: VV
    /// and SS put B in the lower half).
    GradedReversed,
}

/// How the starting state is made.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitMode {
    /// Bodies on a simple-cubic lattice above the base with random velocities.
    Lattice,
    /// Read bodies from a LAMMPS data file (atom_style sphere).
    Lammps,
    /// The state a run or study stage saved (`init.checkpoint`): its bodies, base, velocities
    /// and contact springs, continued as a new run (time from 0) at this configuration's angle,
    /// contact law and outputs; the species and the box are the checkpoint's
    /// (`crate::setup::restart`).
    Checkpoint,
}

/// `[init]`: the starting state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitConfig {
    /// "lattice" (default), "lammps" or "checkpoint".
    pub mode: InitMode,
    /// "random", "alternating_layers", "graded" or "graded_reversed".
    pub arrangement: Arrangement,
    /// Lattice spacing as a multiple of the largest body's bounding diameter. Default 1.05.
    pub spacing: f64,
    /// Highest lattice site [d]; more bodies than fit below it is an error. Default 400.
    pub max_height: f64,
    /// Initial velocities uniform in [−a, a]³ [√(gd)]. Default 0.5.
    pub velocity_amplitude: f64,
    /// LAMMPS data file for `mode = "lammps"` or `chute.base = "lammps"`.
    pub data_file: String,
    /// In the data file, consecutive ids of moving atoms form dumbbells (pairs). Default false.
    pub pair_bodies: bool,
    /// For `mode = "checkpoint"`: a run or study-stage directory, or its `checkpoint/`
    /// directory, whose saved state starts this run. Left out of the written configuration
    /// when empty, so that every other configuration (and the base cache's key, which hashes
    /// one) reads as before.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub checkpoint: String,
}

impl Default for InitConfig {
    fn default() -> Self {
        InitConfig {
            mode: InitMode::Lattice,
            arrangement: Arrangement::Random,
            spacing: 1.05,
            max_height: 400.0,
            velocity_amplitude: 0.5,
            data_file: String::new(),
            pair_bodies: false,
            checkpoint: String::new(),
        }
    }
}

/// `[run]`: time stepping and outputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Time step [√(d/g)]. Default 1e-4.
    pub dt: f64,
    /// Simulated duration [√(d/g)]. Default 5.
    pub duration: f64,
    /// Seed of every random choice of the run (lattice, velocities, orientations).
    pub seed: u64,
    /// Publish a frame every this many steps. Default 100.
    pub sample_every: u64,
    /// Write a checkpoint every this many steps (0: only at the end). Default 100000.
    pub checkpoint_every: u64,
    /// Also write a checkpoint at the first thermo step once this much wall time [s] has passed
    /// since the last one
    /// (0: never by wall time). Default 600. A new run also checkpoints its first step, so a
    /// crash or kill at any moment leaves a state to resume from.
    pub checkpoint_wall_s: f64,
    /// Thermo line (energy.csv) every this many steps. Default 1000.
    pub thermo_every: u64,
    /// Stop when a contact overlap exceeds this fraction of the smaller diameter. Default 0.1.
    pub max_overlap: f64,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            dt: 1.0e-4,
            duration: 5.0,
            seed: 1,
            sample_every: 100,
            checkpoint_every: 100_000,
            checkpoint_wall_s: 600.0,
            thermo_every: 1000,
            max_overlap: 0.1,
        }
    }
}

/// `[neighbor]`: Verlet lists.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NeighborConfig {
    /// Verlet skin [d]: pairs closer than R_i + R_j + skin are listed. Default 0.1 (measured
    /// with the flow rule: README, Speed).
    pub skin: f64,
    /// Re-sort bodies by cell every this many list rebuilds (0: never). Default 10.
    pub sort_every: u64,
    /// When the list is rebuilt: `"flow"` (default) when a pair could have closed the skin,
    /// from each sphere's displacement against the mean flow profile and its shear; or
    /// `"displacement"`, when a sphere has moved skin/2 (LAMMPS's `neigh_modify check yes`).
    /// Both keep the list exact; see `engine::rebuild`.
    pub rebuild: RebuildRule,
}

impl Default for NeighborConfig {
    fn default() -> Self {
        NeighborConfig {
            skin: 0.1,
            sort_every: 10,
            rebuild: RebuildRule::Flow,
        }
    }
}

/// `neighbor.rebuild`: the test that decides when the Verlet list is rebuilt.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RebuildRule {
    /// 2 max_k |Δx_k − u(y_k) τ x̂| + (2 R_max + skin) max|du/dy| τ ≥ skin, with u(y) the mean
    /// v_x profile at the build.
    #[default]
    Flow,
    /// max_k |Δx_k| > skin/2.
    Displacement,
}

impl RebuildRule {
    /// The rules by their names in `neighbor.rebuild`.
    pub const NAMES: [(&'static str, RebuildRule); 2] = [
        ("flow", RebuildRule::Flow),
        ("displacement", RebuildRule::Displacement),
    ];

    /// The rule's name in `neighbor.rebuild`.
    pub fn name(self) -> &'static str {
        RebuildRule::NAMES
            .iter()
            .find(|(_, r)| *r == self)
            .map_or("", |(n, _)| n)
    }

    /// The rule of a `neighbor.rebuild` name.
    pub fn from_name(name: &str) -> Option<RebuildRule> {
        RebuildRule::NAMES
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, r)| *r)
    }
}

/// A skin or rule for the Verlet list asked for on the command line (`--skin`, `--rebuild` of
/// `run`, `study` and `bench`). A new run takes it in place of its `[neighbor]`'s; a resumed run
/// changes its list at once ([`crate::engine::solver::Solver::change_list`]), as LAMMPS's
/// `neighbor` and `neigh_modify` may change between runs after `read_restart`. Both rules keep
/// the list exact, so neither changes the physics, but either changes when the list is rebuilt,
/// and so the order of the force sums and the bits.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ListChoice {
    /// Verlet skin [d].
    pub skin: Option<f64>,
    /// The rebuild rule.
    pub rebuild: Option<RebuildRule>,
}

impl ListChoice {
    /// `neighbor` with this choice's skin and rule in place of its own.
    pub fn apply(&self, neighbor: &mut NeighborConfig) {
        if let Some(s) = self.skin {
            neighbor.skin = s;
        }
        if let Some(r) = self.rebuild {
            neighbor.rebuild = r;
        }
    }

    /// Nothing is asked for.
    pub fn is_empty(&self) -> bool {
        self.skin.is_none() && self.rebuild.is_none()
    }
}

impl NeighborConfig {
    /// `[neighbor]` on its own: the skin in (0, 10] d.
    pub fn check(&self) -> Result<(), ConfigError> {
        within("neighbor.skin", self.skin, 1e-6, 10.0, "(0, 10] d")
    }
}

/// `[record]`: the MCAP trajectory recorder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// Record `trajectory.mcap` in the run directory. Default true.
    pub enabled: bool,
    /// Flush (close a chunk) every this many frames, so a killed run loses at most that many. Default 20.
    pub flush_every: u64,
    /// Write a Foxglove scene every this many frames. Default 10.
    pub viz_every: u64,
    /// zstd level 1..=19. Default 3.
    pub zstd_level: u32,
    /// Publish and record a contact record (pair, force, branch vector) with the frames, so
    /// stresses are spread along branch vectors across slabs, base contacts in full (online and
    /// in replay). Default false.
    pub contacts: bool,
    /// With `contacts`: a contact record with every this many frames (the frames whose step is a
    /// multiple of `contacts_every × run.sample_every`); the contact stress is averaged over the
    /// records. Default 1.
    pub contacts_every: u64,
}

impl Default for RecordConfig {
    fn default() -> Self {
        RecordConfig {
            enabled: true,
            flush_every: 20,
            viz_every: 10,
            zstd_level: 3,
            contacts: false,
            contacts_every: 1,
        }
    }
}

/// The whole run configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    #[serde(default)]
    pub run: RunConfig,
    #[serde(default)]
    pub contact: ContactConfig,
    #[serde(default)]
    pub chute: ChuteConfig,
    #[serde(default)]
    pub neighbor: NeighborConfig,
    #[serde(default)]
    pub init: InitConfig,
    #[serde(default)]
    pub record: RecordConfig,
    /// `[analysis]`: the measurement consumers (see `src/analysis/settings.rs`).
    #[serde(default)]
    pub analysis: analysis::AnalysisConfig,
    #[serde(default = "default_species")]
    pub species: Vec<SpeciesConfig>,
}

/// The species of the built-in default (and of a file with no `[[species]]`): 800 unit spheres.
pub(crate) fn default_species() -> Vec<SpeciesConfig> {
    vec![SpeciesConfig {
        name: "sphere".into(),
        shape: ShapeKind::Sphere,
        diameter: 1.0,
        lambda: 1.0,
        components: vec![],
        count: 800,
        density: default_density(),
    }]
}

impl Default for Config {
    /// The built-in default: a small monodisperse sphere chute (10 × 10 base, 800 spheres)
    /// at β = 24° for 5 time units.
    fn default() -> Self {
        Config {
            run: RunConfig::default(),
            contact: ContactConfig::default(),
            chute: ChuteConfig {
                lx: 10.0,
                lz: 10.0,
                ..ChuteConfig::default()
            },
            neighbor: NeighborConfig::default(),
            init: InitConfig::default(),
            record: RecordConfig::default(),
            analysis: Default::default(),
            species: default_species(),
        }
    }
}

impl Config {
    /// Parse TOML text; unknown fields are errors that name the field.
    pub fn from_toml(text: &str) -> Result<Config, ConfigError> {
        // serde_path_to_error names the field of a bad value (`species[1].count`), which the
        // TOML error alone shows only as a line of the file.
        let cfg: Config =
            serde_path_to_error::deserialize(toml::Deserializer::new(text)).map_err(|e| {
                let path = e.path().to_string();
                let inner = e.into_inner();
                if path.is_empty() || path == "." {
                    ConfigError::Parse(inner.to_string())
                } else {
                    ConfigError::Parse(format!("field `{path}`: {inner}"))
                }
            })?;
        Ok(cfg)
    }

    /// Read and parse a file.
    pub fn from_file(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Io {
            path: path.display().to_string(),
            source: e,
        })?;
        let mut cfg = Config::from_toml(&text).map_err(|e| match e {
            ConfigError::Parse(msg) => ConfigError::Parse(format!("{}: {msg}", path.display())),
            other => other,
        })?;
        // a relative data file or checkpoint is the config file's neighbour, wherever granflow
        // runs from
        for file in [&mut cfg.init.data_file, &mut cfg.init.checkpoint] {
            let given = Path::new(file.as_str());
            if !file.is_empty() && given.is_relative() {
                if let Some(dir) = path.parent() {
                    // absolute, so that the configs written from this one (a run's config.toml,
                    // a sweep's job files) name the same file wherever they are read from
                    let joined = dir.join(given);
                    let full = std::path::absolute(&joined).unwrap_or(joined);
                    *file = full.display().to_string();
                }
            }
        }
        Ok(cfg)
    }

    /// The TOML text of this configuration (every field written out).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("config serialises")
    }

    /// Number of simulation steps: round(duration / dt).
    pub fn steps(&self) -> u64 {
        (self.run.duration / self.run.dt).round() as u64
    }

    /// The range of every field on its own, and that a data file it needs exists (if `files`):
    /// the schema's part of [`Config::validate`] (in `crate::setup::validate`, which adds the checks
    /// that need the bodies, the contact law and the lattice). The message names the field and
    /// the allowed range.
    pub(crate) fn check_ranges(&self, files: bool) -> Result<(), ConfigError> {
        self.run.check_stepping()?;
        self.check_analysis()?;
        self.record.check()?;
        let r = &self.run;
        if !(r.max_overlap > 0.0 && r.max_overlap <= 1.0) {
            return Err(range_err("run.max_overlap", r.max_overlap, "(0, 1]"));
        }
        self.contact.check()?;
        self.chute.check()?;
        self.neighbor.check()?;
        self.check_init(files)?;
        self.check_species()?;
        self.check_box_and_bodies()
    }

    /// `[analysis]` on its own (its field names prefixed with `analysis.`), then that the
    /// averaging window t ≥ t_start [√(d/g)] starts before the run ends when anything averages.
    fn check_analysis(&self) -> Result<(), ConfigError> {
        self.analysis.validate().map_err(|e| match e {
            analysis::AnalysisConfigError::Range {
                field,
                value,
                allowed,
            } => ConfigError::Range {
                field: format!("analysis.{field}"),
                value,
                allowed,
            },
            other => ConfigError::Invalid(format!("[analysis]: {other}")),
        })?;
        let r = &self.run;
        let t0 = self.analysis.averaging.t_start;
        let averages = self.analysis.consumers.profiles
            || self.analysis.consumers.rotation
            || self.analysis.consumers.diffusivity;
        if averages && r.duration > 0.0 && t0 >= r.duration {
            return Err(range_err(
                "analysis.averaging.t_start",
                t0,
                &format!(
                    "below run.duration = {} (nothing would be averaged); or switch the \
                     averaging consumers off",
                    r.duration
                ),
            ));
        }
        Ok(())
    }

    /// `[init]`: lattice spacing, highest site [d] and velocity amplitude [√(gd)], and the LAMMPS
    /// data file named (and, if `files`, present) when the bodies or the base come from one.
    fn check_init(&self, files: bool) -> Result<(), ConfigError> {
        let i = &self.init;
        within("init.spacing", i.spacing, 1.0, 100.0, "[1, 100]")?;
        within("init.max_height", i.max_height, 1e-3, 1e6, "(0, 1e6] d")?;
        within(
            "init.velocity_amplitude",
            i.velocity_amplitude,
            0.0,
            100.0,
            "[0, 100] sqrt(gd)",
        )?;
        // a checkpoint start has its base in the state, whatever base it was poured on
        let needs_file = i.mode == InitMode::Lammps
            || (self.chute.base == BaseKind::Lammps && i.mode != InitMode::Checkpoint);
        if needs_file && i.data_file.is_empty() {
            return Err(ConfigError::Invalid(
                "init.data_file must name a LAMMPS data file when init.mode or chute.base is \"lammps\""
                    .into(),
            ));
        }
        if files && needs_file && !Path::new(&i.data_file).is_file() {
            return Err(ConfigError::Invalid(format!(
                "init.data_file = {:?}: no such file (a relative path is taken from the config \
                 file's folder)",
                i.data_file
            )));
        }
        if i.mode != InitMode::Checkpoint && !i.checkpoint.is_empty() {
            return Err(ConfigError::Invalid(format!(
                "init.checkpoint = {:?} is given but init.mode is not \"checkpoint\" (set \
                 init.mode = \"checkpoint\" to start from it)",
                i.checkpoint
            )));
        }
        if i.mode == InitMode::Checkpoint && i.checkpoint.is_empty() {
            return Err(ConfigError::Invalid(
                "init.checkpoint must name a run or stage directory (or its checkpoint/) when \
                 init.mode is \"checkpoint\""
                    .into(),
            ));
        }
        Ok(())
    }

    /// `[[species]]`: 1 to 255 species, each checked on its own ([`SpeciesConfig::check`]) and
    /// named unlike the species before it.
    fn check_species(&self) -> Result<(), ConfigError> {
        if self.species.is_empty() {
            return Err(ConfigError::Invalid(
                "at least one [[species]] is required".into(),
            ));
        }
        if self.species.len() > 255 {
            return Err(range_err("species", self.species.len(), "1 to 255 species"));
        }
        for (k, s) in self.species.iter().enumerate() {
            s.check(k, &self.species[..k])?;
        }
        Ok(())
    }

    /// The box and the body count together: chute area lx·lz at most [`MAX_AREA`] d², and on a
    /// lattice at least one body.
    fn check_box_and_bodies(&self) -> Result<(), ConfigError> {
        let ch = &self.chute;
        if ch.lx * ch.lz > MAX_AREA {
            return Err(range_err(
                "chute.lx",
                ch.lx,
                &format!(
                    "chute.lx x chute.lz at most {MAX_AREA:e} d^2 (here {})",
                    ch.lx * ch.lz
                ),
            ));
        }
        if self.init.mode == InitMode::Lattice && self.species.iter().all(|s| s.count == 0) {
            return Err(ConfigError::Invalid(
                "no bodies: every [[species]] has count = 0".into(),
            ));
        }
        Ok(())
    }
}

impl RunConfig {
    /// `[run]` time stepping and output intervals: dt > 0 and 0 ≤ duration [√(d/g)] with
    /// duration / dt ≤ [`MAX_STEPS`], intervals ≥ 1 step, and a wall-clock checkpoint interval
    /// ≥ 0 s.
    fn check_stepping(&self) -> Result<(), ConfigError> {
        pos("run.dt", self.dt)?;
        non_negative("run.duration", self.duration)?;
        if self.duration / self.dt > MAX_STEPS {
            return Err(range_err(
                "run.duration",
                self.duration,
                &format!(
                    "[0, {:.3e}] (at most {MAX_STEPS:e} steps of run.dt = {})",
                    MAX_STEPS * self.dt,
                    self.dt
                ),
            ));
        }
        at_least_one("run.sample_every", self.sample_every)?;
        at_least_one("run.thermo_every", self.thermo_every)?;
        if !(self.checkpoint_wall_s.is_finite() && self.checkpoint_wall_s >= 0.0) {
            return Err(range_err(
                "run.checkpoint_wall_s",
                self.checkpoint_wall_s,
                "[0, inf) seconds",
            ));
        }
        Ok(())
    }
}

impl RecordConfig {
    /// `[record]`: flush, contact and scene intervals ≥ 1 frame, zstd level 1 to 19.
    fn check(&self) -> Result<(), ConfigError> {
        at_least_one("record.flush_every", self.flush_every)?;
        at_least_one("record.contacts_every", self.contacts_every)?;
        at_least_one("record.viz_every", self.viz_every)?;
        if !(1..=19).contains(&self.zstd_level) {
            return Err(range_err("record.zstd_level", self.zstd_level, "1 to 19"));
        }
        Ok(())
    }
}

impl ContactConfig {
    /// `[contact]`: k_n > 0 [mg/d]; k_t/k_n, μ_p, γ_n and γ_t [√(g/d)] ≥ 0; 0 < e ≤ 1.
    fn check(&self) -> Result<(), ConfigError> {
        pos("contact.kn", self.kn)?;
        non_negative("contact.kt_over_kn", self.kt_over_kn)?;
        non_negative("contact.friction", self.friction)?;
        if !(self.restitution > 0.0 && self.restitution <= 1.0) {
            return Err(range_err("contact.restitution", self.restitution, "(0, 1]"));
        }
        non_negative("contact.gamma_n", self.gamma_n)?;
        non_negative("contact.gamma_t", self.gamma_t)
    }
}

impl ChuteConfig {
    /// `[chute]`: −90° < β < 90°, g in [0, 100], and the base's thickness, aspect ratio λ,
    /// diameter and the escape height [d] in range.
    fn check(&self) -> Result<(), ConfigError> {
        if !(self.angle_deg.is_finite() && self.angle_deg > -90.0 && self.angle_deg < 90.0) {
            return Err(range_err("chute.angle_deg", self.angle_deg, "(-90, 90)"));
        }
        within("chute.gravity", self.gravity, 0.0, 100.0, "[0, 100] g")?;
        within(
            "chute.base_thickness",
            self.base_thickness,
            1e-3,
            100.0,
            "[0.001, 100] d",
        )?;
        within(
            "chute.base_lambda",
            self.base_lambda,
            1.0,
            2.0,
            DUMBBELL_LAMBDA,
        )?;
        within(
            "chute.base_diameter",
            self.base_diameter,
            1e-3,
            1e3,
            "[0.001, 1000] d",
        )?;
        within(
            "chute.escape_height",
            self.escape_height,
            1e-3,
            1e6,
            "(0, 1e6] d",
        )
    }
}

impl SpeciesConfig {
    /// Species `k` on its own: a trimmed name other than "base" and unlike the `earlier`
    /// species', diameter [d], count, aspect ratio 1 ≤ λ ≤ 2, density [m/d³] and clump
    /// components in range.
    fn check(&self, k: usize, earlier: &[SpeciesConfig]) -> Result<(), ConfigError> {
        let f = |name: &str| format!("species[{k}].{name}");
        let name = self.name.trim();
        if name.is_empty() || name == "base" || name != self.name {
            return Err(ConfigError::Invalid(format!(
                "{} = {:?}: a species needs a name, without spaces around it, other than \
                 \"base\" (the frozen base's)",
                f("name"),
                self.name
            )));
        }
        if let Some(j) = earlier.iter().position(|o| o.name == self.name) {
            return Err(ConfigError::Invalid(format!(
                "{} = {:?} is also species[{j}].name; names must differ",
                f("name"),
                self.name
            )));
        }
        within(&f("diameter"), self.diameter, 1e-3, 1e3, "[0.001, 1000] d")?;
        if self.count > MAX_BODIES {
            return Err(range_err(&f("count"), self.count, "0 to 100000000 bodies"));
        }
        within(&f("lambda"), self.lambda, 1.0, 2.0, DUMBBELL_LAMBDA)?;
        within(&f("density"), self.density, 1e-6, 1e6, "[1e-6, 1e6] m/d^3")?;
        self.check_components(k)
    }

    /// The clump template of species `k`: at least one component for a clump, each with a
    /// diameter > 0 and centre coordinates in [−100, 100] d.
    fn check_components(&self, k: usize) -> Result<(), ConfigError> {
        if self.shape == ShapeKind::Clump && self.components.is_empty() {
            return Err(ConfigError::Invalid(format!(
                "species[{k}].components must list at least one [x, y, z, diameter] for shape = \"clump\""
            )));
        }
        for (j, c) in self.components.iter().enumerate() {
            if !(c[3].is_finite() && c[3] > 0.0) {
                return Err(range_err(
                    &format!("species[{k}].components[{j}][3] (diameter)"),
                    c[3],
                    "(0, inf)",
                ));
            }
            for (a, &x) in c[..3].iter().enumerate() {
                within(
                    &format!("species[{k}].components[{j}][{a}]"),
                    x,
                    -100.0,
                    100.0,
                    "[-100, 100] d",
                )?;
            }
        }
        Ok(())
    }
}

/// The longest box side [d] and the largest box area [d²] (4 × 10⁷ bodies at the paper's depth).
pub(crate) const MAX_SIDE: f64 = 1e4;
const MAX_AREA: f64 = 1e6;
/// The most bodies of one species.
const MAX_BODIES: usize = 100_000_000;

/// `lo ≤ v ≤ hi` (and finite), else a range error naming `field` with `allowed`.
fn within(field: &str, v: f64, lo: f64, hi: f64, allowed: &str) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(range_err(field, v, allowed))
    }
}

/// The most steps a run may have: far beyond any run (10¹² steps at 10⁸ steps/s is three hours of
/// a thousand cores), and well inside a u64 and an f64's exact integers.
const MAX_STEPS: f64 = 1e12;

/// The allowed range of a dumbbell's aspect ratio λ = length/d.
const DUMBBELL_LAMBDA: &str = "[1, 2] (a dumbbell's spheres touch up to lambda = 2)";

/// `v ≥ 0` (and finite), else a range error naming `field`.
fn non_negative(field: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(range_err(field, v, "[0, inf)"))
    }
}

/// An interval of at least one (step, frame), else a range error naming `field`.
fn at_least_one(field: &str, n: u64) -> Result<(), ConfigError> {
    if n == 0 {
        Err(range_err(field, 0, "integers >= 1"))
    } else {
        Ok(())
    }
}

/// `v > 0` (and finite), else a range error naming `field`.
fn pos(field: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(range_err(field, v, "(0, inf)"))
    }
}
