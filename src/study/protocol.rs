//! Preparation protocols of the paper (section II) as sequences of run stages, and the stage
//! runner that chains them, each stage continuing from the previous one's final state.
//!
//! - **Homogeneous** ([`homogeneous`]): a simple-cubic lattice with alternating A/B layers and
//!   random velocities; flow at β = 32° for 100 time units; β = 0° until the total kinetic
//!   energy is below 10⁻⁵ mgd; new random translational velocities in [−0.5, 0.5]³ with the
//!   positions kept; β = 32° for an initial period; then the target angle (the steady run).
//! - **Normally graded** ([`graded`]): a lattice with A in the lower half and B above (EV), or
//!   B below (VV and SS), random velocities, then the target angle (the segregation dynamics).
//!
//! Every stage is an ordinary run directory `DIR/NN-name/` (config.toml, energy.csv,
//! trajectory.mcap, checkpoint/, status.json), so each can be inspected, replayed and opened in
//! Foxglove on its own; the stage's name is the recording's `analysis.label`. A complete stage
//! is skipped when the protocol is run again; an interrupted one resumes from its checkpoint.

use super::guard::{FlowStateReport, GuardMode, GuardSettings, Guarded};
use crate::analysis::flow_state::{ArrestSettings, SteadinessSettings};
use crate::config::{Arrangement, Config};
use crate::engine::solver::Solver;
use crate::runner::run::{self, RunError, RunOptions, RunStatus};
use crate::setup::checkpoint;
use crate::support::rng::Rng;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// How a stage starts.
#[derive(Clone, Debug, PartialEq)]
pub enum StageStart {
    /// From a new lattice with this arrangement and random velocities (`init.*`).
    Lattice(Arrangement),
    /// From the final state of the previous stage.
    Previous,
}

/// One stage of a protocol.
#[derive(Clone, Debug, PartialEq)]
pub struct Stage {
    /// Short name, used in the directory name (`NN-name`) and the recording's label.
    pub name: String,
    /// What the stage does, in words (progress output).
    pub description: String,
    /// How the stage starts.
    pub start: StageStart,
    /// Inclination β [deg].
    pub angle_deg: f64,
    /// Duration (the longest, with `until_ke_below`) [√(d/g)].
    pub duration: f64,
    /// End the stage as soon as the total kinetic energy is below this [mgd].
    pub until_ke_below: Option<f64>,
    /// At the start, give every mobile body a new random translational velocity uniform in
    /// [−a, a]³ [√(gd)], positions and rotations kept.
    pub new_velocities: Option<f64>,
    /// Averaging start of this stage's analyses [√(d/g)], if it is analysed (a steady stage's
    /// guard replaces it by the time steadiness was reached).
    pub analyse_from: Option<f64>,
    /// The flow-state guard of the stage ([`super::guard`]); None at 0°, where the layer is
    /// meant to stop.
    pub guard: Option<GuardSettings>,
}

/// Durations of the protocols [√(d/g)] and the settling threshold [mgd].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolTimes {
    /// Flow at 32° from the lattice (paper: 100).
    pub mix: f64,
    /// Longest settling at 0° (paper: until KE ~ 1e-5).
    pub settle_max: f64,
    /// The settling threshold on the total kinetic energy [mgd] (paper: 1e-5).
    pub settle_ke: f64,
    /// The "initial period" at 32° after the new velocities (not given in the paper).
    pub initial: f64,
    /// The longest run-in of the steady run at the target angle before averaging; averaging
    /// starts as soon as the flow is steady (not before `steady_run_in_min`).
    pub steady_run_in: f64,
    /// The shortest run-in of the steady run.
    pub steady_run_in_min: f64,
    /// Window of the steadiness test: two consecutive windows of this length must agree.
    pub steady_window: f64,
    /// Averaging of the steady run (paper: 4 sets × 250).
    pub steady_average: f64,
    /// The graded run at the target angle (segregation dynamics).
    pub dynamics: f64,
}

impl Default for ProtocolTimes {
    /// The paper's values where it gives them (mix 100 at 32°, settle to KE 1e-5, averaging
    /// 4 × 250), 20 for the initial period (not given), and durations for the paper's depth
    /// chosen from the measured segregation time: τ_c ≈ 900 time units at δ ≈ 12 d, growing as
    /// δ² (segregation is diffusive across the depth), is ≈ 4 000 at the paper's δ ≈ 26 d. The
    /// graded run lasts 3 τ_c ≈ 12 000 (95 % of the rise; SS, see [`graded_duration`] for EV
    /// and VV, whose measured τ_c is longer); the steady run's run-in may last as
    /// long (at most 12 000, at least 500) and ends as soon as two 500-time-unit windows agree.
    ///
    /// The window is τ_c / 8 (blocks of 100 time units). The centroids wander on time scales
    /// of hundreds of time units at full depth, so shorter blocks are not independent: with
    /// windows of 250 the full-depth SS4 run from the homogeneous start passed the test at
    /// t = 3 800 while B − A still rose by 0.7 d over the next 1 000 time units; with 500 that
    /// journal (to t = 4 800) is not steady (`study::recheck` tests). The test cannot see an
    /// exponential approach once its change over the two windows, 1 − e^(−2w/τ_c) ≈ 22 % of
    /// what is left of it, is within its noise; the report gives the windows' means.
    /// A reduced-scale study multiplies them by its time scale (default s²).
    fn default() -> Self {
        ProtocolTimes {
            mix: 100.0,
            settle_max: 400.0,
            settle_ke: 1e-5,
            initial: 20.0,
            steady_run_in: 12000.0,
            steady_run_in_min: 500.0,
            steady_window: 500.0,
            steady_average: 1000.0,
            dynamics: 12000.0,
        }
    }
}

impl ProtocolTimes {
    /// The full-depth durations of `case` (`EV2`, `VV4`, `SS1`, …): the [`Default`] ones with
    /// the graded run of its family, [`graded_duration`], and a longest run-in of the steady
    /// run as long (the run-in ends as soon as the flow is steady).
    pub fn for_case(case: &str) -> ProtocolTimes {
        let graded = graded_duration(case);
        ProtocolTimes {
            dynamics: graded,
            steady_run_in: graded,
            ..ProtocolTimes::default()
        }
    }

    /// Every duration × `f` (the threshold unchanged).
    pub fn scaled(&self, f: f64) -> ProtocolTimes {
        ProtocolTimes {
            mix: self.mix * f,
            settle_max: self.settle_max * f,
            settle_ke: self.settle_ke,
            initial: self.initial * f,
            steady_run_in: self.steady_run_in * f,
            steady_run_in_min: self.steady_run_in_min * f,
            steady_window: self.steady_window * f,
            steady_average: self.steady_average * f,
            dynamics: self.dynamics * f,
        }
    }
}

/// The graded run's duration at full depth for `case` [√(d/g)], from τ_c as measured at full
/// depth (box 10 × 10; fits of y_G(t) = y_f − (y_f − y_0) e^(−t/τ)):
/// - SS: 12 000, 2.6 τ_c (93 % of the approach): the SS4 graded run (t = 0 → 8 000) fitted
///   τ_c = 4 505 / 4 547 time units (B / A).
/// - EV and VV: 30 000. The EV2 graded run's journal to t = 5 664 fits τ ≈ 10 150 (spheres)
///   and 14 300 (dumbbells), both beyond the span fitted, so extrapolated, and the fit has grown
///   as the run went on: 30 000 is 3 τ of the spheres' fit and 2.1 τ (88 %) of the dumbbells',
///   a lower bound. The VV4 graded run showed no saturation by t = 7 500, and the paper orders
///   τ_c VV > EV > SS, so VV's is at least as long and likely longer.
///
/// A study begun under shorter defaults keeps them ([`crate::study::case::with_recorded_durations`]);
/// `--dynamics` lengthens a graded run in place.
///
/// `examples/longruns/README.md` carries those runs; `tools/longrun_progress.py` fits them.
pub fn graded_duration(case: &str) -> f64 {
    let family = case.get(..2).map(|f| f.to_ascii_uppercase());
    match family.as_deref() {
        Some("EV") | Some("VV") => 30000.0,
        _ => ProtocolTimes::default().dynamics,
    }
}

/// The homogeneous protocol ending in the steady run at `angle_deg` (the last stage, analysed
/// from `steady_run_in` on).
pub fn homogeneous(angle_deg: f64, t: &ProtocolTimes) -> Vec<Stage> {
    vec![
        Stage {
            name: "homogeneous-mix".into(),
            description: format!(
                "homogeneous start: alternating A/B lattice layers, random velocities, {} time units at 32°",
                t.mix
            ),
            start: StageStart::Lattice(Arrangement::AlternatingLayers),
            angle_deg: 32.0,
            duration: t.mix,
            until_ke_below: None,
            new_velocities: None,
            analyse_from: None,
            guard: Some(arrest_guard(t)),
        },
        Stage {
            name: "homogeneous-settle".into(),
            description: format!(
                "homogeneous start: 0° until the kinetic energy is below {:e} mgd (at most {} time units)",
                t.settle_ke, t.settle_max
            ),
            start: StageStart::Previous,
            angle_deg: 0.0,
            duration: t.settle_max,
            until_ke_below: Some(t.settle_ke),
            new_velocities: None,
            analyse_from: None,
            guard: None,
        },
        Stage {
            name: "homogeneous-initial".into(),
            description: format!(
                "homogeneous start: new random velocities in [-0.5, 0.5], {} time units at 32°",
                t.initial
            ),
            start: StageStart::Previous,
            angle_deg: 32.0,
            duration: t.initial,
            until_ke_below: None,
            new_velocities: Some(0.5),
            analyse_from: None,
            guard: Some(arrest_guard(t)),
        },
        Stage {
            name: "steady".into(),
            description: format!(
                "steady state from the homogeneous start at {angle_deg}°: run-in until steady ({} to {} time units), then {} time units averaged",
                t.steady_run_in_min, t.steady_run_in, t.steady_average
            ),
            start: StageStart::Previous,
            angle_deg,
            duration: t.steady_run_in + t.steady_average,
            until_ke_below: None,
            new_velocities: None,
            analyse_from: Some(t.steady_run_in),
            guard: Some(GuardSettings {
                mode: GuardMode::RunInUntilSteady {
                    run_in_min: t.steady_run_in_min,
                    run_in_max: t.steady_run_in,
                    average: t.steady_average,
                },
                ..arrest_guard(t)
            }),
        },
    ]
}

/// The normally graded start and the segregation-dynamics run at `angle_deg`: A in the lower
/// half (`b_below = false`, EV) or B in the lower half (`b_below = true`, VV and SS).
pub fn graded(angle_deg: f64, b_below: bool, t: &ProtocolTimes) -> Vec<Stage> {
    vec![Stage {
        name: "graded-dynamics".into(),
        description: format!(
            "segregation dynamics: graded lattice ({} in the lower half), random velocities, {} time units at {angle_deg}°",
            if b_below { "B" } else { "A" },
            t.dynamics
        ),
        start: StageStart::Lattice(if b_below {
            Arrangement::GradedReversed
        } else {
            Arrangement::Graded
        }),
        angle_deg,
        duration: t.dynamics,
        until_ke_below: None,
        new_velocities: None,
        analyse_from: Some(0.0),
        guard: Some(arrest_guard(t)),
    }]
}

/// A guard that stops a stage on arrest (and records its steadiness verdict at the end).
fn arrest_guard(t: &ProtocolTimes) -> GuardSettings {
    GuardSettings {
        mode: GuardMode::ArrestOnly,
        arrest: ArrestSettings::default(),
        steady: SteadinessSettings {
            window: t.steady_window,
            ..Default::default()
        },
    }
}

/// What happened to a stage.
#[derive(Clone, Debug)]
pub struct StageOutcome {
    /// Stage name.
    pub name: String,
    /// Its run directory.
    pub dir: PathBuf,
    /// Its final status.
    pub status: RunStatus,
    /// Wall time of the stage over all its invocations [s].
    pub wall_s: f64,
    /// It was complete before (skipped).
    pub skipped: bool,
    /// Recording segments in order, and the step each following segment resumed from.
    pub recordings: (Vec<PathBuf>, Vec<u64>),
    /// The flow guard's findings (`flow_state.json`), for guarded stages.
    pub flow: Option<FlowStateReport>,
}

/// How the stages are driven.
#[derive(Clone, Debug, Default)]
pub struct StageControl {
    /// Progress bars.
    pub progress: bool,
    /// Ctrl-C flag.
    pub interrupt: Option<Arc<AtomicBool>>,
    /// Stop after this many steps of the invocation (tests: an interruption).
    pub stop_after: Option<u64>,
    /// Serve every stage live to Foxglove (`--live`; one stage after the other on one address).
    pub live: Option<crate::record::live::LiveOptions>,
    /// The Verlet list's skin and rule of every stage this invocation runs (`--skin`,
    /// `--rebuild`): a new stage is configured with them, a resumed one changes to them
    /// ([`RunOptions::list`]).
    pub list: crate::config::ListChoice,
}

/// Error of the stage runner.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    /// The cause is in the message, not a `source` (the CLI prints the chain of sources after
    /// the message: it would print the cause twice).
    #[error("stage {stage}: {error}")]
    Run { stage: String, error: RunError },
    #[error(
        "stage {stage} was interrupted at t = {time:.3}; run the same command again to resume"
    )]
    Interrupted { stage: String, time: f64 },
}

impl ProtocolError {
    /// Whether the error is the user's input (see [`RunError::is_bad_input`]).
    pub fn is_bad_input(&self) -> bool {
        matches!(self, ProtocolError::Run { error, .. } if error.is_bad_input())
    }
}

/// The directory of stage `k` (0-based) of a protocol in `dir`.
pub fn stage_dir(dir: &Path, k: usize, stage: &Stage) -> PathBuf {
    dir.join(format!("{:02}-{}", k + 1, stage.name))
}

/// The configuration of a stage: the base with the stage's angle, duration, start and label.
pub fn stage_config(base: &Config, stage: &Stage) -> Config {
    let mut cfg = base.clone();
    cfg.chute.angle_deg = stage.angle_deg;
    cfg.run.duration = stage.duration;
    if let StageStart::Lattice(a) = &stage.start {
        cfg.init.arrangement = *a;
    }
    let label = if base.analysis.label.is_empty() {
        stage.name.clone()
    } else {
        format!("{} {}", base.analysis.label, stage.name)
    };
    cfg.analysis.label = label;
    if let Some(t0) = stage.analyse_from {
        cfg.analysis.averaging.t_start = t0;
    }
    cfg
}

/// The recordings of a run directory in order (`trajectory.mcap`, then
/// `trajectory-from-<step>.mcap` by step), and the step each later one starts from.
pub fn recording_segments(dir: &Path) -> (Vec<PathBuf>, Vec<u64>) {
    let mut from: Vec<u64> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| {
                let name = e.ok()?.file_name().into_string().ok()?;
                name.strip_prefix("trajectory-from-")?
                    .strip_suffix(".mcap")?
                    .parse()
                    .ok()
            })
            .collect()
        })
        .unwrap_or_default();
    from.sort_unstable();
    let mut paths = vec![dir.join("trajectory.mcap")];
    paths.extend(
        from.iter()
            .map(|s| dir.join(format!("trajectory-from-{s}.mcap"))),
    );
    if !paths[0].exists() && !from.is_empty() {
        // the early segments of a long run carried to another machine without its recording
        // (`tools/longrun.sh`): the analyses start at the first segment kept
        paths.remove(0);
        from.remove(0);
    }
    (paths, from)
}

/// Whether a stage directory holds a recording (its first segment, or a later one only).
fn has_recording(dir: &Path) -> bool {
    recording_segments(dir).0.iter().any(|p| p.exists())
}

/// The stages of `stages` in `dir` that were run, in order, as they stand (complete,
/// interrupted or still running), without running anything: `granflow study --report-only`.
/// A stage was run when it has a recording, or, for a stage that is not analysed (the
/// preparation stages), a `status.json` (a stage carried between machines keeps its status and
/// journals, not its recording); one without `status.json` gets one from its `energy.csv`
/// (last row, not complete). Stops at the first stage with neither: an analysed stage without
/// a recording is reported as not recorded, not analysed.
pub fn recorded_stages(base: &Config, stages: &[Stage], dir: &Path) -> Vec<StageOutcome> {
    let mut out = Vec::new();
    for (k, stage) in stages.iter().enumerate() {
        let sdir = stage_dir(dir, k, stage);
        // a preparation stage carried without its recording still counts
        let carried = || stage.analyse_from.is_none() && RunStatus::read(&sdir).is_some();
        if !has_recording(&sdir) && !carried() {
            break;
        }
        let last_row = crate::analysis::common::CsvTable::read_rows(&sdir.join("energy.csv"))
            .ok()
            .and_then(|t| {
                let r = t.rows.len().checked_sub(1)?;
                let f = [t.number(r, 0), t.number(r, 1), t.number(r, 2)];
                f.iter()
                    .all(|v| v.is_finite())
                    .then(|| (f[0] as u64, f[1], f[2]))
            });
        let mut status = RunStatus::read(&sdir).unwrap_or(RunStatus {
            final_step: 0,
            total_steps: stage_config(base, stage).steps(),
            time: 0.0,
            complete: false,
            settled: false,
            ended_early: None,
            kinetic_energy: f64::NAN,
            wall_s: 0.0,
        });
        if let Some((step, t, ke)) = last_row.filter(|r| r.0 > status.final_step) {
            status.final_step = step;
            status.time = t;
            status.kinetic_energy = ke;
            status.complete = false;
        }
        // today's steadiness test on a stage complete under another, in this report only (its
        // length as it ran: nothing is run)
        use super::recheck::Recheck;
        let flow = match status
            .complete
            .then(|| super::recheck::recheck(stage, &sdir, &status, status.total_steps))
        {
            Some(Recheck::Updated(r)) => Some(r),
            Some(Recheck::Reopen(mut r)) => {
                status.complete = false;
                r.notes.push(
                    "--report-only: nothing was run; the study would re-open this stage".into(),
                );
                Some(r)
            }
            _ => FlowStateReport::read(&sdir),
        };
        out.push(StageOutcome {
            name: stage.name.clone(),
            recordings: recording_segments(&sdir),
            flow,
            dir: sdir,
            wall_s: status.wall_s,
            status,
            skipped: true,
        });
    }
    out
}

/// Give every mobile body of the state a new random velocity uniform in [−a, a]³.
fn new_velocities(st: &mut crate::engine::solver::SolverState, a: f64, seed: u64) {
    let mut rng = Rng::new(seed);
    let sys = &mut st.sys;
    let mut order: Vec<usize> = (0..sys.n_bodies()).collect();
    order.sort_by_key(|&b| sys.bodies.id[b]);
    for b in order {
        if sys.species[sys.bodies.species[b] as usize].frozen {
            continue;
        }
        sys.bodies.v[b] = [rng.range(-a, a), rng.range(-a, a), rng.range(-a, a)];
    }
}

/// Run `stages` in `dir` (created if needed), each continuing from the previous one. Complete
/// stages are skipped, an interrupted one is resumed from its checkpoint. Every stage records
/// (if `base.record.enabled`); no analysis runs online (the caller replays the recordings).
pub fn run_stages(
    base: &Config,
    stages: &[Stage],
    dir: &Path,
    ctl: &StageControl,
) -> Result<Vec<StageOutcome>, ProtocolError> {
    let mut outcomes = Vec::new();
    let mut prev_dir: Option<PathBuf> = None;
    for (k, stage) in stages.iter().enumerate() {
        let sdir = stage_dir(dir, k, stage);
        let complete = RunStatus::read(&sdir).filter(|s| s.complete);
        let reopened = match &complete {
            Some(status) => {
                super::recheck::apply(stage, &sdir, status, stage_config(base, stage).steps())
                    .map_err(|e| ProtocolError::Run {
                        stage: stage.name.clone(),
                        error: RunError::Output {
                            path: sdir.display().to_string(),
                            msg: e.to_string(),
                        },
                    })?
            }
            None => false,
        };
        let outcome = match complete.filter(|_| !reopened) {
            Some(status) => complete_stage(stage, &sdir, status),
            None => {
                let place = (k, stages.len());
                run_stage(base, stage, place, &sdir, prev_dir.as_deref(), ctl)?
            }
        };
        outcomes.push(outcome);
        prev_dir = Some(sdir);
    }
    Ok(outcomes)
}

/// The outcome of a stage that was complete before (skipped).
fn complete_stage(stage: &Stage, sdir: &Path, status: RunStatus) -> StageOutcome {
    StageOutcome {
        name: stage.name.clone(),
        recordings: recording_segments(sdir),
        flow: FlowStateReport::read(sdir),
        dir: sdir.to_path_buf(),
        wall_s: status.wall_s,
        status,
        skipped: true,
    }
}

/// Run (or resume) `stage`, number `place.0` (0-based) of `place.1`, in `sdir`, continuing
/// from `prev_dir` (the previous stage's directory); an interruption is an error.
fn run_stage(
    base: &Config,
    stage: &Stage,
    place: (usize, usize),
    sdir: &Path,
    prev_dir: Option<&Path>,
    ctl: &StageControl,
) -> Result<StageOutcome, ProtocolError> {
    let err = |error: RunError| ProtocolError::Run {
        stage: stage.name.clone(),
        error,
    };
    let resume = sdir.join("checkpoint").join("state.bin").exists();
    let mut cfg = stage_config(base, stage);
    if !ctl.list.is_empty() {
        // a new stage's list (the box must hold its skin); a resumed one changes to it
        ctl.list.apply(&mut cfg.neighbor);
        cfg.validate_resumed()
            .map_err(|e| err(RunError::Config(e)))?;
    }
    let mut solver = stage_solver(stage, cfg, sdir, prev_dir, resume, ctl.list).map_err(err)?;
    if ctl.progress {
        log::info!(
            "granflow: stage {}/{} {}: {}{}",
            place.0 + 1,
            place.1,
            stage.name,
            stage.description,
            if resume { " (resumed)" } else { "" }
        );
    }
    let opts = RunOptions {
        out: sdir.to_path_buf(),
        resume,
        progress: ctl.progress,
        stop_after: ctl.stop_after,
        interrupt: ctl.interrupt.clone(),
        stop_below_ke: stage.until_ke_below,
        ..Default::default()
    };
    let summary = run_recorded(&mut solver, stage, sdir, &opts, ctl).map_err(err)?;
    let status = RunStatus::read(sdir).ok_or_else(|| {
        err(RunError::Output {
            path: sdir.display().to_string(),
            msg: "no status.json after the stage".into(),
        })
    })?;
    if summary.interrupted {
        return Err(ProtocolError::Interrupted {
            stage: stage.name.clone(),
            time: status.time,
        });
    }
    if ctl.progress {
        log_stage_end(stage, &status);
    }
    Ok(StageOutcome {
        name: stage.name.clone(),
        recordings: recording_segments(sdir),
        flow: FlowStateReport::read(sdir),
        dir: sdir.to_path_buf(),
        wall_s: status.wall_s.max(summary.wall_s),
        status,
        skipped: false,
    })
}

/// The solver of a stage: resumed from the stage's own checkpoint, or (in a new stage
/// directory) started from the previous stage's final state or from a new lattice.
fn stage_solver(
    stage: &Stage,
    cfg: Config,
    sdir: &Path,
    prev_dir: Option<&Path>,
    resume: bool,
    list: crate::config::ListChoice,
) -> Result<Solver, RunError> {
    let hold = |d: &Path| {
        crate::support::dirlock::hold(d).map_err(|msg| RunError::Refused {
            path: d.display().to_string(),
            msg,
        })
    };
    if resume {
        // a stage is a run directory: a `granflow run --resume` of it is refused while it runs
        hold(sdir)?;
        let (mut c, st) =
            checkpoint::load(&sdir.join("checkpoint")).map_err(RunError::Checkpoint)?;
        // a stage the study lengthened (`super::recheck`) goes on to its new end; nothing
        // else of the checkpoint's configuration changes
        c.run.duration = c.run.duration.max(cfg.run.duration);
        return run::resumed_with_list(c, st, list);
    }
    std::fs::create_dir_all(sdir).map_err(|e| RunError::Output {
        path: sdir.display().to_string(),
        msg: e.to_string(),
    })?;
    hold(sdir)?;
    match (&stage.start, prev_dir) {
        (StageStart::Previous, Some(p)) => continue_from_previous(stage, cfg, p),
        _ => {
            let opts = RunOptions {
                out: sdir.to_path_buf(),
                ..Default::default()
            };
            run::make_solver(Some(cfg), &opts)
        }
    }
}

/// A solver on the final state of the previous stage (in `prev_dir`), its step count reset,
/// with new random velocities where the stage asks for them.
fn continue_from_previous(stage: &Stage, cfg: Config, prev_dir: &Path) -> Result<Solver, RunError> {
    let (_, mut st) =
        checkpoint::load(&prev_dir.join("checkpoint")).map_err(RunError::Checkpoint)?;
    st.step = 0;
    if let Some(a) = stage.new_velocities {
        new_velocities(
            &mut st,
            a,
            cfg.run.seed ^ crate::setup::chute::fnv1a(&stage.name),
        );
    }
    Solver::continue_with(cfg, st).map_err(RunError::from)
}

/// Run a stage's solver to its end with its recorder (and the live view, if asked for), behind
/// the stage's flow guard if it has one.
fn run_recorded(
    solver: &mut Solver,
    stage: &Stage,
    sdir: &Path,
    opts: &RunOptions,
    ctl: &StageControl,
) -> Result<run::RunSummary, RunError> {
    let mut consumers =
        crate::runner::publish::recorder_consumers(solver.cfg(), sdir, solver.step_count());
    if let Some(live) = &ctl.live {
        consumers.push(Box::new(crate::record::live::LiveView::new(live.clone())));
    }
    let publisher = crate::runner::publish::FramePublisher::for_config(consumers, solver.cfg());
    match &stage.guard {
        Some(g) => {
            let guard =
                super::guard::FlowGuard::new(g.clone(), sdir, solver.cfg().run.sample_every);
            let mut obs = Guarded {
                inner: publisher,
                guard,
            };
            run::run_solver(solver, opts, &mut obs)
        }
        None => {
            let mut obs = publisher;
            run::run_solver(solver, opts, &mut obs)
        }
    }
}

/// Progress at the end of a stage: the kinetic energy of a settling stage, and why a stage
/// ended early.
fn log_stage_end(stage: &Stage, status: &RunStatus) {
    if stage.until_ke_below.is_some() {
        log::info!(
            "granflow: stage {}: kinetic energy {:.3e} mgd at t = {:.2}{}",
            stage.name,
            status.kinetic_energy,
            status.time,
            if status.settled {
                " (below the threshold)"
            } else {
                " (the threshold was not reached within the stage's longest duration)"
            }
        );
    }
    if let Some(why) = &status.ended_early {
        log::info!("granflow: stage {} ended early: {why}", stage.name);
    }
}
