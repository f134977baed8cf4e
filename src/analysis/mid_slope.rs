//! The one mid-layer slope of the concentration profile, `d(φ_B/φ)/dy` at mid-depth [1/d]: the
//! paper's "degree of segregation" (Pe/(4δ) for a Gray & Chugunov profile with f̄ = ½). The
//! report, the segregation flux S and `collect` all use this value.
//!
//! Definition:
//! - the **window** is the slabs whose centres lie within `h = max(0.15 δ, 1.5 Δy)` of mid-depth
//!   `y_b + δ/2` (y_b the base surface, Δy the slab height): about the middle 30 % of the layer,
//!   and at least three slabs;
//! - in each averaging **set** (an independent block of frames), a straight line is fitted to
//!   φ_B/φ against y over the window's slabs; its slope is that set's value;
//! - the result is the **mean over sets ± the standard error over sets**. The sets are the
//!   blocks of the averaging (250 time units each at the paper's 4 × 250), far longer than the
//!   correlation time of the concentration (a few time units), so they are independent and the
//!   error is not the regression error of correlated slabs. With one set the error is NaN.
//!
//! Positive: B's share grows with height (B is above A). On a Gray & Chugunov profile with
//! f̄ = ½ the straight line reads Pe/(4δ) low by the logistic's curvature over the window: by
//! 0.6 % at Pe = 2.5, 1.5 % at Pe = 4 and 7 % at Pe = 9 (δ = 25, tested in `segregation`).

// Units are written in brackets ("[d]"), which rustdoc would read as links.
#![allow(rustdoc::broken_intra_doc_links)]

use serde::{Deserialize, Serialize};

use super::common::{nan_null, SlabProfile, Stat};
use super::fit;

/// Half-width of the mid-layer window as a fraction of δ.
pub const MID_HALF_WIDTH: f64 = 0.15;

/// How [`MidSlope`] is defined, as written into the outputs.
pub const METHOD: &str = "d(phi_B/phi)/dy: straight line through the slabs whose centres lie \
     within max(0.15 delta, 1.5 bin_dy) of mid-depth y_b + delta/2, fitted in each averaging set; \
     mean over sets, error = standard error over sets (independent blocks)";

/// The mid-layer slope and how it was measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MidSlope {
    /// Mean over sets of the per-set slope [1/d]; NaN/null without a window.
    #[serde(with = "nan_null")]
    pub value: f64,
    /// Standard error over sets [1/d] (NaN/null with fewer than two sets).
    #[serde(with = "nan_null")]
    pub err: f64,
    /// The window, absolute y [d] (None without δ).
    pub window: Option<[f64; 2]>,
    /// Number of slabs in the window.
    pub slabs: usize,
    /// Per-set slopes [1/d].
    pub per_set: Vec<f64>,
    /// The definition.
    pub method: String,
}

impl Default for MidSlope {
    fn default() -> Self {
        MidSlope {
            value: f64::NAN,
            err: f64::NAN,
            window: None,
            slabs: 0,
            per_set: Vec::new(),
            method: METHOD.into(),
        }
    }
}

impl MidSlope {
    /// Whether the slope differs from 0 by more than `k` standard errors.
    pub fn significant(&self, k: f64) -> bool {
        self.value.is_finite() && self.err.is_finite() && self.value.abs() > k * self.err
    }
}

/// The window `[y_b + δ/2 − h, y_b + δ/2 + h]` with `h = max(0.15 δ, 1.5 dy)`.
pub fn window(y_base: f64, delta: f64, dy: f64) -> [f64; 2] {
    let mid = y_base + 0.5 * delta;
    let h = (MID_HALF_WIDTH * delta).max(1.5 * dy);
    [mid - h, mid + h]
}

/// The straight-line slope of `conc` (φ_B/φ per slab) against `y_mid` over the slabs whose
/// centres lie in `win` and whose concentration is finite; None with fewer than 3 such slabs.
pub fn slope_in(y_mid: &[f64], conc: &[f64], win: [f64; 2]) -> Option<f64> {
    let (xs, cs): (Vec<f64>, Vec<f64>) = y_mid
        .iter()
        .zip(conc)
        .filter(|(y, c)| **y >= win[0] && **y <= win[1] && c.is_finite())
        .map(|(y, c)| (*y, *c))
        .unzip();
    fit::linear_fit(&xs, &cs).ok().map(|f| f.slope)
}

/// The mid-layer slope of species index 1 (B) over the sets; see the module documentation.
pub fn mid_slope(sets: &[SlabProfile], y_base: f64, delta: f64, dy: f64) -> MidSlope {
    if !(delta.is_finite() && delta > 0.0) || sets.is_empty() {
        return MidSlope::default();
    }
    let win = window(y_base, delta, dy);
    let per_set: Vec<f64> = sets
        .iter()
        .map(|p| {
            p.species
                .get(1)
                .and_then(|b| slope_in(&p.y_mid, &b.conc, win))
                .unwrap_or(f64::NAN)
        })
        .collect();
    let slabs = sets[0]
        .y_mid
        .iter()
        .filter(|y| **y >= win[0] && **y <= win[1])
        .count();
    let s = Stat::of(&per_set);
    MidSlope {
        value: s.mean,
        err: s.err,
        window: Some(win),
        slabs,
        per_set,
        method: METHOD.into(),
    }
}

/// The segregation flux `S = |D · d(φ_B/φ)/dy|` [√(gd)] from a depth-averaged diffusivity
/// `d ± d_err` [d√(gd)] and the mid-layer slope, with first-order error propagation. None if
/// either is missing.
pub fn segregation_flux(
    d: Option<f64>,
    d_err: Option<f64>,
    slope: &MidSlope,
) -> (Option<f64>, Option<f64>) {
    let Some(d) = d.filter(|v| v.is_finite()) else {
        return (None, None);
    };
    if !slope.value.is_finite() {
        return (None, None);
    }
    let s = (d * slope.value).abs();
    let e = match d_err.filter(|v| v.is_finite()) {
        Some(de) if slope.err.is_finite() => {
            Some(((de * slope.value).powi(2) + (d * slope.err).powi(2)).sqrt())
        }
        _ => None,
    };
    (Some(s), e)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::common::SpeciesProfile;

    fn set(y_mid: &[f64], conc_b: impl Fn(f64) -> f64) -> SlabProfile {
        let n = y_mid.len();
        let cb: Vec<f64> = y_mid.iter().map(|&y| conc_b(y)).collect();
        let a = SpeciesProfile {
            conc: cb.iter().map(|c| 1.0 - c).collect(),
            phi: vec![0.3; n],
            ..Default::default()
        };
        let b = SpeciesProfile {
            conc: cb,
            phi: vec![0.3; n],
            ..Default::default()
        };
        SlabProfile {
            y_mid: y_mid.to_vec(),
            species: vec![a, b],
            ..Default::default()
        }
    }

    /// A logistic profile φ_B/φ = ½[1 + tanh(Pe(y* − ½)/2)] has the mid-layer slope Pe/(4δ);
    /// the straight line over the middle 30 % recovers it to within the curvature there (a
    /// few per cent at Pe = 3), and four sets with different offsets give the spread as the error.
    #[test]
    fn logistic_profile_gives_pe_over_4_delta() {
        let (yb, delta, pe) = (1.1, 26.0, 3.0);
        let y: Vec<f64> = (0..40).map(|k| k as f64 + 0.5).collect();
        let sets: Vec<SlabProfile> = (0..4)
            .map(|s| {
                let noise = 0.002 * (s as f64 - 1.5);
                set(&y, move |yy| {
                    let ys = (yy - yb) / delta;
                    0.5 * (1.0 + (pe * (ys - 0.5) / 2.0).tanh()) + noise * (yy - yb - 13.0) / 13.0
                })
            })
            .collect();
        let m = mid_slope(&sets, yb, delta, 1.0);
        let want = pe / (4.0 * delta);
        assert!((m.value / want - 1.0).abs() < 0.05, "{m:?} vs {want}");
        assert!(m.err > 0.0 && m.err < 0.1 * want, "{m:?}");
        assert_eq!(m.per_set.len(), 4);
        assert!(m.slabs >= 7, "{m:?}");
        assert!(m.significant(2.0));
        // the window is centred on mid-depth above the base, not above the plate
        let w = m.window.unwrap();
        assert!((0.5 * (w[0] + w[1]) - (yb + 0.5 * delta)).abs() < 1e-12);
    }

    /// Opposite trends near the base and at mid-depth: the old dense-region straight line
    /// (0.2–0.8 δ) had the opposite sign to the mid-depth slope. This one follows mid-depth.
    #[test]
    fn follows_mid_depth_not_the_whole_dense_region() {
        let (yb, delta) = (0.0, 20.0);
        let y: Vec<f64> = (0..20).map(|k| k as f64 + 0.5).collect();
        // B falls steeply in 4–7 and 13–16, rises gently in the middle 7–13
        let f = |yy: f64| {
            if yy < 7.0 {
                0.9 - 0.1 * (yy - 4.0).max(0.0)
            } else if yy < 13.0 {
                0.6 + 0.01 * (yy - 7.0)
            } else {
                0.66 - 0.1 * (yy - 13.0)
            }
        };
        let sets = vec![set(&y, f), set(&y, f)];
        let m = mid_slope(&sets, yb, delta, 1.0);
        assert!((m.value - 0.01).abs() < 1e-9, "{m:?}");
        let dense = slope_in(&y, &sets[0].species[1].conc, [4.0, 16.0]).unwrap();
        assert!(dense < 0.0, "{dense}");
    }

    #[test]
    fn no_layer_no_slope_and_flux_propagates_errors() {
        assert!(mid_slope(&[], 0.0, 20.0, 1.0).value.is_nan());
        assert!(mid_slope(&[SlabProfile::default()], 0.0, f64::NAN, 1.0)
            .window
            .is_none());
        let m = MidSlope {
            value: -0.02,
            err: 0.002,
            ..Default::default()
        };
        let (s, e) = segregation_flux(Some(0.05), Some(0.005), &m);
        assert!((s.unwrap() - 0.001).abs() < 1e-15);
        assert!((e.unwrap() - (2f64).sqrt() * 1e-4).abs() < 1e-12);
        assert_eq!(segregation_flux(None, None, &m), (None, None));
    }
}
