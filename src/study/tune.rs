//! Angle tuning (`granflow tune`): the chute inclination β [degrees] at which a short steady run
//! reaches a target bulk response, found by root finding instead of the paper's trial and error.
//!
//! - [`find_angle`]: a generic, deterministic root finder of g(β) = measure(β) − target, for a
//!   response assumed monotone in β but noisy. Both bracket ends are measured first; if they do
//!   not bracket the target the search stops with [`TuneError::NotBracketed`], which reports both
//!   measured values (the bracket is never widened by guessing). Inside the bracket it takes
//!   Illinois regula-falsi steps (a false-position step whose stale end has its g halved when the
//!   same end is kept twice), safeguarded to stay inside the bracket. It stops when |g| ≤ `tol`
//!   (absolute tolerance on the response; [`StopReason::Converged`]), when the bracket is
//!   narrower than the angle tolerance ([`StopReason::BracketNarrow`], default
//!   [`ANGLE_TOL_DEG`]), or after `max_runs` measurements ([`StopReason::MaxRuns`]).
//! - [`tune`]: the real response. Trial NN sets `chute.angle_deg = β`, the short duration, the
//!   averaging start, turns the recording and every consumer but the profiles off, runs in
//!   `OUT/trial-NN/` exactly as `granflow run` does and reads `analysis/profiles.json` (and, for
//!   [`Target::StressGradientRatio`], `analysis/profiles.csv`). A complete trial (status.json
//!   complete, profiles.json present, the same configuration) is reused, so an interrupted tune
//!   resumes; an incomplete one is removed and run again. `OUT/tune.json` ([`TuneReport`]) and
//!   `OUT/tune.csv` are written at the start, after every trial and at the end.

// Units are written in brackets ("[d]", "[deg]"), which rustdoc would read as links.
#![allow(rustdoc::broken_intra_doc_links)]

use crate::analysis::common::nan_null;
use crate::analysis::fit::linear_fit;
use crate::analysis::profiles::ProfileSummary;
use crate::config::{Config, ConfigError};
use crate::runner::publish::{self, FramePublisher};
use crate::runner::run::{self, RunError, RunOptions, RunStatus};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Instant;

/// The default angle tolerance: the search stops when the bracket is narrower [degrees].
pub const ANGLE_TOL_DEG: f64 = 0.05;

/// A trial whose final kinetic energy per mobile body is below this has stopped flowing [mgd].
pub const STOPPED_KE_PER_BODY: f64 = 1e-3;

/// Errors of the angle search and of its trials.
#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    /// A setting outside its range.
    #[error("tune: {0}")]
    Invalid(String),
    /// The responses at the bracket ends lie on the same side of the target.
    #[error(
        "the bracket [{lo}, {hi}] deg does not bracket the target {target}: the response is {value_lo} at {lo} deg and {value_hi} at {hi} deg; {hint}"
    )]
    NotBracketed {
        /// The target response.
        target: f64,
        /// Lower angle [degrees].
        lo: f64,
        /// Response measured at `lo`.
        value_lo: f64,
        /// Upper angle [degrees].
        hi: f64,
        /// Response measured at `hi`.
        value_hi: f64,
        /// Which way to move the bracket (for an increasing response).
        hint: String,
        /// Every trial made (the two ends).
        trials: Vec<Trial>,
    },
    /// A measurement returned a non-finite value.
    #[error("the response at {angle_deg} deg is not a number ({value})")]
    NotFinite {
        /// Angle [degrees].
        angle_deg: f64,
        /// The value returned.
        value: f64,
    },
    /// The run of a trial failed.
    #[error("{trial} (beta = {angle_deg} deg): the run failed: {source}")]
    Run {
        /// The trial directory name, e.g. "trial-03".
        trial: String,
        /// Angle [degrees].
        angle_deg: f64,
        /// What failed.
        source: RunError,
    },
    /// The flow of a trial stopped (or never started).
    #[error("{trial} (beta = {angle_deg} deg): the flow stopped (final kinetic energy {ke_per_body:.3e} mgd per body); raise the lower end of --bracket")]
    Stopped {
        /// The trial directory name.
        trial: String,
        /// Angle [degrees].
        angle_deg: f64,
        /// Final kinetic energy per mobile body [mgd].
        ke_per_body: f64,
    },
    /// A trial's outputs could not be read or give no value.
    #[error("{trial} (beta = {angle_deg} deg): {msg}")]
    Trial {
        /// The trial directory name.
        trial: String,
        /// Angle [degrees].
        angle_deg: f64,
        /// What is wrong.
        msg: String,
    },
    /// The output directory cannot be used.
    #[error("tune output {path}: {msg}")]
    Output {
        /// The path.
        path: String,
        /// What is wrong.
        msg: String,
    },
    /// The base configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
}

fn out_err(p: &Path, msg: impl fmt::Display) -> TuneError {
    TuneError::Output {
        path: p.display().to_string(),
        msg: msg.to_string(),
    }
}

/// The bulk response that is tuned.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Target {
    /// Depth-averaged μ = |τ_xy|/P over the dense region (`mu.mean` of profiles.json) [-].
    Mu,
    /// Depth-averaged inertial number I over the dense region (`inertial_number.mean`) [-].
    InertialNumber,
    /// d|τ_xy|/dy ÷ dP/dy from straight-line fits over the dense region of the per-slab
    /// columns `tau_xy` and `P` of profiles.csv [-].
    StressGradientRatio,
}

impl Target {
    /// The name on the command line and in the outputs.
    pub fn as_str(self) -> &'static str {
        match self {
            Target::Mu => "mu",
            Target::InertialNumber => "inertial-number",
            Target::StressGradientRatio => "stress-gradient-ratio",
        }
    }
}

impl fmt::Display for Target {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Target {
    type Err = String;
    fn from_str(s: &str) -> Result<Target, String> {
        match s {
            "mu" => Ok(Target::Mu),
            "inertial-number" => Ok(Target::InertialNumber),
            "stress-gradient-ratio" => Ok(Target::StressGradientRatio),
            _ => Err(format!(
                "unknown target {s:?}: expected mu, inertial-number or stress-gradient-ratio"
            )),
        }
    }
}

/// One measurement.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    /// Inclination β [degrees].
    pub angle_deg: f64,
    /// Response measured at β [-].
    pub value: f64,
}

/// Why the search stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// |value − target| ≤ tol.
    Converged,
    /// The bracket became narrower than the angle tolerance.
    BracketNarrow,
    /// `max_runs` measurements were made.
    MaxRuns,
    /// Still searching (a partial `tune.json`).
    InProgress,
    /// The search ended with an error (see `error` in `tune.json`).
    Failed,
}

impl StopReason {
    /// The name in `tune.json`.
    pub fn as_str(self) -> &'static str {
        match self {
            StopReason::Converged => "converged",
            StopReason::BracketNarrow => "bracket_narrow",
            StopReason::MaxRuns => "max_runs",
            StopReason::InProgress => "in_progress",
            StopReason::Failed => "failed",
        }
    }
}

/// The result of a search.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TuneResult {
    /// The trial angle whose response is closest to the target [degrees] (null if no trial).
    #[serde(with = "nan_null")]
    pub angle_deg: f64,
    /// The response reached at `angle_deg` [-].
    #[serde(with = "nan_null")]
    pub value: f64,
    /// The target response [-].
    pub target: f64,
    /// |value − target| ≤ tol.
    pub converged: bool,
    /// Why the search stopped.
    pub stop: StopReason,
    /// Every trial, in order.
    pub trials: Vec<Trial>,
    /// Number of measurements (trials) made.
    pub runs: usize,
    /// The last bracket [lo, hi] known to hold the target [degrees] (None before both ends are
    /// measured).
    pub bracket: Option<[f64; 2]>,
}

impl TuneResult {
    /// The result of `trials`: the best trial is the one closest to the target (the last of
    /// equals, the nearest the final bracket).
    pub fn from_trials(target: f64, tol: f64, trials: Vec<Trial>, stop: StopReason) -> TuneResult {
        let best = trials.iter().fold(None::<Trial>, |b, t| match b {
            Some(b) if (b.value - target).abs() < (t.value - target).abs() => Some(b),
            _ => Some(*t),
        });
        let (angle_deg, value) = best.map_or((f64::NAN, f64::NAN), |b| (b.angle_deg, b.value));
        TuneResult {
            angle_deg,
            value,
            target,
            converged: (value - target).abs() <= tol,
            stop,
            runs: trials.len(),
            trials,
            bracket: None,
        }
    }
}

/// [`find_angle_with`] with the default angle tolerance [`ANGLE_TOL_DEG`].
pub fn find_angle(
    target: f64,
    bracket: (f64, f64),
    tol: f64,
    max_runs: usize,
    measure: impl FnMut(f64) -> Result<f64, TuneError>,
) -> Result<TuneResult, TuneError> {
    find_angle_with(target, bracket, tol, ANGLE_TOL_DEG, max_runs, measure)
}

/// Checks the search settings: finite target, `lo < hi` in (−90, 90) [degrees], `tol > 0`,
/// `angle_tol > 0` [degrees], `max_runs ≥ 2`.
pub fn check_search(
    target: f64,
    bracket: (f64, f64),
    tol: f64,
    angle_tol: f64,
    max_runs: usize,
) -> Result<(), TuneError> {
    let (lo, hi) = bracket;
    if !target.is_finite() {
        return Err(TuneError::Invalid(format!(
            "target value {target} is not finite"
        )));
    }
    if !(lo.is_finite() && hi.is_finite() && lo < hi && lo > -90.0 && hi < 90.0) {
        return Err(TuneError::Invalid(format!(
            "bracket [{lo}, {hi}] deg: need -90 < lo < hi < 90"
        )));
    }
    if !(tol.is_finite() && tol > 0.0) {
        return Err(TuneError::Invalid(format!("tol {tol}: need > 0")));
    }
    if !(angle_tol.is_finite() && angle_tol > 0.0) {
        return Err(TuneError::Invalid(format!(
            "angle tolerance {angle_tol}: need > 0"
        )));
    }
    if max_runs < 2 {
        return Err(TuneError::Invalid(format!(
            "max runs {max_runs}: need at least 2 (the bracket ends)"
        )));
    }
    Ok(())
}

/// Measures the response at `beta` [degrees], records the trial and returns g(β) =
/// measure(β) − target; a non-finite response is [`TuneError::NotFinite`].
fn measure_offset(
    measure: &mut impl FnMut(f64) -> Result<f64, TuneError>,
    target: f64,
    beta: f64,
    trials: &mut Vec<Trial>,
) -> Result<f64, TuneError> {
    let v = measure(beta)?;
    if !v.is_finite() {
        return Err(TuneError::NotFinite {
            angle_deg: beta,
            value: v,
        });
    }
    trials.push(Trial {
        angle_deg: beta,
        value: v,
    });
    Ok(v - target)
}

/// The error for bracket ends `(a, g(a))`, `(b, g(b))` [degrees, -] on the same side of the
/// target, with the hint which way to move the bracket (for an increasing response).
fn not_bracketed(
    target: f64,
    (a, fa): (f64, f64),
    (b, fb): (f64, f64),
    trials: Vec<Trial>,
) -> TuneError {
    let hint = if fa < 0.0 {
        "the response is below the target at both ends: move the bracket to larger angles"
    } else {
        "the response is above the target at both ends: move the bracket to smaller angles"
    };
    TuneError::NotBracketed {
        target,
        lo: a,
        value_lo: fa + target,
        hi: b,
        value_hi: fb + target,
        hint: hint.to_string(),
        trials,
    }
}

/// The Illinois regula-falsi bracket [a, b] [degrees] with g(a), g(b) of opposite signs.
struct IllinoisBracket {
    /// Lower end [degrees].
    a: f64,
    /// Upper end [degrees].
    b: f64,
    /// g at `a` (halved while `a` is stale).
    fa: f64,
    /// g at `b` (halved while `b` is stale).
    fb: f64,
    /// The end replaced last (−1: b, +1: a, 0: none yet).
    side: i8,
}

impl IllinoisBracket {
    /// The bracket as [a, b] [degrees].
    fn ends(&self) -> [f64; 2] {
        [self.a, self.b]
    }

    /// The next trial angle [degrees]: the false-position root c = (a g(b) − b g(a)) / (g(b) −
    /// g(a)) (the midpoint if that is not finite), kept min(angle_tol/2, w/4) inside the ends.
    fn next_angle(&self, angle_tol: f64) -> f64 {
        let (a, b, fa, fb) = (self.a, self.b, self.fa, self.fb);
        let w = b - a;
        let mut c = (a * fb - b * fa) / (fb - fa);
        if !c.is_finite() {
            c = 0.5 * (a + b);
        }
        // Keep the new angle inside the bracket and apart from its ends.
        let margin = (0.5 * angle_tol).min(0.25 * w);
        c.clamp(a + margin, b - margin)
    }

    /// Replaces the end on the side of g(c) = `fc` by `c`; when the same end is replaced twice
    /// running, the g of the stale other end is halved (the Illinois step).
    fn replace(&mut self, c: f64, fc: f64) {
        if fc.signum() == self.fb.signum() {
            self.b = c;
            self.fb = fc;
            if self.side == -1 {
                self.fa *= 0.5;
            }
            self.side = -1;
        } else {
            self.a = c;
            self.fa = fc;
            if self.side == 1 {
                self.fb *= 0.5;
            }
            self.side = 1;
        }
    }
}

/// Finds β in `bracket` [degrees] with |measure(β) − target| ≤ `tol` (see the
/// [module documentation](self)). `angle_tol` [degrees] is the narrowest bracket searched.
/// Deterministic: the trial angles depend only on the settings and the measured values.
pub fn find_angle_with(
    target: f64,
    bracket: (f64, f64),
    tol: f64,
    angle_tol: f64,
    max_runs: usize,
    mut measure: impl FnMut(f64) -> Result<f64, TuneError>,
) -> Result<TuneResult, TuneError> {
    check_search(target, bracket, tol, angle_tol, max_runs)?;
    let mut trials: Vec<Trial> = Vec::new();
    let mut eval =
        |beta: f64, trials: &mut Vec<Trial>| measure_offset(&mut measure, target, beta, trials);
    let done = |trials: Vec<Trial>, stop, bracket: Option<[f64; 2]>| {
        Ok(TuneResult {
            bracket,
            ..TuneResult::from_trials(target, tol, trials, stop)
        })
    };
    let (a, b) = bracket;
    let fa = eval(a, &mut trials)?;
    if fa.abs() <= tol {
        return done(trials, StopReason::Converged, None);
    }
    let fb = eval(b, &mut trials)?;
    if fb.abs() <= tol {
        return done(trials, StopReason::Converged, None);
    }
    if fa.signum() == fb.signum() {
        return Err(not_bracketed(target, (a, fa), (b, fb), trials));
    }
    let mut br = IllinoisBracket {
        a,
        b,
        fa,
        fb,
        side: 0,
    };
    loop {
        if trials.len() >= max_runs {
            return done(trials, StopReason::MaxRuns, Some(br.ends()));
        }
        if br.b - br.a <= angle_tol {
            return done(trials, StopReason::BracketNarrow, Some(br.ends()));
        }
        let c = br.next_angle(angle_tol);
        let fc = eval(c, &mut trials)?;
        if fc.abs() <= tol {
            return done(trials, StopReason::Converged, Some(br.ends()));
        }
        br.replace(c, fc);
    }
}

/// The settings of a tune (written into `tune.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TuneSettings {
    /// What is tuned.
    pub target: Target,
    /// The target response [-].
    pub value: f64,
    /// The angle bracket (lo, hi) [degrees].
    pub bracket: (f64, f64),
    /// Simulated duration of each trial [√(d/g)].
    pub duration: f64,
    /// Averaging start of each trial (`analysis.averaging.t_start`) [√(d/g)].
    pub average_from: f64,
    /// Absolute tolerance on the response [-].
    pub tol: f64,
    /// The narrowest bracket searched [degrees].
    pub angle_tol: f64,
    /// The most trials.
    pub max_runs: usize,
}

impl Default for TuneSettings {
    fn default() -> Self {
        TuneSettings {
            target: Target::Mu,
            value: 0.45,
            bracket: (20.0, 30.0),
            duration: 100.0,
            average_from: 50.0,
            tol: 0.005,
            angle_tol: ANGLE_TOL_DEG,
            max_runs: 8,
        }
    }
}

impl TuneSettings {
    /// Checks the search settings and `0 ≤ average_from < duration`.
    pub fn validate(&self) -> Result<(), TuneError> {
        check_search(
            self.value,
            self.bracket,
            self.tol,
            self.angle_tol,
            self.max_runs,
        )?;
        if !(self.duration.is_finite()
            && self.average_from.is_finite()
            && self.average_from >= 0.0
            && self.average_from < self.duration)
        {
            return Err(TuneError::Invalid(format!(
                "--average-from {} and --duration {}: need 0 <= average-from < duration",
                self.average_from, self.duration
            )));
        }
        Ok(())
    }
}

/// `tune.json`: the settings, the result so far and the error that ended the search, if any.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TuneReport {
    /// The settings.
    pub settings: TuneSettings,
    /// The result (partial while `result.stop` is `in_progress`).
    pub result: TuneResult,
    /// The error that ended the search.
    pub error: Option<String>,
}

impl TuneReport {
    /// The report in `out/tune.json`, if there is one that parses.
    pub fn read(out: &Path) -> Option<TuneReport> {
        let text = std::fs::read_to_string(out.join("tune.json")).ok()?;
        serde_json::from_str(&text).ok()
    }
}

/// The next free `root/tune-NNNN` directory.
pub fn default_out_dir(root: &Path) -> PathBuf {
    (1..)
        .map(|k| root.join(format!("tune-{k:04}")))
        .find(|p| !p.exists())
        .expect("a free name")
}

/// The base configuration: `config` (a TOML file) or the preset `preset`.
pub fn base_config(preset: Option<&str>, config: Option<&Path>) -> Result<Config, TuneError> {
    match (preset, config) {
        (_, Some(p)) => crate::setup::restart::resolved(Config::from_file(p)?)
            .map_err(|e| TuneError::Invalid(e.to_string())),
        (Some(name), None) => crate::study::presets::preset(name)
            .map(|p| p.config)
            .ok_or_else(|| {
                TuneError::Invalid(format!("unknown preset {name}; see `granflow presets`"))
            }),
        (None, None) => Err(TuneError::Invalid(
            "give --preset NAME or --config FILE".into(),
        )),
    }
}

/// The name of trial `k` (1-based): "trial-NN".
pub fn trial_name(k: usize) -> String {
    format!("trial-{k:02}")
}

/// The configuration of trial `k` at `angle_deg` [degrees]: the base with the angle, duration and
/// averaging start of `s`, no recording, only the profiles consumer, and a label.
pub fn trial_config(base: &Config, s: &TuneSettings, k: usize, angle_deg: f64) -> Config {
    let mut cfg = base.clone();
    cfg.chute.angle_deg = angle_deg;
    cfg.run.duration = s.duration;
    cfg.analysis.averaging.t_start = s.average_from;
    cfg.record.enabled = false;
    let c = &mut cfg.analysis.consumers;
    c.profiles = true;
    c.centroids = false;
    c.diffusivity = false;
    c.rotation = false;
    let prefix = if base.analysis.label.is_empty() {
        String::new()
    } else {
        format!("{} ", base.analysis.label)
    };
    cfg.analysis.label = format!("{prefix}tune {} beta={angle_deg:.4}", trial_name(k));
    cfg
}

/// Reads a profiles.csv: slab centres and the named columns (header cells "name [unit]"; the
/// `csv` crate reads a quoted cell with commas as one cell).
fn read_csv_columns(path: &Path, names: &[&str]) -> Result<(Vec<f64>, Vec<Vec<f64>>), String> {
    let table = crate::analysis::common::CsvTable::read(path)?;
    let mut cols = table
        .numeric_columns(&[&["y_mid"], names].concat())
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let y = cols.remove(0);
    Ok((y, cols))
}

/// d|τ_xy|/dy ÷ dP/dy [-]: the slopes of straight-line fits of the per-slab |τ_xy| and P of
/// `analysis_dir/profiles.csv` against the slab centre, over the slabs with centres in
/// `dense_region` [d] (at least 3 slabs with finite values).
pub fn stress_gradient_ratio(analysis_dir: &Path, dense_region: [f64; 2]) -> Result<f64, String> {
    let (y, cols) = read_csv_columns(&analysis_dir.join("profiles.csv"), &["tau_xy", "P"])?;
    let (mut ys, mut ts, mut ps) = (Vec::new(), Vec::new(), Vec::new());
    for (k, &yk) in y.iter().enumerate() {
        let (t, p) = (cols[0][k], cols[1][k]);
        if yk >= dense_region[0] && yk <= dense_region[1] && t.is_finite() && p.is_finite() {
            ys.push(yk);
            ts.push(t.abs());
            ps.push(p);
        }
    }
    if ys.len() < 3 {
        return Err(format!(
            "only {} slabs with finite stresses in the dense region {:?} d: too few for the stress gradients",
            ys.len(),
            dense_region
        ));
    }
    let ft = linear_fit(&ys, &ts).map_err(|e| format!("fitting tau_xy(y): {e}"))?;
    let fp = linear_fit(&ys, &ps).map_err(|e| format!("fitting P(y): {e}"))?;
    if fp.slope == 0.0 {
        return Err("dP/dy = 0 over the dense region".into());
    }
    Ok(ft.slope / fp.slope)
}

/// The response `target` of the finished run in `dir` (its `analysis/` outputs) [-].
pub fn measure_dir(dir: &Path, target: Target) -> Result<f64, String> {
    let analysis = dir.join("analysis");
    let path = analysis.join("profiles.json");
    let text =
        std::fs::read_to_string(&path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    let s: ProfileSummary =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let v = match target {
        Target::Mu => s.mu.mean,
        Target::InertialNumber => s.inertial_number.mean,
        Target::StressGradientRatio => {
            let region = s
                .dense_region
                .ok_or("profiles.json has no dense region (no layer thickness)")?;
            stress_gradient_ratio(&analysis, region)?
        }
    };
    if !v.is_finite() {
        return Err(format!(
            "{target} is not a number in {} (no dense region or no averaged frames?)",
            path.display()
        ));
    }
    Ok(v)
}

/// How one trial went (for the caller's progress lines).
#[derive(Clone, Debug)]
pub struct TrialReport {
    /// 1-based trial number.
    pub k: usize,
    /// Angle [degrees].
    pub angle_deg: f64,
    /// Response [-].
    pub value: f64,
    /// The trial was found complete and reused.
    pub reused: bool,
    /// Wall time of the run [s] (0 when reused).
    pub wall_s: f64,
}

impl fmt::Display for TrialReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: beta = {:.4} deg -> {:.5}{}",
            trial_name(self.k),
            self.angle_deg,
            self.value,
            if self.reused {
                " (reused)".to_string()
            } else {
                format!(" ({:.1} s)", self.wall_s)
            }
        )
    }
}

/// One trial: its name ("trial-NN"), directory `out/trial-NN`, configuration and angle.
struct TrialRun {
    /// "trial-NN".
    name: String,
    /// `out/trial-NN`.
    dir: PathBuf,
    /// The trial's configuration ([`trial_config`]).
    cfg: Config,
    /// Inclination β [degrees].
    angle_deg: f64,
}

impl TrialRun {
    /// A [`TuneError::Trial`] of this trial.
    fn err(&self, msg: String) -> TuneError {
        TuneError::Trial {
            trial: self.name.clone(),
            angle_deg: self.angle_deg,
            msg,
        }
    }

    /// Whether the directory holds a complete run (status.json complete, profiles.json there).
    fn is_complete(&self) -> bool {
        RunStatus::read(&self.dir).is_some_and(|st| st.complete)
            && self.dir.join("analysis").join("profiles.json").exists()
    }

    /// Checks that the complete run in the directory has this trial's configuration.
    fn check_reusable(&self) -> Result<(), TuneError> {
        let dir = &self.dir;
        let stored = Config::from_file(&dir.join("config.toml"))
            .map_err(|e| self.err(format!("the complete trial cannot be reused: {e}")))?;
        if stored != self.cfg {
            return Err(self.err(format!(
                "{} holds a run with another configuration (beta = {} deg, duration {}); use another --out",
                dir.display(),
                stored.chute.angle_deg,
                stored.run.duration
            )));
        }
        Ok(())
    }

    /// Runs the trial afresh (removing what the directory held) as `granflow run` does.
    fn run_fresh(&self, progress: bool) -> Result<(), TuneError> {
        let dir = &self.dir;
        if dir.exists() {
            std::fs::remove_dir_all(dir).map_err(|e| out_err(dir, e))?;
        }
        let rerr = |source: RunError| TuneError::Run {
            trial: self.name.clone(),
            angle_deg: self.angle_deg,
            source,
        };
        let opts = RunOptions {
            out: dir.clone(),
            resume: false,
            progress,
            stop_after: None,
            stop_below_ke: None,
            interrupt: None,
            ..Default::default()
        };
        let mut solver = run::make_solver(Some(self.cfg.clone()), &opts).map_err(rerr)?;
        run::prepare_out(dir, false).map_err(rerr)?;
        let consumers = publish::run_consumers(solver.cfg(), dir, 0);
        let mut publisher = FramePublisher::for_config(consumers, solver.cfg());
        run::run_solver(&mut solver, &opts, &mut publisher).map_err(rerr)?;
        Ok(())
    }

    /// Checks that the run completed and still flowed at its end: final kinetic energy per
    /// mobile body ≥ [`STOPPED_KE_PER_BODY`] [mgd].
    fn check_flowing(&self) -> Result<(), TuneError> {
        let dir = &self.dir;
        let status = RunStatus::read(dir).ok_or_else(|| {
            self.err(format!("no readable {}", dir.join("status.json").display()))
        })?;
        if !status.complete {
            return Err(self.err("the run did not complete".into()));
        }
        let n_mobile: usize = self.cfg.species.iter().map(|sp| sp.count).sum();
        let ke_per_body = status.kinetic_energy / n_mobile.max(1) as f64;
        if ke_per_body < STOPPED_KE_PER_BODY {
            return Err(TuneError::Stopped {
                trial: self.name.clone(),
                angle_deg: self.angle_deg,
                ke_per_body,
            });
        }
        Ok(())
    }
}

/// Runs (or reuses) trial `k` at `angle_deg` [degrees] in `out/trial-NN` and measures it.
fn run_trial(
    base: &Config,
    s: &TuneSettings,
    out: &Path,
    k: usize,
    angle_deg: f64,
    progress: bool,
) -> Result<TrialReport, TuneError> {
    let name = trial_name(k);
    let trial = TrialRun {
        dir: out.join(&name),
        name,
        cfg: trial_config(base, s, k, angle_deg),
        angle_deg,
    };
    let complete = trial.is_complete();
    let t0 = Instant::now();
    let reused = if complete {
        trial.check_reusable()?;
        true
    } else {
        trial.run_fresh(progress)?;
        false
    };
    trial.check_flowing()?;
    let value = measure_dir(&trial.dir, s.target).map_err(|msg| trial.err(msg))?;
    Ok(TrialReport {
        k,
        angle_deg,
        value,
        reused,
        wall_s: if reused {
            0.0
        } else {
            t0.elapsed().as_secs_f64()
        },
    })
}

fn write_outputs(
    out: &Path,
    s: &TuneSettings,
    result: &TuneResult,
    error: Option<String>,
) -> Result<(), TuneError> {
    let report = TuneReport {
        settings: s.clone(),
        result: result.clone(),
        error,
    };
    let json = serde_json::to_string_pretty(&report).expect("plain struct") + "\n";
    let p = out.join("tune.json");
    std::fs::write(&p, json).map_err(|e| out_err(&p, e))?;
    let mut csv = format!("trial,angle [deg],{} [-]\n", s.target);
    for (k, t) in result.trials.iter().enumerate() {
        csv.push_str(&format!("{},{},{}\n", k + 1, t.angle_deg, t.value));
    }
    let p = out.join("tune.csv");
    std::fs::write(&p, csv).map_err(|e| out_err(&p, e))
}

/// Checks that `out` can hold this tune: absent, empty, or holding a previous tune of the same
/// target and value (which is then resumed). Creates it.
pub fn prepare_tune_out(out: &Path, s: &TuneSettings) -> Result<(), TuneError> {
    if crate::support::dirlock::has_content(out).map_err(|e| out_err(out, e))? {
        match TuneReport::read(out) {
            None => {
                return Err(out_err(
                    out,
                    "exists, is not empty and holds no tune.json; choose another --out (nothing was overwritten)",
                ))
            }
            Some(r) if r.settings.target != s.target || r.settings.value != s.value => {
                return Err(out_err(
                    out,
                    format!(
                        "holds a tune of {} = {}; choose another --out (nothing was overwritten)",
                        r.settings.target, r.settings.value
                    ),
                ))
            }
            Some(_) => {}
        }
    }
    std::fs::create_dir_all(out).map_err(|e| out_err(out, e))?;
    // one tune process per tune directory: a second would remove the first's running trial
    crate::support::dirlock::hold(out).map_err(|e| out_err(out, e))
}

/// Tunes the angle of `base` (see the [module documentation](self)) in `out`, calling `on_trial`
/// after each trial. Every trial runs as `granflow run` would, with a progress bar if `progress`.
/// `tune.json` and `tune.csv` are rewritten after every trial and at the end (also after an
/// error, which they then name).
pub fn tune(
    base: &Config,
    s: &TuneSettings,
    out: &Path,
    progress: bool,
    on_trial: &mut dyn FnMut(&TrialReport),
) -> Result<TuneResult, TuneError> {
    s.validate()?;
    trial_config(base, s, 1, s.bracket.0).validate()?;
    prepare_tune_out(out, s)?;
    let _release = crate::support::dirlock::ReleaseOnDrop(out);
    let mut trials: Vec<Trial> = Vec::new();
    let partial =
        |trials: &[Trial], stop| TuneResult::from_trials(s.value, s.tol, trials.to_vec(), stop);
    write_outputs(out, s, &partial(&trials, StopReason::InProgress), None)?;
    let res = find_angle_with(s.value, s.bracket, s.tol, s.angle_tol, s.max_runs, |beta| {
        let r = run_trial(base, s, out, trials.len() + 1, beta, progress)?;
        trials.push(Trial {
            angle_deg: beta,
            value: r.value,
        });
        write_outputs(out, s, &partial(&trials, StopReason::InProgress), None)?;
        on_trial(&r);
        Ok(r.value)
    });
    match res {
        Ok(r) => {
            write_outputs(out, s, &r, None)?;
            Ok(r)
        }
        Err(e) => {
            write_outputs(
                out,
                s,
                &partial(&trials, StopReason::Failed),
                Some(e.to_string()),
            )?;
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A μ(I)-type response: μ_s + (μ_2 − μ_s)/(1 + I0/I(β)) with I growing with β.
    fn mu_i(beta: f64) -> f64 {
        let (mu_s, mu_2, i0) = (0.38, 0.64, 0.28);
        let i = 0.02 * ((beta - 20.0) / 2.5).exp();
        mu_s + (mu_2 - mu_s) / (1.0 + i0 / i)
    }

    /// Deterministic noise of amplitude `amp`, a function of the call number.
    fn noisy(f: impl Fn(f64) -> f64, amp: f64) -> impl FnMut(f64) -> Result<f64, TuneError> {
        let mut k = 0u32;
        move |b| {
            k += 1;
            Ok(f(b) + amp * (1.7 * k as f64).sin())
        }
    }

    #[test]
    fn converges_on_a_noisy_mu_of_i_response() {
        let target = 0.45;
        let r = find_angle(target, (20.0, 30.0), 0.005, 8, noisy(mu_i, 0.001)).unwrap();
        assert_eq!(r.stop, StopReason::Converged, "{r:?}");
        assert!(r.converged);
        assert!((r.value - target).abs() <= 0.005);
        assert!(r.runs <= 6, "{} runs: {:?}", r.runs, r.trials);
        assert_eq!(r.runs, r.trials.len());
        assert_eq!(r.trials[0].angle_deg, 20.0);
        assert_eq!(r.trials[1].angle_deg, 30.0);
        // The noiseless root, by bisection.
        let (mut a, mut b) = (20.0, 30.0);
        for _ in 0..60 {
            let m = 0.5 * (a + b);
            if mu_i(m) < target {
                a = m
            } else {
                b = m
            }
        }
        assert!((r.angle_deg - a).abs() < 0.3, "{} vs {a}", r.angle_deg);
        println!("mu(I) response: {} runs, {:?}", r.runs, r.trials);
    }

    #[test]
    fn converges_on_tan_beta_plus_offset() {
        let f = |b: f64| b.to_radians().tan() + 0.02;
        let r = find_angle(0.5, (20.0, 30.0), 0.002, 8, noisy(f, 0.0005)).unwrap();
        assert!(r.converged, "{r:?}");
        assert!((r.value - 0.5).abs() <= 0.002);
        assert!(r.runs <= 5, "{} runs", r.runs);
        println!("tan response: {} runs, {:?}", r.runs, r.trials);
    }

    #[test]
    fn same_measurements_give_the_same_trials() {
        let a = find_angle(0.45, (20.0, 30.0), 0.001, 8, noisy(mu_i, 0.002)).unwrap();
        let b = find_angle(0.45, (20.0, 30.0), 0.001, 8, noisy(mu_i, 0.002)).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn reports_a_target_outside_the_bracket() {
        let e = find_angle(0.9, (20.0, 30.0), 0.005, 8, noisy(mu_i, 0.0)).unwrap_err();
        match &e {
            TuneError::NotBracketed {
                value_lo,
                value_hi,
                trials,
                ..
            } => {
                assert_eq!(trials.len(), 2);
                assert_eq!(*value_lo, mu_i(20.0));
                assert_eq!(*value_hi, mu_i(30.0));
            }
            other => panic!("{other:?}"),
        }
        let msg = e.to_string();
        assert!(msg.contains("larger angles"), "{msg}");
        let e = find_angle(0.1, (20.0, 30.0), 0.005, 8, noisy(mu_i, 0.0)).unwrap_err();
        assert!(e.to_string().contains("smaller angles"), "{e}");
    }

    #[test]
    fn respects_max_runs() {
        // A tolerance below the noise cannot be met.
        let mut calls = 0;
        let mut m = noisy(mu_i, 0.003);
        let r = find_angle(0.45, (20.0, 30.0), 1e-9, 4, |b| {
            calls += 1;
            m(b)
        })
        .unwrap();
        assert_eq!(r.stop, StopReason::MaxRuns);
        assert!(!r.converged);
        assert_eq!((r.runs, calls), (4, 4));
    }

    #[test]
    fn a_jump_stops_on_the_narrow_bracket() {
        let step = |b: f64| if b < 23.3 { 0.3 } else { 0.6 };
        let r = find_angle(0.45, (20.0, 30.0), 0.005, 100, noisy(step, 0.0)).unwrap();
        assert_eq!(r.stop, StopReason::BracketNarrow, "{r:?}");
        assert!(!r.converged);
        let [lo, hi] = r.bracket.unwrap();
        assert!(
            lo < 23.3 && 23.3 <= hi && hi - lo <= ANGLE_TOL_DEG,
            "{lo} {hi}"
        );
        assert!([lo, hi].contains(&r.angle_deg), "{}", r.angle_deg);
        assert!(r.runs < 100);
    }

    #[test]
    fn a_failed_measurement_is_an_error() {
        let mut k = 0;
        let e = find_angle(0.45, (20.0, 30.0), 0.005, 8, |b| {
            k += 1;
            if k == 3 {
                Err(TuneError::Invalid("boom".into()))
            } else {
                Ok(mu_i(b))
            }
        })
        .unwrap_err();
        assert!(e.to_string().contains("boom"));
        let e = find_angle(0.45, (20.0, 30.0), 0.005, 8, |_| Ok(f64::NAN)).unwrap_err();
        assert!(matches!(e, TuneError::NotFinite { .. }), "{e:?}");
    }

    #[test]
    fn bad_settings_are_refused() {
        let m = |b: f64| Ok(mu_i(b));
        assert!(find_angle(0.45, (30.0, 20.0), 0.005, 8, m).is_err());
        assert!(find_angle(0.45, (20.0, 30.0), 0.0, 8, m).is_err());
        assert!(find_angle(0.45, (20.0, 30.0), 0.005, 1, m).is_err());
        let s = TuneSettings {
            average_from: 100.0,
            ..Default::default()
        };
        assert!(s.validate().is_err());
        assert!(TuneSettings::default().validate().is_ok());
        assert_eq!("mu".parse::<Target>(), Ok(Target::Mu));
        assert_eq!(
            "stress-gradient-ratio".parse::<Target>(),
            Ok(Target::StressGradientRatio)
        );
        assert!("tau".parse::<Target>().is_err());
    }

    #[test]
    fn report_round_trips_through_json() {
        let r = find_angle(0.45, (20.0, 30.0), 0.005, 8, noisy(mu_i, 0.001)).unwrap();
        let rep = TuneReport {
            settings: TuneSettings::default(),
            result: r,
            error: None,
        };
        let text = serde_json::to_string_pretty(&rep).unwrap();
        assert!(text.contains("\"target\": \"mu\"") && text.contains("\"stop\": \"converged\""));
        assert_eq!(serde_json::from_str::<TuneReport>(&text).unwrap(), rep);
        // An empty partial result (NaN best angle) also round-trips.
        let empty = TuneResult::from_trials(0.45, 0.005, vec![], StopReason::InProgress);
        let back: TuneResult =
            serde_json::from_str(&serde_json::to_string(&empty).unwrap()).unwrap();
        assert!(back.angle_deg.is_nan() && back.trials.is_empty());
    }

    #[test]
    fn stress_gradient_ratio_from_the_slab_columns() {
        // τ_xy = −0.5 (10 − y), P = 1.1 (10 − y): ratio of the gradients of |τ_xy| and P.
        let dir = tempfile::tempdir().unwrap();
        let mut csv = String::from("y_mid [d],phi [-],P [mg/d^2],P_err [mg/d^2],tau_xy [mg/d^2]\n");
        for k in 0..12 {
            let y = k as f64 + 0.5;
            let (t, p) = if k == 11 {
                (f64::NAN, f64::NAN)
            } else {
                (-0.5 * (10.0 - y), 1.1 * (10.0 - y))
            };
            csv.push_str(&format!("{y},0.6,{p},0.01,{t}\n"));
        }
        std::fs::write(dir.path().join("profiles.csv"), csv).unwrap();
        let r = stress_gradient_ratio(dir.path(), [2.0, 8.0]).unwrap();
        assert!((r - 0.5 / 1.1).abs() < 1e-12, "{r}");
        assert!(stress_gradient_ratio(dir.path(), [2.0, 3.0]).is_err());
        assert!(stress_gradient_ratio(&dir.path().join("none"), [2.0, 8.0]).is_err());
    }

    #[test]
    fn trial_config_turns_off_recording_and_other_consumers() {
        let base = crate::config::Config::default();
        let s = TuneSettings {
            duration: 10.0,
            average_from: 5.0,
            ..Default::default()
        };
        let c = trial_config(&base, &s, 3, 24.5);
        assert_eq!(c.chute.angle_deg, 24.5);
        assert_eq!(c.run.duration, 10.0);
        assert_eq!(c.analysis.averaging.t_start, 5.0);
        assert!(!c.record.enabled);
        let sw = &c.analysis.consumers;
        assert!(sw.profiles && !sw.centroids && !sw.diffusivity && !sw.rotation);
        assert!(c.analysis.label.contains("trial-03"));
        assert_eq!(trial_name(3), "trial-03");
        let root = tempfile::tempdir().unwrap();
        assert_eq!(default_out_dir(root.path()), root.path().join("tune-0001"));
        std::fs::create_dir(root.path().join("tune-0001")).unwrap();
        assert_eq!(default_out_dir(root.path()), root.path().join("tune-0002"));
    }

    #[test]
    fn out_dir_must_be_empty_or_a_tune_of_the_same_target() {
        let root = tempfile::tempdir().unwrap();
        let s = TuneSettings::default();
        let out = root.path().join("t");
        prepare_tune_out(&out, &s).unwrap();
        std::fs::write(out.join("x.txt"), "x").unwrap();
        assert!(prepare_tune_out(&out, &s).is_err());
        let empty = TuneResult::from_trials(s.value, s.tol, vec![], StopReason::InProgress);
        write_outputs(&out, &s, &empty, None).unwrap();
        prepare_tune_out(&out, &s).unwrap();
        let other = TuneSettings {
            value: 0.5,
            ..Default::default()
        };
        assert!(prepare_tune_out(&out, &other).is_err());
        let csv = std::fs::read_to_string(out.join("tune.csv")).unwrap();
        assert_eq!(csv, "trial,angle [deg],mu [-]\n");
    }
}
