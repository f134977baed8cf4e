//! The paper's finding 7, "the steady profiles are the same from homogeneous and from graded
//! initial conditions", as a test: the steady profiles of a case's two starts (the steady run
//! of the homogeneous start, and the end of the graded run once the flow-state test finds it
//! steady) compared number by number and slab by slab, with the errors the analyses give
//! (standard errors over their sets).
//!
//! The verdict rests on two statistics: z of the mid-layer slopes d(φ_B/φ)/dy, and
//! χ² = Σ z² of the concentration φ_B/φ over the dense slabs both runs share, with
//! z = (c_g − c_h) / √(e_g² + e_h²). Each error comes from few sets (4 by default), so z is
//! far from Gaussian (about a Student t with 6 degrees of freedom: E[z²] ≈ 1.5), and a bound
//! taken from the normal distribution would call identical profiles different one time in
//! ten. The bounds are therefore the 99.73 % points (the two-sided 3σ level) of the same
//! statistics for two runs of the same flow, simulated: each run's set values drawn from one
//! normal distribution per slab, with the runs' numbers of sets and the ratio of their
//! errors as measured, slabs independent ([`null_bound`]; a fixed seed, so the same inputs
//! give the same verdict). The profiles are **the same within their errors** when both
//! statistics are within their bounds, and **differ** otherwise, or when a slab without errors
//! differs. The other numbers (δ, φ, μ, I, v_x, the dense-region concentrations, Pe) are given
//! with their z and do not enter the verdict. Neighbouring slabs share their sets, so their
//! errors are correlated, which this null leaves out.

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
    #[serde(with = "nan_null")]
    pub y_mid: f64,
    /// Slab centre above the homogeneous run's base surface [d].
    #[serde(with = "nan_null")]
    pub y_above_base: f64,
    /// φ_X/φ of the compared species, homogeneous start.
    pub homogeneous: Stat,
    /// The same, end of the graded run.
    pub graded: Stat,
    #[serde(with = "nan_null")]
    pub z: f64,
}

/// The comparison of the two starts' steady profiles (`both_starts` of the report's
/// `summary.json`; its slabs in `both_starts.csv`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BothStarts {
    /// Letter of the species whose concentration φ_X/φ is compared (the case's B).
    pub species: String,
    /// Start of the homogeneous steady run's averaging [√(d/g)].
    #[serde(with = "nan_null")]
    pub homogeneous_from: f64,
    /// Start of the graded run's steady end, where the flow-state test found it steady.
    #[serde(with = "nan_null")]
    pub graded_from: f64,
    /// Sets of each run (homogeneous, graded).
    pub sets: [usize; 2],
    pub quantities: Vec<Pair>,
    pub slabs: Vec<SlabPair>,
    /// Slabs in χ² (with a finite z); the others have no error or no value.
    pub slabs_used: usize,
    /// Slabs without errors in both runs whose values differ (an infinite z): each one makes
    /// the profiles differ.
    pub slabs_differing_without_error: usize,
    /// χ² of the concentration profile over the slabs used.
    #[serde(with = "nan_null")]
    pub chi2: f64,
    /// The verdict's bound on χ² ([`null_bound`]).
    #[serde(with = "nan_null")]
    pub chi2_limit: f64,
    /// The largest finite |z| of a slab.
    #[serde(with = "nan_null")]
    pub max_abs_z: f64,
    /// z of the mid-layer slopes.
    #[serde(with = "nan_null")]
    pub slope_z: f64,
    /// The verdict's bound on |z| of the slopes ([`null_bound`] of one value).
    #[serde(with = "nan_null")]
    pub slope_limit: f64,
    /// Whether the profiles are the same within their errors (None: not decidable, e.g.
    /// without errors or without shared dense slabs).
    pub same: Option<bool>,
    /// The rule, in words.
    pub rule: String,
}

/// The rule of the verdict, as the report states it.
pub const RULE: &str = "the same within errors when |z| of the mid-layer slopes and the chi2 of the concentration profile over the shared dense slabs are both within the 99.73 % points of the same statistics for two runs of one flow with these numbers of sets and these error ratios (simulated, slabs independent)";

/// Trials of the simulated null distribution, and the level of its bound.
const NULL_TRIALS: usize = 40_000;
const NULL_LEVEL: f64 = 0.9973;

/// The `NULL_LEVEL` point of Σ z_k² for two runs of the same flow: per slab k, `sets[0]` and
/// `sets[1]` normal set values of spreads in the ratio of the measured errors (`ratios[k]` =
/// e_g / e_h, per set: e · √sets), z_k from their means and standard errors as the analyses
/// make them. For one slab, its square root is the bound on |z|. NaN with fewer than two sets.
pub fn null_bound(ratios: &[f64], sets: [usize; 2]) -> f64 {
    let [nh, ng] = sets;
    if nh < 2 || ng < 2 || ratios.is_empty() {
        return f64::NAN;
    }
    let mut rng = crate::support::rng::Rng::new(0x6f7_5e7);
    let mut draw = |n: usize, sd: f64| {
        let v: Vec<f64> = (0..n).map(|_| sd * rng.normal()).collect();
        crate::analysis::common::mean_err(&v)
    };
    let mut sums: Vec<f64> = (0..NULL_TRIALS)
        .map(|_| {
            ratios
                .iter()
                .map(|&r| {
                    // per-set spreads: e_h √nh for the homogeneous run, r e_h √ng for the graded
                    let (mh, eh) = draw(nh, (nh as f64).sqrt());
                    let (mg, eg) = draw(ng, r * (ng as f64).sqrt());
                    let z = (mg - mh) / (eh * eh + eg * eg).sqrt();
                    z * z
                })
                .sum()
        })
        .collect();
    sums.sort_by(f64::total_cmp);
    sums[((NULL_LEVEL * NULL_TRIALS as f64) as usize).min(NULL_TRIALS - 1)]
}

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
    let c = table.numeric_columns(&[
        "y_mid",
        &format!("conc_{letter}"),
        &format!("conc_{letter}_err"),
    ])?;
    Ok((0..c[0].len())
        .map(|r| {
            (
                c[0][r],
                Stat {
                    mean: c[1][r],
                    err: c[2][r],
                },
            )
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
    let used: Vec<&SlabPair> = slabs.iter().filter(|s| s.z.is_finite()).collect();
    let without_error = slabs.iter().filter(|s| s.z.is_infinite()).count();
    let chi2 = if used.is_empty() {
        f64::NAN
    } else {
        used.iter().map(|s| s.z * s.z).sum()
    };
    let max_abs_z = used.iter().fold(f64::NAN, |m, s| s.z.abs().max(m));
    let slabs_used = used.len();
    let sets = [h.n_sets, g.n_sets];
    let ratios: Vec<f64> = used
        .iter()
        .map(|s| s.graded.err / s.homogeneous.err)
        .collect();
    let chi2_limit = null_bound(&ratios, sets);
    let quantities = quantities(h, g);
    let slope = &quantities[0];
    let slope_z = slope.z;
    let slope_limit = null_bound(&[slope.graded.err / slope.homogeneous.err], sets).sqrt();
    let decidable = !used.is_empty() && slope_z.is_finite() && chi2_limit.is_finite();
    let same = (decidable || without_error > 0)
        .then(|| without_error == 0 && slope_z.abs() <= slope_limit && chi2 <= chi2_limit);
    Ok(BothStarts {
        species: letter.into(),
        homogeneous_from: h.t_start,
        graded_from: g.t_start,
        sets,
        quantities,
        slabs_used,
        slabs_differing_without_error: without_error,
        slabs,
        chi2,
        chi2_limit,
        max_abs_z,
        slope_z,
        slope_limit,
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
            "\nMid-layer slopes: |z| = {:.2} against the bound {:.2}. φ_{}/φ over {} of {} shared dense slabs (both_starts.csv; the others without a finite z, {} of them differing without errors): χ² = {:.1} against the bound {:.1}; the largest slab |z| {:.2}. Sets: {} (homogeneous), {} (graded).",
            self.slope_z.abs(),
            self.slope_limit,
            self.species,
            self.slabs_used,
            self.slabs.len(),
            self.slabs_differing_without_error,
            self.chi2,
            self.chi2_limit,
            self.max_abs_z,
            self.sets[0],
            self.sets[1]
        );
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::mid_slope::MidSlope;
    use crate::support::rng::Rng;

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
        // against the straight profile of the homogeneous start
        let cmp = |g: &ProfileSummary, gt: &CsvTable| {
            compare(&h, &table(lin, 0.002), g, gt, "B").unwrap()
        };
        let b = cmp(&summary(0.036, 0.004, 9000.0), &table(wiggle, 0.002));
        assert_eq!(b.slabs.len(), 6, "centres 2.5 … 7.5 lie in [2, 8]");
        assert_eq!(b.slabs[0].y_above_base, 1.5);
        assert!((b.slabs[0].z.abs() - 1e-3 / (2.0f64.sqrt() * 0.002)).abs() < 1e-9);
        assert_eq!(b.same, Some(true), "{}", b.markdown());
        assert_eq!((b.homogeneous_from, b.graded_from), (7774.5, 9000.0));

        let shifted = |y: f64| lin(y) + 5.0 * 2.0f64.sqrt() * 0.002;
        let b = cmp(&summary(0.037, 0.004, 9000.0), &table(shifted, 0.002));
        assert!((b.chi2 - 6.0 * 25.0).abs() < 1e-6 && b.chi2 > b.chi2_limit);
        assert_eq!(b.same, Some(false));

        let steeper = summary(0.037 + 10.0 * 2.0f64.sqrt() * 0.004, 0.004, 9000.0);
        let b = cmp(&steeper, &table(lin, 0.002));
        assert!((b.slope_z - 10.0).abs() < 1e-9 && b.slope_limit < 10.0);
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

    /// The simulated bound: with many sets it is the normal one (|z| ≤ 3 for one value), with
    /// 4 sets per run far wider (z is then close to a Student t of 6 degrees of freedom).
    #[test]
    fn the_null_bound_widens_with_few_sets() {
        let many = null_bound(&[1.0], [2000, 2000]).sqrt();
        assert!((many - 3.0).abs() < 0.2, "{many}");
        let few = null_bound(&[1.0], [4, 4]).sqrt();
        assert!(few > 4.0 && few < 8.0, "{few}");
        let six = null_bound(&[1.0; 6], [4, 4]);
        assert!(
            six > 6.0 + 3.0 * 12f64.sqrt(),
            "{six}: above the normal bound"
        );
        assert!(null_bound(&[1.0], [1, 4]).is_nan());
    }

    /// Two runs of one flow, 4 sets each, 6 dense slabs and the slope: "the same" in all but
    /// about 0.5 % of comparisons (two tests at 0.27 %; at most 3 of 60 allowed). The normal
    /// bound n + 3√(2n) with |z| ≤ 3 calls about one in ten of them different.
    #[test]
    fn two_runs_of_one_flow_are_called_the_same() {
        let mut rng = Rng::new(21);
        let mut run = |t_start: f64| {
            let sets: Vec<[f64; 7]> = (0..4)
                .map(|_| std::array::from_fn(|_| 0.01 * rng.normal()))
                .collect();
            let col = |k: usize| Stat::of(&sets.iter().map(|v| v[k]).collect::<Vec<_>>());
            let slope = col(6);
            let mut csv = String::from("y_mid [d],conc_B [-],conc_B_err [-]\n");
            for k in 0..10 {
                let c = if (2..8).contains(&k) {
                    col(k - 2)
                } else {
                    Stat {
                        mean: 0.4,
                        err: 0.01,
                    }
                };
                let _ = writeln!(csv, "{},{},{}", 0.5 + k as f64, 0.4 + c.mean, c.err);
            }
            (
                summary(0.03 + slope.mean, slope.err, t_start),
                CsvTable::parse(&csv).unwrap(),
            )
        };
        let mut different = 0;
        for _ in 0..60 {
            let (h, ht) = run(0.0);
            let (g, gt) = run(9000.0);
            let b = compare(&h, &ht, &g, &gt, "B").unwrap();
            assert_eq!(b.slabs_used, 6);
            if b.same == Some(false) {
                different += 1;
            }
        }
        assert!(different <= 3, "{different} of 60 called different");
    }

    /// A slab without errors whose values differ makes the profiles differ; one whose values
    /// agree is left out of χ².
    #[test]
    fn a_slab_without_errors_that_differs_is_a_difference() {
        let h = summary(0.03, 0.01, 0.0);
        let exact = |c: f64| {
            CsvTable::parse(&format!(
                "y_mid [d],conc_B [-],conc_B_err [-]\n2.5,0.4,0.01\n3.5,{c},0\n4.5,0.5,0.01\n"
            ))
            .unwrap()
        };
        let b = compare(&h, &exact(0.45), &h, &exact(0.46), "B").unwrap();
        assert_eq!((b.slabs_used, b.slabs_differing_without_error), (2, 1));
        assert_eq!(b.same, Some(false));
        let b = compare(&h, &exact(0.45), &h, &exact(0.45), "B").unwrap();
        assert_eq!((b.slabs_used, b.slabs_differing_without_error), (2, 0));
        assert_eq!(b.same, Some(true));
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
