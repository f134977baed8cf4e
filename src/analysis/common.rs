//! Shared machinery of the stream consumers: the run description taken from the header
//! ([`RunInfo`], [`SpeciesInfo`]), the slab accumulator with mergeable frame blocks
//! ([`SlabAccumulator`]), the per-set slab fields ([`SlabProfile`]), the layer thickness δ,
//! set statistics, CSV columns and the CSV reader (the writers are `crate::report::files`).
//!
//! Conventions used by every consumer:
//! - slab `k` is `[y_min + k·dy, y_min + (k+1)·dy)`; bodies (centres) below `y_min` are ignored;
//!   the slab count grows with the highest body seen;
//! - the averaged frames (time ≥ `t_start`) are kept as a list of equal blocks of consecutive
//!   frames, merged pairwise when there are too many (`64 × n_sets`), so that the window can be
//!   split into `n_sets` consecutive sets of equal length (to within one block, ≤ 1/32 of a set)
//!   without knowing its end in advance; the frame count of each set is reported;
//! - every sum runs over bodies in frame order and over blocks in time order, so results are
//!   bit-for-bit deterministic;
//! - stresses are compression-positive; `P = tr σ/3`.
//!
//! Units: length d, mass m, time √(d/g), velocity √(gd), stress mg/d².

// Units are written in brackets ("[d]", "[mg/d²]"), which rustdoc would read as links.
#![allow(rustdoc::broken_intra_doc_links)]

use std::fs;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::settings::{AnalysisConfig, DMixChoice, PhiMode};
use crate::stream::proto;
use crate::stream::ConsumerError;

// ---------------------------------------------------------------------------------------------
// NaN-tolerant serde for f64 (JSON has no NaN: written as null, read back as NaN)
// ---------------------------------------------------------------------------------------------

/// `#[serde(with = "nan_null")]`: non-finite `f64` ↔ JSON `null`.
pub mod nan_null {
    use serde::{Deserialize, Deserializer, Serializer};

    /// Writes non-finite values as `null`.
    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    /// Reads `null` as NaN.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// A mean and its standard error (NaN when undefined; `null` in JSON).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stat {
    /// Mean over sets.
    #[serde(with = "nan_null")]
    pub mean: f64,
    /// Standard error of the mean over sets, `sd/√n` (NaN with fewer than 2 sets).
    #[serde(with = "nan_null")]
    pub err: f64,
}

impl Stat {
    /// The undefined statistic.
    pub const NAN: Stat = Stat {
        mean: f64::NAN,
        err: f64::NAN,
    };

    /// [`Stat::NAN`], as a function (serde's `default = "..."` needs one).
    pub fn nan() -> Stat {
        Stat::NAN
    }

    /// Mean ± standard error of the finite values of `v` (in order).
    pub fn of(v: &[f64]) -> Stat {
        let (m, e) = mean_err(v);
        Stat { mean: m, err: e }
    }
}

/// Mean and standard error `sd/√n` of the finite values (NaN mean if none, NaN error if < 2).
pub fn mean_err(v: &[f64]) -> (f64, f64) {
    let mut n = 0usize;
    let mut s = 0.0;
    for &x in v {
        if x.is_finite() {
            n += 1;
            s += x;
        }
    }
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let m = s / n as f64;
    if n < 2 {
        return (m, f64::NAN);
    }
    let mut ss = 0.0;
    for &x in v {
        if x.is_finite() {
            ss += (x - m) * (x - m);
        }
    }
    let sd = (ss / (n - 1) as f64).sqrt();
    (m, sd / (n as f64).sqrt())
}

/// Column-wise mean and standard error over sets: `sets[i][k]` is the value of slab `k` in set
/// `i` (shorter sets count as missing values).
pub fn mean_err_columns(sets: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>) {
    let n = sets.iter().map(|s| s.len()).max().unwrap_or(0);
    let mut m = Vec::with_capacity(n);
    let mut e = Vec::with_capacity(n);
    for k in 0..n {
        let col: Vec<f64> = sets
            .iter()
            .map(|s| s.get(k).copied().unwrap_or(f64::NAN))
            .collect();
        let (a, b) = mean_err(&col);
        m.push(a);
        e.push(b);
    }
    (m, e)
}

// ---------------------------------------------------------------------------------------------
// Run description
// ---------------------------------------------------------------------------------------------

/// One mobile species as the analysis uses it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeciesInfo {
    /// Letter used in column names: "A" for the mobile species of lowest id, then "B", ...
    pub letter: String,
    /// Species id in the header.
    pub id: u32,
    /// Species name in the header.
    pub name: String,
    /// Body mass [m].
    pub mass: f64,
    /// Body volume [d³].
    pub volume: f64,
    /// Material density mass/volume [m/d³].
    pub density: f64,
    /// Mean component-sphere diameter [d].
    pub d_component: f64,
    /// Geometric diameter d_g of the species table [d] (volume-equivalent if the table has 0).
    pub d_geometric: f64,
    /// Volume-equivalent diameter (6V/π)^{1/3} [d].
    pub d_volume: f64,
    /// The diameter used in d_mix (per the `d_mix` choice) [d].
    pub d_mix: f64,
    /// Aspect ratio λ = 1 + (centre distance)/d for one sphere or two equal spheres; `None` for
    /// other clumps.
    pub aspect_ratio: Option<f64>,
    /// Number of component spheres.
    pub n_components: usize,
}

/// What the consumers need from the [`proto::RunHeader`].
#[derive(Debug, Clone)]
pub struct RunInfo {
    /// Mobile species, sorted by id.
    pub species: Vec<SpeciesInfo>,
    /// Component spheres of each mobile species: (body-frame offset [d], diameter [d]).
    pub components: Vec<Vec<([f64; 3], f64)>>,
    /// `(species id, index into species)`, sorted by id.
    index: Vec<(u32, usize)>,
    /// Box length along x [d].
    pub lx: f64,
    /// Box length along z [d].
    pub lz: f64,
    /// Gravity vector [g].
    pub gravity: [f64; 3],
    /// |gravity| [g].
    pub g: f64,
    /// Inclination β [degrees], if known.
    pub angle_deg: Option<f64>,
    /// Where the angle came from: the header's typed field (a schema-1 header is completed by
    /// the reader, see [`crate::record::reader::complete_version_1`]) or "unknown".
    pub angle_source: String,
    /// Time between frames, dt × sample_every [√(d/g)].
    pub frame_interval: f64,
    /// The time step [√(d/g)]: the analyses' one clock is [`RunInfo::time`].
    pub dt: f64,
    /// `(id, y)` of every frozen base body, sorted by id.
    pub base_y: Vec<(u32, f64)>,
    /// Frozen species ids (sorted).
    pub frozen_species: Vec<u32>,
    /// The base surface y_b [d]: the origin of every height above the base (δ, y*, y_G/δ, the
    /// dense region). See [`base_surface`].
    pub base_surface: f64,
}

/// The base surface y_b [d]: the mean height of the tops of the frozen base's component spheres,
/// `y_b = (1/N) Σ_c (y_c + d_c/2)` over every component sphere c of every frozen body (its centre
/// y_c from the body's position and orientation). 0 for a flat plate (no frozen bodies). One
/// number, computed from the recording's header, so live analyses and replays agree.
pub fn base_surface(h: &proto::RunHeader) -> f64 {
    let Some(b) = &h.base else { return 0.0 };
    let mut sum = 0.0;
    let mut n = 0usize;
    for (k, sid) in b.species.iter().enumerate() {
        let (Some(p), Some(q)) = (
            b.position.get(3 * k..3 * k + 3),
            b.orientation.get(4 * k..4 * k + 4),
        ) else {
            continue;
        };
        // header quaternions are (x, y, z, w); vec3 takes (w, x, y, z)
        let r = crate::support::vec3::qmat([q[3], q[0], q[1], q[2]]);
        let comps = h
            .species
            .iter()
            .find(|s| s.id == *sid)
            .map(|s| s.components.as_slice())
            .unwrap_or(&[]);
        if comps.is_empty() {
            let d = h
                .species
                .iter()
                .find(|s| s.id == *sid)
                .map_or(1.0, |s| (6.0 * s.volume / std::f64::consts::PI).cbrt());
            sum += p[1] + 0.5 * d;
            n += 1;
        }
        for c in comps {
            let o = [c.offset[0], c.offset[1], c.offset[2]];
            let y = p[1] + crate::support::vec3::mat_vec(&r, o)[1];
            sum += y + 0.5 * c.diameter;
            n += 1;
        }
    }
    if n == 0 || !sum.is_finite() {
        0.0
    } else {
        sum / n as f64
    }
}

fn letter(k: usize) -> String {
    if k < 26 {
        ((b'A' + k as u8) as char).to_string()
    } else {
        format!("S{k}")
    }
}

fn invalid(msg: impl Into<String>) -> ConsumerError {
    ConsumerError::Invalid(msg.into())
}

/// The simulation box of the header, checked to have positive finite lengths lx, lz [d].
fn checked_box(h: &proto::RunHeader) -> Result<&proto::SimBox, ConsumerError> {
    let bx = h
        .r#box
        .as_ref()
        .ok_or_else(|| invalid("run header has no box"))?;
    if !(bx.lx.is_finite() && bx.lx > 0.0 && bx.lz.is_finite() && bx.lz > 0.0) {
        return Err(invalid(format!(
            "box lx = {}, lz = {} must be positive",
            bx.lx, bx.lz
        )));
    }
    Ok(bx)
}

/// The mobile (not frozen) species of the header, sorted by id; an error if there are none.
fn mobile_species(h: &proto::RunHeader) -> Result<Vec<&proto::Species>, ConsumerError> {
    let mut mobile: Vec<&proto::Species> = h.species.iter().filter(|s| !s.frozen).collect();
    mobile.sort_by_key(|s| s.id);
    if mobile.is_empty() {
        return Err(invalid("run header lists no mobile species"));
    }
    Ok(mobile)
}

/// Volume-equivalent diameter d_v = (6V/π)^{1/3} [d] of a body of volume `volume` [d³].
fn volume_equivalent_diameter(volume: f64) -> f64 {
    (6.0 * volume / std::f64::consts::PI).cbrt()
}

/// Mean diameter Σ d_c / N [d] of the component spheres `comps`, or `d_volume` if there are
/// none (a plain sphere).
fn mean_component_diameter(comps: &[([f64; 3], f64)], d_volume: f64) -> f64 {
    if comps.is_empty() {
        d_volume
    } else {
        comps.iter().map(|c| c.1).sum::<f64>() / comps.len() as f64
    }
}

/// Aspect ratio λ of a body made of the component spheres `comps` (offset [d], diameter d [d]):
/// 1 for one sphere (or none), λ = 1 + l/d for two equal spheres with centres l apart, `None`
/// for other clumps.
fn aspect_ratio(comps: &[([f64; 3], f64)]) -> Option<f64> {
    match comps.len() {
        0 | 1 => Some(1.0),
        2 if (comps[0].1 - comps[1].1).abs() <= 1e-9 * comps[0].1 => {
            let a = comps[0].0;
            let b = comps[1].0;
            let l = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
            Some(1.0 + l / comps[0].1)
        }
        _ => None,
    }
}

/// The component spheres of a body: (body-frame offset [d], diameter [d]).
type ComponentSpheres = Vec<([f64; 3], f64)>;

impl SpeciesInfo {
    /// The analysis view of the mobile species `s`, the `k`-th by id (column letter `k`), and
    /// its component spheres (body-frame offset [d], diameter [d]): a species without a
    /// component table is one sphere of diameter d_v at the body centre. Diameters [d]: d_v =
    /// (6V/π)^{1/3}, d_component the mean component diameter, d_geometric from the table (d_v
    /// if 0), d_mix the one `d_mix` picks; density ρ = m/V [m/d³].
    fn from_species(
        k: usize,
        s: &proto::Species,
        d_mix: DMixChoice,
    ) -> Result<(SpeciesInfo, ComponentSpheres), ConsumerError> {
        if !(s.mass.is_finite() && s.mass > 0.0 && s.volume.is_finite() && s.volume > 0.0) {
            return Err(invalid(format!(
                "species {} ('{}'): mass {} and volume {} must be positive",
                s.id, s.name, s.mass, s.volume
            )));
        }
        let comps: ComponentSpheres = s
            .components
            .iter()
            .map(|c| ([c.offset[0], c.offset[1], c.offset[2]], c.diameter))
            .collect();
        let d_volume = volume_equivalent_diameter(s.volume);
        let d_component = mean_component_diameter(&comps, d_volume);
        let d_geometric = if s.geometric_diameter > 0.0 {
            s.geometric_diameter
        } else {
            d_volume
        };
        let d_mix_value = match d_mix {
            DMixChoice::Component => d_component,
            DMixChoice::Geometric => d_geometric,
            DMixChoice::Volume => d_volume,
        };
        let info = SpeciesInfo {
            letter: letter(k),
            id: s.id,
            name: s.name.clone(),
            mass: s.mass,
            volume: s.volume,
            density: s.mass / s.volume,
            d_component,
            d_geometric,
            d_volume,
            d_mix: d_mix_value,
            aspect_ratio: aspect_ratio(&comps),
            n_components: comps.len().max(1),
        };
        let comps = if comps.is_empty() {
            vec![([0.0; 3], d_volume)]
        } else {
            comps
        };
        Ok((info, comps))
    }
}

/// The gravity vector [g] of the header (`(0, −1, 0)` if it has none) and its magnitude
/// g = |gravity| (1 if zero or not finite).
fn gravity_and_magnitude(h: &proto::RunHeader) -> ([f64; 3], f64) {
    let gravity = if h.gravity.len() == 3 {
        [h.gravity[0], h.gravity[1], h.gravity[2]]
    } else {
        [0.0, -1.0, 0.0]
    };
    let g = (gravity[0].powi(2) + gravity[1].powi(2) + gravity[2].powi(2)).sqrt();
    let g = if g > 0.0 && g.is_finite() { g } else { 1.0 };
    (gravity, g)
}

/// The inclination β [degrees] of the header (`None` if not finite) and where it came from.
fn inclination(h: &proto::RunHeader) -> (Option<f64>, String) {
    if !h.inclination_deg.is_finite() {
        (None, "unknown".to_string())
    } else if h.schema_version >= 2 {
        (
            Some(h.inclination_deg),
            "header inclination_deg".to_string(),
        )
    } else {
        (
            Some(h.inclination_deg),
            "header inclination_deg (schema 1: from its configuration or gravity)".to_string(),
        )
    }
}

/// `(id, y)` of every frozen base body of the header, y its centre height [d], sorted by id.
fn base_body_heights(h: &proto::RunHeader) -> Vec<(u32, f64)> {
    let mut base_y = Vec::new();
    if let Some(b) = &h.base {
        for (k, &id) in b.id.iter().enumerate() {
            base_y.push((id, b.position[3 * k + 1]));
        }
    }
    base_y.sort_by_key(|p| p.0);
    base_y
}

/// Ids of the frozen species of the header, sorted.
fn frozen_species_ids(h: &proto::RunHeader) -> Vec<u32> {
    let mut frozen_species: Vec<u32> = h
        .species
        .iter()
        .filter(|s| s.frozen)
        .map(|s| s.id)
        .collect();
    frozen_species.sort_unstable();
    frozen_species
}

impl RunInfo {
    /// The time of step `step`, `step × dt` [√(d/g)]: the one clock of every analysis (the
    /// frames' own `time` field is the same product, written for other readers).
    pub fn time(&self, step: u64) -> f64 {
        step as f64 * self.dt
    }

    /// Reads the species table, box, gravity and angle from the header.
    pub fn from_header(h: &proto::RunHeader, d_mix: DMixChoice) -> Result<RunInfo, ConsumerError> {
        h.validate()?;
        let bx = checked_box(h)?;
        let mobile = mobile_species(h)?;
        let mut species = Vec::new();
        let mut components = Vec::new();
        let mut index = Vec::new();
        for (k, s) in mobile.iter().enumerate() {
            let (info, comps) = SpeciesInfo::from_species(k, s, d_mix)?;
            species.push(info);
            components.push(comps);
            index.push((s.id, k));
        }
        let (gravity, g) = gravity_and_magnitude(h);
        let (angle_deg, angle_source) = inclination(h);
        let base_y = base_body_heights(h);
        let frozen_species = frozen_species_ids(h);
        Ok(RunInfo {
            species,
            components,
            index,
            lx: bx.lx,
            lz: bx.lz,
            gravity,
            g,
            angle_deg,
            angle_source,
            frame_interval: h.dt * h.sample_every.max(1) as f64,
            dt: h.dt,
            base_y,
            frozen_species,
            base_surface: base_surface(h),
        })
    }

    /// Number of mobile species.
    pub fn n_species(&self) -> usize {
        self.species.len()
    }

    /// Index (into `species`) of the mobile species `id`.
    pub fn species_index(&self, id: u32) -> Result<usize, ConsumerError> {
        match self.index.binary_search_by_key(&id, |p| p.0) {
            Ok(k) => Ok(self.index[k].1),
            Err(_) => Err(invalid(format!(
                "frame body of species {id}, which is not a mobile species of the header"
            ))),
        }
    }

    /// y of a frozen base body, if `id` is one.
    pub fn base_y_of(&self, id: u32) -> Option<f64> {
        self.base_y
            .binary_search_by_key(&id, |p| p.0)
            .ok()
            .map(|k| self.base_y[k].1)
    }
}

// ---------------------------------------------------------------------------------------------
// Geometry helpers
// ---------------------------------------------------------------------------------------------

/// Rotates `v` by the unit quaternion `q = [x, y, z, w]`.
pub fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let u = [q[0], q[1], q[2]];
    let w = q[3];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let t = cross(u, v);
    let t = [2.0 * t[0], 2.0 * t[1], 2.0 * t[2]];
    let ut = cross(u, t);
    [
        v[0] + w * t[0] + ut[0],
        v[1] + w * t[1] + ut[1],
        v[2] + w * t[2] + ut[2],
    ]
}

/// Volume of the part of a sphere (centre height `yc`, radius `r`) below the plane `y = h`
/// (closed-form cap volume `π a²(3r − a)/3`, `a` the cap height).
pub fn sphere_volume_below(yc: f64, r: f64, h: f64) -> f64 {
    let a = (h - (yc - r)).clamp(0.0, 2.0 * r);
    std::f64::consts::PI * a * a * (3.0 * r - a) / 3.0
}

/// Calls `f(k, v)` with the volume `v` of the sphere (centre `yc`, radius `r`) inside slab `k`
/// (`[y0 + k dy, y0 + (k+1) dy)`) for every slab `k ≥ 0` it meets.
pub fn sphere_slab_volumes(yc: f64, r: f64, y0: f64, dy: f64, mut f: impl FnMut(usize, f64)) {
    if !(yc.is_finite() && r > 0.0) {
        return;
    }
    let k_lo = ((yc - r - y0) / dy).floor().max(0.0);
    let k_hi = ((yc + r - y0) / dy).floor();
    if k_hi < 0.0 {
        return;
    }
    let (k_lo, k_hi) = (k_lo as usize, k_hi as usize);
    let mut below = sphere_volume_below(yc, r, y0 + k_lo as f64 * dy);
    for k in k_lo..=k_hi {
        let top = sphere_volume_below(yc, r, y0 + (k + 1) as f64 * dy);
        let v = top - below;
        if v > 0.0 {
            f(k, v);
        }
        below = top;
    }
}

// ---------------------------------------------------------------------------------------------
// Mergeable blocks of frames
// ---------------------------------------------------------------------------------------------

/// A run of consecutive frames with summed data.
#[derive(Debug, Clone, Default)]
pub struct Block {
    /// Number of frames.
    pub frames: u64,
    /// Time of the first frame (NaN if none).
    pub t_first: f64,
    /// Time of the last frame (NaN if none).
    pub t_last: f64,
    /// Summed data; layout defined by the owner; shorter vectors are zero-padded.
    pub sums: Vec<f64>,
}

impl Block {
    fn empty() -> Block {
        Block {
            frames: 0,
            t_first: f64::NAN,
            t_last: f64::NAN,
            sums: Vec::new(),
        }
    }

    fn absorb(&mut self, other: &Block) {
        if other.sums.len() > self.sums.len() {
            self.sums.resize(other.sums.len(), 0.0);
        }
        for (a, b) in self.sums.iter_mut().zip(&other.sums) {
            *a += b;
        }
        if other.frames > 0 {
            if self.frames == 0 {
                self.t_first = other.t_first;
            }
            self.t_last = other.t_last;
        }
        self.frames += other.frames;
    }
}

/// Consecutive blocks of `block_frames` frames (the last one possibly partial), merged pairwise
/// when there would be more than `max_blocks`.
#[derive(Debug, Clone)]
pub struct BlockSeries {
    max_blocks: usize,
    block_frames: u64,
    blocks: Vec<Block>,
}

impl BlockSeries {
    /// At most `max_blocks` (rounded up to an even number ≥ 2) blocks.
    pub fn new(max_blocks: usize) -> Self {
        let m = max_blocks.max(2);
        Self {
            max_blocks: m + (m % 2),
            block_frames: 1,
            blocks: Vec::new(),
        }
    }

    /// Registers a frame at time `t` and returns the sums it must be added to.
    pub fn begin_frame(&mut self, t: f64) -> &mut Vec<f64> {
        let need_new = match self.blocks.last() {
            None => true,
            Some(b) => b.frames >= self.block_frames,
        };
        if need_new {
            if self.blocks.len() == self.max_blocks {
                let old = std::mem::take(&mut self.blocks);
                let mut it = old.into_iter();
                while let Some(mut a) = it.next() {
                    if let Some(b) = it.next() {
                        a.absorb(&b);
                    }
                    self.blocks.push(a);
                }
                self.block_frames *= 2;
            }
            self.blocks.push(Block::empty());
        }
        let b = self.blocks.last_mut().expect("a block exists");
        if b.frames == 0 {
            b.t_first = t;
        }
        b.t_last = t;
        b.frames += 1;
        &mut b.sums
    }

    /// The sums of the current block, for data between frames (creates an empty block if none).
    pub fn current(&mut self) -> &mut Vec<f64> {
        if self.blocks.is_empty() {
            self.blocks.push(Block::empty());
        }
        &mut self.blocks.last_mut().expect("a block exists").sums
    }

    /// Total number of frames.
    pub fn frames(&self) -> u64 {
        self.blocks.iter().map(|b| b.frames).sum()
    }

    /// The blocks merged into `n` consecutive sets of (nearly) equal frame counts: block `j`
    /// goes to set `⌊(s_j + f_j/2)·n/N⌋`, with `s_j` its first frame index, `f_j` its frames and
    /// `N` the total. Sets without frames are dropped.
    pub fn sets(&self, n: usize) -> Vec<Block> {
        let total = self.frames();
        let n = n.max(1);
        let mut out: Vec<Block> = (0..n).map(|_| Block::empty()).collect();
        if total == 0 {
            return Vec::new();
        }
        let mut start = 0u64;
        for b in &self.blocks {
            let mid2 = 2 * start + b.frames; // 2 × (start + frames/2)
            let k = ((mid2 as u128 * n as u128) / (2 * total as u128)) as usize;
            out[k.min(n - 1)].absorb(b);
            start += b.frames;
        }
        out.retain(|b| b.frames > 0);
        out
    }
}

// ---------------------------------------------------------------------------------------------
// The slab accumulator
// ---------------------------------------------------------------------------------------------

/// Global entries at the start of a block's sums: number of contact records, number of frames
/// that carried per-body contact stresses.
const GLOBALS: usize = 2;
const G_RECORDS: usize = 0;
const G_STRESS_FRAMES: usize = 1;
/// Per species per slab: N, volume, Σv (3), Σc⊗c (xx, yy, zz, xy, xz, yz), Σω_z, Σ|ω_z|.
const QS: usize = 13;
const Q_N: usize = 0;
const Q_VOL: usize = 1;
const Q_V: usize = 2;
const Q_CC: usize = 5;
const Q_WZ: usize = 11;
const Q_AWZ: usize = 12;
/// Per slab after the species: per-body contact shares (9), contact-record virial (9).
const QC: usize = 18;

/// Where the sums of a slab sit in a block's sums, and the slab grid: slab `k` is
/// `[y_min + k·dy, y_min + (k+1)·dy)` [d].
#[derive(Debug, Clone, Copy)]
struct SlabLayout {
    /// Entries per slab, `ns·QS + QC`.
    stride: usize,
    /// Number of species.
    ns: usize,
    /// Lower edge of slab 0 [d].
    y_min: f64,
    /// Slab height [d].
    dy: f64,
}

impl SlabLayout {
    /// Grows `sums` (with zeros) to hold slab `k`.
    #[inline]
    fn ensure(&self, sums: &mut Vec<f64>, k: usize) {
        let need = GLOBALS + (k + 1) * self.stride;
        if sums.len() < need {
            sums.resize(need, 0.0);
        }
    }

    /// Offset of the sums of species `s` in slab `k`.
    #[inline]
    fn species_at(&self, k: usize, s: usize) -> usize {
        GLOBALS + k * self.stride + s * QS
    }

    /// Offset of the contact sums of slab `k`: the per-body shares (9), then the record
    /// virial (9).
    #[inline]
    fn contacts_at(&self, k: usize) -> usize {
        GLOBALS + k * self.stride + self.ns * QS
    }

    /// The exact φ rule for body `k` of frame `f` (species `s`): its volume V_s [d³] goes to
    /// the slabs its component spheres meet, each slab getting V_s·v_c/Σ_c(πd_c³/6) for the
    /// volume v_c [d³] of a component sphere inside it.
    #[inline]
    fn add_exact_volume(
        &self,
        sums: &mut Vec<f64>,
        f: &proto::Frame,
        k: usize,
        s: usize,
        info: &RunInfo,
    ) {
        let y = f.position[3 * k + 1];
        let vol = info.species[s].volume;
        let q = f.orientation_of(k);
        let comps = &info.components[s];
        let total: f64 = comps
            .iter()
            .map(|c| std::f64::consts::PI * c.1 * c.1 * c.1 / 6.0)
            .sum();
        for &(off, d) in comps {
            let yc = y + rotate(q, off)[1];
            sphere_slab_volumes(yc, 0.5 * d, self.y_min, self.dy, |kk, cv| {
                self.ensure(sums, kk);
                sums[self.species_at(kk, s) + Q_VOL] += vol * cv / total;
            });
        }
    }
}

/// Adds one body's motion to its slab-and-species sums at `o`: N += 1, Σv += v [√(gd)],
/// Σc⊗c += v⊗v (xx, yy, zz, xy, xz, yz) [gd], Σω_z += ω_z and Σ|ω_z| += |ω_z| [√(g/d)].
#[inline]
fn add_body_motion(sums: &mut [f64], o: usize, v: &[f64], wz: f64) {
    sums[o + Q_N] += 1.0;
    sums[o + Q_V] += v[0];
    sums[o + Q_V + 1] += v[1];
    sums[o + Q_V + 2] += v[2];
    sums[o + Q_CC] += v[0] * v[0];
    sums[o + Q_CC + 1] += v[1] * v[1];
    sums[o + Q_CC + 2] += v[2] * v[2];
    sums[o + Q_CC + 3] += v[0] * v[1];
    sums[o + Q_CC + 4] += v[0] * v[2];
    sums[o + Q_CC + 5] += v[1] * v[2];
    sums[o + Q_WZ] += wz;
    sums[o + Q_AWZ] += wz.abs();
}

/// Adds one body's share ½Σ_j F_ij⊗x_ij of the contact virial [mg·d] (row-major, 9 values) to
/// the per-body contact sums of its slab, at `c`.
#[inline]
fn add_contact_share(sums: &mut [f64], c: usize, share: &[f64]) {
    for (x, w) in sums[c..c + 9].iter_mut().zip(share) {
        *x += w;
    }
}

/// How the contact stress of a slab was obtained.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContactStressSource {
    /// No contact data in the frames and no contact records: σ_c is zero (streaming only).
    #[default]
    None,
    /// Per-body assignment: each body's share ½Σ F⊗x_ij goes wholly to the slab of its centre.
    PerBody,
    /// Method of planes from `ContactRecord`s: each contact's F⊗x_ij is spread along its branch
    /// vector over the slabs it crosses, in proportion to the branch length inside each slab.
    ContactRecords,
}

impl ContactStressSource {
    /// A sentence for the outputs.
    pub fn describe(&self) -> &'static str {
        match self {
            ContactStressSource::None => "no contact data: contact stress not included",
            ContactStressSource::PerBody => {
                "per-body assignment: each body's share 1/2 sum_j F_ij (x) x_ij of the contact virial \
                 goes to the slab of its centre (the frame carries only per-body shares; the \
                 method-of-planes rule would spread each contact along its branch vector)"
            }
            ContactStressSource::ContactRecords => {
                "method of planes from contact records: each contact's F_ij (x) x_ij is spread along \
                 its branch vector over the slabs it crosses, in proportion to the length inside \
                 each slab"
            }
        }
    }
}

/// Accumulates per-slab, per-species sums of the frames with time ≥ `t_start`.
#[derive(Debug, Clone)]
pub struct SlabAccumulator {
    /// Slab height [d].
    pub dy: f64,
    /// Lower edge of slab 0 [d].
    pub y_min: f64,
    /// Volume attribution rule.
    pub mode: PhiMode,
    /// Frames before this time are ignored (only their positions are remembered for contacts).
    pub t_start: f64,
    ns: usize,
    blocks: BlockSeries,
    /// y by body id (NaN if unknown): mobile bodies from the latest frame, frozen from the header.
    y_by_id: Vec<f64>,
    frozen_by_id: Vec<bool>,
    /// Contacts of records that could not be placed (unknown body position).
    pub skipped_contacts: u64,
    /// Bodies seen below `y_min` (not counted), summed over frames.
    pub bodies_below: u64,
}

/// Largest body id for which positions are remembered (contacts of higher ids are skipped).
const MAX_TRACKED_ID: u32 = 50_000_000;

impl SlabAccumulator {
    /// A new accumulator for the species of `info`.
    pub fn new(
        info: &RunInfo,
        dy: f64,
        y_min: f64,
        mode: PhiMode,
        t_start: f64,
        n_sets: usize,
    ) -> Self {
        let mut acc = Self {
            dy,
            y_min,
            mode,
            t_start,
            ns: info.n_species(),
            blocks: BlockSeries::new(64 * n_sets.max(1)),
            y_by_id: Vec::new(),
            frozen_by_id: Vec::new(),
            skipped_contacts: 0,
            bodies_below: 0,
        };
        for &(id, y) in &info.base_y {
            acc.remember(id, y, true);
        }
        acc
    }

    /// An accumulator configured from the `[slabs]` and `[averaging]` settings.
    pub fn from_config(info: &RunInfo, cfg: &AnalysisConfig) -> Self {
        Self::new(
            info,
            cfg.slabs.bin_dy,
            cfg.slabs.y_min,
            cfg.slabs.volume_fraction,
            cfg.averaging.t_start,
            cfg.averaging.n_sets,
        )
    }

    fn remember(&mut self, id: u32, y: f64, frozen: bool) {
        if id > MAX_TRACKED_ID {
            return;
        }
        let i = id as usize;
        if self.y_by_id.len() <= i {
            self.y_by_id.resize(i + 1, f64::NAN);
            self.frozen_by_id.resize(i + 1, false);
        }
        if frozen || !self.frozen_by_id[i] {
            self.y_by_id[i] = y;
            self.frozen_by_id[i] = frozen;
        }
    }

    fn y_of(&self, id: u32) -> Option<(f64, bool)> {
        let i = id as usize;
        match self.y_by_id.get(i) {
            Some(&y) if y.is_finite() => Some((y, self.frozen_by_id[i])),
            _ => None,
        }
    }

    /// Number of species.
    pub fn n_species(&self) -> usize {
        self.ns
    }

    fn stride(&self) -> usize {
        self.ns * QS + QC
    }

    /// The block layout and slab grid of the sums.
    fn layout(&self) -> SlabLayout {
        SlabLayout {
            stride: self.stride(),
            ns: self.ns,
            y_min: self.y_min,
            dy: self.dy,
        }
    }

    /// Slab of height `y`, or `None` below `y_min` (or non-finite).
    pub fn slab_of(&self, y: f64) -> Option<usize> {
        if !y.is_finite() {
            return None;
        }
        let k = ((y - self.y_min) / self.dy).floor();
        if (0.0..1e8).contains(&k) {
            Some(k as usize)
        } else {
            None
        }
    }

    /// Number of frames accumulated.
    pub fn frames(&self) -> u64 {
        self.blocks.frames()
    }

    /// Adds one frame.
    pub fn add_frame(&mut self, f: &proto::Frame, info: &RunInfo) -> Result<(), ConsumerError> {
        f.validate()?;
        for k in 0..f.len() {
            self.remember(f.id[k], f.position[3 * k + 1], false);
        }
        let time = info.time(f.step);
        if time < self.t_start {
            return Ok(());
        }
        let layout = self.layout();
        let mode = self.mode;
        let has_stress = !f.contact_stress.is_empty();
        // Species and slab of every body first (so that errors leave no partial frame).
        let mut sp = Vec::with_capacity(f.len());
        for k in 0..f.len() {
            sp.push(info.species_index(f.species[k])?);
        }
        let mut below = 0u64;
        let slabs: Vec<Option<usize>> = (0..f.len())
            .map(|k| self.slab_of(f.position[3 * k + 1]))
            .collect();
        let sums = self.blocks.begin_frame(time);
        layout.ensure(sums, 0);
        if has_stress {
            sums[G_STRESS_FRAMES] += 1.0;
        }
        for k in 0..f.len() {
            let s = sp[k];
            let Some(j) = slabs[k] else {
                below += 1;
                continue;
            };
            layout.ensure(sums, j);
            let o = layout.species_at(j, s);
            let v = &f.velocity[3 * k..3 * k + 3];
            add_body_motion(sums, o, v, f.angular_velocity[3 * k + 2]);
            match mode {
                PhiMode::Centre => sums[o + Q_VOL] += info.species[s].volume,
                PhiMode::Exact => layout.add_exact_volume(sums, f, k, s, info),
            }
            if has_stress {
                let share = &f.contact_stress[9 * k..9 * k + 9];
                add_contact_share(sums, layout.contacts_at(j), share);
            }
        }
        self.bodies_below += below;
        Ok(())
    }

    /// Adds one contact record (positions from the latest frame and the header's base).
    pub fn add_contacts(
        &mut self,
        c: &proto::ContactRecord,
        info: &RunInfo,
    ) -> Result<(), ConsumerError> {
        c.validate()?;
        if info.time(c.step) < self.t_start {
            return Ok(());
        }
        let stride = self.stride();
        let ns = self.ns;
        let (dy, y_min) = (self.dy, self.y_min);
        // Endpoints first (immutable borrow), then the sums.
        let mut segs: Vec<(f64, f64, usize)> = Vec::with_capacity(c.len());
        let mut skipped = 0u64;
        for k in 0..c.len() {
            let b = [c.branch[3 * k], c.branch[3 * k + 1], c.branch[3 * k + 2]];
            let yi = match (self.y_of(c.body_i[k]), self.y_of(c.body_j[k])) {
                (Some((yi, true)), _) => yi,
                (_, Some((yj, true))) => yj + b[1],
                (Some((yi, false)), _) => yi,
                (None, Some((yj, false))) => yj + b[1],
                (None, None) => {
                    skipped += 1;
                    continue;
                }
            };
            segs.push((yi - b[1], yi, k));
        }
        self.skipped_contacts += skipped;
        let sums = self.blocks.current();
        if sums.len() < GLOBALS {
            sums.resize(GLOBALS, 0.0);
        }
        sums[G_RECORDS] += 1.0;
        for (ya, yb, k) in segs {
            let f = [c.force[3 * k], c.force[3 * k + 1], c.force[3 * k + 2]];
            let b = [c.branch[3 * k], c.branch[3 * k + 1], c.branch[3 * k + 2]];
            let mut w = [0.0; 9];
            for a in 0..3 {
                for e in 0..3 {
                    w[3 * a + e] = f[a] * b[e];
                }
            }
            let (lo, hi) = if ya <= yb { (ya, yb) } else { (yb, ya) };
            let len = hi - lo;
            let add = |sums: &mut Vec<f64>, kk: usize, frac: f64| {
                let need = GLOBALS + (kk + 1) * stride;
                if sums.len() < need {
                    sums.resize(need, 0.0);
                }
                let o = GLOBALS + kk * stride + ns * QS + 9;
                for a in 0..9 {
                    sums[o + a] += frac * w[a];
                }
            };
            if len <= 1e-12 * dy {
                let ym = 0.5 * (lo + hi);
                let k = ((ym - y_min) / dy).floor();
                if k >= 0.0 && k.is_finite() {
                    add(sums, k as usize, 1.0);
                }
                continue;
            }
            let k0 = ((lo - y_min) / dy).floor().max(0.0);
            let k1 = ((hi - y_min) / dy).floor();
            if k1 < 0.0 || !k1.is_finite() {
                continue;
            }
            for kk in k0 as usize..=k1 as usize {
                let a = (y_min + kk as f64 * dy).max(lo);
                let b = (y_min + (kk + 1) as f64 * dy).min(hi);
                if b > a {
                    add(sums, kk, (b - a) / len);
                }
            }
        }
        Ok(())
    }

    /// The accumulated frames merged into `n_sets` consecutive sets (empty sets dropped).
    pub fn sets(&self, n_sets: usize) -> Vec<Block> {
        self.blocks.sets(n_sets)
    }

    /// Number of slabs that any of `sets` touches.
    pub fn n_slabs(&self, sets: &[Block]) -> usize {
        let stride = self.stride();
        sets.iter()
            .map(|b| b.sums.len().saturating_sub(GLOBALS).div_ceil(stride))
            .max()
            .unwrap_or(0)
    }

    /// Slab fields of one set, over `nslabs` slabs.
    pub fn derive(&self, set: &Block, info: &RunInfo, nslabs: usize) -> SlabProfile {
        let layout = self.layout();
        let sums = SetSums::new(set, info.lx * info.lz * self.dy);
        let source = sums.contact_source();
        let mut p = SlabProfile::empty(self.ns, nslabs, set, source);
        for k in 0..nslabs {
            p.y_mid[k] = self.y_min + (k as f64 + 0.5) * self.dy;
            let mut tot = SlabTotals::default();
            for (s, sp) in p.species.iter_mut().enumerate() {
                let o = layout.species_at(k, s);
                sums.add_species_slab(o, k, &info.species[s], sp, &mut tot);
            }
            let sc = sums.contact_stress(source, layout.contacts_at(k));
            p.set_mixture(k, &tot);
            p.set_stresses(k, tot.sigma_s, sc);
        }
        p.set_rheology(self.dy);
        p
    }
}

/// The summed data of one set, read as means per frame: `nf` frames (at least 1), slab volume
/// V_slab = lx·lz·dy [d³], the number of contact records and of frames that carried per-body
/// contact stresses.
struct SetSums<'a> {
    sums: &'a [f64],
    nf: f64,
    vslab: f64,
    n_records: f64,
    n_stress: f64,
}

/// Sums over the species of one slab: φ = Σφ_s, mass Σ m_s N_s [m], momentum Σ m_s Σv
/// [m √(gd)], Σφ_s ρ_s [m/d³], Σφ_s d_s [d] and the streaming stress Σσ_s [mg/d²].
#[derive(Debug, Clone, Copy, Default)]
struct SlabTotals {
    phi: f64,
    mass: f64,
    mom: [f64; 3],
    rho_phi: f64,
    d_phi: f64,
    sigma_s: [f64; 9],
}

impl<'a> SetSums<'a> {
    /// The sums of `set`, with slabs of volume `vslab` [d³].
    fn new(set: &'a Block, vslab: f64) -> Self {
        let mut s = SetSums {
            sums: &set.sums,
            nf: set.frames.max(1) as f64,
            vslab,
            n_records: 0.0,
            n_stress: 0.0,
        };
        s.n_records = s.at(G_RECORDS);
        s.n_stress = s.at(G_STRESS_FRAMES);
        s
    }

    /// Entry `i` of the sums (0 past the end: slabs never reached).
    #[inline]
    fn at(&self, i: usize) -> f64 {
        self.sums.get(i).copied().unwrap_or(0.0)
    }

    /// How σ_c is obtained: from contact records if the set has any, else from per-body
    /// shares if any frame carried them, else not at all.
    fn contact_source(&self) -> ContactStressSource {
        if self.n_records > 0.0 {
            ContactStressSource::ContactRecords
        } else if self.n_stress > 0.0 {
            ContactStressSource::PerBody
        } else {
            ContactStressSource::None
        }
    }

    /// Fields of one species (`info`, sums at `o`) in slab `k`, written into `sp`, and its
    /// share of the slab totals: bodies per frame N/N_f, φ_s = ΣV/(N_f V_slab), and where it has
    /// bodies the number means of v [√(gd)], ω_z and |ω_z| [√(g/d)] and σ_s [mg/d²].
    fn add_species_slab(
        &self,
        o: usize,
        k: usize,
        info: &SpeciesInfo,
        sp: &mut SpeciesProfile,
        tot: &mut SlabTotals,
    ) {
        let n = self.at(o + Q_N);
        let m_s = info.mass;
        sp.n[k] = n / self.nf;
        sp.phi[k] = self.at(o + Q_VOL) / (self.nf * self.vslab);
        tot.phi += sp.phi[k];
        tot.rho_phi += sp.phi[k] * info.density;
        tot.d_phi += sp.phi[k] * info.d_mix;
        if n > 0.0 {
            let at = |i: usize| self.at(o + i);
            let v = [at(Q_V) / n, at(Q_V + 1) / n, at(Q_V + 2) / n];
            sp.v[k] = v;
            sp.omega_z[k] = at(Q_WZ) / n;
            sp.abs_omega_z[k] = at(Q_AWZ) / n;
            let sigma = self.kinetic_stress(o, n, m_s, v);
            sp.sigma_s[k] = sigma;
            for (t, x) in tot.sigma_s.iter_mut().zip(sigma) {
                *t += x;
            }
            tot.mass += m_s * n;
            for (a, m) in tot.mom.iter_mut().enumerate() {
                *m += m_s * at(Q_V + a);
            }
        }
    }

    /// Streaming (kinetic) stress of one species in one slab, row-major [mg/d²]:
    /// σ_s = (m N/V)[⟨cc⟩ − vv], with `n` bodies summed at `o` (N/V per frame), ⟨cc⟩ their
    /// number mean of v⊗v and `v` their mean velocity [√(gd)].
    #[inline]
    fn kinetic_stress(&self, o: usize, n: f64, m_s: f64, v: [f64; 3]) -> [f64; 9] {
        let cc = |i: usize| self.at(o + Q_CC + i) / n;
        // (m N/V)[⟨cc⟩ − vv], N/V per frame.
        let pref = m_s * n / (self.nf * self.vslab);
        let sym = [
            cc(0) - v[0] * v[0],
            cc(3) - v[0] * v[1],
            cc(4) - v[0] * v[2],
            cc(3) - v[0] * v[1],
            cc(1) - v[1] * v[1],
            cc(5) - v[1] * v[2],
            cc(4) - v[0] * v[2],
            cc(5) - v[1] * v[2],
            cc(2) - v[2] * v[2],
        ];
        sym.map(|x| pref * x)
    }

    /// Contact stress of the slab whose contact sums start at `c`, row-major [mg/d²]: the
    /// record virial ΣF⊗x / (n_records V_slab) (method of planes), the per-body shares
    /// Σ½ΣF⊗x / (n_stress V_slab), or zero.
    fn contact_stress(&self, source: ContactStressSource, c: usize) -> [f64; 9] {
        let mut sc = [0.0; 9];
        match source {
            ContactStressSource::ContactRecords => {
                for (a, x) in sc.iter_mut().enumerate() {
                    *x = self.at(c + 9 + a) / (self.n_records * self.vslab);
                }
            }
            ContactStressSource::PerBody => {
                for (a, x) in sc.iter_mut().enumerate() {
                    *x = self.at(c + a) / (self.n_stress * self.vslab);
                }
            }
            ContactStressSource::None => {}
        }
        sc
    }
}

/// Centred differences `(f[k+1] − f[k−1])/(2h)`; one-sided `(f[k+1] − f[k])/h` or
/// `(f[k] − f[k−1])/h` where a neighbour is missing (NaN) or at the ends; NaN if both are or
/// if `f[k]` itself is missing (an empty slab).
pub fn derivative(f: &[f64], h: f64) -> Vec<f64> {
    let n = f.len();
    (0..n)
        .map(|k| {
            let c = f[k];
            if !c.is_finite() {
                return f64::NAN;
            }
            let l = if k > 0 { f[k - 1] } else { f64::NAN };
            let r = if k + 1 < n { f[k + 1] } else { f64::NAN };
            if l.is_finite() && r.is_finite() {
                (r - l) / (2.0 * h)
            } else if r.is_finite() {
                (r - c) / h
            } else if l.is_finite() {
                (c - l) / h
            } else {
                f64::NAN
            }
        })
        .collect()
}

/// Fields of one species in the slabs of one set.
#[derive(Debug, Clone, Default)]
pub struct SpeciesProfile {
    /// Bodies per frame.
    pub n: Vec<f64>,
    /// Volume fraction φ_s.
    pub phi: Vec<f64>,
    /// Concentration φ_s/φ (NaN where φ = 0).
    pub conc: Vec<f64>,
    /// Number-mean velocity [√(gd)] (NaN where empty).
    pub v: Vec<[f64; 3]>,
    /// Number-mean ω_z [√(g/d)].
    pub omega_z: Vec<f64>,
    /// Number-mean |ω_z| [√(g/d)].
    pub abs_omega_z: Vec<f64>,
    /// Streaming stress (m N/V)[⟨cc⟩ − vv], row-major [mg/d²] (zero where empty).
    pub sigma_s: Vec<[f64; 9]>,
}

/// Slab fields of one set of frames.
#[derive(Debug, Clone, Default)]
pub struct SlabProfile {
    /// Frames in the set.
    pub frames: u64,
    /// First frame time.
    pub t_first: f64,
    /// Last frame time.
    pub t_last: f64,
    /// How σ_c was obtained.
    pub contact_source: ContactStressSource,
    /// Slab centres [d].
    pub y_mid: Vec<f64>,
    /// Per species.
    pub species: Vec<SpeciesProfile>,
    /// Total φ.
    pub phi: Vec<f64>,
    /// Mass-weighted mean velocity of all bodies (NaN where empty) [√(gd)].
    pub v: Vec<[f64; 3]>,
    /// Volume-averaged density Σφ_s ρ_s/φ [m/d³].
    pub rho_p: Vec<f64>,
    /// d_mix = Σφ_s d_s/φ [d].
    pub d_mix: Vec<f64>,
    /// Streaming stress (sum over species) [mg/d²].
    pub sigma_s: Vec<[f64; 9]>,
    /// Contact stress [mg/d²].
    pub sigma_c: Vec<[f64; 9]>,
    /// Total stress [mg/d²].
    pub sigma: Vec<[f64; 9]>,
    /// P = tr σ/3 [mg/d²].
    pub pressure: Vec<f64>,
    /// τ_xy = σ_xy [mg/d²].
    pub tau_xy: Vec<f64>,
    /// γ̇ = dv_x/dy [√(g/d)].
    pub gamma_dot: Vec<f64>,
    /// μ = |τ_xy|/P.
    pub mu: Vec<f64>,
    /// I = |γ̇| d_mix/√(P/ρ_p).
    pub inertial: Vec<f64>,
}

impl SlabProfile {
    /// Per slab, v_x of species `s` minus that of the first species [√(gd)] (NaN where either
    /// has no body): the paired difference of one set.
    pub fn vx_minus_first(&self, s: usize) -> Vec<f64> {
        (self.species[s].v.iter().zip(&self.species[0].v))
            .map(|(x, a)| x[0] - a[0])
            .collect()
    }

    fn empty(ns: usize, n: usize, set: &Block, source: ContactStressSource) -> Self {
        let nan = vec![f64::NAN; n];
        let nan3 = vec![[f64::NAN; 3]; n];
        SlabProfile {
            frames: set.frames,
            t_first: set.t_first,
            t_last: set.t_last,
            contact_source: source,
            y_mid: vec![0.0; n],
            species: (0..ns)
                .map(|_| SpeciesProfile {
                    n: vec![0.0; n],
                    phi: vec![0.0; n],
                    conc: nan.clone(),
                    v: nan3.clone(),
                    omega_z: nan.clone(),
                    abs_omega_z: nan.clone(),
                    sigma_s: vec![[0.0; 9]; n],
                })
                .collect(),
            phi: vec![0.0; n],
            v: nan3,
            rho_p: nan.clone(),
            d_mix: nan.clone(),
            sigma_s: vec![[0.0; 9]; n],
            sigma_c: vec![[0.0; 9]; n],
            sigma: vec![[0.0; 9]; n],
            pressure: vec![0.0; n],
            tau_xy: vec![0.0; n],
            gamma_dot: nan.clone(),
            mu: nan.clone(),
            inertial: nan,
        }
    }

    /// Mixture fields of slab `k` from the species totals: φ = Σφ_s, the mass-weighted velocity
    /// v = Σ m_s Σv / Σ m_s N_s [√(gd)] (if there is mass), and where φ > 0 the density
    /// ρ_p = Σφ_s ρ_s/φ [m/d³], d_mix = Σφ_s d_s/φ [d] and the concentrations φ_s/φ.
    fn set_mixture(&mut self, k: usize, tot: &SlabTotals) {
        let (phi, mass, mom) = (tot.phi, tot.mass, tot.mom);
        self.phi[k] = phi;
        if mass > 0.0 {
            self.v[k] = [mom[0] / mass, mom[1] / mass, mom[2] / mass];
        }
        if phi > 0.0 {
            self.rho_p[k] = tot.rho_phi / phi;
            self.d_mix[k] = tot.d_phi / phi;
            for sp in &mut self.species {
                sp.conc[k] = sp.phi[k] / phi;
            }
        }
    }

    /// Stresses of slab `k` [mg/d²] from the streaming `ss` and contact `sc` stresses:
    /// σ = σ_s + σ_c, P = tr σ/3, τ_xy = σ_xy.
    fn set_stresses(&mut self, k: usize, ss: [f64; 9], sc: [f64; 9]) {
        let mut st = [0.0; 9];
        for a in 0..9 {
            st[a] = ss[a] + sc[a];
        }
        self.sigma_s[k] = ss;
        self.sigma_c[k] = sc;
        self.sigma[k] = st;
        let pr = (st[0] + st[4] + st[8]) / 3.0;
        self.pressure[k] = pr;
        self.tau_xy[k] = st[1];
    }

    /// Shear rate γ̇ = dv_x/dy [√(g/d)]: centred differences of the slab v_x profile (one-sided
    /// at the ends or next to an empty slab, see [`derivative`]); then, where φ > 0 and P > 0,
    /// the friction coefficient μ = |τ_xy|/P and the inertial number I = |γ̇| d_mix/√(P/ρ_p).
    fn set_rheology(&mut self, dy: f64) {
        let vx: Vec<f64> = self.v.iter().map(|v| v[0]).collect();
        self.gamma_dot = derivative(&vx, dy);
        for k in 0..self.phi.len() {
            let pr = self.pressure[k];
            if self.phi[k] > 0.0 && pr > 0.0 {
                self.mu[k] = self.tau_xy[k].abs() / pr;
                self.inertial[k] =
                    self.gamma_dot[k].abs() * self.d_mix[k] / (pr / self.rho_p[k]).sqrt();
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Layer thickness and depth averages
// ---------------------------------------------------------------------------------------------

/// Layer thickness δ and the bulk φ: δ is the height above the base surface `y_base` (the
/// origin of heights, [`RunInfo::base_surface`]) where φ falls to 50 % of its bulk value
/// (scanning down from the top, linear interpolation between slab centres; the top of the last
/// slab, of height `dy`, if φ never falls below it), and the bulk φ is the mean φ of the slabs
/// whose centres lie in `[y_base + lo·δ, y_base + hi·δ]`. Solved by fixed-point iteration from
/// δ₀ taken with half the largest φ. `None` if φ is zero everywhere.
pub fn layer_thickness(
    y_mid: &[f64],
    phi: &[f64],
    dy: f64,
    y_base: f64,
    lo: f64,
    hi: f64,
) -> Option<(f64, f64)> {
    let n = y_mid.len().min(phi.len());
    if n == 0 {
        return None;
    }
    let y_min = y_base;
    let pmax = phi[..n]
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    if pmax <= 0.0 {
        return None;
    }
    let crossing = |th: f64| -> Option<f64> {
        let k = (0..n).rev().find(|&k| phi[k].is_finite() && phi[k] >= th)?;
        let y = if k + 1 == n {
            y_mid[k] + 0.5 * dy
        } else {
            let a = phi[k];
            let b = if phi[k + 1].is_finite() {
                phi[k + 1]
            } else {
                0.0
            };
            y_mid[k] + (a - th) / (a - b) * (y_mid[k + 1] - y_mid[k])
        };
        Some(y - y_min)
    };
    let bulk_of = |delta: f64| -> f64 {
        let (a, b) = (y_min + lo * delta, y_min + hi * delta);
        let v: Vec<f64> = (0..n)
            .filter(|&k| y_mid[k] >= a && y_mid[k] <= b && phi[k].is_finite())
            .map(|k| phi[k])
            .collect();
        if v.is_empty() {
            // Region thinner than a slab: the slab nearest to its middle.
            let m = 0.5 * (a + b);
            let k = (0..n)
                .min_by(|&i, &j| (y_mid[i] - m).abs().total_cmp(&(y_mid[j] - m).abs()))
                .expect("n > 0");
            phi[k]
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let mut delta = crossing(0.5 * pmax)?;
    let mut bulk = bulk_of(delta);
    for _ in 0..100 {
        let next = crossing(0.5 * bulk)?;
        let done = (next - delta).abs() <= 1e-12 * delta.abs().max(1.0);
        delta = next;
        bulk = bulk_of(delta);
        if done {
            break;
        }
    }
    Some((delta, bulk))
}

/// Indices of the slabs whose centres lie in the dense region `[y_base + lo·δ, y_base + hi·δ]`
/// (heights above the base surface).
pub fn dense_slabs(y_mid: &[f64], y_base: f64, delta: f64, lo: f64, hi: f64) -> Vec<usize> {
    let (a, b) = (y_base + lo * delta, y_base + hi * delta);
    (0..y_mid.len())
        .filter(|&k| y_mid[k] >= a && y_mid[k] <= b)
        .collect()
}

/// Mean of the finite `values[k]` over `slabs` (NaN if none).
pub fn mean_over(values: &[f64], slabs: &[usize]) -> f64 {
    let v: Vec<f64> = slabs
        .iter()
        .filter_map(|&k| values.get(k).copied())
        .filter(|x| x.is_finite())
        .collect();
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

// ---------------------------------------------------------------------------------------------
// Writers
// ---------------------------------------------------------------------------------------------

/// Converts an error into a [`ConsumerError::Other`] with context.
/// An optional number for people: `digits` significant digits, or "none".
pub fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) if x.is_finite() => {
            let mag = if x == 0.0 {
                0
            } else {
                x.abs().log10().floor() as i64
            };
            let decimals = (digits as i64 - 1 - mag).clamp(0, 12) as usize;
            format!("{x:.decimals$}")
        }
        Some(x) => format!("{x}"),
        None => "none".into(),
    }
}

pub fn other(what: &str, e: impl std::fmt::Display) -> ConsumerError {
    ConsumerError::Other(format!("{what}: {e}"))
}

/// One CSV column: header text (name and unit, e.g. `phi [-]`) and values.
#[derive(Debug, Clone)]
pub struct Column {
    /// Header cell, name with unit in brackets.
    pub header: String,
    /// Values, one per row.
    pub values: Vec<f64>,
}

impl Column {
    /// A column `name [unit]`.
    pub fn new(name: &str, unit: &str, values: Vec<f64>) -> Column {
        Column {
            header: format!("{name} [{unit}]"),
            values,
        }
    }
}

/// A CSV table as read back: the header cells and the rows (lines starting with `#` are
/// comments; rows may be shorter or longer than the header).
#[derive(Clone, Debug, Default)]
pub struct CsvTable {
    pub header: Vec<String>,
    pub rows: Vec<Vec<String>>,
}

impl CsvTable {
    /// Parses CSV text with the `csv` crate (quoted cells with commas read as one cell).
    pub fn parse(text: &str) -> Result<CsvTable, String> {
        CsvTable::parse_with(text, true)
    }

    /// Parses CSV text with no header row (a `#` comment line may stand for one).
    pub fn parse_rows(text: &str) -> Result<CsvTable, String> {
        CsvTable::parse_with(text, false)
    }

    /// Reads and parses a file; the message names it.
    pub fn read(path: &Path) -> Result<CsvTable, String> {
        CsvTable::read_with(path, true)
    }

    /// [`CsvTable::parse_rows`] of a file; the message names it.
    pub fn read_rows(path: &Path) -> Result<CsvTable, String> {
        CsvTable::read_with(path, false)
    }

    fn parse_with(text: &str, has_header: bool) -> Result<CsvTable, String> {
        let mut r = csv::ReaderBuilder::new()
            .comment(Some(b'#'))
            .flexible(true)
            .has_headers(has_header)
            .from_reader(text.as_bytes());
        let header = if has_header {
            let h = r.headers().map_err(|e| e.to_string())?;
            h.iter().map(String::from).collect()
        } else {
            Vec::new()
        };
        let rows = r
            .records()
            .map(|rec| rec.map(|r| r.iter().map(String::from).collect()))
            .collect::<Result<_, _>>()
            .map_err(|e| e.to_string())?;
        Ok(CsvTable { header, rows })
    }

    fn read_with(path: &Path, has_header: bool) -> Result<CsvTable, String> {
        let text =
            fs::read_to_string(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
        CsvTable::parse_with(&text, has_header).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// The index of the column whose header, less its ` [unit]`, is `name`.
    pub fn column(&self, name: &str) -> Option<usize> {
        self.header
            .iter()
            .position(|h| h.split(" [").next().unwrap_or("").trim() == name)
    }

    /// Cell `c` of row `r` as a number (NaN if missing or not a number).
    pub fn number(&self, r: usize, c: usize) -> f64 {
        self.rows
            .get(r)
            .and_then(|row| row.get(c))
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or(f64::NAN)
    }

    /// The named columns as numbers, row by row ([`CsvTable::column`], [`CsvTable::number`]);
    /// the message names a missing column.
    pub fn numeric_columns(&self, names: &[&str]) -> Result<Vec<Vec<f64>>, String> {
        names
            .iter()
            .map(|n| {
                let c = self.column(n).ok_or_else(|| format!("no column {n}"))?;
                Ok((0..self.rows.len()).map(|r| self.number(r, c)).collect())
            })
            .collect()
    }
}

/// Points `(x[k], y[k])` with both finite.
pub fn finite_points(x: &[f64], y: &[f64]) -> Vec<(f64, f64)> {
    x.iter()
        .zip(y)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .map(|(&a, &b)| (a, b))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Columns by name less their unit, as numbers (NaN for a cell that is not one); a missing
    /// column is named.
    #[test]
    fn numeric_columns_by_name() {
        let t = CsvTable::parse("y_mid [d],conc_B [-]\n0.5,0.25\n1.5,x\n").unwrap();
        let c = t.numeric_columns(&["conc_B", "y_mid"]).unwrap();
        assert_eq!(c[0][0], 0.25);
        assert!(c[0][1].is_nan());
        assert_eq!(c[1], [0.5, 1.5]);
        assert_eq!(t.numeric_columns(&["phi"]).unwrap_err(), "no column phi");
    }

    /// The base surface is the mean top of the base's component spheres, with each component
    /// placed by its body's orientation; a flat plate (no base bodies) gives 0.
    #[test]
    fn base_surface_is_the_mean_top_of_the_base_spheres() {
        let mut h = crate::analysis::testutil::header(24.0);
        // the test base: spheres of d = 1 at y = 0.5, so every top is at 1
        assert_eq!(base_surface(&h), 1.0);
        // one off-centre component (body x offset 0.3, d = 0.8) on a body turned 90° about z,
        // so the offset points along +y: its top is y + 0.3 + 0.4
        let sp = h.species.iter_mut().find(|s| s.frozen).unwrap();
        sp.components = vec![proto::Component {
            offset: vec![0.3, 0.0, 0.0],
            diameter: 0.8,
        }];
        let b = h.base.as_mut().unwrap();
        let (s, c) = (
            std::f64::consts::FRAC_PI_4.sin(),
            std::f64::consts::FRAC_PI_4.cos(),
        );
        let n = b.id.len();
        b.orientation = (0..n).flat_map(|_| [0.0, 0.0, s, c]).collect();
        for k in 0..n {
            b.position[3 * k + 1] = 0.5 + k as f64;
        }
        let mean_y = (0..n).map(|k| 0.5 + k as f64).sum::<f64>() / n as f64;
        assert!((base_surface(&h) - (mean_y + 0.7)).abs() < 1e-12);
        h.base = None;
        assert_eq!(base_surface(&h), 0.0);
    }

    #[test]
    fn mean_err_basic() {
        let (m, e) = mean_err(&[1.0, 2.0, 3.0, f64::NAN]);
        assert_eq!(m, 2.0);
        assert!((e - 1.0 / 3f64.sqrt()).abs() < 1e-15);
        assert!(mean_err(&[5.0]).1.is_nan());
        assert!(mean_err(&[]).0.is_nan());
    }

    #[test]
    fn sphere_slabs_sum_to_sphere_volume() {
        let r = 0.43;
        let mut tot = 0.0;
        let mut n = 0;
        sphere_slab_volumes(3.27, r, 0.0, 0.3, |_, v| {
            tot += v;
            n += 1;
        });
        let want = 4.0 / 3.0 * std::f64::consts::PI * r * r * r;
        assert!((tot - want).abs() < 1e-13, "{tot} {want}");
        assert_eq!(n, 4);
        // Hemisphere.
        assert!(
            (sphere_volume_below(1.0, 0.5, 1.0) - want / 2.0 * (0.5f64 / r).powi(3)).abs() < 1e-14
        );
    }

    #[test]
    fn quaternion_rotation() {
        // 90° about z: x → y.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let v = rotate([0.0, 0.0, h, h], [1.0, 0.0, 0.0]);
        assert!((v[0]).abs() < 1e-15 && (v[1] - 1.0).abs() < 1e-15);
    }

    #[test]
    fn block_series_sets_are_balanced_and_ordered() {
        let mut b = BlockSeries::new(8);
        for i in 0..1000 {
            let s = b.begin_frame(i as f64);
            if s.is_empty() {
                s.resize(1, 0.0);
            }
            s[0] += i as f64;
        }
        assert_eq!(b.frames(), 1000);
        let sets = b.sets(4);
        assert_eq!(sets.len(), 4);
        let total: u64 = sets.iter().map(|s| s.frames).sum();
        assert_eq!(total, 1000);
        for s in &sets {
            assert!((s.frames as i64 - 250).abs() <= 128, "{}", s.frames);
        }
        // Sums preserved and sets consecutive.
        let sum: f64 = sets.iter().map(|s| s.sums[0]).sum();
        assert_eq!(sum, (0..1000).sum::<i64>() as f64);
        for w in sets.windows(2) {
            assert_eq!(w[0].t_last + 1.0, w[1].t_first);
        }
        // With the real limit (64 per set) the imbalance is at most 1/32 of a set.
        let mut b = BlockSeries::new(64 * 4);
        for i in 0..10_001 {
            b.begin_frame(i as f64);
        }
        for s in b.sets(4) {
            assert!(
                (s.frames as f64 / 2500.25 - 1.0).abs() < 1.0 / 32.0,
                "{}",
                s.frames
            );
        }
    }

    #[test]
    fn layer_thickness_of_a_step_profile() {
        let y: Vec<f64> = (0..40).map(|k| k as f64 + 0.5).collect();
        let phi: Vec<f64> = y
            .iter()
            .map(|&v| if v < 20.0 { 0.58 } else { 0.0 })
            .collect();
        let (d, bulk) = layer_thickness(&y, &phi, 1.0, 0.0, 0.2, 0.8).unwrap();
        assert!((d - 20.0).abs() < 1e-12, "{d}");
        assert!((bulk - 0.58).abs() < 1e-12);
        // A linear tail: φ = 0.6 up to 10, then falling to 0 at 20 (half at 15).
        let phi: Vec<f64> = y
            .iter()
            .map(|&v| {
                if v < 10.0 {
                    0.6
                } else {
                    (0.6 * (20.0 - v) / 10.0).max(0.0)
                }
            })
            .collect();
        let (d, _) = layer_thickness(&y, &phi, 1.0, 0.0, 0.2, 0.8).unwrap();
        // Bulk over [0.2δ, 0.8δ] includes part of the tail: δ slightly above 15.
        assert!(d > 14.0 && d < 16.5, "{d}");
        assert!(layer_thickness(&y, &vec![0.0; 40], 1.0, 0.0, 0.2, 0.8).is_none());
    }

    #[test]
    fn derivative_rules() {
        let f = [0.0, 1.0, 4.0, f64::NAN, 16.0];
        let d = derivative(&f, 1.0);
        assert_eq!(d[0], 1.0);
        assert_eq!(d[1], 2.0);
        assert_eq!(d[2], 3.0);
        assert!(d[3].is_nan());
        assert!(d[4].is_nan());
    }
}
