//! The chute: box, base and starting state.
//!
//! The base is a frozen slice, `chute.base_thickness` thick, of a random packing of near-spherical
//! dumbbells (λ = `chute.base_lambda`), poured onto the flat plate under gravity normal to it,
//! settled, cut at a height away from the plate's layering and shifted to 0 ≤ y < thickness. It is
//! fixed by its parameters and `chute.base_seed`, and cached under `chute.base_cache`.
//! Bases and whole states can also come from a LAMMPS data file.

use crate::config::{Arrangement, BaseKind, Config, InitMode, ShapeKind, SpeciesConfig};
use crate::engine::solver::{Solver, SolverError};
use crate::engine::state::{SimBox, System};
use crate::geometry::body::Species;
use crate::geometry::shape::{ClumpTemplate, ShapeError};
use crate::setup::lammps_data::{DataError, DataFile};
use crate::support::rng::Rng;
use crate::support::vec3::{self, V3};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ChuteError {
    #[error(transparent)]
    Shape(#[from] ShapeError),
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Solver(#[from] SolverError),
    #[error("{0}")]
    Invalid(String),
    #[error("base cache {path}: {msg}")]
    Cache { path: String, msg: String },
}

/// Height below which the pour is cut away from the base slice [d].
const BASE_CUT: f64 = 3.0;

/// One frozen base body: centre and orientation.
pub type BaseBody = (V3, [f64; 4]);

/// The species of the configuration plus the frozen base species (last).
pub fn species_of(cfg: &Config, base_diameter: f64) -> Result<Vec<Species>, ChuteError> {
    let mut species = Vec::new();
    for s in &cfg.species {
        species.push(Species::from_config(s)?);
    }
    let ch = &cfg.chute;
    let base = match ch.base {
        BaseKind::Lammps => Species::from_template(
            "base",
            ClumpTemplate::sphere(base_diameter),
            6.0 / std::f64::consts::PI,
            true,
            base_diameter,
        )?,
        _ => Species::from_template(
            "base",
            ClumpTemplate::dumbbell(ch.base_diameter, ch.base_lambda),
            6.0 / std::f64::consts::PI,
            true,
            crate::geometry::shape::geometric_diameter(ch.base_diameter, ch.base_lambda),
        )?,
    };
    species.push(base);
    Ok(species)
}

/// Build the starting system of a configuration (base + mobile bodies).
pub fn build_system(cfg: &Config) -> Result<System, ChuteError> {
    let sim_box = SimBox {
        lx: cfg.chute.lx,
        lz: cfg.chute.lz,
    };
    let data = if cfg.init.mode == InitMode::Lammps || cfg.chute.base == BaseKind::Lammps {
        Some(DataFile::read(Path::new(&cfg.init.data_file))?)
    } else {
        None
    };
    if let Some(d) = &data {
        let (lx, lz) = (d.hi[0] - d.lo[0], d.hi[2] - d.lo[2]);
        if (lx - sim_box.lx).abs() > 1e-9 || (lz - sim_box.lz).abs() > 1e-9 {
            return Err(ChuteError::Invalid(format!(
                "chute.lx, chute.lz = {}, {} but {} has a {lx} x {lz} box",
                sim_box.lx, sim_box.lz, cfg.init.data_file
            )));
        }
    }
    let base_d = data
        .as_ref()
        .and_then(|d| d.atoms.iter().find(|a| a.kind == 1).map(|a| a.diameter))
        .unwrap_or(1.0);
    let species = species_of(cfg, base_d)?;
    let base_sp = (species.len() - 1) as u16;
    let mut sys = System::new(species, sim_box);
    // base
    match cfg.chute.base {
        BaseKind::Flat => {}
        BaseKind::Bumpy => {
            for (x, q) in bumpy_base(cfg)? {
                sys.add_body(base_sp, x, q, [0.0; 3], [0.0; 3]);
            }
        }
        BaseKind::Lammps => {
            let d = data.as_ref().expect("data file read");
            for a in d.atoms.iter().filter(|a| a.kind == 1) {
                let x = wrap_xz(a.x, &sim_box);
                sys.add_body(base_sp, x, [1.0, 0.0, 0.0, 0.0], [0.0; 3], [0.0; 3]);
            }
        }
    }
    // mobile bodies
    match cfg.init.mode {
        InitMode::Lattice => place_lattice(cfg, &mut sys)?,
        InitMode::Lammps => {
            let d = data.as_ref().expect("data file read");
            place_from_data(cfg, d, &mut sys)?
        }
        InitMode::Checkpoint => {
            return Err(ChuteError::Invalid(
                "init.mode = \"checkpoint\": the state is the checkpoint's \
                 (setup::restart::start_state), not a new system"
                    .into(),
            ))
        }
    }
    Ok(sys)
}

fn wrap_xz(x: V3, b: &SimBox) -> V3 {
    [x[0].rem_euclid(b.lx), x[1], x[2].rem_euclid(b.lz)]
}

/// Highest point of the base (top of its spheres), or 0 for a flat plate [d].
pub fn base_top(sys: &System) -> f64 {
    let mut top: f64 = 0.0;
    for (p, k) in sys.spheres.pos.iter().zip(&sys.spheres.kin) {
        if k.frozen != 0 {
            top = top.max(p.x[1] + p.r);
        }
    }
    top
}

/// The starting lattice: spacing a [d], sites per layer along x and z, height of the first layer.
pub struct Lattice {
    pub a: f64,
    pub nx: usize,
    pub nz: usize,
    pub y0: f64,
}

/// The lattice for `species` (mobile ones first) above a base whose top is at `base_top`, checked
/// against the box and `init.max_height`.
pub fn lattice(cfg: &Config, species: &[Species], base_top: f64) -> Result<Lattice, ChuteError> {
    let total: usize = cfg.species.iter().map(|s| s.count).sum();
    let bound = (0..cfg.species.len())
        .map(|k| 2.0 * species[k].bounding_radius())
        .fold(0.0, f64::max);
    let a = cfg.init.spacing * bound;
    let nx = (cfg.chute.lx / a).floor() as usize;
    let nz = (cfg.chute.lz / a).floor() as usize;
    if nx == 0 || nz == 0 {
        return Err(ChuteError::Invalid(format!(
            "chute.lx x chute.lz = {} x {} cannot hold a lattice site of spacing {a:.3} (init.spacing x body size)",
            cfg.chute.lx, cfg.chute.lz
        )));
    }
    let per_layer = nx * nz;
    let layers = total.div_ceil(per_layer);
    let y0 = base_top + 0.5 * a + 0.05;
    let top = y0 + (layers.max(1) - 1) as f64 * a;
    if top > cfg.init.max_height {
        return Err(ChuteError::Invalid(format!(
            "more bodies than fit: {total} bodies need {layers} lattice layers up to y = {top:.2}, above init.max_height = {} (allowed: at most {} bodies)",
            cfg.init.max_height,
            per_layer * (((cfg.init.max_height - y0) / a).floor().max(-1.0) + 1.0) as usize
        )));
    }
    Ok(Lattice { a, nx, nz, y0 })
}

/// An upper bound of the base's top before the base exists [d].
pub fn base_top_bound(cfg: &Config) -> f64 {
    match cfg.chute.base {
        BaseKind::Flat => 0.0,
        _ => cfg.chute.base_thickness + 0.5 * cfg.chute.base_diameter * cfg.chute.base_lambda,
    }
}

/// Place the configured bodies on a simple-cubic lattice above the base, with random
/// orientations and velocities uniform in [−a, a]³.
pub fn place_lattice(cfg: &Config, sys: &mut System) -> Result<(), ChuteError> {
    let counts: Vec<usize> = cfg.species.iter().map(|s| s.count).collect();
    let Lattice { a, nx, nz, y0 } = lattice(cfg, &sys.species, base_top(sys))?;
    let per_layer = nx * nz;
    let mut rng = Rng::new(cfg.run.seed);
    let labels = arrange(&counts, per_layer, cfg.init.arrangement, &mut rng);
    let amp = cfg.init.velocity_amplitude;
    let (dx, dz) = (sys.sim_box.lx / nx as f64, sys.sim_box.lz / nz as f64);
    for (site, &sp) in labels.iter().enumerate() {
        let layer = site / per_layer;
        let r = site % per_layer;
        let (iz, ix) = (r / nx, r % nx);
        let x = [
            (ix as f64 + 0.5) * dx,
            y0 + layer as f64 * a,
            (iz as f64 + 0.5) * dz,
        ];
        let q = if sys.species[sp].spherical {
            [1.0, 0.0, 0.0, 0.0]
        } else {
            rng.unit_quaternion()
        };
        let v = [
            rng.range(-amp, amp),
            rng.range(-amp, amp),
            rng.range(-amp, amp),
        ];
        sys.add_body(sp as u16, x, q, v, [0.0; 3]);
    }
    Ok(())
}

/// Species label of each lattice site, bottom layer first.
pub fn arrange(counts: &[usize], per_layer: usize, how: Arrangement, rng: &mut Rng) -> Vec<usize> {
    let mut labels = Vec::new();
    match how {
        Arrangement::Graded => {
            for (s, &c) in counts.iter().enumerate() {
                labels.extend(std::iter::repeat_n(s, c));
            }
        }
        Arrangement::GradedReversed => {
            for (s, &c) in counts.iter().enumerate().rev() {
                labels.extend(std::iter::repeat_n(s, c));
            }
        }
        Arrangement::Random => {
            for (s, &c) in counts.iter().enumerate() {
                labels.extend(std::iter::repeat_n(s, c));
            }
            rng.shuffle(&mut labels);
        }
        Arrangement::AlternatingLayers => {
            // Layer by layer, the species that has placed the smallest fraction of its bodies so
            // far fills the next layer (ties: the lower index), so with equal numbers the layers
            // alternate A B A B ..., and with unequal numbers the layers of the fewer species
            // are spread evenly over the height instead of leaving the rest of the other on
            // top. A layer whose species runs out is filled up by the next species in turn.
            let mut left = counts.to_vec();
            let total: usize = counts.iter().sum();
            let placed_fraction =
                |s: usize, left: &[usize]| (counts[s] - left[s]) as f64 / counts[s].max(1) as f64;
            while labels.len() < total {
                let mut s = (0..counts.len())
                    .filter(|&s| left[s] > 0)
                    .min_by(|&a, &b| {
                        placed_fraction(a, &left)
                            .partial_cmp(&placed_fraction(b, &left))
                            .expect("finite")
                    })
                    .expect("bodies left");
                let mut room = per_layer;
                while room > 0 && labels.len() < total {
                    while left[s] == 0 {
                        s = (s + 1) % counts.len();
                    }
                    let take = room.min(left[s]);
                    labels.extend(std::iter::repeat_n(s, take));
                    left[s] -= take;
                    room -= take;
                }
            }
        }
    }
    labels
}

/// Mobile bodies from a LAMMPS data file: every atom of type ≠ 1 is a sphere of species 0, or,
/// with `init.pair_bodies`, consecutive ids form one dumbbell of species 0.
fn place_from_data(cfg: &Config, d: &DataFile, sys: &mut System) -> Result<(), ChuteError> {
    let moving: Vec<_> = d.atoms.iter().filter(|a| a.kind != 1).collect();
    let s0: &SpeciesConfig = &cfg.species[0];
    if cfg.init.pair_bodies {
        if s0.shape != ShapeKind::Dumbbell {
            return Err(ChuteError::Invalid(
                "init.pair_bodies needs species[0].shape = \"dumbbell\"".into(),
            ));
        }
        if moving.len() % 2 != 0 {
            return Err(ChuteError::Invalid(format!(
                "{}: {} moving atoms cannot form pairs",
                cfg.init.data_file,
                moving.len()
            )));
        }
        let l_expect = (s0.lambda - 1.0) * s0.diameter;
        for pair in moving.chunks(2) {
            let (a, b) = (pair[0], pair[1]);
            let mut sep = vec3::sub(b.x, a.x);
            let shift = sys.sim_box.min_image_shift(sep);
            sep = vec3::sub(sep, shift);
            let l = vec3::norm(sep);
            if (l - l_expect).abs() > 1e-3 * s0.diameter.max(1.0) {
                return Err(ChuteError::Invalid(format!(
                    "atoms {} and {} are {l:.5} apart; species[0] (lambda = {}) needs {l_expect:.5}",
                    a.id, b.id, s0.lambda
                )));
            }
            let axis = vec3::scale(sep, 1.0 / l);
            let c = vec3::add(a.x, vec3::scale(sep, 0.5));
            let q = template_axis_quaternion(&sys.species[0], axis);
            let v = vec3::scale(vec3::add(a.v, b.v), 0.5);
            // ω ⟂ axis from the relative velocity of the two centres; spin about the axis is lost
            let dv = vec3::sub(b.v, a.v);
            let omega = vec3::scale(vec3::cross(sep, dv), 1.0 / (l * l));
            sys.add_body(0, wrap_xz(c, &sys.sim_box), q, v, omega);
        }
    } else {
        for a in moving {
            if (a.diameter - s0.diameter).abs() > 1e-9 {
                return Err(ChuteError::Invalid(format!(
                    "atom {} has diameter {} but species[0].diameter = {}",
                    a.id, a.diameter, s0.diameter
                )));
            }
            sys.add_body(
                0,
                wrap_xz(a.x, &sys.sim_box),
                [1.0, 0.0, 0.0, 0.0],
                a.v,
                a.omega,
            );
        }
    }
    Ok(())
}

/// The orientation that puts a dumbbell species' axis (the line through its two components) along
/// `axis`.
fn template_axis_quaternion(s: &Species, axis: V3) -> [f64; 4] {
    let d = vec3::sub(s.offsets[1], s.offsets[0]);
    let body_axis = vec3::scale(d, 1.0 / vec3::norm(d));
    vec3::q_from_to(body_axis, axis)
}

/// FNV-1a, a stable hash for cache keys.
pub fn fnv1a(text: &str) -> u64 {
    fnv1a_bytes(text.as_bytes())
}

/// Version of the engine's trajectory bits: bump it whenever a change alters trajectories by
/// design (a contact-law or integrator change), so that no cached base poured by an older engine
/// is reused, and no checkpoint of an older engine is continued. 3: transcendental functions from
/// the `libm` crate instead of the platform's C library.
pub const ENGINE_BITS_VERSION: u32 = 3;

/// Magic and format version at the head of a base cache file.
const BASE_MAGIC: &[u8; 8] = b"GFBASE02";

/// The configuration the base pour runs: every input of the pour, and nothing else. The pour runs
/// exactly this configuration and the cache key hashes it whole, so the key covers every input
/// by construction (contact law and damping, gravity, time step, skin and sort interval, the
/// lattice spacing and velocities, the base's parameters and seed).
pub fn pour_config(cfg: &Config) -> Config {
    let ch = &cfg.chute;
    let template_d = ch.base_diameter;
    let mut p = Config::default();
    p.run.dt = cfg.run.dt;
    p.run.max_overlap = cfg.run.max_overlap;
    p.run.seed = ch.base_seed;
    p.run.duration = 0.0;
    p.contact = cfg.contact.clone();
    p.neighbor = cfg.neighbor.clone();
    p.chute = ch.clone();
    p.chute.base = BaseKind::Flat;
    p.chute.wall = true;
    p.chute.angle_deg = 0.0;
    p.chute.base_cache = String::new();
    p.init.mode = InitMode::Lattice;
    p.init.arrangement = Arrangement::Random;
    p.init.max_height = 1e6;
    p.init.spacing = cfg.init.spacing;
    p.init.velocity_amplitude = cfg.init.velocity_amplitude;
    p.record.enabled = false;
    p.species = vec![SpeciesConfig {
        name: "base-pour".into(),
        shape: ShapeKind::Dumbbell,
        diameter: template_d,
        lambda: ch.base_lambda,
        components: vec![],
        count: 0,
        density: 6.0 / std::f64::consts::PI,
    }];
    p
}

/// The cache file of the bumpy base of `cfg`: a hash of the whole pour configuration (floats
/// written exactly, shortest round trip) and the engine's bits version.
pub fn base_cache_path(cfg: &Config) -> PathBuf {
    let pour = pour_config(cfg);
    let key = format!(
        "granflow-base engine-bits={ENGINE_BITS_VERSION} pour={}",
        serde_json::to_string(&pour).expect("a config serialises")
    );
    Path::new(&cfg.chute.base_cache).join(format!("base-{:016x}.bin", fnv1a(&key)))
}

/// The cache file's bytes: magic, body count (u64 LE), 7 f64 (centre, quaternion) per body as
/// their exact bits (LE), and an FNV-1a checksum (u64 LE) of everything before it. Written by
/// hand: a few lines, exact by construction, and no format crate needed.
fn encode_base(base: &[BaseBody]) -> Vec<u8> {
    let mut out = Vec::with_capacity(24 + 56 * base.len());
    out.extend_from_slice(BASE_MAGIC);
    out.extend_from_slice(&(base.len() as u64).to_le_bytes());
    for (x, q) in base {
        for v in x.iter().chain(q.iter()) {
            out.extend_from_slice(&v.to_bits().to_le_bytes());
        }
    }
    let sum = fnv1a_bytes(&out);
    out.extend_from_slice(&sum.to_le_bytes());
    out
}

/// Decode [`encode_base`]'s bytes; `None` for anything else (wrong magic, size or checksum).
fn decode_base(bytes: &[u8]) -> Option<Vec<BaseBody>> {
    let body = bytes.get(..bytes.len().checked_sub(8)?)?;
    let sum = u64::from_le_bytes(bytes[body.len()..].try_into().ok()?);
    if body.get(..8)? != BASE_MAGIC || fnv1a_bytes(body) != sum {
        return None;
    }
    let n = u64::from_le_bytes(body.get(8..16)?.try_into().ok()?) as usize;
    let rows = body.get(16..)?;
    if rows.len() != n.checked_mul(56)? {
        return None;
    }
    let f = |k: usize| {
        f64::from_bits(u64::from_le_bytes(
            rows[8 * k..8 * k + 8].try_into().unwrap(),
        ))
    };
    Some(
        (0..n)
            .map(|b| {
                let k = 7 * b;
                (
                    [f(k), f(k + 1), f(k + 2)],
                    [f(k + 3), f(k + 4), f(k + 5), f(k + 6)],
                )
            })
            .collect(),
    )
}

/// FNV-1a over bytes.
fn fnv1a_bytes(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// The bumpy base of `cfg`, from the cache or poured now. A cache hit gives the very bits a
/// miss pours; an unreadable or corrupt cache file is poured again and replaced.
pub fn bumpy_base(cfg: &Config) -> Result<Vec<BaseBody>, ChuteError> {
    let path = base_cache_path(cfg);
    if let Ok(bytes) = std::fs::read(&path) {
        if let Some(base) = decode_base(&bytes) {
            return Ok(base);
        }
        log::warn!(
            "granflow: base cache {} is corrupt; pouring it again",
            path.display()
        );
    }
    log::info!(
        "granflow: pouring the bumpy base ({} x {}, seed {}) once; cached as {}",
        cfg.chute.lx,
        cfg.chute.lz,
        cfg.chute.base_seed,
        path.display()
    );
    let base = pour_base(cfg)?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| ChuteError::Cache {
            path: dir.display().to_string(),
            msg: e.to_string(),
        })?;
    }
    // One temporary file per process: the jobs of a sweep may pour the same base at once.
    let tmp = path.with_extension(format!("bin.tmp-{}", std::process::id()));
    std::fs::write(&tmp, encode_base(&base))
        .and_then(|_| std::fs::rename(&tmp, &path))
        .map_err(|e| ChuteError::Cache {
            path: path.display().to_string(),
            msg: e.to_string(),
        })?;
    Ok(base)
}

/// Pour near-spherical dumbbells onto the flat plate (gravity normal to it), let them settle,
/// keep the bodies whose centres lie in [BASE_CUT, BASE_CUT + thickness) and shift them down.
pub fn pour_base(cfg: &Config) -> Result<Vec<BaseBody>, ChuteError> {
    let ch = &cfg.chute;
    let template = ClumpTemplate::dumbbell(ch.base_diameter, ch.base_lambda);
    let vol = template.mass_properties(1.0)?.volume;
    let height = BASE_CUT + ch.base_thickness + 1.5 * ch.base_diameter;
    let n = (0.60 * ch.lx * ch.lz * height / vol).ceil() as usize;
    let mut pcfg = pour_config(cfg);
    pcfg.species[0].count = n;
    let sys = build_system(&pcfg)?;
    let mut solver = Solver::new(pcfg, sys)?;
    // fall and settle: at least 6 time units, then until the kinetic energy per body < 1e-4
    // (at most 15)
    let dt = solver.dt();
    let chunk = (1.0 / dt).round() as u64;
    let mut t_units = 0;
    loop {
        for _ in 0..chunk {
            solver.step()?;
        }
        t_units += 1;
        let ke = solver.sys().kinetic_energy() / n as f64;
        if (t_units >= 6 && ke < 1e-4) || t_units >= 15 {
            break;
        }
    }
    let sys = solver.sys();
    let mut out: Vec<(u32, BaseBody)> = Vec::new();
    for b in 0..sys.n_bodies() {
        let x = sys.bodies.x[b];
        if x[1] >= BASE_CUT && x[1] < BASE_CUT + ch.base_thickness {
            out.push((
                sys.bodies.id[b],
                ([x[0], x[1] - BASE_CUT, x[2]], sys.bodies.q[b]),
            ));
        }
    }
    out.sort_by_key(|o| o.0);
    Ok(out.into_iter().map(|o| o.1).collect())
}
