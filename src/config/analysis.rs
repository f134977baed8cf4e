//! The `[analysis]` section of a configuration ([`AnalysisConfig`]): which measurements run
//! on the stream, and their settings. The consumers themselves are built by
//! `crate::report::outputs::build_consumers`.
//!
//! The configuration is one serde struct with sub-sections (TOML tables), every field with a
//! unit and a default; unknown fields are refused and [`AnalysisConfig::validate`] names the
//! field and its allowed range. Example (every field optional):
//!
//! ```toml
//! label = "EV2"
//! [consumers]
//! profiles = true
//! centroids = true
//! diffusivity = true
//! rotation = true
//! [slabs]
//! bin_dy = 1.0
//! y_min = 0.0
//! d_mix = "geometric"          # "component" | "geometric" | "volume"
//! volume_fraction = "centre"   # "centre" | "exact"
//! [averaging]
//! t_start = 0.0
//! n_sets = 4
//! dense_lo = 0.2
//! dense_hi = 0.8
//! [msd]
//! sample_interval = 0.1
//! max_lag_time = 10.0
//! origin_every = 10
//! lag_window = [2.0, 10.0]
//! [centroid]
//! delta = 26.5                 # optional: a provided layer thickness
//! [steady]
//! window = 50.0
//! tol_ke = 0.05
//! tol_yg = 0.01
//! min_samples = 10
//! ```
//!
//! Units: length d, time √(d/g).

// Units are written in brackets ("[d]", "[mg/d²]"), which rustdoc would read as links.
#![allow(rustdoc::broken_intra_doc_links)]

use serde::{Deserialize, Serialize};

/// Which diameter of a body enters `d_mix = (Σ φ_s d_s)/φ` in the inertial number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DMixChoice {
    /// The (mean) component-sphere diameter `d` of the body.
    Component,
    /// The geometric diameter `d_g` of the species table (`λ^{1/3} d` for a dumbbell).
    Geometric,
    /// The volume-equivalent diameter `d_v = (6V/π)^{1/3}`.
    Volume,
}

impl DMixChoice {
    /// Lower-case name as in the configuration.
    pub fn as_str(&self) -> &'static str {
        match self {
            DMixChoice::Component => "component",
            DMixChoice::Geometric => "geometric",
            DMixChoice::Volume => "volume",
        }
    }
}

/// How a body's volume is attributed to slabs when computing volume fractions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PhiMode {
    /// The paper's rule: the whole body volume goes to the slab of its centre of mass.
    Centre,
    /// Each body's volume is split between slabs in proportion to the exact sphere–slab
    /// intersection volumes (closed-form sphere caps) of its component spheres. For a dumbbell
    /// the overlap lens is then shared out in the same proportions as the rest of the body
    /// (the split fractions are normalised by the sum of the component sphere volumes, so each
    /// body contributes exactly its own volume).
    Exact,
}

impl PhiMode {
    /// Lower-case name as in the configuration.
    pub fn as_str(&self) -> &'static str {
        match self {
            PhiMode::Centre => "centre",
            PhiMode::Exact => "exact",
        }
    }
}

/// `[consumers]`: which consumers `crate::report::outputs::build_consumers` creates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConsumerSwitches {
    /// Slab profiles, stresses, rheology, δ, Péclet fit (`profiles.*`). Default true.
    pub profiles: bool,
    /// Species centroids y_G(t), their fit and the steady-state detector (`centroids.*`).
    /// Default true.
    pub centroids: bool,
    /// Mean-square displacements and self-diffusivities in y (`msd.csv`, `diffusivity.*`).
    /// Default true.
    pub diffusivity: bool,
    /// Angular velocities against the shear rate (`rotation.*`). Default true.
    pub rotation: bool,
    /// The flow-state series (KE, mean v_x, δ, y_G per frame) with the arrest and steadiness
    /// verdicts (`flow_state.*`). Default true.
    pub flow_state: bool,
}

impl Default for ConsumerSwitches {
    fn default() -> Self {
        Self {
            profiles: true,
            centroids: true,
            diffusivity: true,
            rotation: true,
            flow_state: true,
        }
    }
}

/// `[slabs]`: the horizontal slabs (bins) and how bodies are attributed to them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlabConfig {
    /// Slab height [d]. Slab k is `[y_min + k·bin_dy, y_min + (k+1)·bin_dy)`. Default 1.0
    /// (the paper's bins).
    pub bin_dy: f64,
    /// Lower edge of slab 0 (absolute y) [d]. Bodies below it are ignored in profiles. Default 0
    /// (the flat plate under the frozen base). Heights *above the base* (δ, y*, y′, the dense
    /// region) are measured from the base surface y_b, the mean top of the base spheres, which
    /// every analysis computes from the recording's header.
    pub y_min: f64,
    /// Diameter used in `d_mix`: "component", "geometric" (default, d_g) or "volume".
    pub d_mix: DMixChoice,
    /// Volume-fraction attribution: "centre" (default, the paper's) or "exact".
    pub volume_fraction: PhiMode,
}

impl Default for SlabConfig {
    fn default() -> Self {
        Self {
            bin_dy: 1.0,
            y_min: 0.0,
            d_mix: DMixChoice::Geometric,
            volume_fraction: PhiMode::Centre,
        }
    }
}

/// `[averaging]`: the averaging window and the dense region.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AveragingConfig {
    /// Frames with time ≥ t_start [√(d/g)] are averaged (profiles, rotation, diffusivity).
    /// Default 0.
    pub t_start: f64,
    /// The averaged frames are split into this many equal consecutive sets; results are the
    /// mean over sets ± the standard error over sets. Default 4 (the paper's).
    pub n_sets: usize,
    /// Lower bound of the dense region, as a fraction of δ above the base surface y_b (the mean top of the base spheres) [-]. Default 0.2.
    pub dense_lo: f64,
    /// Upper bound of the dense region, as a fraction of δ above the base surface y_b [-]. Default 0.8.
    pub dense_hi: f64,
}

impl Default for AveragingConfig {
    fn default() -> Self {
        Self {
            t_start: 0.0,
            n_sets: 4,
            dense_lo: 0.2,
            dense_hi: 0.8,
        }
    }
}

/// `[msd]`: mean-square displacement in y and the diffusivity fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MsdConfig {
    /// Sampling interval of the MSD [√(d/g)]: every `stride`-th averaged frame is used, with
    /// `stride = max(1, round(sample_interval / (dt × sample_every)))` (the cost of the estimator
    /// grows with the number of samples per lag window). Default 0.1.
    pub sample_interval: f64,
    /// Largest lag time [√(d/g)]; converted to MSD samples (rounded up). Default 10.
    pub max_lag_time: f64,
    /// A time origin every this many MSD samples [samples]. Default 10 (with the default
    /// sampling: an origin every 1 √(d/g)).
    pub origin_every: usize,
    /// Lag-time window `[t_min, t_max]` of the straight-line fit, D = ½ slope [√(d/g)].
    /// Default [2, 10].
    pub lag_window: (f64, f64),
    /// Time origins are grouped in blocks of this length [√(d/g)], each with its own MSD and D;
    /// the dense-region D's error is the standard error over the blocks (independent: far longer
    /// than the lag window). Default 250 (the paper's averaging set).
    pub block_time: f64,
}

impl Default for MsdConfig {
    fn default() -> Self {
        Self {
            sample_interval: 0.1,
            max_lag_time: 10.0,
            origin_every: 10,
            lag_window: (2.0, 10.0),
            block_time: 250.0,
        }
    }
}

/// `[centroid]`: the centroid-rise fit.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CentroidConfig {
    /// A provided layer thickness δ [d] for y′ = (y − y_b)/δ (y_b the base surface) and t′ = t/√(δ/g). Default: none,
    /// δ is then measured from the consumer's own φ profile of the last of `n_sets` equal sets
    /// of all frames.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub delta: Option<f64>,
    /// The fit uses the frames from this time on, with t′ = 0 there [√(d/g)] (to leave out the
    /// collapse of a starting lattice). Default 0: every frame.
    pub fit_from: f64,
    /// Also wait until the starting packing has settled: the fit starts no earlier than the
    /// first frame after which the centroid of all bodies moves by at most 0.01 δ over the next
    /// 2√(δ/g). Default false.
    pub fit_after_collapse: bool,
    /// The fit uses the frames up to this time only [√(d/g)] (a study sets it where its flow
    /// guard found the layer arrested: a fit never uses a static pile). Default: none, to the end.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fit_until: Option<f64>,
    /// A flow-state journal (`flow_state.csv` of a guarded stage: step, time, kinetic energy,
    /// v_x, δ, then y_G of each species) whose rows before the first replayed frame start the
    /// series: for a long run whose early recording was not kept (`tools/longrun.sh`), the
    /// centroid fit still starts at t = 0. Default: none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub prefix: Option<std::path::PathBuf>,
}

/// `[steady]`: the steady-state detector ([`super::centroid::SteadyState`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SteadyConfig {
    /// Length of the sliding window [√(d/g)]. Default 50.
    pub window: f64,
    /// Largest allowed relative drift of the kinetic energy over the window, |slope|·window/|mean|
    /// [-]. Default 0.05.
    pub tol_ke: f64,
    /// Largest allowed relative drift of y_G (of the first mobile species) over the window [-].
    /// Default 0.01.
    pub tol_yg: f64,
    /// Fewest samples in the window before the test is made [-]. Default 10.
    pub min_samples: usize,
}

impl Default for SteadyConfig {
    fn default() -> Self {
        Self {
            window: 50.0,
            tol_ke: 0.05,
            tol_yg: 0.01,
            min_samples: 10,
        }
    }
}

/// Settings of all stream measurements. Every field has a default; see the
/// [module documentation](self) for the TOML layout.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AnalysisConfig {
    /// A label of the run, copied into the summaries (used by the cross-run rheology tables).
    /// Default "" (none).
    pub label: String,
    /// Which consumers run.
    pub consumers: ConsumerSwitches,
    /// Slabs and attribution rules.
    pub slabs: SlabConfig,
    /// Averaging window, sets and dense region.
    pub averaging: AveragingConfig,
    /// Mean-square displacement and diffusivity.
    pub msd: MsdConfig,
    /// Centroid-rise fit.
    pub centroid: CentroidConfig,
    /// Steady-state detector of the centroid consumer (the older, window-drift test).
    pub steady: SteadyConfig,
    /// The flow-state consumer's steadiness test (the study's criterion).
    pub flow_state: FlowStateConfig,
}

/// `[flow_state]`: the steadiness test of the flow-state consumer
/// ([`super::flow_state::steady_time`], 5 blocks per window, 3 standard errors).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlowStateConfig {
    /// Window length [√(d/g)]: two consecutive windows must agree. Default 100 (a study sets its
    /// own, 250 × its time scale).
    pub window: f64,
}

impl Default for FlowStateConfig {
    fn default() -> Self {
        FlowStateConfig { window: 100.0 }
    }
}

/// A setting outside its allowed range (or unparsable settings).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnalysisConfigError {
    /// A field outside its range.
    #[error("analysis setting `{field}` = {value} is out of range: allowed {allowed}")]
    Range {
        /// Dotted field name, e.g. `slabs.bin_dy`.
        field: String,
        /// The value given.
        value: String,
        /// The allowed range.
        allowed: String,
    },
    /// The TOML text could not be parsed (unknown field, wrong type, ...).
    #[error("analysis settings: {0}")]
    Parse(String),
}

fn range(field: &str, value: impl std::fmt::Display, allowed: &str) -> AnalysisConfigError {
    AnalysisConfigError::Range {
        field: field.to_string(),
        value: value.to_string(),
        allowed: allowed.to_string(),
    }
}

fn positive(field: &str, v: f64) -> Result<(), AnalysisConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(range(field, v, "finite values > 0"))
    }
}

fn finite(field: &str, v: f64) -> Result<(), AnalysisConfigError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(range(field, v, "finite values"))
    }
}

impl AnalysisConfig {
    /// Parse TOML text (unknown fields are errors) and validate it.
    pub fn from_toml(text: &str) -> Result<Self, AnalysisConfigError> {
        let cfg: AnalysisConfig =
            toml::from_str(text).map_err(|e| AnalysisConfigError::Parse(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Check every range; the error names the field and the allowed range. The sections are
    /// checked in turn: slabs, averaging, msd, centroid, flow_state, steady.
    pub fn validate(&self) -> Result<(), AnalysisConfigError> {
        self.slabs.check()?;
        self.averaging.check()?;
        self.msd.check()?;
        self.centroid.check()?;
        positive("flow_state.window", self.flow_state.window)?;
        self.steady.check()?;
        Ok(())
    }
}

impl SlabConfig {
    /// `[slabs]`: the slab height bin_dy in [0.01, 100] d and a finite lower edge y_min [d].
    fn check(&self) -> Result<(), AnalysisConfigError> {
        if !(self.bin_dy.is_finite() && (0.01..=100.0).contains(&self.bin_dy)) {
            return Err(range("slabs.bin_dy", self.bin_dy, "[0.01, 100] d"));
        }
        finite("slabs.y_min", self.y_min)
    }
}

impl AveragingConfig {
    /// `[averaging]`: t_start [√(d/g)] finite or −∞, 1 ..= 1000 sets, and the dense region
    /// 0 ≤ dense_lo < dense_hi ≤ 1 (fractions of δ).
    fn check(&self) -> Result<(), AnalysisConfigError> {
        if self.t_start.is_nan() || self.t_start == f64::INFINITY {
            return Err(range(
                "averaging.t_start",
                self.t_start,
                "finite values (or -inf)",
            ));
        }
        if !(1..=1000).contains(&self.n_sets) {
            return Err(range(
                "averaging.n_sets",
                self.n_sets,
                "integers 1 ..= 1000",
            ));
        }
        if !(self.dense_lo.is_finite() && self.dense_lo >= 0.0 && self.dense_lo < 1.0) {
            return Err(range("averaging.dense_lo", self.dense_lo, "[0, 1)"));
        }
        if !(self.dense_hi.is_finite() && self.dense_hi > self.dense_lo && self.dense_hi <= 1.0) {
            return Err(range(
                "averaging.dense_hi",
                self.dense_hi,
                &format!("(dense_lo = {}, 1]", self.dense_lo),
            ));
        }
        Ok(())
    }
}

impl MsdConfig {
    /// `[msd]`: positive sampling interval and largest lag [√(d/g)], at most 10⁵ lags
    /// (max_lag_time / sample_interval ≤ 1e5, kept in memory), an origin every ≥ 1 samples,
    /// the fit window 0 ≤ t_min < t_max ≤ max_lag_time, and a positive block time.
    fn check(&self) -> Result<(), AnalysisConfigError> {
        positive("msd.sample_interval", self.sample_interval)?;
        positive("msd.max_lag_time", self.max_lag_time)?;
        if self.max_lag_time / self.sample_interval > 1e5 {
            return Err(range(
                "msd.max_lag_time",
                self.max_lag_time,
                &format!(
                    "at most 1e5 x msd.sample_interval = {} (lags kept in memory)",
                    1e5 * self.sample_interval
                ),
            ));
        }
        if self.origin_every == 0 {
            return Err(range("msd.origin_every", 0, "integers >= 1"));
        }
        self.check_lag_window()?;
        positive("msd.block_time", self.block_time)
    }

    /// The straight-line fit window `[t0, t1]` [√(d/g)]: 0 ≤ t0 < t1 ≤ max_lag_time.
    fn check_lag_window(&self) -> Result<(), AnalysisConfigError> {
        let (t0, t1) = self.lag_window;
        if !(t0.is_finite() && t0 >= 0.0) {
            return Err(range("msd.lag_window[0]", t0, "finite values >= 0"));
        }
        if !(t1.is_finite() && t1 > t0 && t1 <= self.max_lag_time) {
            return Err(range(
                "msd.lag_window[1]",
                t1,
                &format!(
                    "(lag_window[0] = {t0}, msd.max_lag_time = {}]",
                    self.max_lag_time
                ),
            ));
        }
        Ok(())
    }
}

impl CentroidConfig {
    /// `[centroid]`: a finite fit_from, fit_until (if given) after it [√(d/g)], and a positive
    /// provided δ [d] (if given).
    fn check(&self) -> Result<(), AnalysisConfigError> {
        finite("centroid.fit_from", self.fit_from)?;
        if let Some(t) = self.fit_until {
            if !(t.is_finite() && t > self.fit_from) {
                return Err(range(
                    "centroid.fit_until",
                    t,
                    &format!("> centroid.fit_from = {}", self.fit_from),
                ));
            }
        }
        if let Some(d) = self.delta {
            positive("centroid.delta", d)?;
        }
        Ok(())
    }
}

impl SteadyConfig {
    /// `[steady]`: a positive window [√(d/g)] and tolerances [-], and at least 3 samples.
    fn check(&self) -> Result<(), AnalysisConfigError> {
        positive("steady.window", self.window)?;
        positive("steady.tol_ke", self.tol_ke)?;
        positive("steady.tol_yg", self.tol_yg)?;
        if self.min_samples < 3 {
            return Err(range(
                "steady.min_samples",
                self.min_samples,
                "integers >= 3",
            ));
        }
        Ok(())
    }
}
