//! The summary of one study case (`REPORT/summary.json`), read back by `granflow collect`.
//!
//! Numbers come from the analyses of the study's stages: the centroid fit (τ_c, ξ_s) from the
//! normally graded run, the profiles (δ, μ, φ, I, Pe, mid-layer slope) and diffusivities (D, S)
//! from the steady run of the homogeneous start. Missing values (a fit that failed, a stage not
//! run) are `null`, with the reason in `notes`.

use serde::{Deserialize, Serialize};

/// A value and its standard error (set to set), either may be missing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Value {
    pub value: Option<f64>,
    pub err: Option<f64>,
}

impl Value {
    /// A value without an error bar.
    pub fn of(v: f64) -> Value {
        Value {
            value: v.is_finite().then_some(v),
            err: None,
        }
    }
    /// A value with its error; non-finite numbers become missing.
    pub fn with_err(v: f64, e: f64) -> Value {
        Value {
            value: v.is_finite().then_some(v),
            err: e.is_finite().then_some(e),
        }
    }
}

/// One species of the case.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StudySpecies {
    /// "A" or "B".
    pub letter: String,
    /// Species name in the configuration.
    pub name: String,
    /// Aspect ratio λ (1 for a sphere).
    pub lambda: f64,
    /// Component diameter d [d].
    pub diameter: f64,
    /// Number of bodies in the run.
    pub count: usize,
    /// Geometric mean diameter d_g = λ^{1/3} d [d].
    pub d_g: f64,
    /// The paper's table r_g (a sphere of diameter d: 0.316 d), where the table has the shape.
    pub r_g_table: Option<f64>,
    /// Centroid height at the start of the graded run, y_G0 [d] (above the plate).
    pub y_g0: Option<f64>,
    /// Measured centroid height at the start of the fit and at the end of the graded run [d].
    #[serde(default)]
    pub y_g_start: Option<f64>,
    #[serde(default)]
    pub y_g_end: Option<f64>,
    /// Fitted final centroid height y_Gf [d].
    pub y_gf: Option<f64>,
    /// τ_c in the paper's units t′ = t/√(δ/g) [-].
    pub tau_c: Option<f64>,
    /// τ_c in time units [√(d/g)].
    pub tau_c_time: Option<f64>,
    /// Segregation index ξ_s = (y_Gf − y_G0)/δ [-].
    pub xi_s: Option<f64>,
    /// Self-diffusivity in y of the MSD pooled over the dense region [d√(gd)], error over
    /// independent blocks of time origins.
    pub diffusivity: Value,
    /// Depth-averaged concentration φ_X/φ over the dense region (steady run).
    pub concentration: Value,
    /// The paper's rotation ratio |ω̄_z|/(½|γ̇|) over the dense region (steady run).
    #[serde(default)]
    pub rotation_ratio: Value,
    /// ξ_s that full mixing alone gives from the graded start [-].
    #[serde(default)]
    pub xi_s_mixed: Option<f64>,
    /// y′_G at the end of the graded run minus the fully mixed y′_mix, ± error [-].
    #[serde(default)]
    pub above_mixed: Value,
    /// "rises", "sinks" or "mixed" against the fully mixed reference (graded run).
    #[serde(default)]
    pub verdict: Option<String>,
}

/// The paper's expectation for the case (figure captions and text).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PaperExpectation {
    /// Inclination of the figure captions [deg].
    pub angle_deg: f64,
    /// Letter of the species the paper finds near the free surface ("A" or "B").
    pub rising: String,
    /// The paper's words on the case.
    pub note: String,
    /// Bulk I expected from the paper's volume-averaged μ(I) parameters at 50/50 (docs/physics.md
    /// §6, derived, rough).
    #[serde(default)]
    pub inertial_number_derived: Option<f64>,
    /// Bulk φ expected likewise.
    #[serde(default)]
    pub phi_derived: Option<f64>,
}

/// `summary.json` of a study case.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StudySummary {
    /// Case name, e.g. "EV2".
    pub case: String,
    /// Geometric scale (box sides and layer depth × scale; body numbers × scale³).
    pub scale: f64,
    /// Durations × this factor.
    pub time_scale: f64,
    /// What the scale changed, in words.
    pub changes: Vec<String>,
    /// Inclination of the runs [deg].
    pub angle_deg: f64,
    /// Box [L_x, L_z] [d].
    pub box_xz: [f64; 2],
    /// A then B.
    pub species: Vec<StudySpecies>,
    /// d_g^B / d_g^A.
    pub dg_ratio: f64,
    /// r_g^B / r_g^A from the paper's table (where both are in the table).
    pub rg_ratio: Option<f64>,
    /// Flowing-layer thickness δ of the steady run [d].
    pub delta: Value,
    /// Letter of the species that ends above the fully mixed reference by more than two
    /// standard errors in the graded run (None if not run, or if none or both do).
    pub rising_dynamics: Option<String>,
    /// Letter of the species enriched near the surface in the steady run (Péclet fit).
    pub rising_steady: Option<String>,
    /// Péclet number of the steady concentration profile.
    pub pe: Value,
    /// Mid-layer slope d(φ_B/φ)/dy [1/d] (fitted profile).
    pub mid_slope: Value,
    /// Segregation flux S = |D d(φ_B/φ)/dy| at mid-layer [√(gd)].
    pub segregation_flux: Value,
    /// Depth-averaged μ = |τ_xy|/P over the dense region.
    pub mu: Value,
    /// Depth-averaged φ.
    pub phi: Value,
    /// Depth-averaged inertial number I.
    pub inertial_number: Value,
    /// The paper's expectation.
    pub paper: PaperExpectation,
    /// Time at which the steady run met the steadiness criterion, where its averaging began
    /// [√(d/g)]; None if it was not shown steady (or not run).
    #[serde(default)]
    pub steady_reached_at: Option<f64>,
    /// Time from which the graded run was steady by the same criterion [√(d/g)], if it was.
    #[serde(default)]
    pub graded_steady_from: Option<f64>,
    /// Stages whose flow arrested, with the time of arrest [√(d/g)]. Their parts are in no fit.
    #[serde(default)]
    pub arrested: Vec<(String, f64)>,
    /// The steady profiles of the two starts compared (the paper's finding 7), where the steady
    /// run and a graded run that became steady both exist.
    #[serde(default)]
    pub both_starts: Option<super::both_starts::BothStarts>,
    /// Wall time of each stage [s], in stage order: (stage, seconds, steps).
    pub stages: Vec<(String, f64, u64)>,
    /// Failed fits, skipped stages, warnings.
    pub notes: Vec<String>,
}
