//! Self-diffusivities in y from the mean-square displacement: [`DiffusivityConsumer`].
//!
//! - The unwrapped `y` of every body of the first averaged frame (time ≥ `t_start`) is pushed
//!   into an [`MsdEstimator`] every `stride` averaged frames, `stride = max(1,
//!   round(sample_interval/(dt·sample_every)))` (bodies missing from a frame are skipped for that
//!   frame); groups are the mobile species; a time origin every `origin_every` samples; lags up
//!   to `⌈max_lag_time/(stride·dt·sample_every)⌉` samples; each body is attributed to the slab of
//!   its position **at the time origin** (slabs up to 1.5 × the height of the first sample; a
//!   body higher than that at an origin counts only in the whole-layer values).
//! - `D = ½ × slope` of `MSD(τ)` over the lag window (per species, for the whole layer and per
//!   slab, [`MsdEstimator::diffusivity`]). The errors of the dense-region pooled D per species
//!   and of the mixture are standard errors over independent blocks of
//!   `msd.block_time` of time origins, each with its own MSD; the whole-layer and per-slab
//!   errors are regression errors, which underestimate the uncertainty (correlated points).
//! - The paper's local volume-averaged diffusivity `D(y) = Σ φ_X D_X(y)/Σ φ_X` and its depth
//!   average over the dense region; per species and for all bodies, also the diffusivity of the
//!   MSD pooled over the dense slabs (counts-weighted) and the plain mean of `D_X(y)` there.
//! - The segregation flux `S = |D d(φ_B/φ)/dy|` is not computed here: it takes the one
//!   mid-layer slope of the profiles ([`super::mid_slope`]) and `mixture_dense` from here, where
//!   both are known (the study report and `collect`, [`super::mid_slope::segregation_flux`]).
//!   δ comes from this consumer's own φ profile (frames ≥ t_start), heights above the base
//!   surface y_b.
//!
//! Outputs: `msd.csv`, `diffusivity.csv`, `diffusivity.json`, `diffusivity.svg`.

// Units are written in brackets ("[d]", "[mg/d²]"), which rustdoc would read as links.
#![allow(rustdoc::broken_intra_doc_links)]

use std::collections::BTreeMap;

use serde::Serialize;

use super::common::{self, dense_slabs, layer_thickness, Column, RunInfo, SlabAccumulator, Stat};
use super::fit;
use super::msd::{MsdEstimator, SlabSpec};
use super::settings::AnalysisConfig;
use crate::stream::proto;
use crate::stream::{Consumer, ConsumerError, Message};

/// A value (diffusivity, slope or flux) with its (regression) error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DValue {
    /// The value (for D: d·√(gd) = d²/√(d/g); for the slope: 1/d; for S: √(gd)); null if the
    /// fit failed.
    pub value: Option<f64>,
    /// Its error.
    pub err: Option<f64>,
}

impl DValue {
    fn new(d: f64, e: f64) -> DValue {
        let f = |v: f64| if v.is_finite() { Some(v) } else { None };
        DValue {
            value: f(d),
            err: f(e),
        }
    }
    fn nan() -> DValue {
        DValue {
            value: None,
            err: None,
        }
    }
}

/// Per-species part of `diffusivity.json`.
#[derive(Debug, Clone, Serialize)]
pub struct SpeciesDiffusivity {
    /// Species letter.
    pub letter: String,
    /// Species name.
    pub name: String,
    /// D over all bodies of the species (whole layer).
    pub whole_layer: DValue,
    /// D of the MSD pooled over the dense-region slabs.
    pub dense_pooled: DValue,
    /// Mean of D_X(y) over the dense-region slabs (error: √(Σ err²)/n).
    pub dense_mean: DValue,
    /// The diffusive check: exponent α of MSD ∝ τ^α over the lag window (straight line through
    /// ln MSD against ln τ of the dense-region pooled MSD). 1 where the motion is diffusive,
    /// up to 2 where it is still ballistic; None without points.
    pub msd_exponent: Option<f64>,
}

/// |α − 1| above this flags a lag window that is not diffusive.
pub const MAX_EXPONENT_DEVIATION: f64 = 0.2;

/// The exponent α of MSD ∝ τ^α over the window `w`: the slope of ln MSD against ln τ.
pub fn msd_exponent(pts: &[(f64, f64, u64)], w: (f64, f64)) -> Option<f64> {
    let (x, y): (Vec<f64>, Vec<f64>) = pts
        .iter()
        .filter(|p| p.0 >= w.0 && p.0 <= w.1 && p.0 > 0.0 && p.1 > 0.0)
        .map(|p| (p.0.ln(), p.1.ln()))
        .unzip();
    fit::linear_fit(&x, &y).ok().map(|f| f.slope)
}

/// `diffusivity.json`.
#[derive(Debug, Clone, Serialize)]
pub struct DiffusivityReport {
    /// Run label.
    pub label: String,
    /// Lag window of the fits [√(d/g)].
    pub lag_window: (f64, f64),
    /// Frames between two MSD samples.
    pub stride: u64,
    /// Largest lag [samples].
    pub max_lag_samples: usize,
    /// Samples between time origins.
    pub origin_every: usize,
    /// Samples pushed.
    pub samples: u64,
    /// Bodies tracked (those of the first averaged frame).
    pub bodies: usize,
    /// Layer thickness from this consumer's φ profile [d].
    pub delta: Option<f64>,
    /// Dense region [d].
    pub dense_region: Option<[f64; 2]>,
    /// Per species.
    pub species: Vec<SpeciesDiffusivity>,
    /// All bodies pooled over the dense slabs.
    pub all_dense_pooled: DValue,
    /// Depth average over the dense region of the volume-averaged D(y) = Σφ_X D_X/Σφ_X (the
    /// paper's D for S).
    pub mixture_dense: DValue,
    /// Definitions.
    pub notes: Vec<String>,
}

struct Tracker {
    ids: Vec<u32>,
    group: Vec<u32>,
    est: MsdEstimator,
    /// One estimator per block of `msd.block_time` of time origins: (block start, estimator).
    blocks: Vec<(f64, MsdEstimator)>,
    coord: Vec<f64>,
    missing: u64,
}

struct State {
    info: RunInfo,
    acc: SlabAccumulator,
    max_lag: usize,
    stride: u64,
    averaged: u64,
    tracker: Option<Tracker>,
}

/// The diffusivity consumer (name "diffusivity"); see the [module documentation](self).
pub struct DiffusivityConsumer {
    cfg: AnalysisConfig,
    state: Option<State>,
}

/// `(lag time, msd, count)` pooled over several `(group, slab)` cells, aligned by lag time.
fn pooled(est: &MsdEstimator, cells: &[(u32, Option<usize>)]) -> Vec<(f64, f64, u64)> {
    let mut m: BTreeMap<u64, (f64, f64, u64)> = BTreeMap::new();
    for &(g, s) in cells {
        for (t, msd, n) in est.msd(g, s) {
            let e = m.entry(t.to_bits()).or_insert((t, 0.0, 0));
            e.1 += msd * n as f64;
            e.2 += n;
        }
    }
    m.into_values()
        .map(|(t, s, n)| (t, s / n as f64, n))
        .collect()
}

/// `D = ½ slope` of a straight line through the `(lag, MSD)` points in the lag window `w`
/// [d·√(gd)], with half the slope's regression error; NaN if the fit fails.
fn fit_d(pts: &[(f64, f64, u64)], w: (f64, f64)) -> DValue {
    let sel: Vec<&(f64, f64, u64)> = pts.iter().filter(|p| p.0 >= w.0 && p.0 <= w.1).collect();
    let x: Vec<f64> = sel.iter().map(|p| p.0).collect();
    let y: Vec<f64> = sel.iter().map(|p| p.1).collect();
    match fit::linear_fit(&x, &y) {
        Ok(f) => DValue::new(0.5 * f.slope, 0.5 * f.slope_err),
        Err(_) => DValue::nan(),
    }
}

/// The `(group, slab)` cells of species `s` in the dense slabs `dense`.
fn dense_cells(s: usize, dense: &[usize]) -> Vec<(u32, Option<usize>)> {
    dense.iter().map(|&k| (s as u32, Some(k))).collect()
}

/// All outputs of [`DiffusivityConsumer::result`].
pub struct DiffusivityResult {
    /// `diffusivity.json`.
    pub report: DiffusivityReport,
    /// `msd.csv` columns.
    pub msd: Vec<Column>,
    /// `diffusivity.csv` columns.
    pub profile: Vec<Column>,
}

/// The slabs and the dense region shared by the phases of [`DiffusivityConsumer::result`]:
/// this consumer's own φ profile (one set, frames ≥ t_start), its layer thickness δ and φ_X.
struct Layer {
    /// Lower edge of slab 0 [d].
    y_min: f64,
    /// Slab thickness [d].
    dy: f64,
    /// Base surface y_b [d]; the dense region lies at heights above it.
    y_base: f64,
    /// Lower edge of the dense region as a fraction of δ (0.2 by default).
    lo: f64,
    /// Upper edge of the dense region as a fraction of δ (0.8 by default).
    hi: f64,
    /// Layer thickness δ of the φ profile [d]; None without one.
    delta: Option<f64>,
    /// φ_X per species and slab [-] (empty rows without a profile).
    phi: Vec<Vec<f64>>,
}

impl Layer {
    /// From the φ profile (one set) accumulated in `st`.
    fn of(st: &State, cfg: &AnalysisConfig) -> Layer {
        let info = &st.info;
        let (lo, hi) = (cfg.averaging.dense_lo, cfg.averaging.dense_hi);
        let y_base = info.base_surface;
        let dy = cfg.slabs.bin_dy;
        let sets = st.acc.sets(1);
        let n_acc = st.acc.n_slabs(&sets);
        let prof = sets.first().map(|b| st.acc.derive(b, info, n_acc));
        let (delta, phi): (Option<f64>, Vec<Vec<f64>>) = match &prof {
            Some(p) => (
                layer_thickness(&p.y_mid, &p.phi, dy, y_base, lo, hi).map(|x| x.0),
                p.species.iter().map(|s| s.phi.clone()).collect(),
            ),
            None => (None, vec![Vec::new(); info.n_species()]),
        };
        Layer {
            y_min: cfg.slabs.y_min,
            dy,
            y_base,
            lo,
            hi,
            delta,
            phi,
        }
    }

    /// φ_X of species `s` in slab `k` [-] (0 outside the profile).
    fn phi_at(&self, s: usize, k: usize) -> f64 {
        self.phi[s].get(k).copied().unwrap_or(0.0)
    }

    /// The slab centres `y_min + (k + ½)·dy` [d] of `nslabs` slabs.
    fn slab_midpoints(&self, nslabs: usize) -> Vec<f64> {
        (0..nslabs)
            .map(|k| self.y_min + (k as f64 + 0.5) * self.dy)
            .collect()
    }

    /// The dense region `[y_b + lo·δ, y_b + hi·δ]` [d].
    fn dense_region(&self) -> Option<[f64; 2]> {
        self.delta
            .map(|d| [self.y_base + self.lo * d, self.y_base + self.hi * d])
    }

    /// The slabs (centres `y_mid` [d]) in the dense region; none without δ.
    fn dense_slabs(&self, y_mid: &[f64]) -> Vec<usize> {
        match self.delta {
            Some(d) => dense_slabs(y_mid, self.y_base, d, self.lo, self.hi),
            None => Vec::new(),
        }
    }
}

/// `msd.csv`: the lag τ [√(d/g)], then `MSD_X(τ)` [d²] and its count per species (NaN and 0 at
/// lags the species lacks), then the MSD of all bodies pooled and its count.
fn msd_columns(est: &MsdEstimator, info: &RunInfo) -> Vec<Column> {
    let ns = info.n_species();
    let mut msd_cols = Vec::new();
    let all_cells: Vec<(u32, Option<usize>)> = (0..ns as u32).map(|g| (g, None)).collect();
    let all = pooled(est, &all_cells);
    let lags: Vec<f64> = all.iter().map(|p| p.0).collect();
    msd_cols.push(Column::new("lag", "sqrt(d/g)", lags.clone()));
    for s in 0..ns {
        let m = pooled(est, &[(s as u32, None)]);
        let map: BTreeMap<u64, (f64, u64)> =
            m.iter().map(|p| (p.0.to_bits(), (p.1, p.2))).collect();
        let l = &info.species[s].letter;
        msd_cols.push(Column::new(
            &format!("msd_{l}"),
            "d^2",
            lags.iter()
                .map(|t| map.get(&t.to_bits()).map_or(f64::NAN, |v| v.0))
                .collect(),
        ));
        msd_cols.push(Column::new(
            &format!("n_{l}"),
            "-",
            lags.iter()
                .map(|t| map.get(&t.to_bits()).map_or(0.0, |v| v.1 as f64))
                .collect(),
        ));
    }
    msd_cols.push(Column::new(
        "msd_all",
        "d^2",
        all.iter().map(|p| p.1).collect(),
    ));
    msd_cols.push(Column::new(
        "n_all",
        "-",
        all.iter().map(|p| p.2 as f64).collect(),
    ));
    msd_cols
}

/// The columns of an empty `msd.csv` (no frames at or after t_start).
fn empty_msd_columns(info: &RunInfo) -> Vec<Column> {
    let mut msd_cols = vec![Column::new("lag", "sqrt(d/g)", Vec::new())];
    for sp in &info.species {
        msd_cols.push(Column::new(
            &format!("msd_{}", sp.letter),
            "d^2",
            Vec::new(),
        ));
        msd_cols.push(Column::new(&format!("n_{}", sp.letter), "-", Vec::new()));
    }
    msd_cols.push(Column::new("msd_all", "d^2", Vec::new()));
    msd_cols.push(Column::new("n_all", "-", Vec::new()));
    msd_cols
}

/// `D_X(y)`: per species and slab, `D = ½ slope` of the MSD of the bodies that started in the
/// slab [d·√(gd)], its regression error and the samples of the fit (NaN, NaN, 0 where the fit
/// fails).
struct SlabDiffusivities {
    /// Number of slabs of the estimator.
    nslabs: usize,
    /// D per species and slab [d·√(gd)].
    d: Vec<Vec<f64>>,
    /// Regression error of D [d·√(gd)].
    err: Vec<Vec<f64>>,
    /// Samples of the fit [-].
    samples: Vec<Vec<f64>>,
}

impl SlabDiffusivities {
    /// Fits D over the lag window `w` [√(d/g)] for each of `ns` species and each slab of `est`.
    fn fit(est: &MsdEstimator, ns: usize, w: (f64, f64)) -> SlabDiffusivities {
        let nslabs = est.slabs().nslabs;
        let mut d_sl = vec![vec![f64::NAN; nslabs]; ns];
        let mut e_sl = vec![vec![f64::NAN; nslabs]; ns];
        let mut n_sl = vec![vec![0.0; nslabs]; ns];
        for s in 0..ns {
            for k in 0..nslabs {
                if let Ok(d) = est.diffusivity(s as u32, Some(k), w) {
                    d_sl[s][k] = d.d;
                    e_sl[s][k] = d.d_err;
                    n_sl[s][k] = d.samples as f64;
                }
            }
        }
        SlabDiffusivities {
            nslabs,
            d: d_sl,
            err: e_sl,
            samples: n_sl,
        }
    }

    /// The number of slabs up to the last one with data (a D or samples of some species): the
    /// trailing slabs without data are trimmed from `diffusivity.csv`.
    fn slabs_with_data(&self) -> usize {
        let ns = self.d.len();
        (0..self.nslabs)
            .rev()
            .find(|&k| (0..ns).any(|s| self.d[s][k].is_finite() || self.samples[s][k] > 0.0))
            .map_or(0, |k| k + 1)
    }

    /// The paper's local volume-averaged diffusivity per slab, `D(y) = Σ φ_X D_X / Σ φ_X`, with
    /// the error `√(Σ (φ_X err_X)²) / Σ φ_X` [d·√(gd)], over the species with φ_X > 0 and a
    /// finite D_X (NaN where there is none).
    fn mixture(&self, layer: &Layer) -> (Vec<f64>, Vec<f64>) {
        let (ns, nslabs) = (self.d.len(), self.nslabs);
        let (d_sl, e_sl) = (&self.d, &self.err);
        let mut dmix = vec![f64::NAN; nslabs];
        let mut emix = vec![f64::NAN; nslabs];
        for k in 0..nslabs {
            let (mut num, mut den, mut var) = (0.0, 0.0, 0.0);
            for s in 0..ns {
                let p = layer.phi_at(s, k);
                if p > 0.0 && d_sl[s][k].is_finite() {
                    num += p * d_sl[s][k];
                    den += p;
                    var += (p * e_sl[s][k]).powi(2);
                }
            }
            if den > 0.0 {
                dmix[k] = num / den;
                emix[k] = var.sqrt() / den;
            }
        }
        (dmix, emix)
    }
}

/// `diffusivity.csv` over the slabs with data: y_mid [d], φ_X [-], then per species D_X ± err
/// [d·√(gd)] and the samples of the fit, then the mixture's `D(y) = Σ φ_X D_X / Σ φ_X` ± err.
fn profile_columns(
    info: &RunInfo,
    layer: &Layer,
    y_mid: &[f64],
    slab: &SlabDiffusivities,
    (dmix, emix): (&[f64], &[f64]),
) -> Vec<Column> {
    let ns = info.n_species();
    let last = slab.slabs_with_data();
    let mut prof_cols = vec![Column::new("y_mid", "d", y_mid[..last].to_vec())];
    for s in 0..ns {
        let l = &info.species[s].letter;
        prof_cols.push(Column::new(
            &format!("phi_{l}"),
            "-",
            (0..last).map(|k| layer.phi_at(s, k)).collect(),
        ));
    }
    for s in 0..ns {
        let l = &info.species[s].letter;
        prof_cols.push(Column::new(
            &format!("D_{l}"),
            "d*sqrt(gd)",
            slab.d[s][..last].to_vec(),
        ));
        prof_cols.push(Column::new(
            &format!("D_{l}_err"),
            "d*sqrt(gd)",
            slab.err[s][..last].to_vec(),
        ));
        prof_cols.push(Column::new(
            &format!("samples_{l}"),
            "-",
            slab.samples[s][..last].to_vec(),
        ));
    }
    prof_cols.push(Column::new("D_mix", "d*sqrt(gd)", dmix[..last].to_vec()));
    prof_cols.push(Column::new(
        "D_mix_err",
        "d*sqrt(gd)",
        emix[..last].to_vec(),
    ));
    prof_cols
}

/// The columns of an empty `diffusivity.csv` (no frames at or after t_start).
fn empty_profile_columns(info: &RunInfo) -> Vec<Column> {
    let mut prof_cols = vec![Column::new("y_mid", "d", Vec::new())];
    for sp in &info.species {
        prof_cols.push(Column::new(&format!("phi_{}", sp.letter), "-", Vec::new()));
    }
    for sp in &info.species {
        let l = &sp.letter;
        prof_cols.push(Column::new(&format!("D_{l}"), "d*sqrt(gd)", Vec::new()));
        prof_cols.push(Column::new(&format!("D_{l}_err"), "d*sqrt(gd)", Vec::new()));
        prof_cols.push(Column::new(&format!("samples_{l}"), "-", Vec::new()));
    }
    prof_cols.push(Column::new("D_mix", "d*sqrt(gd)", Vec::new()));
    prof_cols.push(Column::new("D_mix_err", "d*sqrt(gd)", Vec::new()));
    prof_cols
}

/// The plain mean of `d` [d·√(gd)] over the dense slabs where it is finite, with the error
/// `√(Σ e²) / n`; NaN without any such slab.
fn dense_mean(dense: &[usize], d: &[f64], e: &[f64]) -> DValue {
    let sel: Vec<usize> = dense
        .iter()
        .copied()
        .filter(|&k| d[k].is_finite())
        .collect();
    if sel.is_empty() {
        return DValue::nan();
    }
    let n = sel.len() as f64;
    let m = sel.iter().map(|&k| d[k]).sum::<f64>() / n;
    let v = sel.iter().map(|&k| e[k].powi(2)).sum::<f64>().sqrt() / n;
    DValue::new(m, v)
}

/// The warning for species `letter` whose MSD ∝ τ^α over the lag window `w` [√(d/g)] is not
/// diffusive (|α − 1| > [`MAX_EXPONENT_DEVIATION`]).
fn not_diffusive_warning(letter: &str, a: f64, w: (f64, f64)) -> String {
    format!(
        "warning: species {} is not diffusive in the lag window [{}, {}]: MSD ~ lag^{a:.3} (|alpha - 1| > {MAX_EXPONENT_DEVIATION}); D is not a diffusivity there: lengthen msd.lag_window and msd.max_lag_time",
        letter, w.0, w.1
    )
}

/// Per species over the lag window `w` [√(d/g)]: D of the whole layer, D of the MSD pooled over
/// the dense slabs, the mean of D_X(y) there and the MSD exponent α (regression errors); a
/// warning into `notes` for each species that is not diffusive.
fn species_diffusivities(
    est: &MsdEstimator,
    info: &RunInfo,
    dense: &[usize],
    slab: &SlabDiffusivities,
    w: (f64, f64),
    notes: &mut Vec<String>,
) -> Vec<SpeciesDiffusivity> {
    let mut species_out = Vec::new();
    for s in 0..info.n_species() {
        let sp = &info.species[s];
        let whole = est
            .diffusivity(s as u32, None, w)
            .map(|d| DValue::new(d.d, d.d_err))
            .unwrap_or(DValue::nan());
        let pts = pooled(est, &dense_cells(s, dense));
        let alpha = msd_exponent(&pts, w);
        if let Some(a) = alpha.filter(|a| (a - 1.0).abs() > MAX_EXPONENT_DEVIATION) {
            notes.push(not_diffusive_warning(&sp.letter, a, w));
        }
        species_out.push(SpeciesDiffusivity {
            letter: sp.letter.clone(),
            name: sp.name.clone(),
            whole_layer: whole,
            dense_pooled: fit_d(&pts, w),
            dense_mean: dense_mean(dense, &slab.d[s], &slab.err[s]),
            msd_exponent: alpha,
        });
    }
    species_out
}

/// In each block of time origins: the dense-region pooled D of each species [d·√(gd)] (where
/// finite), and, where every species has one, the mixture's `Σ w_X D_X / Σ w_X` with the weights
/// `w_X = Σ_dense φ_X`. Returns (per species, mixture), one value per block.
fn block_diffusivities(
    blocks: &[(f64, MsdEstimator)],
    layer: &Layer,
    dense: &[usize],
    ns: usize,
    w: (f64, f64),
) -> (Vec<Vec<f64>>, Vec<f64>) {
    let wts: Vec<f64> = (0..ns)
        .map(|s| dense.iter().map(|&k| layer.phi_at(s, k)).sum::<f64>())
        .collect();
    let mut per_species: Vec<Vec<f64>> = vec![Vec::new(); ns];
    let mut per_mix = Vec::new();
    for (_, e) in blocks {
        let ds: Vec<f64> = (0..ns)
            .map(|s| {
                fit_d(&pooled(e, &dense_cells(s, dense)), w)
                    .value
                    .unwrap_or(f64::NAN)
            })
            .collect();
        let wsum: f64 = wts.iter().sum();
        if ds.iter().all(|d| d.is_finite()) && wsum > 0.0 {
            per_mix.push(ds.iter().zip(&wts).map(|(d, w)| d * w).sum::<f64>() / wsum);
        }
        for (s, d) in ds.into_iter().enumerate() {
            if d.is_finite() {
                per_species[s].push(d);
            }
        }
    }
    (per_species, per_mix)
}

/// The standard error over independent blocks of the values `v`; None with fewer than two.
fn block_error(v: &[f64]) -> Option<f64> {
    (v.len() >= 2).then(|| Stat::of(v).err)
}

/// The outputs of [`DiffusivityConsumer::result`] that come from the MSD of the tracked bodies.
struct Fits {
    /// `msd.csv` columns.
    msd: Vec<Column>,
    /// `diffusivity.csv` columns.
    profile: Vec<Column>,
    /// Per species.
    species: Vec<SpeciesDiffusivity>,
    /// All bodies pooled over the dense slabs.
    all_dense: DValue,
    /// Depth average of the mixture's D(y) over the dense region.
    mixture_dense: DValue,
    /// Blocks of time origins with a mixture D (block errors where ≥ 2).
    blocks_used: usize,
}

impl Fits {
    /// The fits of the tracked bodies `tr` over the lag window `w` [√(d/g)]; the warnings go to
    /// `notes`. The errors of the dense-region pooled D and of the mixture are replaced by the
    /// standard errors over independent blocks of time origins (not the regression errors of
    /// correlated MSD points), where there are at least two blocks.
    fn of(
        tr: &Tracker,
        info: &RunInfo,
        layer: &Layer,
        w: (f64, f64),
        notes: &mut Vec<String>,
    ) -> Fits {
        let est = &tr.est;
        let ns = info.n_species();
        let msd = msd_columns(est, info);
        let slab = SlabDiffusivities::fit(est, ns, w);
        let y_mid = layer.slab_midpoints(slab.nslabs);
        let (dmix, emix) = slab.mixture(layer);
        let profile = profile_columns(info, layer, &y_mid, &slab, (&dmix, &emix));
        let dense = layer.dense_slabs(&y_mid);
        let mut species = species_diffusivities(est, info, &dense, &slab, w, notes);
        let cells: Vec<(u32, Option<usize>)> = (0..ns as u32)
            .flat_map(|g| dense.iter().map(move |&k| (g, Some(k))))
            .collect();
        let all_dense = fit_d(&pooled(est, &cells), w);
        let mut mixture_dense = dense_mean(&dense, &dmix, &emix);
        let (per_species, per_mix) = block_diffusivities(&tr.blocks, layer, &dense, ns, w);
        for (s, sp) in species.iter_mut().enumerate() {
            if let Some(e) = block_error(&per_species[s]) {
                sp.dense_pooled.err = Some(e);
            }
        }
        if let Some(e) = block_error(&per_mix) {
            mixture_dense.err = Some(e);
        }
        Fits {
            msd,
            profile,
            species,
            all_dense,
            mixture_dense,
            blocks_used: per_mix.len(),
        }
    }

    /// No tracked bodies: empty tables, no species, no values.
    fn empty(info: &RunInfo) -> Fits {
        Fits {
            msd: empty_msd_columns(info),
            profile: empty_profile_columns(info),
            species: Vec::new(),
            all_dense: DValue::nan(),
            mixture_dense: DValue::nan(),
            blocks_used: 0,
        }
    }
}

/// The definitions that open the notes of `diffusivity.json`.
fn definition_notes() -> Vec<String> {
    vec![
        "D = 1/2 slope of MSD_y(lag) over the lag window".to_string(),
        "slab of a body = slab of its position at the time origin".to_string(),
        "mixture D(y) = sum(phi_X D_X)/sum(phi_X) (the paper's local volume average)".to_string(),
        "unit of D: d^2/sqrt(d/g) = d sqrt(gd)".to_string(),
    ]
}

/// The note on the errors: standard errors over `blocks_used` independent blocks of
/// `block_time` [√(d/g)] of time origins, or regression errors with fewer than two blocks.
fn error_note(blocks_used: usize, block_time: f64) -> String {
    if blocks_used >= 2 {
        format!(
            "errors of dense_pooled and mixture_dense: standard error over {blocks_used} blocks of {} time units of time origins (independent blocks); whole-layer and per-slab errors are regression errors",
            block_time
        )
    } else {
        format!(
            "fewer than two blocks of {} time units: every error is a regression error (an underestimate)",
            block_time
        )
    }
}

impl DiffusivityConsumer {
    /// A consumer with the settings `cfg`.
    pub fn new(cfg: AnalysisConfig) -> Self {
        Self { cfg, state: None }
    }

    /// The results from what was received so far (None before `start`).
    pub fn result(&self) -> Option<DiffusivityResult> {
        let st = self.state.as_ref()?;
        let cfg = &self.cfg;
        let info = &st.info;
        let w = cfg.msd.lag_window;
        let layer = Layer::of(st, cfg);
        let mut notes = definition_notes();
        let fits = match &st.tracker {
            Some(tr) => Fits::of(tr, info, &layer, w, &mut notes),
            None => {
                notes.push(format!(
                    "no frames at or after t_start = {}: outputs are empty",
                    cfg.averaging.t_start
                ));
                Fits::empty(info)
            }
        };
        if let Some(tr) = &st.tracker {
            if tr.missing > 0 {
                notes.push(format!(
                    "{} body-frames of bodies absent from the first averaged frame were ignored",
                    tr.missing
                ));
            }
        }
        notes.push(error_note(fits.blocks_used, cfg.msd.block_time));
        let report = DiffusivityReport {
            label: cfg.label.clone(),
            lag_window: w,
            stride: st.stride,
            max_lag_samples: st.max_lag,
            origin_every: cfg.msd.origin_every,
            samples: st.tracker.as_ref().map_or(0, |t| t.est.n_pushes()),
            bodies: st.tracker.as_ref().map_or(0, |t| t.ids.len()),
            delta: layer.delta,
            dense_region: layer.dense_region(),
            species: fits.species,
            all_dense_pooled: fits.all_dense,
            mixture_dense: fits.mixture_dense,
            notes,
        };
        Some(DiffusivityResult {
            report,
            msd: fits.msd,
            profile: fits.profile,
        })
    }
}

impl Consumer for DiffusivityConsumer {
    fn name(&self) -> &str {
        "diffusivity"
    }

    fn start(&mut self, header: &proto::RunHeader) -> Result<(), ConsumerError> {
        self.cfg
            .validate()
            .map_err(|e| ConsumerError::Invalid(e.to_string()))?;
        let info = RunInfo::from_header(header, self.cfg.slabs.d_mix)?;
        if !(info.frame_interval > 0.0 && info.frame_interval.is_finite()) {
            return Err(ConsumerError::Invalid(format!(
                "frame interval dt*sample_every = {} must be positive",
                info.frame_interval
            )));
        }
        let stride = (self.cfg.msd.sample_interval / info.frame_interval)
            .round()
            .max(1.0) as u64;
        let max_lag = ((self.cfg.msd.max_lag_time / (stride as f64 * info.frame_interval)) - 1e-9)
            .ceil()
            .max(1.0) as usize;
        let acc = SlabAccumulator::new(
            &info,
            self.cfg.slabs.bin_dy,
            self.cfg.slabs.y_min,
            self.cfg.slabs.volume_fraction,
            self.cfg.averaging.t_start,
            1,
        );
        self.state = Some(State {
            info,
            acc,
            max_lag,
            stride,
            averaged: 0,
            tracker: None,
        });
        Ok(())
    }

    fn message(&mut self, msg: &Message) -> Result<(), ConsumerError> {
        let st = self
            .state
            .as_mut()
            .ok_or_else(|| ConsumerError::Invalid("diffusivity: message before start".into()))?;
        let Message::Frame(f) = msg else {
            return Ok(());
        };
        st.acc.add_frame(f, &st.info)?;
        let time = st.info.time(f.step);
        if time < self.cfg.averaging.t_start {
            return Ok(());
        }
        st.averaged += 1;
        if (st.averaged - 1) % st.stride != 0 {
            return Ok(());
        }
        if st.tracker.is_none() {
            let mut order: Vec<usize> = (0..f.len()).collect();
            order.sort_by_key(|&k| f.id[k]);
            let ids: Vec<u32> = order.iter().map(|&k| f.id[k]).collect();
            let mut group = Vec::with_capacity(ids.len());
            for &k in &order {
                group.push(st.info.species_index(f.species[k])? as u32);
            }
            let ymax = (0..f.len())
                .map(|k| f.position[3 * k + 1])
                .filter(|y| y.is_finite())
                .fold(self.cfg.slabs.y_min, f64::max);
            let span = (ymax - self.cfg.slabs.y_min).max(0.0);
            let nslabs = (1.5 * span / self.cfg.slabs.bin_dy).ceil() as usize + 4;
            let est = MsdEstimator::new(
                ids.len(),
                st.max_lag,
                self.cfg.msd.origin_every,
                SlabSpec::new(self.cfg.slabs.y_min, self.cfg.slabs.bin_dy, nslabs),
            );
            let n = ids.len();
            st.tracker = Some(Tracker {
                ids,
                group,
                blocks: Vec::new(),
                est,
                coord: vec![f64::NAN; n],
                missing: 0,
            });
        }
        let tr = st.tracker.as_mut().expect("tracker set");
        tr.coord.iter_mut().for_each(|c| *c = f64::NAN);
        for k in 0..f.len() {
            match tr.ids.binary_search(&f.id[k]) {
                Ok(i) => tr.coord[i] = f.position[3 * k + 1],
                Err(_) => tr.missing += 1,
            }
        }
        tr.est.push(time, &tr.coord, &tr.group);
        let bt = self.cfg.msd.block_time;
        if tr.blocks.last().is_none_or(|(t0, _)| time >= t0 + bt) {
            if let Some((_, e)) = tr.blocks.last_mut() {
                e.close_origins();
            }
            let e = MsdEstimator::new(
                tr.ids.len(),
                tr.est.max_lag(),
                tr.est.origin_every(),
                tr.est.slabs(),
            );
            tr.blocks.push((time, e));
        }
        for (_, e) in tr.blocks.iter_mut().filter(|(_, e)| !e.is_done()) {
            e.push(time, &tr.coord, &tr.group);
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<String, ConsumerError> {
        Ok(super::finish_summary(self))
    }
}

impl super::Analysis for DiffusivityConsumer {
    type Outcome = DiffusivityResult;

    fn outcome(&self) -> Option<DiffusivityResult> {
        self.result()
    }

    fn summary(&self, res: &DiffusivityResult) -> String {
        let r = &res.report;
        let ds: Vec<String> = r
            .species
            .iter()
            .map(|s| {
                format!(
                    "D_{} = {}",
                    s.letter,
                    common::fmt_opt(s.whole_layer.value, 5)
                )
            })
            .collect();
        format!("{} samples, {}", r.samples, ds.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::testutil::{self as tu, Body};
    use crate::report::outputs::Reported;

    fn walks(d_a: f64, d_b: f64, n: u32, steps: u64, seed: u64) -> Vec<proto::Frame> {
        let mut rng = tu::Rng(seed);
        let mut bodies: Vec<Body> = (0..n)
            .map(|i| Body::at(i, i % 2, [1.0, 2.0 + 16.0 * rng.uniform(), 1.0]))
            .collect();
        let mut frames = Vec::new();
        for s in 0..steps {
            frames.push(tu::frame(s, &bodies, 1.0));
            for b in bodies.iter_mut() {
                let d = if b.species == 0 { d_a } else { d_b };
                b.pos[1] += (2.0 * d * tu::FRAME_DT).sqrt() * rng.normal();
            }
        }
        frames
    }

    /// The report of a consumer with settings `c` fed `frames`.
    fn report_of(c: AnalysisConfig, frames: Vec<proto::Frame>) -> DiffusivityReport {
        let dir = tempfile::tempdir().unwrap();
        let mut cons = Reported::new(DiffusivityConsumer::new(c), dir.path());
        tu::feed(&mut cons, &tu::header(24.0), &tu::messages(frames));
        cons.analysis().result().unwrap().report
    }

    fn cfg() -> AnalysisConfig {
        let mut c = AnalysisConfig::default();
        c.msd.max_lag_time = 3.0;
        c.msd.origin_every = 5;
        c.msd.lag_window = (0.5, 3.0);
        c
    }

    #[test]
    fn random_walks_recover_d_per_species() {
        let (d_a, d_b) = (0.08, 0.03);
        let frames = walks(d_a, d_b, 4000, 600, 21);
        let dir = tempfile::tempdir().unwrap();
        let mut c = Reported::new(DiffusivityConsumer::new(cfg()), dir.path());
        tu::feed(&mut c, &tu::header(24.0), &tu::messages(frames));
        let r = c.analysis().result().unwrap().report;
        let da = r.species[0].whole_layer.value.unwrap();
        let db = r.species[1].whole_layer.value.unwrap();
        assert!((da / d_a - 1.0).abs() < 0.03, "D_A = {da}");
        assert!((db / d_b - 1.0).abs() < 0.03, "D_B = {db}");
        // Dense-region values and the mixture are consistent too (looser: fewer samples).
        let pa = r.species[0].dense_pooled.value.unwrap();
        assert!((pa / d_a - 1.0).abs() < 0.06, "{pa}");
        let mix = r.mixture_dense.value.unwrap();
        assert!(mix > d_b && mix < d_a, "{mix}");
        // Per-slab D in the middle of the layer.
        let csv = std::fs::read_to_string(dir.path().join("diffusivity.csv")).unwrap();
        let head: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let ia = head.iter().position(|h| *h == "D_A [d*sqrt(gd)]").unwrap();
        let row: Vec<&str> = csv.lines().nth(10).unwrap().split(',').collect();
        let d10: f64 = row[ia].parse().unwrap();
        assert!((d10 / d_a - 1.0).abs() < 0.2, "{d10}");
        assert!(r.mixture_dense.value.is_some());
        let msd = std::fs::read_to_string(dir.path().join("msd.csv")).unwrap();
        assert!(msd.starts_with("lag [sqrt(d/g)],msd_A [d^2],n_A [-],msd_B [d^2]"));
        assert_eq!(msd.lines().count(), 31);
        tu::assert_svg(&dir.path().join("diffusivity.svg"));
    }

    /// Errors from independent blocks of time origins: with six blocks of 10 time units, the
    /// dense-region D of random walks lies within three block errors of the truth, and the block
    /// error is larger than the regression error of correlated MSD points (an underestimate).
    #[test]
    fn errors_come_from_independent_blocks() {
        let (d_a, d_b) = (0.05, 0.02);
        let frames = walks(d_a, d_b, 3000, 600, 13);
        let run = |block_time: f64| {
            let mut c = cfg();
            c.msd.block_time = block_time;
            report_of(c, frames.clone())
        };
        let blocked = run(10.0);
        let single = run(1000.0);
        for (s, want) in [(0, d_a), (1, d_b)] {
            let b = &blocked.species[s].dense_pooled;
            let r = &single.species[s].dense_pooled;
            let (v, e) = (b.value.unwrap(), b.err.unwrap());
            assert!((v - want).abs() < 3.0 * e, "{v} ± {e} vs {want}");
            assert!(e > r.err.unwrap(), "block {e} vs regression {:?}", r.err);
            assert_eq!(b.value, r.value, "the value is the one of all origins");
        }
        assert!(blocked
            .notes
            .iter()
            .any(|n| n.contains("blocks of 10 time units")));
        assert!(single.notes.iter().any(|n| n.contains("regression error")));
    }

    /// The diffusive check: random walks give MSD ∝ τ (α ≈ 1, no warning); bodies drifting at
    /// constant random velocities give MSD ∝ τ² (α ≈ 2), flagged as not diffusive.
    #[test]
    fn msd_exponent_tells_diffusive_from_ballistic() {
        let r = report_of(cfg(), walks(0.05, 0.05, 2000, 400, 4));
        for sp in &r.species {
            let a = sp.msd_exponent.unwrap();
            assert!((a - 1.0).abs() < 0.05, "{a}");
        }
        assert!(
            !r.notes.iter().any(|n| n.contains("not diffusive")),
            "{:?}",
            r.notes
        );
        let mut rng = tu::Rng(5);
        let mut bodies: Vec<Body> = (0..2000u32)
            .map(|i| Body::at(i, i % 2, [1.0, 6.0 + 8.0 * rng.uniform(), 1.0]))
            .collect();
        let v: Vec<f64> = bodies.iter().map(|_| 0.01 * rng.normal()).collect();
        let mut frames = Vec::new();
        for s in 0..400 {
            frames.push(tu::frame(s, &bodies, 1.0));
            for (b, v) in bodies.iter_mut().zip(&v) {
                b.pos[1] += v * tu::FRAME_DT;
            }
        }
        let r = report_of(cfg(), frames);
        for sp in &r.species {
            let a = sp.msd_exponent.unwrap();
            assert!((a - 2.0).abs() < 0.05, "{a}");
        }
        assert!(
            r.notes.iter().any(|n| n.contains("not diffusive")),
            "{:?}",
            r.notes
        );
    }

    #[test]
    fn sampling_stride_keeps_the_answer() {
        let (d_a, d_b) = (0.06, 0.02);
        let frames = walks(d_a, d_b, 2000, 600, 9);
        let dir = tempfile::tempdir().unwrap();
        let mut c = cfg();
        c.msd.sample_interval = 0.2;
        c.msd.origin_every = 3;
        let mut cons = Reported::new(DiffusivityConsumer::new(c), dir.path());
        tu::feed(&mut cons, &tu::header(24.0), &tu::messages(frames));
        let r = cons.analysis().result().unwrap().report;
        assert_eq!(r.stride, 2);
        assert_eq!(r.samples, 300);
        assert_eq!(r.max_lag_samples, 15);
        let da = r.species[0].whole_layer.value.unwrap();
        assert!((da / d_a - 1.0).abs() < 0.05, "{da}");
    }

    #[test]
    fn deterministic_and_empty_outputs() {
        let frames = walks(0.05, 0.02, 200, 100, 3);
        let mut outs = Vec::new();
        for _ in 0..2 {
            let dir = tempfile::tempdir().unwrap();
            let mut c = Reported::new(DiffusivityConsumer::new(cfg()), dir.path());
            tu::feed(&mut c, &tu::header(24.0), &tu::messages(frames.clone()));
            outs.push((tu::dir_bytes(dir.path()), dir));
        }
        assert_eq!(outs[0].0.len(), 4);
        assert_eq!(outs[0].0, outs[1].0);
        // No frames after t_start: valid empty files.
        let dir = tempfile::tempdir().unwrap();
        let mut c2 = cfg();
        c2.averaging.t_start = 1e6;
        let mut c = Reported::new(DiffusivityConsumer::new(c2), dir.path());
        tu::feed(&mut c, &tu::header(24.0), &tu::messages(frames));
        let j: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("diffusivity.json")).unwrap(),
        )
        .unwrap();
        assert!(j["species"].as_array().unwrap().is_empty());
        let msd = std::fs::read_to_string(dir.path().join("msd.csv")).unwrap();
        assert_eq!(msd.lines().count(), 1);
        assert!(msd.starts_with("lag [sqrt(d/g)],msd_A [d^2]"));
        tu::assert_svg(&dir.path().join("diffusivity.svg"));
    }
}
