//! Slab profiles of the steady flow (the paper's bins), their stresses and rheology, the layer
//! thickness δ and the Péclet fit: [`ProfilesConsumer`].
//!
//! Per slab of height `bin_dy` (from `y_min` up to the highest body seen) and per set of frames:
//! - per species: bodies per frame `n_X`, volume fraction `φ_X` (`centre` or `exact` mode),
//!   number-mean velocity `v_X` and angular velocity `ω_z,X`, streaming stress
//!   `σ_s,X = (m_X N_X/V)[⟨cc⟩ − v_X v_X]` (N_X per frame; ⟨⟩ over bodies and frames);
//! - totals: `φ = Σ φ_X`, concentrations `φ_X/φ`, the mass-weighted velocity `v`, `ρ_p = Σφ_Xρ_X/φ`,
//!   `d_mix = Σφ_X d_X/φ` (d per the `d_mix` choice), `σ = Σσ_s,X + σ_c`
//!   (compression-positive), `P = tr σ/3`, `τ_xy = σ_xy` (force along x times branch along y),
//!   `γ̇ = dv_x/dy` (centred differences of the slab profile), `μ = |τ_xy|/P`,
//!   `I = |γ̇| d_mix/√(P/ρ_p)`;
//! - contact stress `σ_c`: with `ContactRecord`s in the stream, each contact's `F⊗x_ij` is spread
//!   along its branch vector over the slabs it crosses (method of planes); otherwise each body's
//!   share `½ΣF⊗x_ij` (the frame's `contact_stress`) goes to the slab of its centre (per-body
//!   assignment). The method used is written in the outputs.
//!
//! Frames with time ≥ `t_start` are split in `n_sets` equal consecutive sets; every column is
//! the mean over sets ± the standard error over sets. δ is where φ falls to half its bulk value
//! (see [`common::layer_thickness`]); depth averages are over slabs with centres in
//! `[y_min + dense_lo·δ, y_min + dense_hi·δ]`.
//!
//! Outputs (in `finish`): `profiles.csv`, `profiles.json` ([`ProfileSummary`]), `profiles.svg`
//! (six panels: v_x, φ_B/φ, φ, τ_xy, P, γ̇ against y).

// Units are written in brackets ("[d]", "[mg/d²]"), which rustdoc would read as links.
#![allow(rustdoc::broken_intra_doc_links)]

use serde::{Deserialize, Serialize};

use super::common::{
    dense_slabs, layer_thickness, mean_err_columns, mean_over, nan_null, Column,
    ContactStressSource, RunInfo, SlabAccumulator, SlabProfile, SpeciesInfo, Stat,
};
use super::mid_slope::{mid_slope, MidSlope};
use super::segregation::{fit_segregation, SegregationSummary};
use super::settings::{AnalysisConfig, DMixChoice, PhiMode};
use crate::stream::proto;
use crate::stream::{Consumer, ConsumerError, Message};

/// Per-species part of [`ProfileSummary`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeciesSummary {
    /// The species (letter, id, name, mass, volume, diameters, λ).
    pub species: SpeciesInfo,
    /// Depth-averaged φ_X over the dense region.
    pub phi_dense: Stat,
    /// Depth-averaged concentration φ_X/φ over the dense region.
    pub conc_dense: Stat,
    /// Depth-averaged v_x of the species over the dense region [√(gd)].
    pub vx_dense: Stat,
    /// The same for v_x of this species minus that of the first species (A), set by set [√(gd)]:
    /// the paired difference, whose error leaves out what the two share. Per set it averages
    /// the dense slabs where both species have a v_x (a slab without B in a set is left out of
    /// that set's difference, where `vx_dense` of A keeps it). 0 ± 0 for A itself (NaN without
    /// dense slabs); NaN in a summary written before it existed.
    #[serde(default = "Stat::nan")]
    pub vx_dense_minus_first: Stat,
}

/// The summary of a profiles run (`profiles.json`); deserialisable, for
/// [`crate::study::rheology::collect_rheology`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProfileSummary {
    /// Run label (from the analysis settings).
    pub label: String,
    /// Inclination β [degrees], if known.
    pub angle_deg: Option<f64>,
    /// Where β came from.
    pub angle_source: String,
    /// tan β (the expected bulk μ), if β is known.
    pub tan_beta: Option<f64>,
    /// Lower edge of slab 0 [d] (absolute y, from the flat plate).
    pub y_min: f64,
    /// The base surface y_b, the origin of heights above the base (δ, y*, the dense region):
    /// the mean top of the base's component spheres [d], 0 on a flat plate.
    #[serde(default, with = "nan_null")]
    pub base_surface: f64,
    /// Slab height [d].
    pub bin_dy: f64,
    /// Volume-fraction mode ("centre" or "exact").
    pub volume_fraction_mode: PhiMode,
    /// Which diameter enters d_mix.
    pub d_mix_choice: DMixChoice,
    /// How the contact stress was obtained.
    pub contact_stress_method: ContactStressSource,
    /// Averaging start [√(d/g)] (−∞ is written as null and read back as NaN).
    #[serde(with = "nan_null")]
    pub t_start: f64,
    /// First averaged frame time [√(d/g)] (NaN/null if none).
    #[serde(with = "nan_null")]
    pub t_first: f64,
    /// Last averaged frame time [√(d/g)].
    #[serde(with = "nan_null")]
    pub t_last: f64,
    /// Number of non-empty sets.
    pub n_sets: usize,
    /// Frames in each set.
    pub frames_per_set: Vec<u64>,
    /// Layer thickness δ [d]: `mean` from the set-averaged φ profile, `err` the standard error
    /// of the per-set values.
    pub delta: Stat,
    /// Bulk φ (mean over the dense region) used for δ.
    pub bulk_phi: Stat,
    /// The dense region `[y_b + dense_lo·δ, y_b + dense_hi·δ]` [d], absolute y (None without δ).
    pub dense_region: Option<[f64; 2]>,
    /// Number of slabs in the dense region.
    pub dense_slabs: usize,
    /// Depth-averaged μ = |τ_xy|/P.
    pub mu: Stat,
    /// Depth-averaged φ.
    pub phi: Stat,
    /// Depth-averaged inertial number I.
    pub inertial_number: Stat,
    /// Depth-averaged P [mg/d²].
    pub pressure: Stat,
    /// Depth-averaged τ_xy [mg/d²].
    pub tau_xy: Stat,
    /// Depth-averaged γ̇ [√(g/d)].
    pub gamma_dot: Stat,
    /// Depth-averaged d_mix [d].
    pub d_mix: Stat,
    /// Depth-averaged ρ_p [m/d³].
    pub rho_p: Stat,
    /// Per species.
    pub species: Vec<SpeciesSummary>,
    /// The one mid-layer slope d(φ_B/φ)/dy [1/d] with its error over sets (two mobile species
    /// only; see [`super::mid_slope`]).
    #[serde(default)]
    pub mid_slope: Option<MidSlope>,
    /// Péclet fit (two mobile species only).
    pub segregation: Option<SegregationSummary>,
    /// Definitions and warnings.
    pub notes: Vec<String>,
}

/// One per-slab quantity: mean over sets and standard error.
#[derive(Debug, Clone)]
pub struct TableColumn {
    /// Column name, e.g. "phi_B".
    pub name: String,
    /// Unit, e.g. "mg/d^2".
    pub unit: &'static str,
    /// Mean over sets, per slab.
    pub mean: Vec<f64>,
    /// Standard error over sets, per slab.
    pub err: Vec<f64>,
}

/// The per-slab table behind `profiles.csv`.
#[derive(Debug, Clone, Default)]
pub struct ProfileTable {
    /// Slab centres [d] (absolute y, from the flat plate).
    pub y_mid: Vec<f64>,
    /// The base surface y_b [d]; `y_mid − y_b` is the height above the base.
    pub base_surface: f64,
    /// Columns, in CSV order.
    pub columns: Vec<TableColumn>,
}

impl ProfileTable {
    /// The column `name`.
    pub fn get(&self, name: &str) -> Option<&TableColumn> {
        self.columns.iter().find(|c| c.name == name)
    }

    /// Mean values of `name` (NaNs if absent).
    pub fn mean(&self, name: &str) -> Vec<f64> {
        self.get(name)
            .map(|c| c.mean.clone())
            .unwrap_or_else(|| vec![f64::NAN; self.y_mid.len()])
    }

    /// CSV columns: y_mid, y_above_base, then each quantity followed by its `_err`.
    pub fn csv_columns(&self) -> Vec<Column> {
        let above = self.y_mid.iter().map(|y| y - self.base_surface).collect();
        let mut v = vec![
            Column::new("y_mid", "d", self.y_mid.clone()),
            Column::new("y_above_base", "d", above),
        ];
        for c in &self.columns {
            v.push(Column::new(&c.name, c.unit, c.mean.clone()));
            v.push(Column::new(
                &format!("{}_err", c.name),
                c.unit,
                c.err.clone(),
            ));
        }
        v
    }
}

/// Everything [`compute_profiles`] derives.
#[derive(Debug, Clone)]
pub struct ProfilesResult {
    /// The JSON summary.
    pub summary: ProfileSummary,
    /// The per-slab table.
    pub table: ProfileTable,
    /// The per-set slab fields.
    pub sets: Vec<SlabProfile>,
}

/// Per-set columns of a slab profile, in CSV order: (name, unit, values).
pub fn set_columns(p: &SlabProfile, info: &RunInfo) -> Vec<(String, &'static str, Vec<f64>)> {
    let ns = info.n_species();
    let mut v: Vec<(String, &'static str, Vec<f64>)> = Vec::new();
    let l = |s: usize| info.species[s].letter.clone();
    v.push(("phi".into(), "-", p.phi.clone()));
    for s in 0..ns {
        v.push((format!("phi_{}", l(s)), "-", p.species[s].phi.clone()));
    }
    if ns >= 2 {
        for s in 0..ns {
            v.push((format!("conc_{}", l(s)), "-", p.species[s].conc.clone()));
        }
    }
    let comp = |a: &[[f64; 3]], i: usize| a.iter().map(|x| x[i]).collect::<Vec<f64>>();
    for (i, c) in ["vx", "vy", "vz"].iter().enumerate() {
        v.push((c.to_string(), "sqrt(gd)", comp(&p.v, i)));
    }
    for s in 0..ns {
        for (i, c) in ["vx", "vy", "vz"].iter().enumerate() {
            v.push((
                format!("{c}_{}", l(s)),
                "sqrt(gd)",
                comp(&p.species[s].v, i),
            ));
        }
    }
    // the paired difference v_x,X − v_x,A of each set: A and B see the same flow, so its error
    // over sets leaves out the drift and the fluctuations they share (finding 5 of the paper)
    for s in 1..ns {
        let d = p.vx_minus_first(s);
        v.push((format!("vx_{}_minus_{}", l(s), l(0)), "sqrt(gd)", d));
    }
    for s in 0..ns {
        v.push((
            format!("omega_z_{}", l(s)),
            "sqrt(g/d)",
            p.species[s].omega_z.clone(),
        ));
    }
    for s in 0..ns {
        v.push((
            format!("n_{}", l(s)),
            "bodies/frame",
            p.species[s].n.clone(),
        ));
    }
    v.push(("rho_p".into(), "m/d^3", p.rho_p.clone()));
    v.push(("d_mix".into(), "d", p.d_mix.clone()));
    v.push(("P".into(), "mg/d^2", p.pressure.clone()));
    v.push(("tau_xy".into(), "mg/d^2", p.tau_xy.clone()));
    v.push(("gamma_dot".into(), "sqrt(g/d)", p.gamma_dot.clone()));
    v.push(("mu".into(), "-", p.mu.clone()));
    v.push(("I".into(), "-", p.inertial.clone()));
    let t = |a: &[[f64; 9]], i: usize| a.iter().map(|x| x[i]).collect::<Vec<f64>>();
    let comps = [("xx", 0), ("yy", 4), ("zz", 8), ("xy", 1), ("yx", 3)];
    for &(n, i) in &comps {
        v.push((format!("sigma_{n}"), "mg/d^2", t(&p.sigma, i)));
    }
    for &(n, i) in &comps[..4] {
        v.push((format!("sigma_s_{n}"), "mg/d^2", t(&p.sigma_s, i)));
    }
    for &(n, i) in &comps {
        v.push((format!("sigma_c_{n}"), "mg/d^2", t(&p.sigma_c, i)));
    }
    for s in 0..ns {
        for &(n, i) in &comps[..4] {
            v.push((
                format!("sigma_s_{n}_{}", l(s)),
                "mg/d^2",
                t(&p.species[s].sigma_s, i),
            ));
        }
    }
    v
}

/// Derives the table and the summary from an accumulator (see the module documentation).
pub fn compute_profiles(
    acc: &SlabAccumulator,
    info: &RunInfo,
    cfg: &AnalysisConfig,
) -> ProfilesResult {
    let a = &cfg.averaging;
    let y_base = info.base_surface;
    let dy = cfg.slabs.bin_dy;
    let blocks = acc.sets(a.n_sets);
    let nslabs = acc.n_slabs(&blocks);
    let sets: Vec<SlabProfile> = blocks.iter().map(|b| acc.derive(b, info, nslabs)).collect();
    let table = profile_table(acc, info, cfg, &sets, nslabs);
    let (lo, hi) = (a.dense_lo, a.dense_hi);
    let layer = DenseLayer::of(&table, &sets, cfg, y_base);
    let delta = layer.delta;
    let dstat = |f: &dyn Fn(&SlabProfile) -> Vec<f64>| -> Stat {
        let v: Vec<f64> = sets
            .iter()
            .map(|p| mean_over(&f(p), &layer.dense))
            .collect();
        Stat::of(&v)
    };
    let mid_slope = (info.n_species() == 2).then(|| mid_slope(&sets, y_base, delta, dy));
    let segregation = mid_slope
        .as_ref()
        .map(|m| segregation_of(info, &table, m.value, delta, cfg));
    let source = contact_source(&sets);
    let summary = ProfileSummary {
        label: cfg.label.clone(),
        angle_deg: info.angle_deg,
        angle_source: info.angle_source.clone(),
        tan_beta: info.angle_deg.map(|b| b.to_radians().tan()),
        y_min: cfg.slabs.y_min,
        base_surface: y_base,
        bin_dy: cfg.slabs.bin_dy,
        volume_fraction_mode: cfg.slabs.volume_fraction,
        d_mix_choice: cfg.slabs.d_mix,
        contact_stress_method: source,
        t_start: a.t_start,
        t_first: sets.first().map_or(f64::NAN, |p| p.t_first),
        t_last: sets.last().map_or(f64::NAN, |p| p.t_last),
        n_sets: sets.len(),
        frames_per_set: sets.iter().map(|p| p.frames).collect(),
        delta: Stat {
            mean: delta,
            err: Stat::of(&layer.delta_sets).err,
        },
        bulk_phi: Stat {
            mean: layer.bulk_phi,
            err: Stat::of(&layer.bulk_sets).err,
        },
        dense_region: if delta.is_finite() {
            Some([y_base + lo * delta, y_base + hi * delta])
        } else {
            None
        },
        dense_slabs: layer.dense.len(),
        mu: dstat(&|p| p.mu.clone()),
        phi: dstat(&|p| p.phi.clone()),
        inertial_number: dstat(&|p| p.inertial.clone()),
        pressure: dstat(&|p| p.pressure.clone()),
        tau_xy: dstat(&|p| p.tau_xy.clone()),
        gamma_dot: dstat(&|p| p.gamma_dot.clone()),
        d_mix: dstat(&|p| p.d_mix.clone()),
        rho_p: dstat(&|p| p.rho_p.clone()),
        species: species_summaries(info, &sets, &layer.dense),
        mid_slope,
        segregation,
        notes: profile_notes(acc, cfg, source, y_base),
    };
    ProfilesResult {
        summary,
        table,
        sets,
    }
}

/// The fit of the concentration profile of B to the theory, with the mid-layer slope `slope`.
fn segregation_of(
    info: &RunInfo,
    table: &ProfileTable,
    slope: f64,
    delta: f64,
    cfg: &AnalysisConfig,
) -> SegregationSummary {
    let phis = vec![table.mean("phi_A"), table.mean("phi_B")];
    fit_segregation(
        &info.species,
        &table.y_mid,
        &phis,
        info.base_surface,
        delta,
        slope,
        cfg.averaging.dense_lo,
        cfg.averaging.dense_hi,
    )
}

/// Each species' φ, concentration φ_X/φ and v_x [√(gd)] over the dense slabs, mean ± standard
/// error over the sets.
fn species_summaries(info: &RunInfo, sets: &[SlabProfile], dense: &[usize]) -> Vec<SpeciesSummary> {
    let dstat = |f: &dyn Fn(&SlabProfile) -> Vec<f64>| -> Stat {
        let v: Vec<f64> = sets.iter().map(|p| mean_over(&f(p), dense)).collect();
        Stat::of(&v)
    };
    (0..info.n_species())
        .map(|s| SpeciesSummary {
            species: info.species[s].clone(),
            phi_dense: dstat(&|p| p.species[s].phi.clone()),
            conc_dense: dstat(&|p| p.species[s].conc.clone()),
            vx_dense: dstat(&|p| p.species[s].v.iter().map(|v| v[0]).collect()),
            vx_dense_minus_first: dstat(&|p| p.vx_minus_first(s)),
        })
        .collect()
}

/// The slab table: y_mid [d] and every per-set column as mean ± standard error over the sets
/// (NaN columns of `nslabs` rows when there is no set).
fn profile_table(
    acc: &SlabAccumulator,
    info: &RunInfo,
    cfg: &AnalysisConfig,
    sets: &[SlabProfile],
    nslabs: usize,
) -> ProfileTable {
    let mut table = ProfileTable {
        y_mid: (0..nslabs)
            .map(|k| cfg.slabs.y_min + (k as f64 + 0.5) * cfg.slabs.bin_dy)
            .collect(),
        base_surface: info.base_surface,
        columns: Vec::new(),
    };
    let per_set: Vec<Vec<(String, &'static str, Vec<f64>)>> =
        sets.iter().map(|p| set_columns(p, info)).collect();
    let template = match per_set.first() {
        Some(t) => t.clone(),
        None => set_columns(&acc.derive(&Default::default(), info, 0), info),
    };
    for (ci, (name, unit, _)) in template.iter().enumerate() {
        let vals: Vec<Vec<f64>> = per_set.iter().map(|c| c[ci].2.clone()).collect();
        let (mean, err) = mean_err_columns(&vals);
        let (mean, err) = if mean.is_empty() {
            (vec![f64::NAN; nslabs], vec![f64::NAN; nslabs])
        } else {
            (mean, err)
        };
        table.columns.push(TableColumn {
            name: name.clone(),
            unit,
            mean,
            err,
        });
    }
    table
}

/// The flowing layer: δ [d] of the mean φ profile and of each set, the bulk φ, and the dense
/// slabs (centres within [y_b + lo δ, y_b + hi δ]) with each set's φ over them.
struct DenseLayer {
    delta: f64,
    delta_sets: Vec<f64>,
    bulk_phi: f64,
    bulk_sets: Vec<f64>,
    dense: Vec<usize>,
}

impl DenseLayer {
    fn of(table: &ProfileTable, sets: &[SlabProfile], cfg: &AnalysisConfig, y_base: f64) -> Self {
        let (lo, hi) = (cfg.averaging.dense_lo, cfg.averaging.dense_hi);
        let dy = cfg.slabs.bin_dy;
        let phi_mean = table.mean("phi");
        let lt = layer_thickness(&table.y_mid, &phi_mean, dy, y_base, lo, hi);
        let delta_sets: Vec<f64> = sets
            .iter()
            .map(|p| {
                layer_thickness(&p.y_mid, &p.phi, dy, y_base, lo, hi)
                    .map(|x| x.0)
                    .unwrap_or(f64::NAN)
            })
            .collect();
        let delta = lt.map(|x| x.0).unwrap_or(f64::NAN);
        let dense = if delta.is_finite() {
            dense_slabs(&table.y_mid, y_base, delta, lo, hi)
        } else {
            Vec::new()
        };
        let bulk_sets: Vec<f64> = sets.iter().map(|p| mean_over(&p.phi, &dense)).collect();
        DenseLayer {
            delta,
            delta_sets,
            bulk_phi: lt.map(|x| x.1).unwrap_or(f64::NAN),
            bulk_sets,
            dense,
        }
    }
}

/// The most detailed contact-stress source of any set (records > per body > none).
fn contact_source(sets: &[SlabProfile]) -> ContactStressSource {
    sets.iter()
        .map(|p| p.contact_source)
        .max_by_key(|s| match s {
            ContactStressSource::None => 0,
            ContactStressSource::PerBody => 1,
            ContactStressSource::ContactRecords => 2,
        })
        .unwrap_or(ContactStressSource::None)
}

/// The notes of `profiles.json`: definitions (stresses, means, φ, I, errors, heights, δ), then
/// what was missing or skipped.
fn profile_notes(
    acc: &SlabAccumulator,
    cfg: &AnalysisConfig,
    source: ContactStressSource,
    y_base: f64,
) -> Vec<String> {
    let mut notes = vec![
        format!("contact stress: {}", source.describe()),
        "stresses are compression-positive; P = tr(sigma)/3 (the paper's P = -tr/3 is a sign typo); \
         tau_xy = sigma_xy = (force along x) times (branch along y)"
            .to_string(),
        "v_X, omega_z_X: number means over the bodies of species X whose centres are in the slab; \
         vx, vy, vz: mass-weighted mean of all bodies in the slab; gamma_dot = dvx/dy by centred \
         differences (one-sided at the ends)"
            .to_string(),
        format!(
            "phi: {}",
            match cfg.slabs.volume_fraction {
                PhiMode::Centre => "whole body volume in the slab of its centre (the paper's rule)",
                PhiMode::Exact =>
                    "body volume split by exact sphere-slab intersection of its component spheres",
            }
        ),
        format!(
            "I = |gamma_dot| d_mix / sqrt(P/rho_p), d_mix = sum(phi_X d_X)/phi with d = {} \
             diameter, rho_p = sum(phi_X rho_X)/phi",
            cfg.slabs.d_mix.as_str()
        ),
        "errors: standard error over sets (NaN with one set); sets are equal to within one block \
         (at most 1/32 of a set)"
            .to_string(),
        format!(
            "heights above the base are measured from the base surface y_b = {y_base:.4} d (the \
             mean top of the base's component spheres); y_mid is the absolute height, \
             y_above_base = y_mid - y_b"
        ),
        "delta: height above the base surface where phi falls to 50% of the bulk phi (mean \
         over the dense region), interpolated between slab centres"
            .to_string(),
    ];
    if acc.frames() == 0 {
        notes.push(format!(
            "no frames at or after t_start = {}: outputs are empty",
            cfg.averaging.t_start
        ));
    }
    if acc.skipped_contacts > 0 {
        notes.push(format!(
            "{} contacts of contact records skipped (unknown body position)",
            acc.skipped_contacts
        ));
    }
    if acc.bodies_below > 0 {
        notes.push(format!(
            "{} body-frames with centre below y_min = {} were not counted",
            acc.bodies_below, cfg.slabs.y_min
        ));
    }
    notes
}

struct State {
    info: RunInfo,
    acc: SlabAccumulator,
}

/// The profiles consumer (name "profiles"); see the [module documentation](self).
pub struct ProfilesConsumer {
    cfg: AnalysisConfig,
    state: Option<State>,
}

impl ProfilesConsumer {
    /// A consumer with the settings `cfg`.
    pub fn new(cfg: AnalysisConfig) -> Self {
        Self { cfg, state: None }
    }

    /// The results so far (None before `start`).
    pub fn result(&self) -> Option<ProfilesResult> {
        self.state
            .as_ref()
            .map(|s| compute_profiles(&s.acc, &s.info, &self.cfg))
    }
}

impl Consumer for ProfilesConsumer {
    fn name(&self) -> &str {
        "profiles"
    }

    fn start(&mut self, header: &proto::RunHeader) -> Result<(), ConsumerError> {
        self.cfg
            .validate()
            .map_err(|e| ConsumerError::Invalid(e.to_string()))?;
        let info = RunInfo::from_header(header, self.cfg.slabs.d_mix)?;
        let acc = SlabAccumulator::from_config(&info, &self.cfg);
        self.state = Some(State { info, acc });
        Ok(())
    }

    fn message(&mut self, msg: &Message) -> Result<(), ConsumerError> {
        let st = self
            .state
            .as_mut()
            .ok_or_else(|| ConsumerError::Invalid("profiles: message before start".into()))?;
        match msg {
            Message::Frame(f) => st.acc.add_frame(f, &st.info),
            Message::Contacts(c) => st.acc.add_contacts(c, &st.info),
            Message::Thermo(_) => Ok(()),
        }
    }

    fn finish(&mut self) -> Result<String, ConsumerError> {
        Ok(super::finish_summary(self))
    }
}

impl super::Analysis for ProfilesConsumer {
    type Outcome = ProfilesResult;

    fn outcome(&self) -> Option<ProfilesResult> {
        self.result()
    }

    fn summary(&self, res: &ProfilesResult) -> String {
        let s = &res.summary;
        format!(
            "{} sets of {:?} frames, delta = {:.3} d, mu = {:.4}, phi = {:.4}, I = {:.4} \
             (dense region)",
            s.n_sets, s.frames_per_set, s.delta.mean, s.mu.mean, s.phi.mean, s.inertial_number.mean,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::testutil::{self as tu, Body};
    use crate::report::outputs::Reported;
    use std::f64::consts::PI;
    use std::path::Path;

    fn run(cfg: &AnalysisConfig, frames: Vec<proto::Frame>, dir: &Path) -> ProfilesResult {
        let h = tu::header(24.0);
        let mut c = Reported::new(ProfilesConsumer::new(cfg.clone()), dir);
        let msgs = tu::messages(frames);
        tu::feed(&mut c, &h, &msgs);
        c.analysis().result().unwrap()
    }

    /// A lattice of bodies symmetric within each slab (so slab means of y are slab centres).
    fn lattice(h: usize, per_layer: usize, f: impl Fn(u32, [f64; 3]) -> Body) -> Vec<Body> {
        let mut v = Vec::new();
        let mut id = 0u32;
        let side = (per_layer as f64).sqrt() as usize;
        for layer in 0..2 * h {
            // Two sub-layers per slab, at k + 0.25 and k + 0.75.
            let y = 0.25 + 0.5 * layer as f64;
            for i in 0..side {
                for j in 0..side {
                    let x = (i as f64 + 0.5) * tu::LX / side as f64;
                    let z = (j as f64 + 0.5) * tu::LZ / side as f64;
                    v.push(f(id, [x, y, z]));
                    id += 1;
                }
            }
        }
        v
    }

    #[test]
    fn linear_velocity_profile_gives_its_shear_rate() {
        let a = 0.37;
        let dir = tempfile::tempdir().unwrap();
        let frames: Vec<proto::Frame> = (0..8)
            .map(|s| {
                let bodies = lattice(12, 16, |id, p| {
                    let mut b = Body::at(id, id % 2, p);
                    b.v = [a * p[1], 0.0, 0.0];
                    b
                });
                tu::frame(s, &bodies, 1.0)
            })
            .collect();
        let res = run(&AnalysisConfig::default(), frames, dir.path());
        let t = &res.table;
        assert_eq!(t.y_mid.len(), 12);
        let gd = t.get("gamma_dot").unwrap();
        let vx = t.get("vx").unwrap();
        let vxa = t.get("vx_A").unwrap();
        for k in 0..12 {
            assert!((gd.mean[k] - a).abs() < 1e-12, "slab {k}: {}", gd.mean[k]);
            assert!((vx.mean[k] - a * t.y_mid[k]).abs() < 1e-12);
            assert!((vxa.mean[k] - a * t.y_mid[k]).abs() < 1e-12);
            assert!(gd.err[k].abs() < 1e-12);
        }
        assert_eq!(res.summary.n_sets, 4);
        assert_eq!(res.summary.frames_per_set, vec![2, 2, 2, 2]);
        assert!((res.summary.gamma_dot.mean - a).abs() < 1e-12);
        // Streaming stress: v = a y exactly per body, but bodies of a slab sit at two heights, so
        // ⟨cc⟩ − vv = a² (¼)² (variance of y in the slab).
        let sxx = t.get("sigma_s_xx").unwrap();
        let phi = t.get("phi").unwrap();
        let k = 5;
        let rho_n: f64 = phi.mean[k]; // φ; with mixed masses compare per species instead
        assert!(rho_n > 0.0);
        let want = t.get("n_A").unwrap().mean[k] * 1.0 / (tu::LX * tu::LZ) * a * a / 16.0
            + t.get("n_B").unwrap().mean[k] * tu::RHO * tu::dumbbell_volume(tu::DB, tu::LAMBDA_B)
                / (tu::LX * tu::LZ)
                * a
                * a
                / 16.0;
        assert!(
            (sxx.mean[k] / want - 1.0).abs() < 1e-9,
            "{} {want}",
            sxx.mean[k]
        );
        assert!(dir.path().join("profiles.csv").exists());
        tu::assert_svg(&dir.path().join("profiles.svg"));
        let csv = std::fs::read_to_string(dir.path().join("profiles.csv")).unwrap();
        let head = csv.lines().next().unwrap();
        assert!(
            head.starts_with("y_mid [d],y_above_base [d],phi [-],phi_err [-],phi_A [-]"),
            "{head}"
        );
        assert!(head.contains("vx [sqrt(gd)]") && head.contains("P [mg/d^2]"));
        assert!(head.contains("gamma_dot_err [sqrt(g/d)]") && head.contains("I_err [-]"));
        assert_eq!(csv.lines().count(), 13);
    }

    /// The paired difference v_x,B − v_x,A: a drift of the whole flow from frame to frame (which
    /// both species share) leaves it exact, where each species' own v_x carries the drift in
    /// its error over sets.
    #[test]
    fn the_paired_velocity_difference_leaves_out_the_shared_drift() {
        let (a, offset) = (0.37, 0.01);
        let dir = tempfile::tempdir().unwrap();
        let frames: Vec<proto::Frame> = (0..8)
            .map(|s| {
                let drift = 0.5 * s as f64;
                let bodies = lattice(12, 16, |id, p| {
                    let mut b = Body::at(id, id % 2, p);
                    let extra = if id % 2 == 1 { offset } else { 0.0 };
                    b.v = [a * p[1] + drift + extra, 0.0, 0.0];
                    b
                });
                tu::frame(s, &bodies, 1.0)
            })
            .collect();
        let res = run(&AnalysisConfig::default(), frames, dir.path());
        let d = res.table.get("vx_B_minus_A").unwrap();
        for k in 0..12 {
            assert!(
                (d.mean[k] - offset).abs() < 1e-12,
                "slab {k}: {}",
                d.mean[k]
            );
            assert!(d.err[k].abs() < 1e-12, "slab {k}: {}", d.err[k]);
        }
        assert!(res.table.get("vx_A_minus_A").is_none());
        let sp = &res.summary.species;
        assert!(
            sp[1].vx_dense.err > 0.1,
            "the drift is in v_x's error: {:?}",
            sp[1]
        );
        assert!((sp[1].vx_dense_minus_first.mean - offset).abs() < 1e-12);
        assert!(sp[1].vx_dense_minus_first.err < 1e-12);
        assert_eq!(sp[0].vx_dense_minus_first.mean, 0.0);
        let csv = std::fs::read_to_string(dir.path().join("profiles.csv")).unwrap();
        assert!(csv
            .lines()
            .next()
            .unwrap()
            .contains("vx_B_minus_A [sqrt(gd)]"));
        // a summary written before the field existed still reads, with NaN there
        let text = std::fs::read_to_string(dir.path().join("profiles.json")).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        for sp in v["species"].as_array_mut().unwrap() {
            sp.as_object_mut().unwrap().remove("vx_dense_minus_first");
        }
        let old: ProfileSummary = serde_json::from_value(v).unwrap();
        assert!(old.species[1].vx_dense_minus_first.mean.is_nan());
        assert_eq!(old.species[1].vx_dense, sp[1].vx_dense);
    }

    fn random_packing(
        rng: &mut tu::Rng,
        phi0: f64,
        height: f64,
        id0: u32,
        species: u32,
    ) -> Vec<Body> {
        let vol = if species == 0 {
            PI / 6.0
        } else {
            tu::dumbbell_volume(tu::DB, tu::LAMBDA_B)
        };
        let n = (phi0 * tu::LX * tu::LZ * height / vol).round() as u32;
        (0..n)
            .map(|i| {
                let mut b = Body::at(
                    id0 + i,
                    species,
                    [
                        rng.range(0.0, tu::LX),
                        rng.range(1.0, 1.0 + height),
                        rng.range(0.0, tu::LZ),
                    ],
                );
                b.q = rng.quaternion();
                b
            })
            .collect()
    }

    #[test]
    fn random_packing_volume_fraction_and_exact_mode_conservation() {
        let mut rng = tu::Rng(17);
        let (phi_a, phi_b, h) = (0.3, 0.25, 20.0);
        let frames: Vec<proto::Frame> = (0..40)
            .map(|s| {
                let mut b = random_packing(&mut rng, phi_a, h, 0, 0);
                let n = b.len() as u32;
                b.extend(random_packing(&mut rng, phi_b, h, n, 1));
                tu::frame(s, &b, 1.0)
            })
            .collect();
        let total_vol: f64 = frames
            .iter()
            .map(|f| {
                f.species
                    .iter()
                    .map(|&s| {
                        if s == 0 {
                            PI / 6.0
                        } else {
                            tu::dumbbell_volume(tu::DB, tu::LAMBDA_B)
                        }
                    })
                    .sum::<f64>()
            })
            .sum();
        for mode in [PhiMode::Centre, PhiMode::Exact] {
            let dir = tempfile::tempdir().unwrap();
            let mut cfg = AnalysisConfig::default();
            cfg.slabs.volume_fraction = mode;
            cfg.averaging.n_sets = 1;
            let res = run(&cfg, frames.clone(), dir.path());
            let t = &res.table;
            let pa = t.get("phi_A").unwrap();
            let pb = t.get("phi_B").unwrap();
            // Slabs fully inside the packing (y in [2, 20]): φ within 5σ of the truth.
            for k in 2..20 {
                let n_slab = 0.3 * tu::LX * tu::LZ / (PI / 6.0) * 40.0;
                let sig = 0.3 / n_slab.sqrt();
                assert!(
                    (pa.mean[k] - phi_a).abs() < 5.0 * sig,
                    "{mode:?} k {k}: {}",
                    pa.mean[k]
                );
                assert!(
                    (pb.mean[k] - phi_b).abs() < 5.0 * sig * 1.2,
                    "{mode:?} k {k}: {}",
                    pb.mean[k]
                );
            }
            // Total volume: Σ φ V_slab × frames = Σ body volumes (every body is above y_min).
            let got: f64 = t
                .get("phi")
                .unwrap()
                .mean
                .iter()
                .map(|p| p * tu::LX * tu::LZ * 1.0 * 40.0)
                .sum();
            assert!(
                (got / total_vol - 1.0).abs() < 1e-9,
                "{mode:?}: {got} vs {total_vol}"
            );
            // δ of a packing from y = 1 to 21 is 20 above the base surface: the test base's
            // spheres (d = 1) sit at y = 0.5, so their tops, y_b, are at 1 (from the flat
            // plate, y = 0, it would be 21).
            assert_eq!(res.summary.base_surface, 1.0);
            assert!(
                (res.summary.delta.mean - 20.0).abs() < 0.3,
                "{:?}",
                res.summary.delta
            );
            assert!((res.summary.phi.mean - 0.55).abs() < 0.01);
            let conc = res.summary.species[1].conc_dense.mean;
            assert!((conc - 0.25 / 0.55).abs() < 0.02);
            // Concentration is uniform: tiny Pe.
            let seg = res.summary.segregation.as_ref().unwrap();
            assert!(seg.pe.is_nan() || seg.pe < 1.0, "{seg:?}");
        }
    }

    #[test]
    fn overburden_contact_stress_gives_exact_p_and_sigma_yy() {
        // Bodies at rest in slabs 0..10, two per sub-layer; per-body shares chosen so that the
        // slab sum of W_yy is the binned overburden ρ_p g cosβ V_slab (Σ_{j>k} φ_j + ½ φ_k) dy
        // (docs/physics.md §5), with W_xy = tanβ W_yy and W_xx = W_zz = W_yy (isotropic normal
        // stresses).
        let beta = 24f64.to_radians();
        let nsl = 10;
        let dir = tempfile::tempdir().unwrap();
        let bodies = lattice(nsl, 4, |id, p| Body::at(id, 0, p));
        let per_slab = bodies.len() / nsl;
        let vslab = tu::LX * tu::LZ * 1.0;
        let phi_slab = per_slab as f64 * (PI / 6.0) / vslab;
        let target = |k: usize| tu::RHO * beta.cos() * phi_slab * ((nsl - 1 - k) as f64 + 0.5); // mg/d²
        let bodies: Vec<Body> = bodies
            .into_iter()
            .map(|mut b| {
                let k = b.pos[1].floor() as usize;
                let w = target(k) * vslab / per_slab as f64;
                let mut s = [0.0; 9];
                s[0] = w;
                s[4] = w;
                s[8] = w;
                s[1] = beta.tan() * w;
                b.stress = Some(s);
                b
            })
            .collect();
        let frames = (0..4).map(|s| tu::frame(s, &bodies, 0.0)).collect();
        let res = run(&AnalysisConfig::default(), frames, dir.path());
        let t = &res.table;
        for k in 0..nsl {
            assert!((t.get("phi").unwrap().mean[k] - phi_slab).abs() < 1e-15);
            assert!((t.get("sigma_yy").unwrap().mean[k] - target(k)).abs() < 1e-12);
            assert!((t.get("P").unwrap().mean[k] - target(k)).abs() < 1e-12);
            assert!((t.get("mu").unwrap().mean[k] - beta.tan()).abs() < 1e-12);
            assert!(t.get("sigma_s_yy").unwrap().mean[k].abs() < 1e-15);
        }
        assert_eq!(
            res.summary.contact_stress_method,
            ContactStressSource::PerBody
        );
        assert!((res.summary.mu.mean - beta.tan()).abs() < 1e-12);
        assert_eq!(res.summary.tan_beta, Some(beta.tan()));
        // The JSON reads back into a ProfileSummary.
        let text = std::fs::read_to_string(dir.path().join("profiles.json")).unwrap();
        let back: ProfileSummary = serde_json::from_str(&text).unwrap();
        assert_eq!(back.mu.mean, res.summary.mu.mean);
        // Bodies at rest: γ̇ = 0, so I = 0.
        assert_eq!(back.inertial_number.mean, 0.0);
    }

    #[test]
    fn contact_records_are_spread_along_the_branch() {
        // A vertical chain: body i at y = 0.5 + i (slab i), contact between i and i+1 with
        // force F on the lower body pointing down (compression), branch x_i − x_j = (0, −1, 0).
        // The method of planes puts half of each F·1 in each of the two slabs it crosses.
        let n = 6u32;
        let bodies: Vec<Body> = (0..n)
            .map(|i| Body::at(i, 0, [1.0, 0.5 + i as f64, 1.0]))
            .collect();
        let f = proto::ContactRecord {
            step: 0,
            time: 0.0,
            body_i: (0..n - 1).collect(),
            body_j: (1..n).collect(),
            force: (0..n - 1)
                .flat_map(|i| [0.3, -((n - 1 - i) as f64), 0.0])
                .collect(),
            branch: (0..n - 1).flat_map(|_| [0.0, -1.0, 0.0]).collect(),
        };
        // A base contact: frozen body 100000 at y = 0.5, mobile body 0 above it by 0.5 in y.
        let mut f2 = f.clone();
        f2.body_i.push(0);
        f2.body_j.push(100_000);
        f2.force.extend_from_slice(&[0.0, -10.0, 0.0]);
        f2.branch.extend_from_slice(&[0.0, 0.0, 0.0]);
        let h = tu::header(24.0);
        let info = RunInfo::from_header(&h, DMixChoice::Geometric).unwrap();
        let mut acc = SlabAccumulator::from_config(&info, &AnalysisConfig::default());
        acc.add_frame(&tu::frame(0, &bodies, 0.0), &info).unwrap();
        acc.add_contacts(&f2, &info).unwrap();
        let sets = acc.sets(1);
        let p = acc.derive(&sets[0], &info, acc.n_slabs(&sets));
        assert_eq!(p.contact_source, ContactStressSource::ContactRecords);
        let v = tu::LX * tu::LZ;
        // Slab k gets half of contact (k−1, k) and half of contact (k, k+1).
        for k in 0..n as usize {
            let fy = |c: i64| -> f64 {
                if c < 0 || c >= (n - 1) as i64 {
                    0.0
                } else {
                    (n as i64 - 1 - c) as f64
                }
            };
            let want = 0.5 * (fy(k as i64 - 1) + fy(k as i64)) / v;
            assert!(
                (p.sigma_c[k][4] - want).abs() < 1e-12,
                "slab {k}: {}",
                p.sigma_c[k][4]
            );
            // σ_yx = F_y b_x = 0; σ_xy = F_x b_y = −0.3 per contact (half in each slab).
            let nc = (if k > 0 { 1.0 } else { 0.0 }) + (if k + 1 < n as usize { 1.0 } else { 0.0 });
            assert!((p.sigma_c[k][1] + 0.3 * 0.5 * nc / v).abs() < 1e-12);
        }
        // Conservation: Σ_k σ_c V = Σ F ⊗ b.
        let tot: f64 = p.sigma_c.iter().map(|s| s[4] * v).sum();
        let want: f64 = (0..n - 1).map(|i| (n - 1 - i) as f64).sum();
        assert!((tot - want).abs() < 1e-12);
        assert_eq!(acc.skipped_contacts, 0);
    }

    #[test]
    fn empty_run_writes_valid_files() {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = AnalysisConfig::default();
        cfg.averaging.t_start = 100.0;
        let frames = vec![tu::frame(0, &[Body::at(0, 0, [1.0, 2.0, 3.0])], 0.0)];
        let res = run(&cfg, frames, dir.path());
        assert_eq!(res.summary.n_sets, 0);
        assert!(res.summary.delta.mean.is_nan());
        let csv = std::fs::read_to_string(dir.path().join("profiles.csv")).unwrap();
        assert_eq!(csv.lines().count(), 1);
        let text = std::fs::read_to_string(dir.path().join("profiles.json")).unwrap();
        let back: ProfileSummary = serde_json::from_str(&text).unwrap();
        assert!(back.notes.iter().any(|n| n.contains("no frames")));
        tu::assert_svg(&dir.path().join("profiles.svg"));
        // A consumer that never started writes nothing and does not fail.
        let mut c = Reported::new(ProfilesConsumer::new(cfg), dir.path());
        assert!(c.finish().is_ok());
        assert!(c
            .message(&tu::messages(vec![proto::Frame::default()])[0])
            .is_err());
    }

    #[test]
    fn same_frames_give_identical_files() {
        let mut rng = tu::Rng(5);
        let frames: Vec<proto::Frame> = (0..12)
            .map(|s| {
                let mut b = random_packing(&mut rng, 0.3, 10.0, 0, 0);
                let n = b.len() as u32;
                b.extend(random_packing(&mut rng, 0.3, 10.0, n, 1));
                for x in b.iter_mut() {
                    x.v = [rng.normal() + x.pos[1], rng.normal(), rng.normal()];
                    x.w = [0.0, 0.0, rng.normal()];
                    x.stress = Some([rng.normal(); 9]);
                }
                tu::frame(s, &b, 1.0)
            })
            .collect();
        let d1 = tempfile::tempdir().unwrap();
        let d2 = tempfile::tempdir().unwrap();
        let mut cfg = AnalysisConfig::default();
        cfg.slabs.volume_fraction = PhiMode::Exact;
        run(&cfg, frames.clone(), d1.path());
        run(&cfg, frames, d2.path());
        let a = tu::dir_bytes(d1.path());
        assert_eq!(a.len(), 3);
        assert_eq!(a, tu::dir_bytes(d2.path()));
    }
}
