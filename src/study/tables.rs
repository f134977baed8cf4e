//! The paper's tables, as printed: the dumbbells' structural properties (docs/physics.md §4) with
//! their comparison to the exact union geometry (`granflow shapes`), and the fitted rheology
//! parameters of the pure species (docs/physics.md §7, paper Table III). The engine and the
//! analyses compute; only the study compares with the paper.

use std::fmt::Write as _;

use crate::analysis::fit::{MuIParams, PhiIParams};
use crate::geometry::shape::{dumbbell_exact, geometric_diameter};

/// One row of the paper's table of dumbbell structural properties (docs/physics.md §4), as
/// printed: component diameter d, aspect ratio λ, particle volume V, "radius of gyration" r_g and
/// geometric mean diameter d_g, all in units of the unit-sphere diameter.
#[derive(Clone, Debug, PartialEq)]
pub struct PaperShapeRow {
    /// Short name: `sphere`, `vary-d <λ>` (equal volume) or `fixed-d <λ>` (d = 1).
    pub label: &'static str,
    /// Component diameter d.
    pub diameter: f64,
    /// Aspect ratio λ (overall length / d).
    pub lambda: f64,
    /// Particle volume as printed in the table.
    pub table_volume: f64,
    /// r_g as printed (not a true radius of gyration; see [`shapes_report`]).
    pub table_rg: f64,
    /// d_g as printed.
    pub table_dg: f64,
}

/// The 9 rows of the paper's dumbbell table, with the printed V, r_g and d_g.
pub fn paper_shape_table() -> Vec<PaperShapeRow> {
    const ROWS: [(&str, f64, f64, f64, f64, f64); 9] = [
        ("sphere", 1.0, 1.0, 0.524, 0.316, 1.0),
        ("vary-d 1.2", 0.92, 1.20, 0.526, 0.284, 0.978),
        ("vary-d 1.4", 0.86, 1.40, 0.522, 0.284, 0.962),
        ("vary-d 1.55", 0.831, 1.55, 0.523, 0.299, 0.962),
        ("vary-d 1.7", 0.81, 1.70, 0.523, 0.319, 0.967),
        ("fixed-d 1.1", 1.0, 1.1, 0.602, 0.308, 1.032),
        ("fixed-d 1.2", 1.0, 1.2, 0.679, 0.308, 1.063),
        ("fixed-d 1.3", 1.0, 1.3, 0.752, 0.316, 1.091),
        ("fixed-d 1.4", 1.0, 1.4, 0.821, 0.330, 1.119),
    ];
    ROWS.iter()
        .map(|&(label, diameter, lambda, v, rg, dg)| PaperShapeRow {
            label,
            diameter,
            lambda,
            table_volume: v,
            table_rg: rg,
            table_dg: dg,
        })
        .collect()
}

/// The paper's table r_g of a body of component diameter `d` and aspect ratio `lambda` [d]: a
/// sphere of diameter d has 0.316 d; a dumbbell must match a table row (λ within 0.026, d within
/// 0.03).
pub fn table_rg(d: f64, lambda: Option<f64>) -> Option<f64> {
    let lambda = lambda?;
    if (lambda - 1.0).abs() < 0.01 {
        return Some(0.316 * d);
    }
    paper_shape_table()
        .into_iter()
        .filter(|r| {
            r.lambda != 1.0 && (r.lambda - lambda).abs() < 0.026 && (r.diameter - d).abs() < 0.03
        })
        .min_by(|a, b| {
            let ka = (a.lambda - lambda).abs() + (a.diameter - d).abs();
            let kb = (b.lambda - lambda).abs() + (b.diameter - d).abs();
            ka.total_cmp(&kb)
        })
        .map(|r| r.table_rg)
}

/// Plain-text comparison of the paper's dumbbell table with the exact union geometry, for
/// `granflow shapes`. One fixed-width row per table row: label, d, λ, V of the union and the
/// table's V, I_ax/m and I_perp/m (d², about the centroid), d_g = λ^(1/3) d and the table's d_g,
/// the table's r_g, the exact perpendicular-axis radius of gyration √(I_perp/m), and the closest
/// simple formula to the table's r_g, √(d²/10 + l²/4)·d/d_g (two full spheres without overlap
/// correction, divided by λ^(1/3); docs/physics.md §4). Ends with a note line on the table's errors.
pub fn shapes_report() -> String {
    let rows = paper_shape_table();
    let mut out = String::new();
    // `write!` into a String cannot fail.
    let _ = writeln!(
        out,
        "Dumbbell structural properties: paper table vs exact union of two spheres \
         (lengths in unit-sphere diameters, I/m in d^2 about the centroid)"
    );
    let _ = writeln!(
        out,
        "{:<12} {:>6} {:>6} {:>8} {:>7} {:>8} {:>8} {:>7} {:>7} {:>7} {:>9} {:>9}",
        "case",
        "d",
        "lambda",
        "V_union",
        "V_tab",
        "Iax/m",
        "Iperp/m",
        "d_g",
        "d_g_tab",
        "r_g_tab",
        "rg_perp",
        "rg_2sph/c"
    );
    for row in &rows {
        let (d, lam) = (row.diameter, row.lambda);
        let (v, i_ax, i_perp) = dumbbell_exact(d, lam);
        let dg = geometric_diameter(d, lam);
        let l = (lam - 1.0) * d;
        let rg_perp = i_perp.sqrt();
        let rg_two_spheres = (d * d / 10.0 + l * l / 4.0).sqrt() * d / dg;
        let _ = writeln!(
            out,
            "{:<12} {:>6.3} {:>6.3} {:>8.4} {:>7.3} {:>8.5} {:>8.5} {:>7.3} {:>7.3} {:>7.3} {:>9.4} {:>9.4}",
            row.label,
            d,
            lam,
            v,
            row.table_volume,
            i_ax,
            i_perp,
            dg,
            row.table_dg,
            row.table_rg,
            rg_perp,
            rg_two_spheres
        );
    }
    let _ = writeln!(
        out,
        "rg_perp = sqrt(Iperp/m) of the exact union; rg_2sph/c = sqrt(d^2/10 + l^2/4)*d/d_g with \
         l = (lambda-1)d (two full spheres, no overlap correction, over c = lambda^(1/3))."
    );
    let bad = &rows[1];
    let v_bad = dumbbell_exact(bad.diameter, bad.lambda).0;
    let d_for_table = (bad.table_volume / dumbbell_exact(1.0, bad.lambda).0).cbrt();
    let _ = writeln!(
        out,
        "Note: the table's V = {:.3} (d = {}, lambda = {}) does not match the geometry (union V = \
         {:.4}; {:.3} needs d = {:.4}); all other V and d_g match to 0.001. The table's r_g is not a \
         true radius of gyration (at d = 1 it falls from 0.316 to 0.308 at lambda = 1.1, which \
         adding material cannot do); it is quoted as printed, and the dynamics use the exact \
         union inertia.",
        bad.table_volume, bad.diameter, bad.lambda, v_bad, bad.table_volume, d_for_table
    );
    out
}
/// The paper's table of fitted rheology parameters (docs/physics.md §7, paper Table III), one row per
/// pure species: `(label, component diameter d, aspect ratio λ, μ(I) parameters, φ(I)
/// parameters)`. The `d` of the "vary-d" rows are the paper's rounded values (the exact
/// equal-volume diameters are 0.9172, 0.8608, 0.8311, 0.8105; docs/physics.md §4).
pub fn paper_rheology_table() -> Vec<(&'static str, f64, f64, MuIParams, PhiIParams)> {
    #[allow(clippy::type_complexity)]
    let rows: [(&'static str, f64, f64, [f64; 6]); 9] = [
        ("sphere", 1.0, 1.0, [0.37, 0.74, 0.38, 0.59, 0.17, 1.18]),
        (
            "vary-d λ=1.2",
            0.92,
            1.2,
            [0.44, 0.74, 0.38, 0.59, 0.15, 1.18],
        ),
        (
            "vary-d λ=1.4",
            0.86,
            1.4,
            [0.52, 0.78, 0.38, 0.59, 0.14, 1.18],
        ),
        (
            "vary-d λ=1.55",
            0.831,
            1.55,
            [0.55, 0.84, 0.38, 0.59, 0.14, 1.18],
        ),
        (
            "vary-d λ=1.7",
            0.81,
            1.7,
            [0.57, 0.86, 0.38, 0.57, 0.13, 1.18],
        ),
        (
            "fixed-d λ=1.1",
            1.0,
            1.1,
            [0.40, 0.72, 0.38, 0.59, 0.16, 1.18],
        ),
        (
            "fixed-d λ=1.2",
            1.0,
            1.2,
            [0.44, 0.74, 0.38, 0.59, 0.14, 1.18],
        ),
        (
            "fixed-d λ=1.3",
            1.0,
            1.3,
            [0.48, 0.75, 0.38, 0.595, 0.13, 1.18],
        ),
        (
            "fixed-d λ=1.4",
            1.0,
            1.4,
            [0.52, 0.78, 0.38, 0.59, 0.125, 1.18],
        ),
    ];
    rows.iter()
        .map(|&(label, d, lambda, v)| {
            (
                label,
                d,
                lambda,
                MuIParams {
                    mu_s: v[0],
                    mu_m: v[1],
                    i0: v[2],
                },
                PhiIParams {
                    phi_max: v[3],
                    b: v[4],
                    n: v[5],
                },
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::fit::{mixture_rule, mixture_rule_phi, mu_of_i, phi_of_i};

    #[test]
    fn paper_table_matches_geometry_except_the_0526_entry() {
        let rows = paper_shape_table();
        assert_eq!(rows.len(), 9);
        for row in &rows {
            let v = dumbbell_exact(row.diameter, row.lambda).0;
            let dg = geometric_diameter(row.diameter, row.lambda);
            assert!(
                (dg - row.table_dg).abs() <= 0.001,
                "{}: d_g {dg}",
                row.label
            );
            if row.table_volume == 0.526 {
                assert!((v - row.table_volume).abs() > 0.002, "{}: V {v}", row.label);
                assert!((v - 0.5284).abs() < 5e-5);
            } else {
                assert!(
                    (v - row.table_volume).abs() <= 0.001,
                    "{}: V {v}",
                    row.label
                );
            }
        }
        // The closest simple formula to the table's r_g: within 0.005 on every row.
        for row in &rows {
            let (d, lam) = (row.diameter, row.lambda);
            let l = (lam - 1.0) * d;
            let rg = (d * d / 10.0 + l * l / 4.0).sqrt() * d / geometric_diameter(d, lam);
            assert!((rg - row.table_rg).abs() < 0.005, "{}: {rg}", row.label);
        }
    }

    #[test]
    fn shapes_report_lists_rows_and_note() {
        let report = shapes_report();
        let lines: Vec<&str> = report.lines().collect();
        assert_eq!(lines.len(), 2 + 9 + 2);
        for (line, row) in lines[2..11].iter().zip(paper_shape_table()) {
            assert!(line.starts_with(row.label), "{line}");
        }
        assert!(lines[3].contains("0.5284") && lines[3].contains("0.526"));
        assert!(lines[10].contains("0.8210") && lines[10].contains("0.4045"));
        let note = lines[12];
        assert!(note.contains("0.526") && note.contains("0.5284") && note.contains("r_g"));
        // Fixed-width: all data rows have the same length.
        assert!(lines[2..11].iter().all(|l| l.len() == lines[2].len()));
    }

    #[test]
    fn rheology_table_and_mixture_rule() {
        let t = paper_rheology_table();
        assert_eq!(t.len(), 9);
        let (s_mu, s_phi) = (t[0].3, t[0].4);
        assert_eq!(
            (
                s_mu.mu_s,
                s_mu.mu_m,
                s_mu.i0,
                s_phi.phi_max,
                s_phi.b,
                s_phi.n
            ),
            (0.37, 0.74, 0.38, 0.59, 0.17, 1.18)
        );
        let ev4 = t.iter().find(|r| r.0 == "vary-d λ=1.7").unwrap();
        assert_eq!(
            (ev4.1, ev4.2, ev4.3.mu_m, ev4.4.phi_max),
            (0.81, 1.7, 0.86, 0.57)
        );
        let ff13 = t.iter().find(|r| r.0 == "fixed-d λ=1.3").unwrap();
        assert_eq!((ff13.3.mu_s, ff13.4.phi_max, ff13.4.b), (0.48, 0.595, 0.13));
        // 50/50 sphere + vary-d λ=1.4 (EV2).
        let ev2 = t.iter().find(|r| r.0 == "vary-d λ=1.4").unwrap();
        let m = mixture_rule(&[(0.29, s_mu), (0.29, ev2.3)]);
        assert!((m.mu_s - 0.445).abs() < 1e-12 && (m.mu_m - 0.76).abs() < 1e-12);
        assert!((m.i0 - 0.38).abs() < 1e-12);
        let p = mixture_rule_phi(&[(0.3, s_phi), (0.1, ev2.4)]);
        assert!((p.b - (0.3 * 0.17 + 0.1 * 0.14) / 0.4).abs() < 1e-12);
        assert!((p.n - 1.18).abs() < 1e-12);
        // One species alone gives its own parameters.
        assert_eq!(mixture_rule(&[(0.58, s_mu)]), s_mu);
        // Evaluators.
        assert!((mu_of_i(&s_mu, 0.38) - (0.37 + 0.37 / 2.0)).abs() < 1e-15);
        assert_eq!(mu_of_i(&s_mu, 0.0), 0.37);
        assert!((phi_of_i(&s_phi, 1.0) - 0.42).abs() < 1e-15);
    }
}
