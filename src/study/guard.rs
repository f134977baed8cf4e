//! Flow-state guards of a study stage, checked as the stage runs ([`Guarded`], a step observer
//! around the stage's frame publisher):
//!
//! - at every frame the guard samples the **kinetic energy**, the mass-weighted **mean v_x**, the
//!   **flow height δ** and each mobile species' **centroid height y_G** of the published frame
//!   ([`flow_series::frame_sample`], the same function a replay's `flow_state` consumer uses),
//!   and appends them to `flow_state.csv` in the stage directory (kept on resume, cut back to
//!   the checkpoint);
//! - **arrest** ([`flow_state::arrest_time`]): when KE and mean v_x have collapsed for the hold
//!   time, the stage stops at once, as complete, with the reason in `status.json` and
//!   `flow_state.json`; nothing after it is a flow;
//! - **run-in until steady** (steady stages only): from `run_in_min` on, the two windows ending at
//!   the latest frame are compared ([`flow_state::steady_at_end`]) for all the signals above. The
//!   first time they agree, `t_s`, averaging starts; the stage ends at `t_s + average`. If no
//!   steadiness is found by the longest run-in, the test stops there (the averaging has begun),
//!   the stage runs to its end and averages its last `average` time units, and
//!   `flow_state.json` says it was not shown steady.
//!
//! `flow_state.json` ([`FlowStateReport`]) is what the study reads: when averaging starts, whether
//! the stage arrested, and the verdict with its windows.

use crate::analysis::common::RunInfo;
use crate::analysis::flow_series;
use crate::analysis::flow_state::{
    self, ArrestSettings, Series, SteadinessSettings, SteadyVerdict,
};
use crate::engine::solver::Solver;
use crate::runner::publish::FramePublisher;
use crate::runner::run::{RunError, StepObserver};
use serde::{Deserialize, Serialize};
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// What a guard does besides watching for arrest.
#[derive(Clone, Debug, PartialEq)]
pub enum GuardMode {
    /// Stop on arrest only (preparation stages, the graded run).
    ArrestOnly,
    /// A steady run: run in until steady (not before `run_in_min`, not after the longest
    /// run-in `run_in_max`), then average for `average`; the stage's duration is `run_in_max`
    /// plus `average` [√(d/g)]. A run not steady by `run_in_max` averages its last `average`
    /// (the averaging has begun: a verdict found during it would leave less than `average`).
    RunInUntilSteady {
        run_in_min: f64,
        run_in_max: f64,
        average: f64,
    },
}

/// The guard's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct GuardSettings {
    pub mode: GuardMode,
    pub arrest: ArrestSettings,
    pub steady: SteadinessSettings,
}

/// A run-in records its windows' test every this many samples while it is not steady.
pub const CHECK_EVERY: usize = 200;

/// The windows' test at one time, signal by signal ([`flow_state::window_check`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LastCheck {
    /// End of the second window [√(d/g)].
    pub at: f64,
    pub signals: Vec<flow_state::WindowPair>,
}

impl LastCheck {
    /// The check at the series' last sample, if the series spans two windows.
    pub fn of(series: &Series, s: &SteadinessSettings) -> Option<LastCheck> {
        Some(LastCheck {
            at: *series.t.last()?,
            signals: flow_state::window_check(series, s)?,
        })
    }

    /// The signals that do not agree yet, in words.
    pub fn describe_differing(&self) -> String {
        let d: Vec<String> = self
            .signals
            .iter()
            .filter(|p| !p.agrees)
            .map(flow_state::WindowPair::describe)
            .collect();
        if d.is_empty() {
            "every signal agrees".into()
        } else {
            d.join("; ")
        }
    }
}

/// `flow_state.json`: the guard's findings for one stage.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct FlowStateReport {
    /// The signals sampled at every frame (columns of `flow_state.csv`).
    pub signals: Vec<String>,
    /// Time from which the flow was arrested (the stage stopped then) [√(d/g)].
    pub arrested_at: Option<f64>,
    /// The steadiness verdict (steady stages; also recorded for the graded run at its end).
    pub steady: Option<SteadyVerdict>,
    /// Averaging starts here (steady stages) [√(d/g)].
    pub average_from: Option<f64>,
    /// The stage ends here once steady (steady stages) [√(d/g)].
    pub end_at: Option<f64>,
    /// The criterion, in words.
    pub criterion: String,
    /// The test of the two windows ending at the latest check (every [`CHECK_EVERY`] samples
    /// of a run-in while it is not steady, and at every stage's end): how far from steady.
    #[serde(default)]
    pub last_check: Option<LastCheck>,
    /// Notes for the report.
    pub notes: Vec<String>,
}

impl FlowStateReport {
    /// The report of the stage in `dir`, if it has one.
    pub fn read(dir: &Path) -> Option<FlowStateReport> {
        serde_json::from_str(&std::fs::read_to_string(dir.join("flow_state.json")).ok()?).ok()
    }

    /// Writes `dir/flow_state.json` (through a temporary file, so a crash leaves the old one).
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        let tmp = dir.join("flow_state.json.tmp");
        let text = serde_json::to_string_pretty(self).expect("plain struct") + "\n";
        std::fs::write(&tmp, text).and_then(|_| std::fs::rename(&tmp, dir.join("flow_state.json")))
    }
}

/// The guard's tests in words, as `flow_state.json` records them: a stage whose record names
/// another criterion is tested again (`super::recheck`). The longest run-in is not in it: the
/// study's identity records it, and a longer one re-opens the stage as a lengthening.
pub fn criterion(settings: &GuardSettings) -> String {
    let mut c = flow_state::describe(&settings.arrest, &settings.steady);
    if let GuardMode::RunInUntilSteady {
        run_in_min,
        average,
        ..
    } = settings.mode
    {
        c.push_str(&format!(
            "; the run-in ends at the first such time from t = {run_in_min} on, then {average} time units are averaged"
        ));
    }
    c
}

/// One complete row of `flow_state.csv` (step, time, then `n` signals), or `None` for a cut
/// or malformed line.
fn journal_row(line: &str, n: usize) -> Option<Vec<f64>> {
    let f: Vec<f64> = line
        .trim()
        .split(',')
        .map(|v| v.parse().unwrap_or(f64::NAN))
        .collect();
    (line.ends_with('\n') && f.len() == 2 + n && f[0].is_finite()).then_some(f)
}

/// The journal `flow_state.csv` of a stage as a series of the signals `names`.
pub fn read_journal(path: &Path, names: &[String]) -> std::io::Result<Series> {
    let text = std::fs::read_to_string(path)?;
    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let mut series = Series::new(&refs);
    for line in text.split_inclusive('\n').filter(|l| !l.starts_with('#')) {
        if let Some(f) = journal_row(line, names.len()) {
            series.push(f[1], &f[2..]);
        }
    }
    Ok(series)
}

/// The report a resumed guard goes on with, from the one `found` on disk, the journal `series`
/// read back to the checkpoint (time `t_now`) and today's settings: findings after the
/// checkpoint are forgotten with the samples that made them, and a verdict made under another
/// criterion is dropped; a steady stage without a verdict then gets the one today's test finds
/// in the journal (what the guard would have found had it run with today's settings from the
/// start).
fn resumed_report(
    found: FlowStateReport,
    series: &Series,
    settings: &GuardSettings,
    t_now: f64,
) -> FlowStateReport {
    let today = criterion(settings);
    let mut r = found;
    let late = r.steady.as_ref().is_some_and(|v| v.reached_at > t_now);
    if late || r.criterion != today {
        r.steady = None;
        r.average_from = None;
        r.end_at = None;
    }
    if r.criterion != today || r.last_check.as_ref().is_some_and(|c| c.at > t_now) {
        r.last_check = None;
    }
    if let GuardMode::RunInUntilSteady {
        run_in_min,
        run_in_max,
        average,
    } = settings.mode
    {
        if r.steady.is_none() && r.criterion != today {
            if let Some(v) = steady_in_run_in(series, &settings.steady, (run_in_min, run_in_max)) {
                r.average_from = Some(v.reached_at);
                r.end_at = Some(v.reached_at + average);
                r.steady = Some(v);
            }
        }
    }
    r.arrested_at = None;
    r.criterion = today;
    r
}

/// The first time in `series` from which the test holds within the run-in `[min, max]`
/// [√(d/g)], if any (a verdict after the longest run-in does not count).
pub fn steady_in_run_in(
    series: &Series,
    s: &SteadinessSettings,
    (min, max): (f64, f64),
) -> Option<SteadyVerdict> {
    flow_state::steady_time_after(series, s, min).filter(|v| v.reached_at <= max + 1e-9)
}

/// The guard's state.
pub struct FlowGuard {
    settings: GuardSettings,
    dir: PathBuf,
    sample_every: u64,
    series: Series,
    csv: Option<std::fs::File>,
    report: FlowStateReport,
    info: Option<RunInfo>,
    n_mobile: usize,
    stop: Option<String>,
    /// A new progress check waits to be written.
    check_pending: bool,
}

impl FlowGuard {
    /// A guard for the stage in `dir`, recording a sample every `sample_every` steps.
    pub fn new(settings: GuardSettings, dir: &Path, sample_every: u64) -> FlowGuard {
        FlowGuard {
            settings,
            dir: dir.to_path_buf(),
            sample_every: sample_every.max(1),
            series: Series::new(&[]),
            csv: None,
            report: FlowStateReport::default(),
            info: None,
            n_mobile: 0,
            stop: None,
            check_pending: false,
        }
    }

    /// Reads back the samples of an interrupted invocation up to `step` (the checkpoint).
    fn load_csv(&mut self, path: &Path, step: u64) -> std::io::Result<String> {
        let Ok(text) = std::fs::read_to_string(path) else {
            return Ok(String::new());
        };
        let mut keep = String::new();
        for line in text.split_inclusive('\n') {
            if line.starts_with('#') {
                keep.push_str(line);
                continue;
            }
            if let Some(f) =
                journal_row(line, self.series.names.len()).filter(|f| f[0] as u64 <= step)
            {
                self.series.push(f[1], &f[2..]);
                keep.push_str(line);
            }
        }
        Ok(keep)
    }

    fn start(
        &mut self,
        solver: &Solver,
        header: &crate::stream::proto::RunHeader,
        first: Option<&crate::stream::proto::Frame>,
    ) -> Result<(), RunError> {
        let info = RunInfo::from_header(header, crate::analysis::settings::DMixChoice::Geometric)
            .map_err(|e| RunError::Stream(e.to_string()))?;
        self.n_mobile = solver.counts().0;
        let names = flow_series::signal_names(&info);
        self.info = Some(info);
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        self.series = Series::new(&refs);
        let path = self.dir.join("flow_state.csv");
        let err = |e: std::io::Error| RunError::Output {
            path: path.display().to_string(),
            msg: e.to_string(),
        };
        let step = solver.step_count();
        let mut keep = if step > 0 {
            self.load_csv(&path, step).map_err(err)?
        } else {
            String::new()
        };
        if keep.is_empty() {
            keep = format!(
                "# step, time [sqrt(d/g)], kinetic_energy [mgd], vx [sqrt(gd)], delta [d], {}\n",
                names[3..]
                    .iter()
                    .map(|n| format!("{n} [d]"))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        std::fs::write(&path, keep).map_err(err)?;
        self.csv = Some(
            std::fs::OpenOptions::new()
                .append(true)
                .open(&path)
                .map_err(err)?,
        );
        let found = FlowStateReport::read(&self.dir)
            .filter(|r| r.signals == names)
            .unwrap_or_default();
        self.report = resumed_report(found, &self.series, &self.settings, solver.time());
        self.report.signals = names;
        if let (0, Some(f)) = (step, first) {
            self.observe(f)?;
        }
        Ok(())
    }

    fn write_report(&self) -> Result<(), RunError> {
        self.report.write(&self.dir).map_err(|e| RunError::Output {
            path: self.dir.join("flow_state.json").display().to_string(),
            msg: e.to_string(),
        })
    }

    fn observe(&mut self, f: &crate::stream::proto::Frame) -> Result<(), RunError> {
        let t = f.time;
        let v = flow_series::frame_sample(self.info.as_ref().expect("started"), f);
        if let Some(out) = self.csv.as_mut() {
            // shortest round-trip text: a resumed guard reads back the very same values
            let row: Vec<String> = v.iter().map(|x| format!("{x:e}")).collect();
            // a journal of numbers only (nothing to quote), written and cut back line by line
            // for crash recovery, so by hand rather than through the `csv` crate's writer
            let _ = writeln!(out, "{},{t:e},{}", f.step, row.join(","));
        }
        if self.check(t, &v) {
            self.write_report()?;
        } else if std::mem::take(&mut self.check_pending) {
            // a progress record only: a failed write must not end the run
            if let Err(e) = self.write_report() {
                log::warn!("granflow: {e}");
            }
        }
        Ok(())
    }

    /// Takes one sample (KE, mean v_x, δ, y_G…) at time `t` and applies the tests; true when
    /// a finding changed (an arrest, or steadiness reached). Sets the stop reason. A new
    /// [`LastCheck`] alone marks the report for a best-effort write (`check_pending`).
    pub fn check(&mut self, t: f64, v: &[f64]) -> bool {
        self.series.push(t, v);
        if self.stop.is_some() {
            return false;
        }
        let ke = self.series.signal("kinetic_energy").unwrap_or(&[]);
        let vx = self.series.signal("vx");
        if let Some(ta) =
            flow_state::arrest_time(&self.series.t, ke, vx, self.n_mobile, &self.settings.arrest)
        {
            self.report.arrested_at = Some(ta);
            self.report.notes.push(format!(
                "the flow arrested at t = {ta:.2} (kinetic energy {:.3e} mgd for {} bodies, mean v_x {:.2e}); the stage stopped at t = {t:.2}",
                v[0], self.n_mobile, v[1]
            ));
            self.stop = Some(format!("arrested at t = {ta:.2}"));
            return true;
        }
        let mut changed = false;
        if let GuardMode::RunInUntilSteady {
            run_in_min,
            run_in_max,
            average,
        } = self.settings.mode
        {
            let in_run_in = t >= run_in_min && t <= run_in_max + 1e-9;
            if self.report.steady.is_none() && in_run_in {
                if let Some(verdict) =
                    flow_state::steady_at_end(&self.series, &self.settings.steady)
                {
                    self.report.average_from = Some(verdict.reached_at);
                    self.report.end_at = Some(verdict.reached_at + average);
                    self.report.steady = Some(verdict);
                    self.report.last_check = None;
                    changed = true;
                } else if self.series.t.len().is_multiple_of(CHECK_EVERY) {
                    if let Some(c) = LastCheck::of(&self.series, &self.settings.steady) {
                        self.report.last_check = Some(c);
                        self.check_pending = true;
                    }
                }
            }
            if let Some(end) = self.report.end_at {
                if t >= end - 1e-9 {
                    self.stop = Some(format!("steady, averaged to t = {end:.2}"));
                }
            }
        }
        changed
    }

    /// The findings so far.
    pub fn report(&self) -> &FlowStateReport {
        &self.report
    }

    /// Why the stage should end now, if it should.
    pub fn stop_reason(&self) -> Option<&str> {
        self.stop.as_deref()
    }

    /// A guard fed by [`FlowGuard::check`] only (tests): `n_mobile` bodies, signals `names`.
    pub fn detached(settings: GuardSettings, n_mobile: usize, names: &[&str]) -> FlowGuard {
        let mut g = FlowGuard::new(settings, Path::new("."), 1);
        g.series = Series::new(names);
        g.n_mobile = n_mobile;
        g
    }

    fn finish(&mut self, solver: &Solver) -> Result<(), RunError> {
        if let Some(f) = self.csv.as_mut() {
            let _ = f.sync_data();
        }
        if let GuardMode::RunInUntilSteady { average, .. } = self.settings.mode {
            let complete = solver.step_count() >= solver.cfg().steps() || self.stop.is_some();
            if complete && self.report.average_from.is_none() && self.report.arrested_at.is_none() {
                let from = (solver.time() - average).max(0.0);
                self.report.average_from = Some(from);
                self.report.notes.push(format!(
                    "warning: the steadiness criterion was not met by the longest run-in; the last {average} time units (from t = {from:.2}) were averaged, not shown steady"
                ));
            }
        } else if self.report.arrested_at.is_none() {
            self.report.steady = flow_state::steady_time(&self.series, &self.settings.steady);
        }
        if self.report.arrested_at.is_none() {
            self.report.last_check = LastCheck::of(&self.series, &self.settings.steady);
        }
        self.write_report()
    }
}

/// The frame publisher of a stage with a flow guard: the guard samples every published frame
/// and may end the run.
pub struct Guarded {
    pub inner: FramePublisher,
    pub guard: FlowGuard,
}

impl StepObserver for Guarded {
    fn start(&mut self, solver: &Solver) -> Result<(), RunError> {
        self.inner.start(solver)?;
        let header = self.inner.header().cloned().expect("published at start");
        let first = self.inner.last_frame().cloned();
        self.guard.start(solver, &header, first.as_deref())
    }
    fn before_step(&mut self, solver: &mut Solver) {
        self.inner.before_step(solver);
    }
    fn needs_sync(&self, step: u64) -> bool {
        self.inner.needs_sync(step)
    }
    fn after_step(&mut self, solver: &Solver) -> Result<(), RunError> {
        self.inner.after_step(solver)?;
        if solver.step_count().is_multiple_of(self.guard.sample_every) {
            if let Some(f) = self.inner.last_frame().cloned() {
                self.guard.observe(&f)?;
            }
        }
        Ok(())
    }
    fn stop(&self) -> Option<String> {
        self.guard.stop.clone()
    }
    fn finish(&mut self, solver: &Solver) -> Result<Vec<String>, RunError> {
        let lines = self.inner.finish(solver);
        self.guard.finish(solver)?;
        lines
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::support::rng::Rng;

    const NAMES: [&str; 5] = ["kinetic_energy", "vx", "delta", "yG_A", "yG_B"];

    fn settings(mode: GuardMode) -> GuardSettings {
        GuardSettings {
            mode,
            arrest: ArrestSettings::default(),
            steady: SteadinessSettings {
                window: 20.0,
                ..Default::default()
            },
        }
    }

    /// A sample (KE, v_x, δ, y_G,A, y_G,B) at `t` of a flowing layer that relaxes as e^(−t/15)
    /// to a steady state, with uniform noise.
    fn relaxing_sample(t: f64, rng: &mut Rng) -> [f64; 5] {
        let relax = (-t / 15.0).exp();
        let mut n = |a: f64| a * rng.range(-1.0, 1.0);
        [
            3000.0 * (1.0 + relax) + n(30.0),
            2.0 * (1.0 + relax) + n(0.02),
            20.0 + n(0.1),
            8.0 - relax + n(0.05),
            12.0 + relax + n(0.05),
        ]
    }

    /// A flowing layer that relaxes to a steady state: the run-in ends once the windows agree
    /// (not before `run_in_min`), averaging starts there and the stage stops `average` later.
    #[test]
    fn a_relaxing_flow_is_averaged_from_when_it_is_steady() {
        let mut g = FlowGuard::detached(
            settings(GuardMode::RunInUntilSteady {
                run_in_min: 30.0,
                run_in_max: 1000.0,
                average: 50.0,
            }),
            1000,
            &NAMES,
        );
        let mut rng = Rng::new(3);
        let mut t: f64 = 0.0;
        let mut stopped_at = None;
        while t < 1000.0 {
            g.check(t, &relaxing_sample(t, &mut rng));
            if g.stop_reason().is_some() {
                stopped_at = Some(t);
                break;
            }
            t += 0.5;
        }
        let r = g.report();
        let reached = r.steady.as_ref().expect("steady").reached_at;
        assert!(reached >= 30.0, "{reached}");
        // relaxation e^(-t/15) is below the noise after ~100 time units
        assert!(reached < 200.0, "{reached}");
        assert_eq!(r.average_from, Some(reached));
        let stop = stopped_at.expect("stopped");
        assert!((stop - (reached + 50.0)).abs() <= 0.5, "{stop} {reached}");
        assert!(r.arrested_at.is_none());
        assert!(
            r.last_check.is_none(),
            "a steady run-in keeps no progress check"
        );
        assert!(g.stop_reason().unwrap().starts_with("steady"));
    }

    /// The test stops at the longest run-in: a flow that becomes steady only during the
    /// averaging after it gets no verdict (it would leave less than the averaging time).
    #[test]
    fn no_verdict_after_the_longest_run_in() {
        let guard = |run_in_max: f64| {
            let mut g = FlowGuard::detached(
                settings(GuardMode::RunInUntilSteady {
                    run_in_min: 30.0,
                    run_in_max,
                    average: 50.0,
                }),
                1000,
                &NAMES,
            );
            let mut rng = Rng::new(3);
            for k in 0..1000 {
                let t = k as f64 * 0.5;
                g.check(t, &relaxing_sample(t, &mut rng));
            }
            g.report().steady.as_ref().map(|v| v.reached_at)
        };
        let reached = guard(1000.0).expect("steady with a long run-in");
        assert!(reached > 40.0, "{reached}");
        assert_eq!(guard(reached - 5.0), None);
        assert_eq!(guard(reached), Some(reached));
    }

    /// A drift that never ends (a centroid still rising linearly) is never called steady.
    #[test]
    fn a_drifting_centroid_is_not_steady() {
        let mut g = FlowGuard::detached(
            settings(GuardMode::RunInUntilSteady {
                run_in_min: 0.0,
                run_in_max: 2000.0,
                average: 50.0,
            }),
            1000,
            &NAMES,
        );
        let mut rng = Rng::new(4);
        for k in 0..4000 {
            let t = k as f64 * 0.5;
            let v = [
                3000.0 + 30.0 * rng.range(-1.0, 1.0),
                2.0 + 0.02 * rng.range(-1.0, 1.0),
                20.0 + 0.1 * rng.range(-1.0, 1.0),
                8.0 + 0.002 * t + 0.05 * rng.range(-1.0, 1.0),
                12.0 - 0.002 * t + 0.05 * rng.range(-1.0, 1.0),
            ];
            g.check(t, &v);
        }
        assert!(g.report().steady.is_none());
        assert!(g.stop_reason().is_none());
        // the run-in's last check (every CHECK_EVERY samples) names the drifting centroids only
        let c = g.report().last_check.as_ref().expect("a check");
        assert_eq!(c.at, 1999.5); // 4 000 samples: the last one is a check
        let differ: Vec<&str> = c
            .signals
            .iter()
            .filter(|p| !p.agrees)
            .map(|p| p.name.as_str())
            .collect();
        assert_eq!(differ, ["yG_A", "yG_B"]);
        assert!(c.describe_differing().starts_with("yG_A"));
    }

    /// A layer whose kinetic energy and mean velocity collapse is stopped as arrested, from the
    /// time the collapse began, once it has lasted the hold time (5 time units).
    #[test]
    fn an_arrest_stops_the_stage() {
        let mut g = FlowGuard::detached(settings(GuardMode::ArrestOnly), 1000, &NAMES);
        let mut t: f64 = 0.0;
        while g.stop_reason().is_none() && t < 100.0 {
            let (ke, vx) = if t < 40.0 {
                (100.0 * (-t / 4.0).exp(), 0.5 * (-t / 4.0).exp())
            } else {
                (1e-9, 1e-6)
            };
            g.check(t, &[ke, vx, 20.0, 8.0, 12.0]);
            t += 0.5;
        }
        let r = g.report();
        assert_eq!(r.arrested_at, Some(40.0));
        assert!((t - 45.5).abs() < 1e-9, "{t}");
        assert!(g.stop_reason().unwrap().starts_with("arrested"));
        // a slow but steady flow (KE per body 1e-3, v_x 0.05) is not an arrest
        let mut g = FlowGuard::detached(settings(GuardMode::ArrestOnly), 1000, &NAMES);
        for k in 0..400 {
            g.check(k as f64 * 0.5, &[1.0, 0.05, 20.0, 8.0, 12.0]);
        }
        assert!(g.stop_reason().is_none());
    }
    /// A resumed guard drops a verdict made under another criterion and tests the journal
    /// read back with today's; a verdict of today's criterion up to the checkpoint is kept, a
    /// later one forgotten.
    #[test]
    fn a_resumed_guard_tests_its_journal_with_todays_criterion() {
        let g = settings(GuardMode::RunInUntilSteady {
            run_in_min: 10.0,
            run_in_max: 100.0,
            average: 30.0,
        });
        let mut series = Series::new(&NAMES);
        let mut rng = Rng::new(9);
        let mut t = 0.0_f64;
        while t <= 100.0 {
            let y = 10.0 + 0.1 * t.min(60.0) + 0.01 * rng.range(-1.0, 1.0);
            series.push(t, &[1000.0, 5.0, 27.0, y, 20.0]);
            t += 0.5;
        }
        // an old verdict (drifting still): dropped, today's test finds one after the drift
        let old = FlowStateReport {
            // as an older, laxer criterion found it, during the drift
            steady: Some(SteadyVerdict {
                steady_from: 20.0,
                reached_at: 30.0,
                signals: Vec::new(),
            }),
            average_from: Some(30.0),
            end_at: Some(60.0),
            criterion: "an older criterion".into(),
            ..Default::default()
        };
        let t_old = old
            .steady
            .as_ref()
            .expect("steady by the old windows")
            .reached_at;
        assert!(t_old < 70.0, "{t_old}");
        let r = resumed_report(old.clone(), &series, &g, 100.0);
        let v = r.steady.as_ref().expect("steady by today's test");
        assert!(v.reached_at > 80.0, "{}", v.reached_at);
        assert_eq!(r.average_from, Some(v.reached_at));
        assert_eq!(r.criterion, criterion(&g));
        // the same criterion: kept up to the checkpoint, forgotten after it
        let today = FlowStateReport {
            criterion: criterion(&g),
            ..r.clone()
        };
        assert_eq!(resumed_report(today.clone(), &series, &g, 100.0), today);
        let forgotten = resumed_report(today, &series, &g, v.reached_at - 1.0);
        assert!(forgotten.steady.is_none() && forgotten.average_from.is_none());
    }
    /// A `flow_state.json` written before the per-signal checks (the full-depth SS4 steady
    /// run's, session 14) still reads: its verdict's pairs agree, their trends are unknown.
    #[test]
    fn an_older_flow_state_json_reads() {
        let text = include_str!("testdata/ss4-full-steady-session14.flow_state.json");
        let r: FlowStateReport = serde_json::from_str(text).unwrap();
        let v = r.steady.expect("the old verdict");
        assert_eq!(v.reached_at, 3800.5);
        assert!(v
            .signals
            .iter()
            .all(|p| p.agrees && p.trend_change.is_nan()));
        assert!(r.last_check.is_none());
    }
}
