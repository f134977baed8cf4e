//! Segregation theory on a steady profile: the Péclet number of the Gray & Chugunov (2006)
//! concentration profile fitted to the measured φ_B/φ in the dense region
//! ([`fit_segregation`], using [`fit::fit_peclet`]).
//!
//! - `y* = (y − y_b)/δ` with y_b the base surface (heights above the base); only slabs whose centres lie in `[dense_lo, dense_hi]` in `y*` are
//!   fitted (the theory holds in the dense flowing layer);
//! - the **rising species** is decided from the data: the one whose concentration increases with
//!   height at mid-depth, the sign of the one mid-layer slope ([`super::mid_slope`]);
//! - `f̄` is that species' depth-averaged concentration: the mean of φ_rise/φ over the slabs
//!   with centres in `[y_b, y_b + δ]` (the theory's constraint `∫₀¹ φ_rise/φ dy* = f̄`);
//! - reported: `Pe ± err` and the centroid `y_G/δ` the fitted Pe implies. The mid-layer slope
//!   itself is measured from the profile ([`super::mid_slope`]), not from this fit.

// Units are written in brackets ("[d]", "[mg/d²]"), which rustdoc would read as links.
#![allow(rustdoc::broken_intra_doc_links)]

use serde::{Deserialize, Serialize};

use super::common::{nan_null, SpeciesInfo};
use super::fit;

/// Result of the Péclet fit (written in `profiles.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegregationSummary {
    /// Letter of the rising species ("A" or "B").
    pub rising_letter: String,
    /// Name of the rising species.
    pub rising_name: String,
    /// Depth-averaged concentration f̄ of the rising species (mean of φ_rise/φ over the slabs
    /// with 0 ≤ y* ≤ 1).
    #[serde(with = "nan_null")]
    pub fbar: f64,
    /// Fitted Péclet number Pe = qδ/D.
    #[serde(with = "nan_null")]
    pub pe: f64,
    /// Standard error of Pe.
    #[serde(with = "nan_null")]
    pub pe_err: f64,
    /// Centroid y_G/δ of the rising species implied by the fitted Pe.
    #[serde(with = "nan_null")]
    pub centroid_rising: f64,
    /// Sum of squared residuals of the fit.
    #[serde(with = "nan_null")]
    pub ssr: f64,
    /// Number of fitted slabs.
    pub n_points: usize,
    /// The fitted y* range `[dense_lo, dense_hi]`.
    pub y_star_range: [f64; 2],
    /// Why the fit failed, if it did.
    pub error: Option<String>,
}

impl SegregationSummary {
    fn failed(msg: String, lo: f64, hi: f64) -> Self {
        SegregationSummary {
            rising_letter: String::new(),
            rising_name: String::new(),
            fbar: f64::NAN,
            pe: f64::NAN,
            pe_err: f64::NAN,
            centroid_rising: f64::NAN,
            ssr: f64::NAN,
            n_points: 0,
            y_star_range: [lo, hi],
            error: Some(msg),
        }
    }

    /// φ_B/φ of the fitted theory at `y_star` (NaN if the fit failed).
    pub fn conc_b_model(&self, y_star: f64) -> f64 {
        if !self.pe.is_finite() {
            return f64::NAN;
        }
        let rise = fit::concentration_large(y_star, self.pe, self.fbar);
        if self.rising_letter == "B" {
            rise
        } else {
            1.0 - rise
        }
    }
}

/// Fits Pe to the profile of two species: `phi[s][k]` the volume fraction of species `s`
/// (0 = A, 1 = B) in the slab centred at `y_mid[k]`, heights above the base surface `y_base`;
/// the rising species is B if the measured mid-layer slope `mid_slope` d(φ_B/φ)/dy [1/d] is
/// positive, A if negative. See the [module documentation](self).
#[allow(clippy::too_many_arguments)]
pub fn fit_segregation(
    species: &[SpeciesInfo],
    y_mid: &[f64],
    phi: &[Vec<f64>],
    y_base: f64,
    delta: f64,
    mid_slope: f64,
    lo: f64,
    hi: f64,
) -> SegregationSummary {
    if species.len() != 2 || phi.len() != 2 {
        return SegregationSummary::failed(
            format!("needs exactly two mobile species, got {}", species.len()),
            lo,
            hi,
        );
    }
    if !(delta.is_finite() && delta > 0.0) {
        return SegregationSummary::failed(format!("no layer thickness (δ = {delta})"), lo, hi);
    }
    let n = y_mid.len();
    let at = |s: usize, k: usize| phi[s].get(k).copied().unwrap_or(0.0);
    let conc = |s: usize, k: usize| {
        let t = at(0, k) + at(1, k);
        if t > 0.0 {
            at(s, k) / t
        } else {
            f64::NAN
        }
    };
    let ystar = |k: usize| (y_mid[k] - y_base) / delta;
    let dense: Vec<usize> = (0..n)
        .filter(|&k| ystar(k) >= lo && ystar(k) <= hi && conc(1, k).is_finite())
        .collect();
    if !(mid_slope.is_finite() && mid_slope != 0.0) {
        return SegregationSummary::failed(
            format!("cannot decide the rising species: no mid-layer slope ({mid_slope})"),
            lo,
            hi,
        );
    }
    let rise = if mid_slope > 0.0 { 1 } else { 0 };
    let (mut num, mut den) = (0.0, 0.0);
    for k in 0..n {
        let y = ystar(k);
        let c = conc(rise, k);
        if (0.0..=1.0).contains(&y) && c.is_finite() {
            num += c;
            den += 1.0;
        }
    }
    let fbar = if den > 0.0 { num / den } else { f64::NAN };
    let yst: Vec<f64> = dense.iter().map(|&k| ystar(k)).collect();
    let c: Vec<f64> = dense.iter().map(|&k| conc(rise, k)).collect();
    let mut out = SegregationSummary::failed(String::new(), lo, hi);
    out.rising_letter = species[rise].letter.clone();
    out.rising_name = species[rise].name.clone();
    out.fbar = fbar;
    out.n_points = yst.len();
    match fit::fit_peclet(&yst, &c, fbar, true) {
        Ok(f) => {
            out.pe = f.pe;
            out.pe_err = f.pe_err;
            out.centroid_rising = f.centroid_rising;
            out.ssr = f.ssr;
            out.error = None;
        }
        Err(e) => out.error = Some(format!("Péclet fit failed: {e}")),
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sp(letter: &str) -> SpeciesInfo {
        SpeciesInfo {
            letter: letter.into(),
            id: 0,
            name: format!("sp{letter}"),
            mass: 1.0,
            volume: 0.5,
            density: 2.0,
            d_component: 1.0,
            d_geometric: 1.0,
            d_volume: 1.0,
            d_mix: 1.0,
            aspect_ratio: Some(1.0),
            n_components: 1,
        }
    }

    #[test]
    fn recovers_pe_and_the_rising_species() {
        let delta = 25.0;
        let y_min = 1.0;
        let y: Vec<f64> = (0..30).map(|k| y_min + k as f64 + 0.5).collect();
        for &(pe, b_rises) in &[(4.0, true), (9.0, false), (2.5, true)] {
            let phi_tot = 0.58;
            let mut pa = Vec::new();
            let mut pb = Vec::new();
            for &yy in &y {
                let ys = (yy - y_min) / delta;
                if ys > 1.0 {
                    pa.push(0.0);
                    pb.push(0.0);
                    continue;
                }
                let rise = fit::concentration_large(ys, pe, 0.5);
                let cb = if b_rises { rise } else { 1.0 - rise };
                pa.push(phi_tot * (1.0 - cb));
                pb.push(phi_tot * cb);
            }
            let conc_b: Vec<f64> = pa.iter().zip(&pb).map(|(a, b)| b / (a + b)).collect();
            let win = super::super::mid_slope::window(y_min, delta, 1.0);
            let mid = super::super::mid_slope::slope_in(&y, &conc_b, win).unwrap();
            // the measured mid-layer slope is Pe/(4δ), signed, to within the profile's curvature
            // over the window (a straight line through a logistic: −1.5 % at Pe = 4, −7 % at 9)
            let want_mid = if b_rises { pe / 4.0 } else { -pe / 4.0 } / delta;
            let tol = if pe <= 4.0 { 0.02 } else { 0.08 };
            assert!((mid / want_mid - 1.0).abs() < tol, "{mid} vs {want_mid}");
            let s = fit_segregation(
                &[sp("A"), sp("B")],
                &y,
                &[pa, pb],
                y_min,
                delta,
                mid,
                0.2,
                0.8,
            );
            assert!(s.error.is_none(), "{s:?}");
            assert_eq!(s.rising_letter, if b_rises { "B" } else { "A" });
            assert!((s.pe / pe - 1.0).abs() < 0.02, "{s:?}");
            assert!((s.fbar - 0.5).abs() < 0.02, "{s:?}");
            assert!((s.conc_b_model(0.5) - 0.5).abs() < 0.05);
        }
        let bad = fit_segregation(
            &[sp("A")],
            &y,
            &[vec![0.5; 30]],
            y_min,
            delta,
            0.01,
            0.2,
            0.8,
        );
        assert!(bad.error.is_some());
        let flat = fit_segregation(
            &[sp("A"), sp("B")],
            &y,
            &[vec![0.3; 30], vec![0.3; 30]],
            y_min,
            delta,
            f64::NAN,
            0.2,
            0.8,
        );
        assert!(flat.error.unwrap().contains("rising species"));
    }
}
