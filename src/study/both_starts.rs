//! The paper's finding 7, "the steady profiles are the same from homogeneous and from graded
//! initial conditions", as a test: the steady profiles of a case's two starts (the steady run
//! of the homogeneous start, and the end of the graded run once the flow-state test finds it
//! steady) compared number by number and slab by slab, with the errors the analyses give
//! (standard errors over their sets).
//!
//! The verdict rests on two numbers: the mid-layer slope d(φ_B/φ)/dy, and the concentration
//! profile φ_B/φ over the dense slabs both runs share, by
//! χ² = Σ (c_g − c_h)² / (e_g² + e_h²). The profiles are **the same within their errors** when
//! the slopes differ by at most 3 combined standard errors and χ² is at most
//! n + 3√(2n) (its mean plus three standard deviations for n slabs with Gaussian errors), and
//! **differ** otherwise. The other numbers (δ, φ, μ, I, v_x, the dense-region concentrations,
//! Pe) are given with their differences in combined errors, and do not enter the verdict. With 4
//! sets per run each error is itself uncertain (3 degrees of freedom), which this rule does not
//! correct for: a borderline verdict is worth a longer averaging.

use crate::analysis::common::{nan_null, CsvTable, Stat};
use crate::analysis::profiles::ProfileSummary;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

/// One number of both starts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pair {
    /// What it is, e.g. "mid-layer d(φ_B/φ)/dy".
    pub name: String,
    /// Its unit, e.g. "1/d".
    pub unit: String,
    pub homogeneous: Stat,
    pub graded: Stat,
    /// (graded − homogeneous) / √(e_h² + e_g²); NaN without both errors.
    #[serde(with = "nan_null")]
    pub z: f64,
}

/// One dense slab of the compared concentration profile.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SlabPair {
    /// Slab centre, absolute [d].
    pub y_mid: f64,
    /// Slab centre above the homogeneous run's base surface [d].
    pub y_above_base: f64,
    /// φ_X/φ of the compared species, homogeneous start.
    pub homogeneous: Stat,
    /// The same, end of the graded run.
    pub graded: Stat,
    #[serde(with = "nan_null")]
    pub z: f64,
}

/// The comparison of the two starts' steady profiles (`report/both_starts.json`, `.csv`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BothStarts {
    /// Letter of the species whose concentration φ_X/φ is compared (the case's B).
    pub species: String,
    /// Start of the homogeneous steady run's averaging [√(d/g)].
    pub homogeneous_from: f64,
    /// Start of the graded run's steady end, where the flow-state test found it steady.
    pub graded_from: f64,
    pub quantities: Vec<Pair>,
    pub slabs: Vec<SlabPair>,
    /// χ² of the concentration profile over `slabs`.
    #[serde(with = "nan_null")]
    pub chi2: f64,
    /// The verdict's bound on χ², n + 3√(2n).
    #[serde(with = "nan_null")]
    pub chi2_limit: f64,
    /// The largest |z| of a slab.
    #[serde(with = "nan_null")]
    pub max_abs_z: f64,
    /// z of the mid-layer slopes.
    #[serde(with = "nan_null")]
    pub slope_z: f64,
    /// Whether the profiles are the same within their errors (None: not decidable, e.g.
    /// without errors or without shared dense slabs).
    pub same: Option<bool>,
    /// The rule, in words.
    pub rule: String,
}

/// The rule of the verdict, as the report states it.
pub const RULE: &str = "the same within errors when the mid-layer slopes differ by at most 3 combined standard errors and the concentration profile's chi2 over the shared dense slabs is at most n + 3 sqrt(2n); errors are standard errors over each run's sets";

/// z of a pair of numbers with standard errors.
fn z_of(h: Stat, g: Stat) -> f64 {
    (g.mean - h.mean) / (h.err * h.err + g.err * g.err).sqrt()
}

fn pair(name: &str, unit: &str, h: Stat, g: Stat) -> Pair {
    Pair {
        name: name.into(),
        unit: unit.into(),
        homogeneous: h,
        graded: g,
        z: z_of(h, g),
    }
}

/// The per-slab φ_X/φ (mean, error) of a profiles table, by slab centre.
fn concentration(table: &CsvTable, letter: &str) -> Result<Vec<(f64, Stat)>, String> {
    let col = |n: &str| table.column(n).ok_or_else(|| format!("no column {n}"));
    let (cy, cm, ce) = (
        col("y_mid")?,
        col(&format!("conc_{letter}"))?,
        col(&format!("conc_{letter}_err"))?,
    );
    Ok((0..table.rows.len())
        .map(|r| {
            let s = Stat {
                mean: table.number(r, cm),
                err: table.number(r, ce),
            };
            (table.number(r, cy), s)
        })
        .collect())
}

/// The dense slabs (centres inside both dense regions) of the two profiles, matched by centre.
fn slab_pairs(
    h: &ProfileSummary,
    ht: &CsvTable,
    g: &ProfileSummary,
    gt: &CsvTable,
    letter: &str,
) -> Result<Vec<SlabPair>, String> {
    let (Some(dh), Some(dg)) = (h.dense_region, g.dense_region) else {
        return Ok(Vec::new());
    };
    let (lo, hi) = (dh[0].max(dg[0]), dh[1].min(dg[1]));
    if h.bin_dy != g.bin_dy || h.y_min != g.y_min {
        return Err(format!(
            "the two profiles have different slabs (dy {} and {}, y_min {} and {}): not compared slab by slab",
            h.bin_dy, g.bin_dy, h.y_min, g.y_min
        ));
    }
    let gc = concentration(gt, letter)?;
    let mut out = Vec::new();
    for (y, hs) in concentration(ht, letter)? {
        if !(lo..=hi).contains(&y) {
            continue;
        }
        if let Some(&(_, gs)) = gc.iter().find(|(yg, _)| (yg - y).abs() < 1e-9 * h.bin_dy) {
            out.push(SlabPair {
                y_mid: y,
                y_above_base: y - h.base_surface,
                homogeneous: hs,
                graded: gs,
                z: z_of(hs, gs),
            });
        }
    }
    Ok(out)
}

/// The numbers of the two summaries side by side.
fn quantities(h: &ProfileSummary, g: &ProfileSummary) -> Vec<Pair> {
    let slope = |p: &ProfileSummary| {
        p.mid_slope.as_ref().map_or(Stat::NAN, |m| Stat {
            mean: m.value,
            err: m.err,
        })
    };
    let pe = |p: &ProfileSummary| {
        p.segregation.as_ref().map_or(Stat::NAN, |s| Stat {
            mean: s.pe,
            err: s.pe_err,
        })
    };
    let mut q = vec![
        pair("mid-layer d(φ_B/φ)/dy", "1/d", slope(h), slope(g)),
        pair("Pe (fit)", "-", pe(h), pe(g)),
        pair("δ above the base surface", "d", h.delta, g.delta),
        pair("φ (dense)", "-", h.phi, g.phi),
        pair("μ (dense)", "-", h.mu, g.mu),
        pair("I (dense)", "-", h.inertial_number, g.inertial_number),
    ];
    for (sh, sg) in h.species.iter().zip(&g.species) {
        let l = &sh.species.letter;
        q.push(pair(
            &format!("φ_{l}/φ (dense)"),
            "-",
            sh.conc_dense,
            sg.conc_dense,
        ));
        q.push(pair(
            &format!("v_x of {l} (dense)"),
            "√(gd)",
            sh.vx_dense,
            sg.vx_dense,
        ));
    }
    q
}

/// Compare the steady profiles of the homogeneous start (`h`, its `profiles.csv` table `ht`)
/// with the graded run's steady end (`g`, `gt`), for the concentration of species `letter`.
pub fn compare(
    h: &ProfileSummary,
    ht: &CsvTable,
    g: &ProfileSummary,
    gt: &CsvTable,
    letter: &str,
) -> Result<BothStarts, String> {
    let slabs = slab_pairs(h, ht, g, gt, letter)?;
    let zs: Vec<f64> = slabs
        .iter()
        .map(|s| s.z)
        .filter(|z| z.is_finite())
        .collect();
    let n = zs.len();
    let chi2 = if n > 0 {
        zs.iter().map(|z| z * z).sum()
    } else {
        f64::NAN
    };
    let chi2_limit = n as f64 + 3.0 * (2.0 * n as f64).sqrt();
    let max_abs_z = zs.iter().fold(f64::NAN, |m, z| z.abs().max(m));
    let quantities = quantities(h, g);
    let slope_z = quantities[0].z;
    let same = (n > 0 && slope_z.is_finite()).then(|| slope_z.abs() <= 3.0 && chi2 <= chi2_limit);
    Ok(BothStarts {
        species: letter.into(),
        homogeneous_from: h.t_start,
        graded_from: g.t_start,
        quantities,
        slabs,
        chi2,
        chi2_limit,
        max_abs_z,
        slope_z,
        same,
        rule: RULE.into(),
    })
}

/// [`compare`] of two analysis directories (each with `profiles.json` and `profiles.csv`).
pub fn compare_dirs(homogeneous: &Path, graded: &Path, letter: &str) -> Result<BothStarts, String> {
    let summary = |d: &Path| -> Result<ProfileSummary, String> {
        let p = d.join("profiles.json");
        let text = std::fs::read_to_string(&p).map_err(|e| format!("{}: {e}", p.display()))?;
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))
    };
    let table = |d: &Path| CsvTable::read(&d.join("profiles.csv"));
    compare(
        &summary(homogeneous)?,
        &table(homogeneous)?,
        &summary(graded)?,
        &table(graded)?,
        letter,
    )
}

impl BothStarts {
    /// The verdict in words.
    pub fn verdict(&self) -> &'static str {
        match self.same {
            Some(true) => "the same within errors",
            Some(false) => "different",
            None => "not decidable (no errors or no shared dense slabs)",
        }
    }

    /// The slab table (`both_starts.csv`).
    pub fn csv(&self) -> String {
        let l = &self.species;
        let mut records = vec![[
            "y_mid [d]".to_string(),
            "y_above_base [d]".into(),
            format!("conc_{l}_homogeneous [-]"),
            format!("conc_{l}_homogeneous_err [-]"),
            format!("conc_{l}_graded [-]"),
            format!("conc_{l}_graded_err [-]"),
            "z [-]".into(),
        ]
        .to_vec()];
        for s in &self.slabs {
            records.push(
                [
                    s.y_mid,
                    s.y_above_base,
                    s.homogeneous.mean,
                    s.homogeneous.err,
                    s.graded.mean,
                    s.graded.err,
                    s.z,
                ]
                .iter()
                .map(|v| v.to_string())
                .collect(),
            );
        }
        crate::report::files::csv_text(&records)
    }

    /// The report's section.
    pub fn markdown(&self) -> String {
        let mut m = String::new();
        let _ = writeln!(
            m,
            "\n## Both starts (the paper's finding 7)\n\nSteady profiles of the homogeneous start (averaged from t = {:.1}) and of the graded run's end (from t = {:.1}, where it became steady): **{}**. Rule: {}.\n",
            self.homogeneous_from,
            self.graded_from,
            self.verdict(),
            self.rule
        );
        let _ = writeln!(
            m,
            "| quantity | homogeneous start | graded start | difference / combined SE |\n|---|---|---|---|"
        );
        let f = |s: Stat| format!("{:.5} ± {:.5}", s.mean, s.err);
        for q in &self.quantities {
            let _ = writeln!(
                m,
                "| {} [{}] | {} | {} | {:.2} |",
                q.name,
                q.unit,
                f(q.homogeneous),
                f(q.graded),
                q.z
            );
        }
        let _ = writeln!(
            m,
            "\nφ_{}/φ over {} shared dense slabs (both_starts.csv): χ² = {:.1} against the bound {:.1}; the largest slab difference {:.2} combined SE.",
            self.species,
            self.slabs.len(),
            self.chi2,
            self.chi2_limit,
            self.max_abs_z
        );
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::mid_slope::MidSlope;

    /// A profiles table of 10 slabs of 1 d from y = 0 with φ_B/φ = c(y) ± e.
    fn table(c: impl Fn(f64) -> f64, e: f64) -> CsvTable {
        let mut s = String::from("y_mid [d],conc_B [-],conc_B_err [-]\n");
        for k in 0..10 {
            let y = 0.5 + k as f64;
            let _ = writeln!(s, "{y},{},{e}", c(y));
        }
        CsvTable::parse(&s).unwrap()
    }

    fn summary(slope: f64, err: f64, t_start: f64) -> ProfileSummary {
        use crate::analysis::common::ContactStressSource;
        use crate::analysis::settings::{DMixChoice, PhiMode};
        let st = |m: f64| Stat { mean: m, err: 0.01 };
        ProfileSummary {
            label: "test".into(),
            angle_deg: Some(24.5),
            angle_source: "test".into(),
            tan_beta: Some(24.5f64.to_radians().tan()),
            y_min: 0.0,
            base_surface: 1.0,
            bin_dy: 1.0,
            volume_fraction_mode: PhiMode::Centre,
            d_mix_choice: DMixChoice::Geometric,
            contact_stress_method: ContactStressSource::PerBody,
            t_start,
            t_first: t_start,
            t_last: t_start + 1000.0,
            n_sets: 4,
            frames_per_set: vec![500; 4],
            delta: st(27.4),
            bulk_phi: st(0.57),
            dense_region: Some([2.0, 8.0]),
            dense_slabs: 6,
            mu: st(0.48),
            phi: st(0.57),
            inertial_number: st(0.15),
            pressure: st(10.0),
            tau_xy: st(4.8),
            gamma_dot: st(0.3),
            d_mix: st(1.05),
            rho_p: st(1.9),
            species: vec![],
            mid_slope: Some(MidSlope {
                value: slope,
                err,
                ..MidSlope::default()
            }),
            segregation: None,
            notes: vec![],
        }
    }

    /// The same profile within its noise is "the same"; a profile shifted by 5 errors in every
    /// dense slab, or a slope 5 errors away, is "different"; the slabs compared are the dense
    /// ones both share, with their z.
    #[test]
    fn the_two_starts_are_the_same_only_within_their_errors() {
        let h = summary(0.037, 0.004, 7774.5);
        let lin = |y: f64| 0.3 + 0.037 * y;
        // alternating ±0.5 SE (combined SE = √2 · 0.002)
        let wiggle = |y: f64| lin(y) + if (y as i64) % 2 == 0 { 1e-3 } else { -1e-3 };
        let b = compare(
            &h,
            &table(lin, 0.002),
            &summary(0.036, 0.004, 9000.0),
            &table(wiggle, 0.002),
            "B",
        )
        .unwrap();
        assert_eq!(b.slabs.len(), 6, "centres 2.5 … 7.5 lie in [2, 8]");
        assert_eq!(b.slabs[0].y_above_base, 1.5);
        assert!((b.slabs[0].z.abs() - 1e-3 / (2.0f64.sqrt() * 0.002)).abs() < 1e-9);
        assert_eq!(b.same, Some(true), "{}", b.markdown());
        assert_eq!((b.homogeneous_from, b.graded_from), (7774.5, 9000.0));

        let shifted = |y: f64| lin(y) + 5.0 * 2.0f64.sqrt() * 0.002;
        let b = compare(
            &h,
            &table(lin, 0.002),
            &summary(0.037, 0.004, 9000.0),
            &table(shifted, 0.002),
            "B",
        )
        .unwrap();
        assert!((b.chi2 - 6.0 * 25.0).abs() < 1e-6 && b.chi2 > b.chi2_limit);
        assert_eq!(b.same, Some(false));

        let steeper = summary(0.037 + 5.0 * 2.0f64.sqrt() * 0.004, 0.004, 9000.0);
        let b = compare(&h, &table(lin, 0.002), &steeper, &table(lin, 0.002), "B").unwrap();
        assert!((b.slope_z - 5.0).abs() < 1e-9);
        assert_eq!(b.same, Some(false));
        assert!(b.csv().lines().count() == 7 && b.markdown().contains("different"));

        // without errors: not decidable
        let b = compare(
            &summary(0.03, f64::NAN, 0.0),
            &table(lin, f64::NAN),
            &h,
            &table(lin, f64::NAN),
            "B",
        )
        .unwrap();
        assert_eq!(b.same, None);
    }

    /// Profiles binned differently are not compared slab by slab.
    #[test]
    fn profiles_on_other_slabs_are_refused() {
        let h = summary(0.03, 0.01, 0.0);
        let mut g = summary(0.03, 0.01, 0.0);
        g.bin_dy = 0.5;
        let t = table(|_| 0.4, 0.01);
        assert!(compare(&h, &t, &g, &t, "B")
            .unwrap_err()
            .contains("different slabs"));
    }
}
