//! Species centroids `y_G(t)`, the paper's centroid-rise fit and the steady-state detector:
//! [`CentroidConsumer`] and [`SteadyState`].
//!
//! - `y_G` of a mobile species at a frame is the **number** mean of the centre heights `y` of all
//!   its bodies in the frame (not mass-weighted; all bodies, whatever their height).
//! - At `finish`, with `y′ = (y_G − y_b)/δ` (y_b the base surface, [`RunInfo::base_surface`]) and `t′ = (t − t₀)/√(δ/g)` (`t₀` the first frame's
//!   time, `g = |gravity|`), each species' series is fitted with
//!   `y′(t′) = y′_G0 + (y′_Gf − y′_G0)(1 − exp(−t′/τ_c))` ([`fit::fit_centroid`]); the
//!   segregation index is `ξ_s = (y_Gf − y_G0)/δ = y′_Gf − y′_G0`.
//! - δ is the configured `centroid.delta` if given, otherwise the layer thickness of this
//!   consumer's own φ profile over the **last** of `n_sets` equal sets of all frames.
//! - [`SteadyState`] is fed every frame with (t, kinetic energy, y_G of the first mobile species)
//!   and reports when both have been flat within their relative tolerances over the window.
//!
//! Outputs: `centroids.csv`, `centroids.json`, `centroids.svg`.

// Units are written in brackets ("[d]", "[mg/d²]"), which rustdoc would read as links.
#![allow(rustdoc::broken_intra_doc_links)]

use std::collections::VecDeque;
use std::path::Path;

use serde::Serialize;

use super::common::{self, layer_thickness, Column, CsvTable, RunInfo, SlabAccumulator};
use super::fit::{self, CentroidFit};
use super::settings::{AnalysisConfig, SteadyConfig};
use crate::stream::proto;
use crate::stream::{Consumer, ConsumerError, Message};

// ---------------------------------------------------------------------------------------------
// Steady-state detector
// ---------------------------------------------------------------------------------------------

/// Steady-state detector on two signals (the paper's test: total kinetic energy and the centroid
/// of one species constant in time).
///
/// Over a sliding window of length `window` (time), each signal `q` gets a straight-line fit
/// `q ≈ a + b t`; its **relative drift** is `|b|·window/|mean(q)|`. The flow is declared steady
/// at the first sample where (1) the samples seen so far span at least one window, (2) the
/// window holds at least `min_samples` samples, and (3) the KE drift ≤ `tol_ke` and the y_G drift
/// ≤ `tol_yg`. Once steady it stays steady (latched); [`SteadyState::steady_since`] is the start
/// of that first flat window and [`SteadyState::detected_at`] its end. Non-finite samples make a
/// window non-flat. The test (O(samples in the window)) is made at most once per `window/200`
/// of time, which bounds the detection delay by that much.
#[derive(Debug, Clone)]
pub struct SteadyState {
    window: f64,
    tol_ke: f64,
    tol_yg: f64,
    min_samples: usize,
    samples: VecDeque<(f64, f64, f64)>,
    t_first: Option<f64>,
    pushes: u64,
    steady_since: Option<f64>,
    detected_at: Option<f64>,
    last_drift: (f64, f64),
    next_check: f64,
}

/// What the detector found (JSON).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SteadyReport {
    /// Window length [√(d/g)].
    pub window: f64,
    /// KE relative-drift tolerance.
    pub tol_ke: f64,
    /// y_G relative-drift tolerance.
    pub tol_yg: f64,
    /// Fewest samples per window.
    pub min_samples: usize,
    /// Whether steady state was reached.
    pub steady: bool,
    /// Start of the first flat window [√(d/g)].
    pub steady_since: Option<f64>,
    /// Time at which steadiness was detected (end of that window) [√(d/g)].
    pub detected_at: Option<f64>,
    /// Relative KE drift of the last tested window (NaN/null if none).
    pub last_drift_ke: Option<f64>,
    /// Relative y_G drift of the last tested window.
    pub last_drift_yg: Option<f64>,
    /// Samples pushed.
    pub samples: u64,
    /// Which signals were used.
    pub signals: String,
}

/// Relative drift `|slope|·window/|mean|` of signal `q(sample)` over the samples.
fn rel_drift(
    samples: &VecDeque<(f64, f64, f64)>,
    q: impl Fn(&(f64, f64, f64)) -> f64,
    window: f64,
) -> f64 {
    let n = samples.len() as f64;
    if samples.is_empty() || samples.iter().any(|s| !q(s).is_finite()) {
        return f64::INFINITY;
    }
    let tm = samples.iter().map(|s| s.0).sum::<f64>() / n;
    let qm = samples.iter().map(&q).sum::<f64>() / n;
    let mut sxx = 0.0;
    let mut sxy = 0.0;
    for s in samples {
        let (a, b) = (s.0, q(s));
        sxx += (a - tm) * (a - tm);
        sxy += (a - tm) * (b - qm);
    }
    if sxx <= 0.0 {
        return f64::INFINITY;
    }
    let drift = (sxy / sxx).abs() * window;
    if qm == 0.0 {
        if drift == 0.0 {
            0.0
        } else {
            f64::INFINITY
        }
    } else {
        drift / qm.abs()
    }
}

impl SteadyState {
    /// A detector with window length `window` [√(d/g)], relative tolerances and the fewest samples
    /// per window (at least 3).
    pub fn new(window: f64, tol_ke: f64, tol_yg: f64, min_samples: usize) -> Self {
        Self {
            window,
            tol_ke,
            tol_yg,
            min_samples: min_samples.max(3),
            samples: VecDeque::new(),
            t_first: None,
            pushes: 0,
            steady_since: None,
            detected_at: None,
            last_drift: (f64::NAN, f64::NAN),
            next_check: f64::NEG_INFINITY,
        }
    }

    /// A detector from the `[steady]` settings.
    pub fn from_config(c: &SteadyConfig) -> Self {
        Self::new(c.window, c.tol_ke, c.tol_yg, c.min_samples)
    }

    /// Adds a sample (time, kinetic energy, y_G); returns [`is_steady`](Self::is_steady).
    pub fn push(&mut self, t: f64, ke: f64, yg: f64) -> bool {
        self.pushes += 1;
        if self.steady_since.is_some() {
            return true;
        }
        let t0 = *self.t_first.get_or_insert(t);
        self.samples.push_back((t, ke, yg));
        let eps = 1e-9 * self.window;
        while let Some(&(ta, _, _)) = self.samples.front() {
            if t - ta > self.window + eps {
                self.samples.pop_front();
            } else {
                break;
            }
        }
        if t - t0 < self.window - eps
            || self.samples.len() < self.min_samples
            || t < self.next_check
        {
            return false;
        }
        self.next_check = t + self.window / 200.0;
        let dk = rel_drift(&self.samples, |s| s.1, self.window);
        let dy = rel_drift(&self.samples, |s| s.2, self.window);
        self.last_drift = (dk, dy);
        if dk <= self.tol_ke && dy <= self.tol_yg {
            self.steady_since = Some(self.samples[0].0);
            self.detected_at = Some(t);
            self.samples.clear();
            return true;
        }
        false
    }

    /// Whether the flow has been declared steady.
    pub fn is_steady(&self) -> bool {
        self.steady_since.is_some()
    }

    /// Start of the first flat window (the time from which the flow is steady).
    pub fn steady_since(&self) -> Option<f64> {
        self.steady_since
    }

    /// Time at which steadiness was detected.
    pub fn detected_at(&self) -> Option<f64> {
        self.detected_at
    }

    /// A serialisable report.
    pub fn report(&self) -> SteadyReport {
        let fin = |v: f64| if v.is_finite() { Some(v) } else { None };
        SteadyReport {
            window: self.window,
            tol_ke: self.tol_ke,
            tol_yg: self.tol_yg,
            min_samples: self.min_samples,
            steady: self.is_steady(),
            steady_since: self.steady_since,
            detected_at: self.detected_at,
            last_drift_ke: fin(self.last_drift.0),
            last_drift_yg: fin(self.last_drift.1),
            samples: self.pushes,
            signals: "total kinetic energy and y_G of the first mobile species".into(),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The consumer
// ---------------------------------------------------------------------------------------------

/// Centroid results of one species (JSON).
#[derive(Debug, Clone, Serialize)]
pub struct SpeciesCentroid {
    /// Species letter.
    pub letter: String,
    /// Species name.
    pub name: String,
    /// y_G at the first frame [d].
    pub y_g_first: Option<f64>,
    /// y_G at the last frame [d].
    pub y_g_last: Option<f64>,
    /// y_G at the first fitted frame (t = t₀) [d].
    pub y_g_fit_start: Option<f64>,
    /// The fit in normalised units (y′, t′), if it succeeded.
    pub fit: Option<CentroidFit>,
    /// τ_c in time units, τ_c·√(δ/g) [√(d/g)].
    pub tau_c_time: Option<f64>,
    /// Segregation index ξ_s = (y_Gf − y_G0)/δ from the fit.
    pub xi_s: Option<f64>,
    /// Why the fit failed.
    pub error: Option<String>,
    /// A fit whose τ_c exceeds the fitted time span: the plateau y′_Gf is extrapolated.
    pub warning: Option<String>,
    /// y′_G = (y_G − y_b)/δ at the end: mean over the end window ± the standard error of its
    /// 5 block means (see [`MixedReference`]).
    pub y_prime_end: Option<[f64; 2]>,
    /// ξ_s that full mixing alone would give from this start: y′_mix − y′_G(t₀).
    pub xi_s_mixed: Option<f64>,
    /// y′_G,end − y′_mix ± its error: how far the species ends above the mixed state.
    pub above_mixed: Option<[f64; 2]>,
    /// "rises" / "sinks" if the species ends above / below the mixed reference by more than
    /// two standard errors, "mixed" otherwise; judged from where it ends up.
    pub verdict: Option<String>,
}

/// The fully mixed reference of a graded start: in a layer of uniform composition every
/// species' centroid is the centroid of all bodies, so `y′_mix` is the number-mean height of all
/// mobile bodies above the base, over δ, averaged over the end window (the last
/// [`END_WINDOW_FRACTION`] of the fitted time span, up to any `fit_until`), with the standard
/// error of 5 block means.
#[derive(Debug, Clone, Serialize)]
pub struct MixedReference {
    /// y′_mix, mean and standard error.
    pub y_prime: [f64; 2],
    /// The end window [√(d/g)].
    pub window: [f64; 2],
    /// How it is defined.
    pub method: String,
}

/// The end window is this fraction of the fitted span.
pub const END_WINDOW_FRACTION: f64 = 0.1;

/// The end of the collapse of a starting lattice (which moves every centroid down regardless of
/// segregation): the first time t at which the centroid of all bodies `y_all` changes by at most
/// 0.01 δ over the next Δ = 2√(δ/g) (without δ: 0.01 of its value over Δ = 5). Compaction moves
/// it by many diameters per Δ, segregation by a small fraction of one.
fn collapse_end(time: &[f64], y_all: &[f64], delta: Option<f64>, g: f64) -> Option<f64> {
    let (window, tol) = match delta {
        Some(d) => (2.0 * (d / g).sqrt(), 0.01 * d),
        None => (5.0, f64::NAN),
    };
    let mut j = 0;
    for i in 0..time.len() {
        while j < time.len() && time[j] < time[i] + window {
            j += 1;
        }
        if j == time.len() {
            return None;
        }
        let tol = if tol.is_nan() {
            0.01 * y_all[i].abs()
        } else {
            tol
        };
        if (y_all[i] - y_all[j]).abs() <= tol {
            return Some(time[i]);
        }
    }
    None
}

/// A fit with τ_c above this multiple of the fitted time span is refused: no plateau is seen.
pub const MAX_TAU_OVER_SPAN: f64 = 3.0;

/// `centroids.json`.
#[derive(Debug, Clone, Serialize)]
pub struct CentroidReport {
    /// Run label.
    pub label: String,
    /// How y_G is averaged.
    pub averaging: String,
    /// Origin of heights: the base surface y_b, the mean top of the base spheres [d].
    pub base_surface: f64,
    /// δ used [d].
    pub delta: Option<f64>,
    /// Where δ came from.
    pub delta_source: String,
    /// t₀, the time of the first fitted frame (the first at or after `centroid.fit_from`) [√(d/g)].
    pub time_origin: Option<f64>,
    /// √(δ/g), the unit of t′ [√(d/g)].
    pub time_unit: Option<f64>,
    /// Number of frames.
    pub frames: usize,
    /// Per species.
    pub species: Vec<SpeciesCentroid>,
    /// The fully mixed reference (with δ and frames only).
    pub mixed_reference: Option<MixedReference>,
    /// The steady-state detector.
    pub steady: SteadyReport,
    /// Notes.
    pub notes: Vec<String>,
}

struct State {
    info: RunInfo,
    acc: SlabAccumulator,
    time: Vec<f64>,
    ke: Vec<f64>,
    yg: Vec<Vec<f64>>,
    /// Centroid of all mobile bodies [d].
    y_all: Vec<f64>,
    steady: SteadyState,
    /// Leading entries taken from `centroid.prefix` rather than from frames.
    prefix_rows: usize,
}

impl State {
    /// The rows of the flow-state journal at `path` from before `t_first` (the first replayed
    /// frame), as frames of centroids and kinetic energy only; `cnt` is the bodies per species
    /// (the same in every frame), which weights the all-bodies centroid.
    fn push_prefix(&mut self, path: &Path, t_first: f64, cnt: &[u64]) -> Result<(), ConsumerError> {
        let bad =
            |m: String| ConsumerError::Invalid(format!("centroid.prefix {}: {m}", path.display()));
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let names: Vec<String> = text
            .lines()
            .next()
            .and_then(|l| l.strip_prefix('#'))
            .ok_or_else(|| bad("no header line".into()))?
            .split(',')
            .map(|h| h.split(" [").next().unwrap_or("").trim().to_string())
            .collect();
        let col = |n: &str| {
            names
                .iter()
                .position(|h| h == n)
                .ok_or_else(|| bad(format!("no column {n}")))
        };
        let (ct, cke) = (col("time")?, col("kinetic_energy")?);
        let cy: Vec<usize> = self
            .info
            .species
            .iter()
            .map(|sp| col(&format!("yG_{}", sp.letter)))
            .collect::<Result<_, _>>()?;
        let rows = CsvTable::parse_rows(&text).map_err(bad)?;
        let n_all: u64 = cnt.iter().sum();
        for r in 0..rows.rows.len() {
            let t = rows.number(r, ct);
            if t.is_nan() || t >= t_first {
                continue;
            }
            let yg: Vec<f64> = cy.iter().map(|&c| rows.number(r, c)).collect();
            let ke = rows.number(r, cke);
            let y_all = yg.iter().zip(cnt).map(|(y, &n)| y * n as f64).sum::<f64>() / n_all as f64;
            self.time.push(t);
            self.ke.push(ke);
            self.y_all.push(y_all);
            for (s, y) in yg.iter().enumerate() {
                self.yg[s].push(*y);
            }
            self.steady.push(t, ke, yg[0]);
            self.prefix_rows += 1;
        }
        Ok(())
    }
}

/// The centroid consumer (name "centroids"); see the [module documentation](self).
pub struct CentroidConsumer {
    cfg: AnalysisConfig,
    state: Option<State>,
}

impl CentroidConsumer {
    /// A consumer with the settings `cfg`.
    pub fn new(cfg: AnalysisConfig) -> Self {
        Self { cfg, state: None }
    }

    /// The detector's current state (None before `start`).
    pub fn steady(&self) -> Option<&SteadyState> {
        self.state.as_ref().map(|s| &s.steady)
    }

    /// The report and the CSV columns from what was received so far.
    pub fn result(&self) -> Option<(CentroidReport, Vec<Column>)> {
        let st = self.state.as_ref()?;
        let cfg = &self.cfg;
        let mut notes = Vec::new();
        let (delta, source) = self.layer_thickness(st);
        notes.extend(prefix_note(st, cfg));
        let frame = FitFrame::new(st, cfg, delta, &mut notes);
        let mixed = frame.end_mean(&st.time, &st.y_all);
        let species: Vec<SpeciesCentroid> = (0..st.info.n_species())
            .map(|s| species_centroid(st, s, &frame, mixed))
            .collect();
        if st.time.is_empty() {
            notes.push("no frames received: outputs are empty".to_string());
        }
        let report = CentroidReport {
            label: cfg.label.clone(),
            averaging: "number mean of the centre heights y of all bodies of the species".into(),
            base_surface: frame.y_base,
            delta,
            delta_source: source,
            time_origin: frame.t0,
            time_unit: frame.unit,
            frames: st.time.len(),
            species,
            mixed_reference: mixed.zip(frame.end_window).map(|(m, w)| MixedReference {
                y_prime: m,
                window: w,
                method: "number-mean height of all mobile bodies above the base over delta, \
                         mean over the end window (last 10% of the fitted span) +- standard \
                         error of 5 block means; a species rises if it ends above it by more \
                         than 2 combined standard errors"
                    .into(),
            }),
            steady: st.steady.report(),
            notes,
        };
        Some((report, centroid_columns(st, &frame)))
    }

    /// The layer thickness δ [d] the heights are scaled by, and where it came from: the
    /// configured `centroid.delta`, else the φ profile of the last of `n_sets` sets.
    fn layer_thickness(&self, st: &State) -> (Option<f64>, String) {
        let cfg = &self.cfg;
        if let Some(d) = cfg.centroid.delta {
            return (Some(d), "config centroid.delta".to_string());
        }
        let sets = st.acc.sets(cfg.averaging.n_sets);
        let n = st.acc.n_slabs(&sets);
        let d = sets.last().and_then(|b| {
            let p = st.acc.derive(b, &st.info, n);
            layer_thickness(
                &p.y_mid,
                &p.phi,
                cfg.slabs.bin_dy,
                st.info.base_surface,
                cfg.averaging.dense_lo,
                cfg.averaging.dense_hi,
            )
            .map(|x| x.0)
        });
        (
            d,
            format!(
                "phi profile of the last of {} equal sets of all frames",
                cfg.averaging.n_sets
            ),
        )
    }
}

/// The note on points taken from the flow-state journal before the recording starts, if any.
fn prefix_note(st: &State, cfg: &AnalysisConfig) -> Option<String> {
    if st.prefix_rows == 0 {
        return None;
    }
    Some(format!(
        "the first {} points (t = {:.1} to {:.1}) come from the flow-state journal {} \
         (centroids and kinetic energy only): the recording starts at t = {:.1}; delta \
         is measured from the recorded frames",
        st.prefix_rows,
        st.time[0],
        st.time[st.prefix_rows - 1],
        cfg.centroid
            .prefix
            .as_ref()
            .map_or(String::new(), |p| p.display().to_string()),
        st.time.get(st.prefix_rows).copied().unwrap_or(f64::NAN)
    ))
}

/// What the fit of every species shares: the base surface y_b [d], the layer thickness δ [d],
/// the fit's time origin t0 and time unit √(δ/g) [√(d/g)], the end window [t_a, t_b] of the
/// mixed reference and the last time fitted (`fit_until`, else ∞).
struct FitFrame {
    y_base: f64,
    delta: Option<f64>,
    t0: Option<f64>,
    unit: Option<f64>,
    end_window: Option<[f64; 2]>,
    t_end: f64,
}

impl FitFrame {
    /// The frame of the fits: t0 is the first frame at or after `fit_from`, moved past the
    /// settling of the starting packing when `fit_after_collapse` (with a note); the end window
    /// is the last [`END_WINDOW_FRACTION`] of [t0, last frame ≤ `fit_until`].
    fn new(st: &State, cfg: &AnalysisConfig, delta: Option<f64>, notes: &mut Vec<String>) -> Self {
        let mut fit_from = cfg.centroid.fit_from;
        if cfg.centroid.fit_after_collapse {
            if let Some(t) = collapse_end(&st.time, &st.y_all, delta, st.info.g) {
                notes.push(format!(
                    "the starting packing had settled at t = {t:.3} (the centroid of all bodies then moves by at most 0.01 delta over 2 sqrt(delta/g))"
                ));
                fit_from = fit_from.max(t);
            }
        }
        let t0 = st.time.iter().copied().find(|&t| t >= fit_from);
        let unit = delta.map(|d| (d / st.info.g).sqrt());
        let t_end = cfg.centroid.fit_until.unwrap_or(f64::INFINITY);
        let t_last = st.time.iter().copied().rev().find(|&t| t <= t_end);
        let end_window = t0
            .zip(t_last)
            .map(|(a, b)| [b - END_WINDOW_FRACTION * (b - a), b]);
        FitFrame {
            y_base: st.info.base_surface,
            delta,
            t0,
            unit,
            end_window,
            t_end,
        }
    }

    /// The mean of y' = (y − y_b)/δ over the end window ± the standard error of 5 block means.
    fn end_mean(&self, time: &[f64], v: &[f64]) -> Option<[f64; 2]> {
        let (d, w) = (self.delta?, self.end_window?);
        let sel: Vec<f64> = time
            .iter()
            .zip(v)
            .filter(|(&t, y)| t >= w[0] && t <= w[1] && y.is_finite())
            .map(|(_, &y)| (y - self.y_base) / d)
            .collect();
        let (m, e) = crate::analysis::flow_state::block_mean_se(&sel, 5)?;
        Some([m, e])
    }
}

/// Species `s`: its first, last and fit-start heights, its end against the mixed reference, and
/// the fit of its rise.
fn species_centroid(
    st: &State,
    s: usize,
    frame: &FitFrame,
    mixed: Option<[f64; 2]>,
) -> SpeciesCentroid {
    let sp = &st.info.species[s];
    let ys = &st.yg[s];
    let mut out = SpeciesCentroid {
        letter: sp.letter.clone(),
        name: sp.name.clone(),
        y_g_first: ys.first().copied().filter(|v| v.is_finite()),
        y_g_last: ys.last().copied().filter(|v| v.is_finite()),
        y_g_fit_start: frame.t0.and_then(|t0| {
            st.time
                .iter()
                .zip(ys)
                .find(|(&t, y)| t >= t0 && y.is_finite())
                .map(|(_, &y)| y)
        }),
        fit: None,
        tau_c_time: None,
        xi_s: None,
        error: None,
        warning: None,
        y_prime_end: frame.end_mean(&st.time, ys),
        xi_s_mixed: None,
        above_mixed: None,
        verdict: None,
    };
    compare_with_mixed(&mut out, mixed, frame);
    fit_rise(&mut out, &st.time, ys, frame);
    out
}

/// The species' end height against the mixed reference: the difference ± the combined
/// standard error, the verdict (rises or sinks beyond 2 errors, else mixed), and
/// ξ_s,mixed = y'_mixed − y'(t0).
fn compare_with_mixed(out: &mut SpeciesCentroid, mixed: Option<[f64; 2]>, frame: &FitFrame) {
    if let (Some(e), Some(m)) = (out.y_prime_end, mixed) {
        let diff = e[0] - m[0];
        let err = (e[1] * e[1] + m[1] * m[1]).sqrt();
        out.above_mixed = Some([diff, err]);
        out.verdict = Some(
            if diff > 2.0 * err {
                "rises"
            } else if diff < -2.0 * err {
                "sinks"
            } else {
                "mixed"
            }
            .into(),
        );
    }
    if let (Some(m), Some(y0), Some(d)) = (mixed, out.y_g_fit_start, frame.delta) {
        out.xi_s_mixed = Some(m[0] - (y0 - frame.y_base) / d);
    }
}

/// The fit of y'(t') = (y_G − y_b)/δ against t' = (t − t0)/√(δ/g) ([`fit::fit_centroid`]):
/// refused as "no plateau" when τ_c exceeds [`MAX_TAU_OVER_SPAN`] × the fitted span, flagged as
/// extrapolated when it exceeds the span.
fn fit_rise(out: &mut SpeciesCentroid, time: &[f64], ys: &[f64], frame: &FitFrame) {
    let (Some(d), Some(t0), Some(u)) = (frame.delta, frame.t0, frame.unit) else {
        out.error = Some("no layer thickness δ (or no frames)".into());
        return;
    };
    let mut tp = Vec::new();
    let mut yp = Vec::new();
    for (&t, &y) in time.iter().zip(ys) {
        if y.is_finite() && t >= t0 && t <= frame.t_end {
            tp.push((t - t0) / u);
            yp.push((y - frame.y_base) / d);
        }
    }
    let span = tp.last().copied().unwrap_or(0.0);
    match fit::fit_centroid(&tp, &yp) {
        Ok(f) if f.tau_c > MAX_TAU_OVER_SPAN * span => {
            out.error = Some(format!(
                "no plateau: the fitted tau_c = {:.3e} is more than {MAX_TAU_OVER_SPAN} times the fitted span t' = {span:.1} (the centroid still moves linearly); run longer",
                f.tau_c
            ));
        }
        Ok(f) => {
            if f.tau_c > span {
                out.warning = Some(format!(
                    "tau_c = {:.1} exceeds the fitted span t' = {span:.1}: y'_Gf and xi_s are extrapolated",
                    f.tau_c
                ));
            }
            out.tau_c_time = Some(f.tau_c * u);
            out.xi_s = Some(f.xi_s);
            out.fit = Some(f);
        }
        Err(e) => out.error = Some(format!("centroid fit failed: {e}")),
    }
}

/// The `centroids.csv` columns: t, t', the kinetic energy, and per species y_G and y'_G.
fn centroid_columns(st: &State, frame: &FitFrame) -> Vec<Column> {
    let mut cols = vec![
        Column::new("t", "sqrt(d/g)", st.time.clone()),
        Column::new(
            "t_prime",
            "-",
            match (frame.t0, frame.unit) {
                (Some(t0), Some(u)) => st.time.iter().map(|t| (t - t0) / u).collect(),
                _ => vec![f64::NAN; st.time.len()],
            },
        ),
        Column::new("kinetic_energy", "mgd", st.ke.clone()),
    ];
    for s in 0..st.info.n_species() {
        let l = &st.info.species[s].letter;
        cols.push(Column::new(&format!("yG_{l}"), "d", st.yg[s].clone()));
        cols.push(Column::new(
            &format!("yG_{l}_prime"),
            "-",
            match frame.delta {
                Some(d) => st.yg[s].iter().map(|y| (y - frame.y_base) / d).collect(),
                None => vec![f64::NAN; st.time.len()],
            },
        ));
    }
    cols
}

impl Consumer for CentroidConsumer {
    fn name(&self) -> &str {
        "centroids"
    }

    fn start(&mut self, header: &proto::RunHeader) -> Result<(), ConsumerError> {
        self.cfg
            .validate()
            .map_err(|e| ConsumerError::Invalid(e.to_string()))?;
        let info = RunInfo::from_header(header, self.cfg.slabs.d_mix)?;
        let acc = SlabAccumulator::new(
            &info,
            self.cfg.slabs.bin_dy,
            self.cfg.slabs.y_min,
            self.cfg.slabs.volume_fraction,
            f64::NEG_INFINITY,
            self.cfg.averaging.n_sets,
        );
        let ns = info.n_species();
        self.state = Some(State {
            info,
            acc,
            time: Vec::new(),
            ke: Vec::new(),
            yg: vec![Vec::new(); ns],
            y_all: Vec::new(),
            steady: SteadyState::from_config(&self.cfg.steady),
            prefix_rows: 0,
        });
        Ok(())
    }

    fn message(&mut self, msg: &Message) -> Result<(), ConsumerError> {
        let st = self
            .state
            .as_mut()
            .ok_or_else(|| ConsumerError::Invalid("centroids: message before start".into()))?;
        let Message::Frame(f) = msg else {
            return Ok(());
        };
        st.acc.add_frame(f, &st.info)?;
        let ns = st.info.n_species();
        let mut sum = vec![0.0; ns];
        let mut cnt = vec![0u64; ns];
        for k in 0..f.len() {
            let s = st.info.species_index(f.species[k])?;
            sum[s] += f.position[3 * k + 1];
            cnt[s] += 1;
        }
        let time = st.info.time(f.step);
        if st.time.is_empty() {
            if let Some(path) = self.cfg.centroid.prefix.as_deref() {
                st.push_prefix(path, time, &cnt)?;
            }
        }
        st.time.push(time);
        st.ke.push(f.kinetic_energy);
        let n_all: u64 = cnt.iter().sum();
        st.y_all.push(if n_all > 0 {
            sum.iter().sum::<f64>() / n_all as f64
        } else {
            f64::NAN
        });
        for s in 0..ns {
            st.yg[s].push(if cnt[s] > 0 {
                sum[s] / cnt[s] as f64
            } else {
                f64::NAN
            });
        }
        let y0 = st.yg[0].last().copied().unwrap_or(f64::NAN);
        st.steady.push(time, f.kinetic_energy, y0);
        Ok(())
    }

    fn finish(&mut self) -> Result<String, ConsumerError> {
        Ok(super::finish_summary(self))
    }
}

/// The centroid analysis's outcome: the report, the CSV columns and the series behind the plot.
pub struct CentroidOutcome {
    /// `centroids.json`.
    pub report: CentroidReport,
    /// `centroids.csv` columns.
    pub columns: Vec<Column>,
    /// Frame times [√(d/g)].
    pub time: Vec<f64>,
    /// Centroid height of each species per frame [d].
    pub yg: Vec<Vec<f64>>,
}

impl super::Analysis for CentroidConsumer {
    type Outcome = CentroidOutcome;

    fn outcome(&self) -> Option<CentroidOutcome> {
        let (report, columns) = self.result()?;
        let st = self.state.as_ref()?;
        Some(CentroidOutcome {
            report,
            columns,
            time: st.time.clone(),
            yg: st.yg.clone(),
        })
    }

    fn summary(&self, o: &CentroidOutcome) -> String {
        let report = &o.report;
        let fits: Vec<String> = report
            .species
            .iter()
            .map(|s| match &s.fit {
                Some(f) => format!("{}: tau_c = {:.4}, xi_s = {:.4}", s.letter, f.tau_c, f.xi_s),
                None => format!("{}: no fit", s.letter),
            })
            .collect();
        format!(
            "{} frames, delta = {}, {}; steady = {}",
            report.frames,
            common::fmt_opt(report.delta, 3),
            fits.join(", "),
            report.steady.steady,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::testutil::{self as tu, Body};
    use crate::report::outputs::Reported;

    #[test]
    fn centroid_fit_recovers_tau_c() {
        let delta: f64 = 20.0;
        let (y0, yf, tau) = (0.25, 0.62, 4.0);
        let u = delta.sqrt();
        let mut rng = tu::Rng(8);
        let n = 40u32;
        let frames: Vec<proto::Frame> = (0..1000u64)
            .map(|s| {
                let t = s as f64 * tu::FRAME_DT;
                let yb = delta * (fit::centroid_model(t / u, y0, yf, tau) + 0.002 * rng.normal());
                let ya = delta * 0.5;
                let bodies: Vec<Body> = (0..2 * n)
                    .map(|i| {
                        let sp = i % 2;
                        // Zero-mean offsets per species.
                        let off = ((i / 2) as f64 - (n as f64 - 1.0) / 2.0) * 0.1;
                        let y = if sp == 1 { yb } else { ya } + off;
                        Body::at(i, sp, [1.0, y, 1.0])
                    })
                    .collect();
                tu::frame(s, &bodies, 10.0 + rng.normal())
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = AnalysisConfig::default();
        cfg.centroid.delta = Some(delta);
        let mut c = Reported::new(CentroidConsumer::new(cfg), dir.path());
        let h = tu::header(24.0);
        tu::feed(&mut c, &h, &tu::messages(frames));
        let (rep, _) = c.analysis().result().unwrap();
        let b = &rep.species[1];
        let f = b.fit.as_ref().unwrap();
        assert!((f.tau_c / tau - 1.0).abs() < 0.05, "{f:?}");
        assert!((f.xi_s - (yf - y0)).abs() < 0.01, "{f:?}");
        assert!((b.tau_c_time.unwrap() / (tau * u) - 1.0).abs() < 0.05);
        assert_eq!(rep.delta, Some(delta));
        let csv = std::fs::read_to_string(dir.path().join("centroids.csv")).unwrap();
        assert!(csv.starts_with("t [sqrt(d/g)],t_prime [-],kinetic_energy [mgd],yG_A [d]"));
        assert_eq!(csv.lines().count(), 1001);
        tu::assert_svg(&dir.path().join("centroids.svg"));
        let js: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("centroids.json")).unwrap(),
        )
        .unwrap();
        assert!(js["steady"]["steady"].is_boolean());
        assert!((js["species"][1]["fit"]["tau_c"].as_f64().unwrap() / tau - 1.0).abs() < 0.05);
    }

    /// A graded start (A below, B above) judged against the fully mixed state. When the two
    /// species just mix, A "rises" from the start, as mixing alone makes it, yet it ends at the
    /// mixed reference: the verdict is "mixed" and ξ_s equals ξ_s if fully mixed. When A ends
    /// above the mixed state, it "rises".
    #[test]
    fn rising_is_judged_against_the_mixed_state() {
        let delta: f64 = 20.0;
        let yb = 1.0; // the test base's surface
        for (a_end, want_a, want_b) in [(0.5, "mixed", "mixed"), (0.62, "rises", "sinks")] {
            let mut rng = tu::Rng(11);
            let n = 200u32;
            let frames: Vec<proto::Frame> = (0..600u64)
                .map(|s| {
                    let t = s as f64 * tu::FRAME_DT;
                    let w = 1.0 - (-t / 5.0).exp();
                    // centroids over δ: A from 0.25, B from 0.75, to a_end and 1 - a_end
                    let ya = 0.25 + (a_end - 0.25) * w;
                    let yb_ = 0.75 + (1.0 - a_end - 0.75) * w;
                    let bodies: Vec<Body> = (0..2 * n)
                        .map(|i| {
                            let sp = i % 2;
                            let c = if sp == 0 { ya } else { yb_ };
                            let y = yb + delta * (c + 0.003 * rng.normal());
                            Body::at(i, sp, [1.0, y, 1.0])
                        })
                        .collect();
                    tu::frame(s, &bodies, 10.0)
                })
                .collect();
            let dir = tempfile::tempdir().unwrap();
            let mut cfg = AnalysisConfig::default();
            cfg.centroid.delta = Some(delta);
            let mut c = Reported::new(CentroidConsumer::new(cfg), dir.path());
            tu::feed(&mut c, &tu::header(24.0), &tu::messages(frames));
            let (rep, _) = c.analysis().result().unwrap();
            let m = rep.mixed_reference.as_ref().expect("mixed reference");
            assert!((m.y_prime[0] - 0.5).abs() < 0.002, "{m:?}");
            let a = &rep.species[0];
            assert_eq!(a.verdict.as_deref(), Some(want_a), "{a:?}");
            assert_eq!(rep.species[1].verdict.as_deref(), Some(want_b));
            // from y′ = 0.25, mixing alone gives ξ_s = 0.25
            assert!((a.xi_s_mixed.unwrap() - 0.25).abs() < 0.01, "{a:?}");
            if want_a == "mixed" {
                // A moved up as far as mixing takes it: its ξ_s is the mixed one
                assert!(
                    (a.xi_s.unwrap() - a.xi_s_mixed.unwrap()).abs() < 0.01,
                    "{a:?}"
                );
            }
        }
    }

    #[test]
    fn own_delta_from_last_set_and_determinism() {
        // A static uniform lattice from 0 to 16: δ = 16 from the φ profile.
        let bodies: Vec<Body> = (0..32 * 25)
            .map(|i| {
                let layer = i / 25;
                let j = i % 25;
                let p = [
                    (j % 5) as f64 * 2.0 + 1.0,
                    0.25 + 0.5 * layer as f64,
                    (j / 5) as f64 * 2.0 + 1.0,
                ];
                Body::at(i as u32, (i % 2) as u32, p)
            })
            .collect();
        let frames: Vec<proto::Frame> = (0..20).map(|s| tu::frame(s, &bodies, 1.0)).collect();
        let mut outs = Vec::new();
        for _ in 0..2 {
            let dir = tempfile::tempdir().unwrap();
            let mut c = Reported::new(CentroidConsumer::new(AnalysisConfig::default()), dir.path());
            tu::feed(&mut c, &tu::header(24.0), &tu::messages(frames.clone()));
            let (rep, _) = c.analysis().result().unwrap();
            // δ above the base surface y_b = 1 (the test base's sphere tops), not the plate
            assert_eq!(rep.base_surface, 1.0);
            assert!((rep.delta.unwrap() - 15.0).abs() < 1e-9, "{:?}", rep.delta);
            assert!(rep.delta_source.contains("last"));
            outs.push((tu::dir_bytes(dir.path()), dir));
        }
        assert_eq!(outs[0].0.len(), 3);
        assert_eq!(outs[0].0, outs[1].0);
    }

    #[test]
    fn collapse_end_is_where_the_packing_has_settled() {
        // y_all = 10 + 10 exp(-t/2) - 0.001 t (a slow segregation drift): over Δ = 2√10 it
        // moves by 10 e^(-t/2) (1 - e^(-Δ/2)) + 0.001 Δ, which is 0.01 δ = 0.1 (δ = 10) at
        // t = 2 ln(10 (1 - e^(-Δ/2)) / (0.1 - 0.001 Δ))
        let time: Vec<f64> = (0..20000).map(|k| k as f64 * 0.01).collect();
        let y: Vec<f64> = time
            .iter()
            .map(|t| 10.0 + 10.0 * (-t / 2.0).exp() - 0.001 * t)
            .collect();
        let w = 2.0 * 10f64.sqrt();
        let expect = 2.0 * (10.0 * (1.0 - (-w / 2.0).exp()) / (0.1 - 0.001 * w)).ln();
        let t = collapse_end(&time, &y, Some(10.0), 1.0).unwrap();
        assert!((t - expect).abs() < 0.02, "{t} vs {expect}");
        assert_eq!(collapse_end(&time[..3], &y[..3], Some(10.0), 1.0), None);
    }

    #[test]
    fn steady_state_detector() {
        let mut s = SteadyState::new(20.0, 0.02, 0.01, 10);
        let mut rng = tu::Rng(1);
        let mut at40 = None;
        for k in 0..2000 {
            let t = k as f64 * 0.1;
            let ke = 100.0 * (1.0 - (-t / 10.0).exp()) * (1.0 + 0.01 * rng.normal());
            let yg = 10.0 + 2.0 * (1.0 - (-t / 10.0).exp());
            s.push(t, ke, yg);
            if k == 400 {
                at40 = Some(s.is_steady());
            }
        }
        assert_eq!(at40, Some(false));
        assert!(s.is_steady());
        let since = s.steady_since().unwrap();
        let det = s.detected_at().unwrap();
        assert!((det - since - 20.0).abs() < 0.11, "{since} {det}");
        assert!(since > 20.0 && since < 70.0, "{since}");
        // A ramp never becomes steady; NaN signals never do.
        let mut r = SteadyState::new(10.0, 0.01, 0.01, 10);
        let mut q = SteadyState::new(10.0, 0.01, 0.01, 10);
        for k in 0..1000 {
            let t = k as f64 * 0.1;
            r.push(t, 1.0 + t, 5.0);
            q.push(t, 1.0, f64::NAN);
        }
        assert!(!r.is_steady() && !q.is_steady());
        assert!(r.report().last_drift_ke.unwrap() > 0.01);
        // Constant signals: steady as soon as a window is covered.
        let mut c = SteadyState::new(5.0, 0.01, 0.01, 10);
        for k in 0..100 {
            c.push(k as f64 * 0.1, 2.0, 3.0);
        }
        assert_eq!(c.detected_at(), Some(5.0));
        assert_eq!(c.steady_since(), Some(0.0));
    }
}
