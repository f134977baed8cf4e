//! Flow-state guards for a run's time series: has the flow **arrested**, and from when is it
//! **steady**?
//!
//! - **Arrest** ([`arrest_time`]): the kinetic energy per body falls below `ke_per_body` and the
//!   mean streamwise velocity below `vx`, and both stay there for `hold` time units. The defaults,
//!   10⁻⁶ mgd per body (an r.m.s. speed of 1.4 × 10⁻³ √(gd)) and 10⁻³ √(gd), are three orders of
//!   magnitude below the slowest flow of the paper's study (mean v_x ≳ 1 √(gd) in every steady
//!   profile), and far above what a static pile keeps (the thin EV2 run that stopped fell to
//!   10⁻¹⁶ mgd in all): a flowing layer never meets them, a stopped one meets them within a few
//!   time units of stopping.
//! - **Steadiness** ([`steady_time`]): at time t, two consecutive windows [t − 2w, t − w) and
//!   [t − w, t] are compared signal by signal (kinetic energy, mean v_x, flow height δ, the
//!   species' centroid heights y_G). Each window is cut into `blocks` blocks; the window's mean
//!   has the standard error s/√blocks of its block means (blocks of w/blocks time units, longer
//!   than the flow's correlation times, so the block means are nearly independent). The flow is
//!   steady at the first t where, for every signal, (1) the two means agree within `z` combined
//!   standard errors and (2) the straight line through all 2·blocks block means changes by less
//!   than `z` of its standard errors over the 2w (a drift inflates the block means' spread and
//!   could hide in test 1; test 2 sees it). Either passes within `rel_floor` of the mean, for
//!   signals with no measurable noise. It is steady *from* t − 2w: both windows then hold the
//!   same state.
//!
//! Both work on any sampled series (the thermo and frame series of a run, or a recorded CSV), so
//! a study can stop a run-in once steady, and a fit can leave out an arrested tail.

/// Named signals sampled at common times.
#[derive(Clone, Debug, Default)]
pub struct Series {
    /// Signal names (outputs and messages).
    pub names: Vec<String>,
    /// Sample times [√(d/g)], increasing.
    pub t: Vec<f64>,
    /// `values[s][k]`: signal `s` at `t[k]`.
    pub values: Vec<Vec<f64>>,
}

impl Series {
    /// An empty series of these signals.
    pub fn new(names: &[&str]) -> Series {
        Series {
            names: names.iter().map(|s| s.to_string()).collect(),
            t: Vec::new(),
            values: vec![Vec::new(); names.len()],
        }
    }

    /// Append one sample (one value per signal).
    pub fn push(&mut self, t: f64, values: &[f64]) {
        assert_eq!(values.len(), self.names.len(), "one value per signal");
        self.t.push(t);
        for (v, &x) in self.values.iter_mut().zip(values) {
            v.push(x);
        }
    }

    /// The values of the signal called `name`.
    pub fn signal(&self, name: &str) -> Option<&[f64]> {
        let k = self.names.iter().position(|n| n == name)?;
        Some(&self.values[k])
    }
}

/// Thresholds of the arrest test (see the module doc for the defaults' reasons).
#[derive(Clone, Debug, PartialEq)]
pub struct ArrestSettings {
    /// Kinetic energy per mobile body [mgd]. Default 1e-6.
    pub ke_per_body: f64,
    /// Mean streamwise velocity [√(gd)]. Default 1e-3.
    pub vx: f64,
    /// How long both must stay below [√(d/g)]. Default 5.
    pub hold: f64,
}

impl Default for ArrestSettings {
    fn default() -> Self {
        ArrestSettings {
            ke_per_body: 1e-6,
            vx: 1e-3,
            hold: 5.0,
        }
    }
}

/// The time from which the flow is arrested: the first sample from which the total kinetic
/// energy `ke` (of `n_bodies` bodies) and |mean v_x| (`vx`, if given) stay below the thresholds to
/// the end of the series, for at least `hold`. `None`: not arrested.
pub fn arrest_time(
    t: &[f64],
    ke: &[f64],
    vx: Option<&[f64]>,
    n_bodies: usize,
    s: &ArrestSettings,
) -> Option<f64> {
    let n = t
        .len()
        .min(ke.len())
        .min(vx.map_or(usize::MAX, <[f64]>::len));
    let t = &t[..n];
    let still = |k: usize| {
        ke[k] <= s.ke_per_body * n_bodies as f64 && vx.is_none_or(|v| v[k].abs() <= s.vx)
    };
    // the start of the still tail
    let mut start = None;
    for k in (0..t.len()).rev() {
        if !still(k) {
            break;
        }
        start = Some(k);
    }
    let k = start?;
    (t[t.len() - 1] - t[k] >= s.hold).then_some(t[k])
}

/// Settings of the steadiness test.
#[derive(Clone, Debug, PartialEq)]
pub struct SteadinessSettings {
    /// Window length w [√(d/g)]. Default 100.
    pub window: f64,
    /// Blocks per window for the standard errors. Default 5.
    pub blocks: usize,
    /// Agreement within this many combined standard errors. Default 3.
    pub z: f64,
    /// Agreement within this fraction of |mean| always counts (noise-free signals). Default 1e-3.
    pub rel_floor: f64,
}

impl Default for SteadinessSettings {
    fn default() -> Self {
        SteadinessSettings {
            window: 100.0,
            blocks: 5,
            z: 3.0,
            rel_floor: 1e-3,
        }
    }
}

/// One signal's two windows at a check: their means and standard errors, and the change over
/// both of the line through their block means with its standard error.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WindowPair {
    pub name: String,
    // a signal with no value (δ of an empty layer, y_G of an absent species) is NaN, which
    // JSON writes as null: read back as NaN
    #[serde(deserialize_with = "nan_if_null")]
    pub mean_first: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub se_first: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub mean_second: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub se_second: f64,
    /// Change of the trend line over the two windows (recorded since session 15; NaN in a
    /// verdict written before).
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub trend_change: f64,
    #[serde(default = "nan", deserialize_with = "nan_if_null")]
    pub trend_change_se: f64,
    /// Both tests pass for this signal.
    #[serde(default = "yes")]
    pub agrees: bool,
}

fn yes() -> bool {
    true
}

fn nan() -> f64 {
    f64::NAN
}

/// A number, or null (how serde_json writes NaN) as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    use serde::Deserialize;
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

impl WindowPair {
    /// The comparison in words, e.g. `yG_B 18.0100 ± 2.00e-2 → 18.2100 ± 2.00e-2, trend
    /// +3.000e-1 ± 5.00e-2 (differs)`.
    pub fn describe(&self) -> String {
        format!(
            "{} {:.4} ± {:.2e} → {:.4} ± {:.2e}, trend {:+.3e} ± {:.2e}{}",
            self.name,
            self.mean_first,
            self.se_first,
            self.mean_second,
            self.se_second,
            self.trend_change,
            self.trend_change_se,
            if self.agrees { "" } else { " (differs)" }
        )
    }
}

/// When the series became steady, and the windows that showed it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SteadyVerdict {
    /// Start of the first of the two agreeing windows [√(d/g)]: steady from here.
    pub steady_from: f64,
    /// End of the second window: the time at which steadiness was known.
    pub reached_at: f64,
    pub signals: Vec<WindowPair>,
}

/// The means of `blocks` equal blocks of `v`.
fn block_means(v: &[f64], blocks: usize) -> Option<Vec<f64>> {
    let n = v.len();
    if n < blocks || blocks < 2 {
        return None;
    }
    Some(
        (0..blocks)
            .map(|b| {
                let (lo, hi) = (b * n / blocks, (b + 1) * n / blocks);
                v[lo..hi].iter().sum::<f64>() / (hi - lo) as f64
            })
            .collect(),
    )
}

/// Mean and standard error of `v` from `blocks` equal blocks.
pub fn block_mean_se(v: &[f64], blocks: usize) -> Option<(f64, f64)> {
    let means = block_means(v, blocks)?;
    let m = means.iter().sum::<f64>() / blocks as f64;
    let var = means.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (blocks - 1) as f64;
    Some((m, (var / blocks as f64).sqrt()))
}

/// The first time at which the series is steady (see the module doc), or `None`.
pub fn steady_time(series: &Series, s: &SteadinessSettings) -> Option<SteadyVerdict> {
    steady_time_after(series, s, f64::NEG_INFINITY)
}

/// The first time t ≥ `t_min` at which the series is steady: what a steady stage's guard,
/// which checks from its shortest run-in `t_min` on, finds in its journal.
pub fn steady_time_after(
    series: &Series,
    s: &SteadinessSettings,
    t_min: f64,
) -> Option<SteadyVerdict> {
    let t = &series.t;
    let first_t = *t.first()?;
    let mut a = 0; // first sample of window 1
    let mut b = 0; // first sample of window 2
    for end in 0..t.len() {
        let t_end = t[end];
        if t_end - first_t < 2.0 * s.window || t_end < t_min {
            continue;
        }
        while t[a] < t_end - 2.0 * s.window {
            a += 1;
        }
        while t[b] < t_end - s.window {
            b += 1;
        }
        if let Some(v) = compare_windows(series, (a, b, end + 1), s) {
            return Some(SteadyVerdict {
                steady_from: t[a],
                reached_at: t_end,
                signals: v,
            });
        }
    }
    None
}

/// The arrest and steadiness tests in words, as written into the outputs.
pub fn describe(a: &ArrestSettings, s: &SteadinessSettings) -> String {
    format!(
        "arrest: kinetic energy below {:e} mgd per body and |mean v_x| below {:e} sqrt(gd) for {} time units; steady: two consecutive windows of {} time units ({} blocks each) agree for every signal within {} combined standard errors of their block means, and the line through the block means changes by less than {} of its standard errors (or within {} of the mean)",
        a.ke_per_body, a.vx, a.hold, s.window, s.blocks, s.z, s.z, s.rel_floor
    )
}

/// The steadiness test for the two windows that end at the latest sample only: what
/// [`steady_time`] finds when it is called after every new sample, at O(window) cost (a run
/// checks it as it goes).
pub fn steady_at_end(series: &Series, s: &SteadinessSettings) -> Option<SteadyVerdict> {
    let (a, b, c) = last_windows(series, s)?;
    compare_windows(series, (a, b, c), s).map(|v| SteadyVerdict {
        steady_from: series.t[a],
        reached_at: series.t[c - 1],
        signals: v,
    })
}

/// The sample ranges `[a, b)` and `[b, c)` of the two windows that end at the latest sample,
/// or `None` while the series spans less than two windows.
fn last_windows(series: &Series, s: &SteadinessSettings) -> Option<(usize, usize, usize)> {
    let t = &series.t;
    let (&first_t, &t_end) = (t.first()?, t.last()?);
    if t_end - first_t < 2.0 * s.window {
        return None;
    }
    let a = t.partition_point(|&x| x < t_end - 2.0 * s.window);
    let b = t.partition_point(|&x| x < t_end - s.window);
    Some((a, b, t.len()))
}

/// The change over the span of the straight line through the block means `y` at times `x`, and
/// its standard error.
fn line_change(x: &[f64], y: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
    let sxx: f64 = x.iter().map(|v| (v - mx) * (v - mx)).sum();
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let slope = sxy / sxx;
    let rss: f64 = x
        .iter()
        .zip(y)
        .map(|(a, b)| {
            let r = b - my - slope * (a - mx);
            r * r
        })
        .sum();
    let se = (rss / (n - 2.0) / sxx).sqrt();
    let span = x[x.len() - 1] - x[0];
    (slope * span, se * span)
}

/// Every signal's windows `[a, b)` and `[b, c)` agree: their pairs, else `None` (at the first
/// signal that does not).
fn compare_windows(
    series: &Series,
    (a, b, c): (usize, usize, usize),
    s: &SteadinessSettings,
) -> Option<Vec<WindowPair>> {
    let mut out = Vec::with_capacity(series.names.len());
    for k in 0..series.names.len() {
        let pair = compare_signal(series, k, (a, b, c), s)?;
        if !pair.agrees {
            return None;
        }
        out.push(pair);
    }
    Some(out)
}

/// The steadiness test of the two windows that end at the latest sample, signal by signal,
/// whether they agree or not: how far from steady a run still is. `None` while the series is
/// shorter than two windows (or a window has fewer samples than blocks).
pub fn window_check(series: &Series, s: &SteadinessSettings) -> Option<Vec<WindowPair>> {
    let w = last_windows(series, s)?;
    (0..series.names.len())
        .map(|k| compare_signal(series, k, w, s))
        .collect()
}

/// Signal `k`'s windows `[a, b)` and `[b, c)`: the two tests of the module doc.
fn compare_signal(
    series: &Series,
    k: usize,
    (a, b, c): (usize, usize, usize),
    s: &SteadinessSettings,
) -> Option<WindowPair> {
    let v = &series.values[k];
    let (m1, e1) = block_mean_se(&v[a..b], s.blocks)?;
    let (m2, e2) = block_mean_se(&v[b..c], s.blocks)?;
    // the trend through both windows' block means
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for (lo, hi) in [(a, b), (b, c)] {
        let means = block_means(&v[lo..hi], s.blocks)?;
        let n = hi - lo;
        for (q, m) in means.into_iter().enumerate() {
            let (l, h) = (lo + q * n / s.blocks, lo + (q + 1) * n / s.blocks);
            x.push(0.5 * (series.t[l] + series.t[h - 1]));
            y.push(m);
        }
    }
    let (change, se) = line_change(&x, &y);
    let floor = s.rel_floor * m1.abs().max(m2.abs());
    let finite = m1.is_finite() && m2.is_finite() && change.is_finite() && se.is_finite();
    let agrees = finite
        && (m2 - m1).abs() <= (s.z * (e1 * e1 + e2 * e2).sqrt()).max(floor)
        && change.abs() <= (s.z * se).max(floor);
    Some(WindowPair {
        name: series.names[k].clone(),
        mean_first: m1,
        se_first: e1,
        mean_second: m2,
        se_second: e2,
        trend_change: change,
        trend_change_se: se,
        agrees,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::support::rng::Rng;

    /// A series of f(t) + noise of amplitude `noise`, sampled every `dt` up to `t_end`.
    fn synthetic(f: impl Fn(f64) -> f64, noise: f64, dt: f64, t_end: f64, seed: u64) -> Series {
        let mut rng = Rng::new(seed);
        let mut s = Series::new(&["q"]);
        let mut t = 0.0;
        while t <= t_end {
            s.push(t, &[f(t) + noise * rng.range(-1.0, 1.0)]);
            t += dt;
        }
        s
    }

    /// Checking after every sample with [`steady_at_end`] finds the same first time as
    /// [`steady_time`] on the whole series.
    #[test]
    fn checking_as_it_goes_finds_the_same_time() {
        let full = synthetic(|t| 3.0 + 2.0 * (-t / 150.0).exp(), 0.2, 0.5, 1500.0, 3);
        let want = steady_time(&full, &SteadinessSettings::default()).expect("steady");
        let mut s = Series::new(&["q"]);
        let mut got = None;
        for (k, &t) in full.t.iter().enumerate() {
            s.push(t, &[full.values[0][k]]);
            if let Some(v) = steady_at_end(&s, &SteadinessSettings::default()) {
                got = Some(v);
                break;
            }
        }
        assert_eq!(got, Some(want));
    }

    #[test]
    fn a_noisy_constant_is_steady_after_two_windows() {
        for seed in 1..20 {
            let s = synthetic(|_| 3.0, 0.3, 0.5, 1000.0, seed);
            let v = steady_time(&s, &SteadinessSettings::default()).expect("steady");
            assert!(v.reached_at <= 260.0, "seed {seed}: {v:?}");
            assert_eq!(v.steady_from, v.reached_at - 200.0);
        }
    }

    #[test]
    fn a_linear_drift_above_the_noise_is_never_steady() {
        // 0.02 per time unit: 2 per window, against a noise of 0.3 (a window's SE ~ 0.01)
        let s = synthetic(|t| 3.0 + 0.002 * t, 0.3, 0.5, 3000.0, 7);
        let v = steady_time(&s, &SteadinessSettings::default());
        assert!(v.is_none(), "{v:?}");
    }

    /// A check with a signal that has no value (NaN, written as null) reads back, and a
    /// verdict written before the trend was recorded reads with NaN trends.
    #[test]
    fn window_pairs_read_back_with_nan_and_from_old_files() {
        let p = WindowPair {
            name: "delta".into(),
            mean_first: f64::NAN,
            se_first: 0.1,
            mean_second: 1.0,
            se_second: f64::NAN,
            trend_change: f64::NAN,
            trend_change_se: 0.2,
            agrees: false,
        };
        let text = serde_json::to_string(&p).unwrap();
        assert!(text.contains("null"), "{text}");
        let q: WindowPair = serde_json::from_str(&text).unwrap();
        assert!(q.mean_first.is_nan() && q.se_second.is_nan() && q.trend_change.is_nan());
        assert_eq!((q.se_first, q.trend_change_se, q.agrees), (0.1, 0.2, false));
        let old = r#"{"name": "vx", "mean_first": 5.5, "se_first": 0.01, "mean_second": 5.51, "se_second": 0.01}"#;
        let o: WindowPair = serde_json::from_str(old).unwrap();
        assert!(o.agrees && o.trend_change.is_nan() && o.mean_second == 5.51);
    }

    /// The check of the last two windows says how far from steady a drifting series is: the
    /// trend over both windows is the drift, and the signal is marked as differing; a steady
    /// series' check is the verdict's windows.
    #[test]
    fn the_last_check_measures_the_drift() {
        let st = SteadinessSettings::default();
        let s = synthetic(|t| 3.0 + 0.002 * t, 0.3, 0.5, 3000.0, 7);
        let c = window_check(&s, &st).expect("two windows");
        assert!(!c[0].agrees);
        // 0.002 per time unit over 2w = 200 (the line runs between the first and last block
        // centres, 180 apart)
        assert!((c[0].trend_change - 0.36).abs() < 0.1, "{:?}", c[0]);
        assert!(
            (c[0].mean_second - c[0].mean_first - 0.2).abs() < 0.08,
            "{:?}",
            c[0]
        );
        assert!(c[0].describe().contains("(differs)"));
        // (a 3-SE test now and then calls a flat realisation unsteady: take the first steady)
        let flat = (1..10)
            .map(|seed| synthetic(|_| 3.0, 0.3, 0.5, 3000.0, seed))
            .find(|f| steady_at_end(f, &st).is_some())
            .expect("a steady realisation");
        let c = window_check(&flat, &st).expect("two windows");
        assert!(c[0].agrees, "{:?}", c[0]);
        assert_eq!(steady_at_end(&flat, &st).map(|v| v.signals), Some(c));
        let short = synthetic(|_| 3.0, 0.3, 0.5, 150.0, 7);
        assert_eq!(window_check(&short, &st), None);
    }

    #[test]
    fn an_exponential_approach_is_steady_only_once_its_drift_is_within_the_noise() {
        // y = 10 − 5 e^{−t/τ} with uniform noise ±0.05: consecutive windows' means differ by
        // ≈ 1.4 e^{−t/τ}, the tolerance is ≈ 0.01 (3 combined SE, and the 1e-3 floor), so the
        // two agree only from t ≈ 5τ on
        let tau = 300.0;
        let s = synthetic(|t| 10.0 - 5.0 * (-t / tau).exp(), 0.05, 0.5, 6000.0, 3);
        let v = steady_time(&s, &SteadinessSettings::default()).expect("steady in the end");
        assert!(v.reached_at > 4.0 * tau, "declared steady too early: {v:?}");
        // and the drift left at that time is within the noise
        let drift = 5.0 * (-(v.steady_from) / tau).exp();
        assert!(drift < 0.1, "{drift}");
    }

    #[test]
    fn every_signal_must_agree() {
        let mut s = Series::new(&["flat", "drifting"]);
        for k in 0..4000 {
            let t = k as f64 * 0.5;
            s.push(t, &[1.0 + 0.01 * ((k % 7) as f64 - 3.0), 1.0 + 0.001 * t]);
        }
        assert!(steady_time(&s, &SteadinessSettings::default()).is_none());
    }

    /// The reduced-scale SS4 study of `examples/` (δ ≈ 12): its old detector declared it steady
    /// at t = 47 while y_G drifted for another 2000 time units. The windows' test does not.
    #[test]
    fn the_thin_ss4_series_is_not_steady_while_its_centroids_drift() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/examples/study-SS4/report/dynamics_centroids.csv"
        );
        let text = std::fs::read_to_string(path).unwrap();
        let mut s = Series::new(&["kinetic_energy", "yG_A", "yG_B"]);
        for line in text.lines().skip(1) {
            let c: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
            s.push(c[0], &[c[2], c[3], c[5]]);
        }
        let v = steady_time(&s, &SteadinessSettings::default());
        let when = v.as_ref().map_or(f64::INFINITY, |v| v.steady_from);
        eprintln!("thin SS4: steady from t = {when}");
        assert!(when > 1000.0, "steady from {when}: {v:?}");
    }

    #[test]
    fn arrest_is_found_where_the_flow_stops_and_not_in_a_flow() {
        let t: Vec<f64> = (0..2000).map(|k| k as f64).collect();
        // flowing with KE ~ 3 until t = 1790, then decaying to 1e-16 within a few time units
        let ke: Vec<f64> = t
            .iter()
            .map(|&t| {
                if t < 1790.0 {
                    3.0
                } else {
                    3.0 * (-(t - 1790.0) * 8.0).exp() + 1e-16
                }
            })
            .collect();
        let vx: Vec<f64> = ke.iter().map(|k| k.sqrt()).collect();
        let s = ArrestSettings::default();
        let at = arrest_time(&t, &ke, Some(&vx), 300, &s).expect("arrested");
        assert!((1790.0..1800.0).contains(&at), "{at}");
        // a flowing series, and one that stopped only at its very end (shorter than `hold`)
        assert_eq!(arrest_time(&t, &vec![3.0; 2000], None, 300, &s), None);
        let mut late = vec![3.0; 2000];
        late[1998] = 0.0;
        late[1999] = 0.0;
        assert_eq!(arrest_time(&t, &late, None, 300, &s), None);
    }
}
