//! Rheology across runs: μ(I) and φ(I) from the depth-averaged values of several profiles runs
//! ([`collect_rheology`]), written by [`write_rheology`].
//!
//! Each [`ProfileSummary`] (a `profiles.json`) gives one point `(I, μ, φ)` with set-to-set
//! errors. The report holds:
//! - a fit of `μ(I) = μ_s + (μ_m − μ_s)/(1 + I₀/I)` and `φ(I) = φ_max − b Iⁿ` over **all** runs
//!   ([`fit::fit_mu_i`], [`fit::fit_phi_i`], with parameter standard errors);
//! - the same fits per **pure species** (runs where one species holds ≥ 99 % of the dense-region
//!   volume; species told apart by name, component diameter and aspect ratio), each compared
//!   with the matching row of the paper's table ([`crate::study::tables::paper_rheology_table`]: λ ≈ 1 matches
//!   "sphere"; otherwise the row within 0.026 in λ and 0.03 in d);
//! - for every run, the paper's volume-averaged **mixture rule** ([`fit::mixture_rule`],
//!   [`fit::mixture_rule_phi`], weights the dense-region φ_X of the run) evaluated at the run's
//!   I, with the paper's pure-species parameters and, where this report has them, with the
//!   fitted pure-species parameters.
//!
//! Outputs: `rheology.json`, `rheology.csv`, `mu_I.svg`, `phi_I.svg`.

// Units are written in brackets ("[d]", "[mg/d²]"), which rustdoc would read as links.
#![allow(rustdoc::broken_intra_doc_links)]

use std::path::Path;

use serde::Serialize;

use crate::analysis::common;
use crate::analysis::fit::{self, MuIFit, MuIParams, PhiIFit, PhiIParams};
use crate::analysis::profiles::ProfileSummary;
use crate::report::files::{self, fmt_num};
use crate::report::plot::{self, Series};
use crate::stream::ConsumerError;

/// One species of a run's composition.
#[derive(Debug, Clone, Serialize)]
pub struct CompositionEntry {
    /// Species name.
    pub name: String,
    /// Component diameter [d].
    pub d_component: f64,
    /// Aspect ratio λ, if defined.
    pub aspect_ratio: Option<f64>,
    /// Dense-region φ_X.
    pub phi: f64,
    /// φ_X/φ.
    pub fraction: f64,
    /// Matching row of the paper's table.
    pub paper_row: Option<String>,
}

/// One run's point.
#[derive(Debug, Clone, Serialize)]
pub struct RheologyPoint {
    /// Run label (or "run k").
    pub label: String,
    /// Inclination [degrees].
    pub angle_deg: Option<f64>,
    /// I ± err.
    pub inertial_number: f64,
    /// Its error.
    pub inertial_number_err: f64,
    /// μ.
    pub mu: f64,
    /// Its error.
    pub mu_err: f64,
    /// φ.
    pub phi: f64,
    /// Its error.
    pub phi_err: f64,
    /// Composition.
    pub composition: Vec<CompositionEntry>,
    /// Index of the pure-species group, if the run is pure.
    pub pure_group: Option<usize>,
    /// All-runs fit at this I.
    pub mu_fit_all: Option<f64>,
    /// All-runs φ fit at this I.
    pub phi_fit_all: Option<f64>,
    /// Mixture rule with the paper's parameters, at this I.
    pub mu_mixture_paper: Option<f64>,
    /// Mixture rule (φ) with the paper's parameters.
    pub phi_mixture_paper: Option<f64>,
    /// Mixture rule with this report's pure-species fits.
    pub mu_mixture_fitted: Option<f64>,
    /// Mixture rule (φ) with this report's pure-species fits.
    pub phi_mixture_fitted: Option<f64>,
}

/// μ(I) and φ(I) fits (or why they failed).
#[derive(Debug, Clone, Serialize)]
pub struct FitPair {
    /// Points used.
    pub n_points: usize,
    /// μ(I) fit.
    pub mu: Option<MuIFit>,
    /// Why the μ fit failed.
    pub mu_error: Option<String>,
    /// φ(I) fit.
    pub phi: Option<PhiIFit>,
    /// Why the φ fit failed.
    pub phi_error: Option<String>,
}

/// Fits of one pure species and the paper's values.
#[derive(Debug, Clone, Serialize)]
pub struct SpeciesRheology {
    /// Species name.
    pub name: String,
    /// Component diameter [d].
    pub d_component: f64,
    /// Aspect ratio.
    pub aspect_ratio: Option<f64>,
    /// Labels of its runs.
    pub runs: Vec<String>,
    /// The fits.
    pub fit: FitPair,
    /// The matching paper row.
    pub paper_row: Option<String>,
    /// The paper's μ(I) parameters.
    pub paper_mu: Option<MuIParams>,
    /// The paper's φ(I) parameters.
    pub paper_phi: Option<PhiIParams>,
    /// Fitted minus paper μ(I) parameters.
    pub mu_minus_paper: Option<MuIParams>,
    /// Fitted minus paper φ(I) parameters.
    pub phi_minus_paper: Option<PhiIParams>,
}

/// A row of the paper's table (for the JSON).
#[derive(Debug, Clone, Serialize)]
pub struct PaperRow {
    /// Label.
    pub label: String,
    /// Component diameter.
    pub d: f64,
    /// Aspect ratio.
    pub lambda: f64,
    /// μ(I) parameters.
    pub mu: MuIParams,
    /// φ(I) parameters.
    pub phi: PhiIParams,
}

/// `rheology.json`.
#[derive(Debug, Clone, Serialize)]
pub struct RheologyReport {
    /// One point per run, in input order.
    pub points: Vec<RheologyPoint>,
    /// Fits over all runs.
    pub all_runs: FitPair,
    /// Per pure species, in order of first appearance.
    pub species: Vec<SpeciesRheology>,
    /// The paper's table.
    pub paper_table: Vec<PaperRow>,
    /// Notes.
    pub notes: Vec<String>,
}

fn fin(v: f64) -> Option<f64> {
    if v.is_finite() {
        Some(v)
    } else {
        None
    }
}

/// The paper row for a body of component diameter `d` and aspect ratio `lambda`.
pub fn paper_row_for(d: f64, lambda: Option<f64>) -> Option<(String, MuIParams, PhiIParams)> {
    let lambda = lambda?;
    let table = crate::study::tables::paper_rheology_table();
    if (lambda - 1.0).abs() < 0.01 {
        return table
            .iter()
            .find(|r| r.0 == "sphere")
            .map(|r| (r.0.to_string(), r.3, r.4));
    }
    table
        .iter()
        .filter(|r| r.2 != 1.0 && (r.2 - lambda).abs() < 0.026 && (r.1 - d).abs() < 0.03)
        .min_by(|a, b| {
            let ka = (a.2 - lambda).abs() + (a.1 - d).abs();
            let kb = (b.2 - lambda).abs() + (b.1 - d).abs();
            ka.total_cmp(&kb)
        })
        .map(|r| (r.0.to_string(), r.3, r.4))
}

fn fit_pair(i: &[f64], mu: &[f64], phi: &[f64]) -> FitPair {
    let (m, me) = match fit::fit_mu_i(i, mu) {
        Ok(f) => (Some(f), None),
        Err(e) => (None, Some(e.to_string())),
    };
    let (p, pe) = match fit::fit_phi_i(i, phi) {
        Ok(f) => (Some(f), None),
        Err(e) => (None, Some(e.to_string())),
    };
    FitPair {
        n_points: i.len(),
        mu: m,
        mu_error: me,
        phi: p,
        phi_error: pe,
    }
}

fn same_species(a: &CompositionEntry, b: &SpeciesRheology) -> bool {
    a.name == b.name
        && (a.d_component - b.d_component).abs() <= 1e-9
        && match (a.aspect_ratio, b.aspect_ratio) {
            (Some(x), Some(y)) => (x - y).abs() <= 1e-9,
            (None, None) => true,
            _ => false,
        }
}

/// The pure-species groups of a report, in order of first appearance, with the indices of
/// their runs' points.
#[derive(Default)]
struct PureGroups {
    /// One entry per species (fits still empty while the runs are gathered).
    species: Vec<SpeciesRheology>,
    /// Point indices of each species' runs.
    runs: Vec<Vec<usize>>,
}

impl PureGroups {
    /// Adds run `k` (labelled `label`) to the group of species `c`, opening the group (with its
    /// matching paper row) if it is new; returns the group index.
    fn join(&mut self, c: &CompositionEntry, label: &str, k: usize) -> usize {
        let g = match self.species.iter().position(|g| same_species(c, g)) {
            Some(g) => g,
            None => {
                let paper = paper_row_for(c.d_component, c.aspect_ratio);
                self.species.push(SpeciesRheology {
                    name: c.name.clone(),
                    d_component: c.d_component,
                    aspect_ratio: c.aspect_ratio,
                    runs: Vec::new(),
                    fit: fit_pair(&[], &[], &[]),
                    paper_row: paper.as_ref().map(|r| r.0.clone()),
                    paper_mu: paper.as_ref().map(|r| r.1),
                    paper_phi: paper.as_ref().map(|r| r.2),
                    mu_minus_paper: None,
                    phi_minus_paper: None,
                });
                self.runs.push(Vec::new());
                self.species.len() - 1
            }
        };
        self.species[g].runs.push(label.to_string());
        self.runs[g].push(k);
        g
    }
}

/// The dense-region composition of a run: per species φ_X (negative or non-finite taken as 0),
/// its fraction φ_X / Σφ_X (over the finite positive φ_X; NaN if there are none) and its paper row.
fn dense_composition(s: &ProfileSummary) -> Vec<CompositionEntry> {
    let total: f64 = s
        .species
        .iter()
        .map(|x| x.phi_dense.mean)
        .filter(|v| v.is_finite() && *v > 0.0)
        .sum();
    s.species
        .iter()
        .map(|x| {
            let phi = if x.phi_dense.mean.is_finite() {
                x.phi_dense.mean.max(0.0)
            } else {
                0.0
            };
            CompositionEntry {
                name: x.species.name.clone(),
                d_component: x.species.d_component,
                aspect_ratio: x.species.aspect_ratio,
                phi,
                fraction: if total > 0.0 { phi / total } else { f64::NAN },
                paper_row: paper_row_for(x.species.d_component, x.species.aspect_ratio)
                    .map(|r| r.0),
            }
        })
        .collect()
}

/// A finite positive inertial number I and finite μ and φ: the point can be fitted.
fn fittable(i: f64, mu: f64, phi: f64) -> bool {
    i.is_finite() && i > 0.0 && mu.is_finite() && phi.is_finite()
}

/// The point `(I, μ, φ)` of run `k` (model values still empty); a fittable run with one
/// species holding ≥ 99 % of the dense-region volume joins that species' group in `groups`.
fn run_point(k: usize, s: &ProfileSummary, groups: &mut PureGroups) -> RheologyPoint {
    let composition = dense_composition(s);
    let label = if s.label.is_empty() {
        format!("run {k}")
    } else {
        s.label.clone()
    };
    let usable = fittable(s.inertial_number.mean, s.mu.mean, s.phi.mean);
    let pure = composition.iter().position(|c| c.fraction >= 0.99);
    let mut pure_group = None;
    if let (Some(p), true) = (pure, usable) {
        pure_group = Some(groups.join(&composition[p], &label, k));
    }
    RheologyPoint {
        label,
        angle_deg: s.angle_deg,
        inertial_number: s.inertial_number.mean,
        inertial_number_err: s.inertial_number.err,
        mu: s.mu.mean,
        mu_err: s.mu.err,
        phi: s.phi.mean,
        phi_err: s.phi.err,
        composition,
        pure_group,
        mu_fit_all: None,
        phi_fit_all: None,
        mu_mixture_paper: None,
        phi_mixture_paper: None,
        mu_mixture_fitted: None,
        phi_mixture_fitted: None,
    }
}

/// The columns I, μ, φ of the points `idx`.
fn point_columns(points: &[RheologyPoint], idx: &[usize]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    (
        idx.iter()
            .map(|&k| points[k].inertial_number)
            .collect::<Vec<f64>>(),
        idx.iter().map(|&k| points[k].mu).collect::<Vec<f64>>(),
        idx.iter().map(|&k| points[k].phi).collect::<Vec<f64>>(),
    )
}

/// Fits μ(I) and φ(I) of each pure species over its runs, and the differences fitted − paper
/// of the parameters (μ_s, μ_m, I₀) and (φ_max, b, n) where the paper has the species.
fn fit_pure_species(groups: &mut PureGroups, points: &[RheologyPoint]) {
    for (g, idx) in groups.species.iter_mut().zip(&groups.runs) {
        let (i, m, p) = point_columns(points, idx);
        g.fit = fit_pair(&i, &m, &p);
        if let (Some(f), Some(pm)) = (&g.fit.mu, &g.paper_mu) {
            g.mu_minus_paper = Some(MuIParams {
                mu_s: f.params.mu_s - pm.mu_s,
                mu_m: f.params.mu_m - pm.mu_m,
                i0: f.params.i0 - pm.i0,
            });
        }
        if let (Some(f), Some(pp)) = (&g.fit.phi, &g.paper_phi) {
            g.phi_minus_paper = Some(PhiIParams {
                phi_max: f.params.phi_max - pp.phi_max,
                b: f.params.b - pp.b,
                n: f.params.n - pp.n,
            });
        }
    }
}

/// The mixture rule at inertial number `x`: μ(I) and φ(I) with the parameters volume-averaged
/// over `rows` = (φ_X, μ(I) parameters, φ(I) parameters) of the species present (None where
/// not finite).
fn mixture_at(rows: &[(f64, MuIParams, PhiIParams)], x: f64) -> (Option<f64>, Option<f64>) {
    let mu = fit::mixture_rule(&rows.iter().map(|r| (r.0, r.1)).collect::<Vec<_>>());
    let ph = fit::mixture_rule_phi(&rows.iter().map(|r| (r.0, r.2)).collect::<Vec<_>>());
    (fin(fit::mu_of_i(&mu, x)), fin(fit::phi_of_i(&ph, x)))
}

/// Fills the model values of a point at its I: the all-runs fits, and the mixture rule with
/// the paper's pure-species parameters and with this report's pure-species fits (each where
/// every species present has them).
fn evaluate_models(pt: &mut RheologyPoint, all_runs: &FitPair, species: &[SpeciesRheology]) {
    let x = pt.inertial_number;
    if let Some(f) = &all_runs.mu {
        pt.mu_fit_all = fin(fit::mu_of_i(&f.params, x));
    }
    if let Some(f) = &all_runs.phi {
        pt.phi_fit_all = fin(fit::phi_of_i(&f.params, x));
    }
    let present: Vec<&CompositionEntry> = pt.composition.iter().filter(|c| c.phi > 0.0).collect();
    if present.is_empty() || !x.is_finite() {
        return;
    }
    let paper: Option<Vec<(f64, MuIParams, PhiIParams)>> = present
        .iter()
        .map(|c| paper_row_for(c.d_component, c.aspect_ratio).map(|r| (c.phi, r.1, r.2)))
        .collect();
    if let Some(rows) = paper {
        (pt.mu_mixture_paper, pt.phi_mixture_paper) = mixture_at(&rows, x);
    }
    let fitted: Option<Vec<(f64, MuIParams, PhiIParams)>> = present
        .iter()
        .map(|c| {
            let g = species.iter().find(|g| same_species(c, g))?;
            Some((c.phi, g.fit.mu.as_ref()?.params, g.fit.phi.as_ref()?.params))
        })
        .collect();
    if let Some(rows) = fitted {
        (pt.mu_mixture_fitted, pt.phi_mixture_fitted) = mixture_at(&rows, x);
    }
}

/// The paper's table as JSON rows.
fn paper_table_rows() -> Vec<PaperRow> {
    crate::study::tables::paper_rheology_table()
        .into_iter()
        .map(|r| PaperRow {
            label: r.0.to_string(),
            d: r.1,
            lambda: r.2,
            mu: r.3,
            phi: r.4,
        })
        .collect()
}

/// The report's notes; `skipped` runs could not be fitted.
fn report_notes(skipped: usize) -> Vec<String> {
    let mut notes = vec![
        "points: depth-averaged I, mu, phi over each run's dense region, errors over sets".into(),
        "pure runs: one species holds >= 99% of the dense-region volume".into(),
        "mixture rule: parameters volume-averaged with the run's dense-region phi_X (paper)".into(),
    ];
    if skipped > 0 {
        notes.push(format!(
            "{skipped} runs without finite positive I, mu, phi were not fitted"
        ));
    }
    notes
}

/// Builds the cross-run report (see the [module documentation](self)). Runs without a finite
/// positive I, μ and φ are listed but not fitted.
pub fn collect_rheology(summaries: &[ProfileSummary]) -> RheologyReport {
    let mut groups = PureGroups::default();
    let mut points: Vec<RheologyPoint> = Vec::new();
    for (k, s) in summaries.iter().enumerate() {
        points.push(run_point(k, s, &mut groups));
    }
    let usable: Vec<usize> = (0..points.len())
        .filter(|&k| {
            let p = &points[k];
            fittable(p.inertial_number, p.mu, p.phi)
        })
        .collect();
    let (i, m, p) = point_columns(&points, &usable);
    let all_runs = fit_pair(&i, &m, &p);
    fit_pure_species(&mut groups, &points);
    for pt in points.iter_mut() {
        evaluate_models(pt, &all_runs, &groups.species);
    }
    let notes = report_notes(points.len() - usable.len());
    RheologyReport {
        points,
        all_runs,
        species: groups.species,
        paper_table: paper_table_rows(),
        notes,
    }
}

/// Reads `profiles.json` files.
pub fn load_summaries(paths: &[&Path]) -> Result<Vec<ProfileSummary>, ConsumerError> {
    paths
        .iter()
        .map(|p| {
            let text = std::fs::read_to_string(p)?;
            serde_json::from_str(&text).map_err(|e| common::other(&p.display().to_string(), e))
        })
        .collect()
}

fn opt(v: Option<f64>) -> String {
    fmt_num(v.unwrap_or(f64::NAN))
}

/// The records of `rheology.csv`: the header, then one row per point (missing values NaN).
fn rheology_csv_records(r: &RheologyReport) -> Vec<Vec<String>> {
    let header = "label,angle_deg [deg],I [-],I_err [-],mu [-],mu_err [-],phi [-],phi_err [-],\
         mu_fit_all [-],phi_fit_all [-],mu_mixture_paper [-],phi_mixture_paper [-],\
         mu_mixture_fitted [-],phi_mixture_fitted [-]";
    let mut records: Vec<Vec<String>> = vec![header.split(',').map(String::from).collect()];
    for p in &r.points {
        let cells = [
            p.label.clone(),
            opt(p.angle_deg),
            fmt_num(p.inertial_number),
            fmt_num(p.inertial_number_err),
            fmt_num(p.mu),
            fmt_num(p.mu_err),
            fmt_num(p.phi),
            fmt_num(p.phi_err),
            opt(p.mu_fit_all),
            opt(p.phi_fit_all),
            opt(p.mu_mixture_paper),
            opt(p.phi_mixture_paper),
            opt(p.mu_mixture_fitted),
            opt(p.phi_mixture_fitted),
        ];
        records.push(cells.to_vec());
    }
    records
}

/// The I grid [-] the fitted curves are drawn on: 100 steps up to 1.05 × the largest finite
/// measured I (at least 10⁻³).
fn inertial_number_grid(r: &RheologyReport) -> Vec<f64> {
    let i_max = r
        .points
        .iter()
        .map(|p| p.inertial_number)
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
        .max(1e-3);
    (1..=100).map(|k| i_max * 1.05 * k as f64 / 100.0).collect()
}

/// The measured points of one law (μ(I) if `is_mu`, else φ(I)) with their errors: one series
/// per pure species, then one of the mixtures (if any).
fn measured_series(r: &RheologyReport, is_mu: bool) -> Vec<Series> {
    let mut series = Vec::new();
    let val = |p: &RheologyPoint| {
        if is_mu {
            (p.mu, p.mu_err)
        } else {
            (p.phi, p.phi_err)
        }
    };
    let mut add_points = |name: String, idx: Vec<&RheologyPoint>| {
        let pts = idx.iter().map(|p| (p.inertial_number, val(p).0)).collect();
        let err = idx.iter().map(|p| val(p).1).collect();
        series.push(Series::points(name, pts).with_errors(err));
    };
    for (g, sp) in r.species.iter().enumerate() {
        add_points(
            sp.name.clone(),
            r.points
                .iter()
                .filter(|p| p.pure_group == Some(g))
                .collect(),
        );
    }
    let mixed: Vec<&RheologyPoint> = r.points.iter().filter(|p| p.pure_group.is_none()).collect();
    if !mixed.is_empty() {
        add_points("mixtures".into(), mixed);
    }
    series
}

/// The fitted curve of one law of `fit` over `grid` (μ(I) if `is_mu`, else φ(I)), if that fit
/// succeeded.
fn fitted_curve(fit: &FitPair, is_mu: bool, grid: &[f64]) -> Option<Vec<(f64, f64)>> {
    let curve =
        |f: &dyn Fn(f64) -> f64| -> Vec<(f64, f64)> { grid.iter().map(|&x| (x, f(x))).collect() };
    if is_mu {
        let p = fit.mu.as_ref()?.params;
        Some(curve(&|x| fit::mu_of_i(&p, x)))
    } else {
        let p = fit.phi.as_ref()?.params;
        Some(curve(&|x| fit::phi_of_i(&p, x)))
    }
}

/// Writes the figure of one law (`mu_I.svg` if `is_mu`, else `phi_I.svg`): the measured
/// points, each pure species' fit, and the all-runs fit unless there is exactly one species.
fn write_law_figure(
    r: &RheologyReport,
    dir: &Path,
    file: &str,
    is_mu: bool,
    grid: &[f64],
) -> Result<(), ConsumerError> {
    let mut series = measured_series(r, is_mu);
    for sp in &r.species {
        if let Some(c) = fitted_curve(&sp.fit, is_mu, grid) {
            series.push(Series::line(format!("fit {}", sp.name), c));
        }
    }
    if r.species.len() != 1 {
        if let Some(c) = fitted_curve(&r.all_runs, is_mu, grid) {
            series.push(Series::line("fit, all runs", c));
        }
    }
    let (title, ylab) = if is_mu {
        ("Friction law mu(I)", "mu = |tau_xy|/P [-]")
    } else {
        ("Dilatancy law phi(I)", "phi [-]")
    };
    plot::line_plot(&dir.join(file), title, "I [-]", ylab, &series)
        .map_err(|e| common::other(file, e))
}

/// Writes `rheology.json`, `rheology.csv`, `mu_I.svg` and `phi_I.svg` into `dir`.
pub fn write_rheology(r: &RheologyReport, dir: &Path) -> Result<(), ConsumerError> {
    files::write_json(&dir.join("rheology.json"), r)?;
    let s = files::csv_text(&rheology_csv_records(r));
    files::write_text(&dir.join("rheology.csv"), &s)?;
    let grid = inertial_number_grid(r);
    for (file, is_mu) in [("mu_I.svg", true), ("phi_I.svg", false)] {
        write_law_figure(r, dir, file, is_mu, &grid)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::common::ContactStressSource;
    use crate::analysis::common::{SpeciesInfo, Stat};
    use crate::analysis::profiles::SpeciesSummary;
    use crate::analysis::settings::{DMixChoice, PhiMode};
    use crate::analysis::testutil as tu;

    fn species(name: &str, d: f64, lambda: f64) -> SpeciesInfo {
        SpeciesInfo {
            letter: "A".into(),
            id: 0,
            name: name.into(),
            mass: 1.0,
            volume: 0.52,
            density: 1.9,
            d_component: d,
            d_geometric: lambda.cbrt() * d,
            d_volume: 1.0,
            d_mix: lambda.cbrt() * d,
            aspect_ratio: Some(lambda),
            n_components: if lambda == 1.0 { 1 } else { 2 },
        }
    }

    fn summary(
        label: &str,
        sp: &[(SpeciesInfo, f64)],
        i: f64,
        mu: f64,
        phi: f64,
    ) -> ProfileSummary {
        let st = |m: f64| Stat {
            mean: m,
            err: 0.002,
        };
        ProfileSummary {
            label: label.into(),
            angle_deg: Some(24.0),
            angle_source: "test".into(),
            tan_beta: Some(24f64.to_radians().tan()),
            y_min: 0.0,
            base_surface: 0.0,
            bin_dy: 1.0,
            volume_fraction_mode: PhiMode::Centre,
            d_mix_choice: DMixChoice::Geometric,
            contact_stress_method: ContactStressSource::PerBody,
            t_start: 0.0,
            t_first: 0.0,
            t_last: 1.0,
            n_sets: 4,
            frames_per_set: vec![1; 4],
            delta: st(26.0),
            bulk_phi: st(phi),
            dense_region: Some([5.0, 20.0]),
            dense_slabs: 15,
            mu: st(mu),
            phi: st(phi),
            inertial_number: st(i),
            pressure: st(10.0),
            tau_xy: st(4.0),
            gamma_dot: st(0.3),
            d_mix: st(1.0),
            rho_p: st(1.9),
            species: sp
                .iter()
                .map(|(s, p)| SpeciesSummary {
                    species: s.clone(),
                    phi_dense: st(*p),
                    conc_dense: st(p / phi),
                    vx_dense: st(1.0),
                    vx_dense_minus_first: st(0.0),
                })
                .collect(),
            mid_slope: None,
            segregation: None,
            notes: vec![],
        }
    }

    #[test]
    fn fits_recover_parameters_and_mixture_rule() {
        let table = crate::study::tables::paper_rheology_table();
        let sphere = table.iter().find(|r| r.0 == "sphere").unwrap();
        let db = table.iter().find(|r| r.0 == "vary-d λ=1.4").unwrap();
        let a = species("sphere", 1.0, 1.0);
        let b = species("dumbbell-1.4", 0.8608, 1.4);
        let mut rng = tu::Rng(4);
        let mut runs = Vec::new();
        for k in 0..12 {
            let i = 0.02 * 20f64.powf(k as f64 / 11.0);
            let mut n = |s: f64| s * rng.normal();
            runs.push(summary(
                &format!("sphere {k}"),
                &[(a.clone(), fit::phi_of_i(&sphere.4, i)), (b.clone(), 0.0)],
                i,
                fit::mu_of_i(&sphere.3, i) + n(0.001),
                fit::phi_of_i(&sphere.4, i) + n(0.0003),
            ));
            runs.push(summary(
                &format!("db {k}"),
                &[(b.clone(), fit::phi_of_i(&db.4, i))],
                i,
                fit::mu_of_i(&db.3, i) + n(0.001),
                fit::phi_of_i(&db.4, i) + n(0.0003),
            ));
        }
        // A 50/50 mixture run.
        let mix_mu = fit::mixture_rule(&[(0.29, sphere.3), (0.29, db.3)]);
        runs.push(summary(
            "mix",
            &[(a.clone(), 0.29), (b.clone(), 0.29)],
            0.1,
            fit::mu_of_i(&mix_mu, 0.1),
            0.58,
        ));
        let r = collect_rheology(&runs);
        assert_eq!(r.species.len(), 2);
        let g0 = &r.species[0];
        assert_eq!(g0.paper_row.as_deref(), Some("sphere"));
        assert_eq!(r.species[1].paper_row.as_deref(), Some("vary-d λ=1.4"));
        for (g, row) in [(&r.species[0], sphere), (&r.species[1], db)] {
            let f = g.fit.mu.as_ref().unwrap();
            assert!((f.params.mu_s / row.3.mu_s - 1.0).abs() < 0.05, "{f:?}");
            assert!((f.params.mu_m / row.3.mu_m - 1.0).abs() < 0.05, "{f:?}");
            assert!((f.params.i0 / row.3.i0 - 1.0).abs() < 0.1, "{f:?}");
            assert!(f.mu_s_err > 0.0 && f.i0_err > 0.0);
            let p = g.fit.phi.as_ref().unwrap();
            assert!((p.params.phi_max - row.4.phi_max).abs() < 0.005, "{p:?}");
            assert!((p.params.b / row.4.b - 1.0).abs() < 0.1, "{p:?}");
            assert!((p.params.n / row.4.n - 1.0).abs() < 0.1, "{p:?}");
            assert_eq!(g.runs.len(), 12);
            assert!(g.mu_minus_paper.unwrap().mu_s.abs() < 0.02);
        }
        let mix = r.points.last().unwrap();
        assert_eq!(mix.pure_group, None);
        assert!((mix.mu_mixture_paper.unwrap() - mix.mu).abs() < 1e-12);
        assert!((mix.mu_mixture_fitted.unwrap() - mix.mu).abs() < 0.01);
        assert!(r.all_runs.mu.is_some());
        let dir = tempfile::tempdir().unwrap();
        write_rheology(&r, dir.path()).unwrap();
        let csv = std::fs::read_to_string(dir.path().join("rheology.csv")).unwrap();
        assert_eq!(csv.lines().count(), 26);
        assert!(csv.starts_with("label,angle_deg [deg],I [-]"));
        tu::assert_svg(&dir.path().join("mu_I.svg"));
        tu::assert_svg(&dir.path().join("phi_I.svg"));
        assert!(dir.path().join("rheology.json").exists());
        // Summaries read back from JSON give the same report.
        let p = dir.path().join("s.json");
        std::fs::write(&p, serde_json::to_string(&runs[0]).unwrap()).unwrap();
        let back = load_summaries(&[&p]).unwrap();
        assert_eq!(back[0], runs[0]);
    }

    #[test]
    fn too_few_runs_do_not_panic() {
        let a = species("sphere", 1.0, 1.0);
        let runs = vec![summary("x", &[(a, 0.58)], 0.1, 0.45, 0.58)];
        let r = collect_rheology(&runs);
        assert!(r.all_runs.mu.is_none() && r.all_runs.mu_error.is_some());
        let dir = tempfile::tempdir().unwrap();
        write_rheology(&r, dir.path()).unwrap();
        write_rheology(&collect_rheology(&[]), dir.path()).unwrap();
        tu::assert_svg(&dir.path().join("mu_I.svg"));
        assert_eq!(paper_row_for(1.0, Some(1.3)).unwrap().0, "fixed-d λ=1.3");
        assert_eq!(paper_row_for(0.92, Some(1.2)).unwrap().0, "vary-d λ=1.2");
        assert!(paper_row_for(1.0, Some(2.5)).is_none());
    }
}
