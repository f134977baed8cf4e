//! `granflow study CASE`: one case of the paper end to end.
//!
//! 1. the homogeneous protocol ([`protocol::homogeneous`]) ending in the steady run at the
//!    case's angle, in `DIR/homogeneous/`;
//! 2. the normally graded start and the segregation dynamics ([`protocol::graded`]), in
//!    `DIR/graded/`;
//! 3. the analyses, by replaying each analysed stage's recordings (all segments, if a stage was
//!    interrupted and resumed): profiles, stresses, rheology, Péclet fit, diffusivity and
//!    rotation of the steady run (averaged in 4 sets after its run-in), and the centroid fit of
//!    the graded run with the steady run's δ;
//! 4. the report `DIR/report/`: `summary.json` ([`StudySummary`]), `summary.md` (the table beside
//!    the paper's values and trends), and the CSV and SVG files of the analyses.
//!
//! `--scale s` multiplies the box sides and the layer depth by `s` (body numbers by s³) and
//! every duration by the time scale (default s², since segregation is diffusive over the
//! depth); the report lists what changed. Running the same command again resumes: complete
//! stages are skipped, an interrupted one continues from its checkpoint.

use super::presets;
use super::protocol::{self, ProtocolError, ProtocolTimes, StageControl, StageOutcome};
use super::summary::{PaperExpectation, StudySpecies, StudySummary, Value};
use crate::analysis::profiles::ProfileSummary;
use crate::config::{Config, ShapeKind};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Options of one study case.
#[derive(Clone, Debug)]
pub struct StudyOptions {
    /// Case name: EV1–4, VV1–4, SS1–4.
    pub case: String,
    /// Geometric scale s (box and depth × s).
    pub scale: f64,
    /// Durations × this (default s²).
    pub time_scale: Option<f64>,
    /// Study directory.
    pub out: PathBuf,
    /// A frame every this many steps. Default 1000 (0.1 time units).
    pub sample_every: u64,
    /// Seed of the lattices and velocities.
    pub seed: u64,
    /// Durations at full scale.
    pub times: ProtocolTimes,
    /// Which parts run.
    pub parts: Parts,
    /// Where the bumpy base is cached (default: the preset's, `runs/cache`).
    pub base_cache: Option<String>,
    /// Box side L_x = L_z [d] instead of 20·s (body numbers follow the area; the depth stays
    /// × s).
    pub box_side: Option<f64>,
    /// Durations [√(d/g)] that replace the scaled ones: steady run-in, steady averaging,
    /// dynamics.
    pub steady_run_in: Option<f64>,
    pub steady_average: Option<f64>,
    pub dynamics: Option<f64>,
    /// Run nothing: analyse the stages as recorded so far and write the report.
    pub report_only: bool,
}

/// Which parts of a study run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Parts {
    /// The homogeneous protocol and the steady run.
    pub steady: bool,
    /// The graded start and the segregation dynamics.
    pub dynamics: bool,
}

impl StudyOptions {
    /// The full-scale study of `case` into `out`.
    pub fn new(case: &str, out: &Path) -> StudyOptions {
        StudyOptions {
            case: case.to_string(),
            scale: 1.0,
            time_scale: None,
            out: out.to_path_buf(),
            sample_every: 1000,
            seed: 1,
            times: ProtocolTimes::for_case(case),
            parts: Parts {
                steady: true,
                dynamics: true,
            },
            base_cache: None,
            box_side: None,
            steady_run_in: None,
            steady_average: None,
            dynamics: None,
            report_only: false,
        }
    }

    /// The durations in use: the full-scale ones × the time scale, then the overrides.
    pub fn final_times(&self) -> ProtocolTimes {
        let t = self.times.scaled(self.time_factor());
        let run_in = self.steady_run_in.unwrap_or(t.steady_run_in);
        ProtocolTimes {
            steady_run_in: run_in,
            // a shorter longest run-in than the shortest one shortens the shortest too
            steady_run_in_min: t.steady_run_in_min.min(run_in),
            steady_average: self.steady_average.unwrap_or(t.steady_average),
            dynamics: self.dynamics.unwrap_or(t.dynamics),
            ..t
        }
    }
    /// The longest simulated time of the stages this study runs [√(d/g)]: the homogeneous
    /// protocol with its longest settling and run-in and the averaging (`steady`), and the
    /// graded run (`dynamics`).
    pub fn longest_time(&self) -> f64 {
        let t = self.final_times();
        let steady = t.mix + t.settle_max + t.initial + t.steady_run_in + t.steady_average;
        let part = |run: bool, x: f64| if run { x } else { 0.0 };
        part(self.parts.steady, steady) + part(self.parts.dynamics, t.dynamics)
    }
    /// The time scale in use.
    pub fn time_factor(&self) -> f64 {
        self.time_scale.unwrap_or(self.scale * self.scale)
    }
}

/// Error of a study.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error("unknown case {0}: the cases are EV1-4, VV1-4 and SS1-4 (see `granflow presets`)")]
    UnknownCase(String),
    #[error("{field} = {value} is out of range: allowed {allowed}")]
    Range {
        field: &'static str,
        value: String,
        allowed: &'static str,
    },
    #[error("{dir} holds another study ({found}); use another --out (nothing was overwritten)")]
    Mismatch { dir: String, found: String },
    #[error("{dir}: {what} of {asked} is shorter than the {recorded} this study recorded; a study is lengthened, never cut (leave it out to keep {recorded}, or use another --out)")]
    Shortened {
        dir: String,
        what: &'static str,
        asked: f64,
        recorded: f64,
    },
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("analysis of {stage}: {msg}")]
    Analysis { stage: String, msg: String },
    #[error("{path}: {msg}")]
    Io { path: String, msg: String },
    /// Another granflow process is running this study (its directory's lock).
    #[error("{dir}: {msg}")]
    Busy { dir: String, msg: String },
}

impl StudyError {
    /// Whether the study stopped on a signal, cleanly (its stage can be resumed).
    pub fn is_interrupted(&self) -> bool {
        matches!(
            self,
            StudyError::Protocol(ProtocolError::Interrupted { .. })
        )
    }
    /// Whether the error is the user's input (case, ranges, another study's directory, a
    /// configuration or checkpoint refused).
    pub fn is_bad_input(&self) -> bool {
        match self {
            StudyError::UnknownCase(_)
            | StudyError::Range { .. }
            | StudyError::Mismatch { .. }
            | StudyError::Busy { .. }
            | StudyError::Config(_) => true,
            StudyError::Protocol(p) => p.is_bad_input(),
            _ => false,
        }
    }
}

fn io_err(p: &Path, e: impl std::fmt::Display) -> StudyError {
    StudyError::Io {
        path: p.display().to_string(),
        msg: e.to_string(),
    }
}

/// The paper's expectations for a case: the caption angle, the species found near the free
/// surface, and the derived bulk I and φ of docs/physics.md §6.
pub fn paper_expectation(case: &str, angle: f64) -> PaperExpectation {
    const DERIVED: [(&str, f64, f64); 12] = [
        ("EV1", 0.052, 0.585),
        ("EV2", 0.049, 0.586),
        ("EV3", 0.047, 0.586),
        ("EV4", 0.042, 0.576),
        ("VV1", 0.040, 0.587),
        ("VV2", 0.028, 0.590),
        ("VV3", 0.014, 0.589),
        ("VV4", 0.016, 0.589),
        ("SS1", 0.094, 0.580),
        ("SS2", 0.104, 0.578),
        ("SS3", 0.107, 0.578),
        ("SS4", 0.115, 0.577),
    ];
    let d = DERIVED.iter().find(|r| r.0.eq_ignore_ascii_case(case));
    let (rising, note) = match case.get(..2).map(|s| s.to_ascii_uppercase()).as_deref() {
        Some("EV") => (
            "A",
            "EV: the dumbbells (B) settle and the spheres (A) float up; d_g^B < d_g^A",
        ),
        Some("VV") => (
            "B",
            "VV: the longer dumbbells (B) rise to the free surface; d_g^B > d_g^A",
        ),
        _ => (
            "B",
            "SS: the larger spheres (B) accumulate near the free surface",
        ),
    };
    PaperExpectation {
        angle_deg: angle,
        rising: rising.into(),
        note: note.into(),
        inertial_number_derived: d.map(|r| r.1),
        phi_derived: d.map(|r| r.2),
    }
}

/// The case's configuration at scale `s`: the preset with box sides × s and numbers × s³.
pub fn case_config(opts: &StudyOptions) -> Result<(Config, Vec<String>), StudyError> {
    let name = opts.case.to_ascii_uppercase();
    let is_mixture = ["EV", "VV", "SS"].iter().any(|p| name.starts_with(p));
    let preset = presets::preset(&name)
        .filter(|_| is_mixture)
        .ok_or_else(|| StudyError::UnknownCase(opts.case.clone()))?;
    check_ranges(opts)?;
    let mut cfg = preset.config;
    let mut changes = Vec::new();
    scale_box(&mut cfg, opts, &mut changes);
    let t = opts.final_times();
    if t != opts.times {
        changes.push(durations_change(opts, &t));
    }
    if let Some(c) = &opts.base_cache {
        cfg.chute.base_cache = c.clone();
    }
    cfg.run.seed = opts.seed;
    cfg.run.sample_every = opts.sample_every;
    cfg.run.thermo_every = 1000;
    cfg.record.enabled = true;
    cfg.record.viz_every = 10;
    // contact records (every 10th frame) for the contact stress along branch vectors: base
    // contacts count in full, so σ_yy is the overburden down to the lowest slab
    cfg.record.contacts = true;
    cfg.record.contacts_every = 10;
    cfg.analysis.label = name.clone();
    cfg.validate()?;
    Ok((cfg, changes))
}

/// Refuses a scale, time scale, frame interval, box side or duration out of range.
fn check_ranges(opts: &StudyOptions) -> Result<(), StudyError> {
    if !(opts.scale > 0.0 && opts.scale <= 1.0) {
        return Err(StudyError::Range {
            field: "--scale",
            value: opts.scale.to_string(),
            allowed: "0 < scale <= 1",
        });
    }
    let tf = opts.time_factor();
    if !(tf > 0.0 && tf.is_finite()) {
        return Err(StudyError::Range {
            field: "--time-scale",
            value: tf.to_string(),
            allowed: "> 0",
        });
    }
    if opts.sample_every == 0 {
        return Err(StudyError::Range {
            field: "--sample-every",
            value: "0".into(),
            allowed: ">= 1",
        });
    }
    for (field, v) in [
        ("--box", opts.box_side),
        ("--run-in", opts.steady_run_in),
        ("--average", opts.steady_average),
        ("--dynamics", opts.dynamics),
    ] {
        if let Some(v) = v.filter(|v| !(*v > 0.0 && v.is_finite())) {
            return Err(StudyError::Range {
                field,
                value: v.to_string(),
                allowed: "> 0",
            });
        }
    }
    Ok(())
}

/// The box sides × s (or `--box`) and the body numbers × the area and × s for the layer
/// depth, each change described in `changes`.
fn scale_box(cfg: &mut Config, opts: &StudyOptions, changes: &mut Vec<String>) {
    let s = opts.scale;
    let (lx, lz) = (cfg.chute.lx, cfg.chute.lz);
    let side = opts.box_side.unwrap_or(lx * s);
    let area = side * side / (lx * lz);
    if s != 1.0 || opts.box_side.is_some() {
        cfg.chute.lx = side;
        cfg.chute.lz = side;
        changes.push(format!("box {lx} x {lz} -> {side} x {side}"));
        for sp in &mut cfg.species {
            let n = sp.count;
            sp.count = ((n as f64) * area * s).round().max(1.0) as usize;
            changes.push(format!(
                "species {}: {n} -> {} bodies (x {:.4} for the area, x {s} for the layer depth)",
                sp.name, sp.count, area
            ));
        }
    }
}

/// The durations `t` in use against the paper's, in words.
fn durations_change(opts: &StudyOptions, t: &ProtocolTimes) -> String {
    let tf = opts.time_factor();
    format!(
        "durations: mix {:.1}, settle at most {:.1}, initial {:.1}, steady run-in {:.1} + averaging {:.1}, dynamics {:.1} (paper-scale values x {tf:.4}{})",
        t.mix,
        t.settle_max,
        t.initial,
        t.steady_run_in,
        t.steady_average,
        t.dynamics,
        if opts.steady_run_in.is_some() || opts.steady_average.is_some() || opts.dynamics.is_some() {
            ", with --run-in/--average/--dynamics as given or as the study recorded them"
        } else {
            ""
        }
    )
}

/// Replay the recordings of an analysed stage through the analyses of `cfg` into
/// `stage/analysis/` (replacing an earlier analysis there).
fn analyse(outcome: &StageOutcome, cfg: &Config) -> Result<PathBuf, StudyError> {
    analyse_into(outcome, cfg, "analysis")
}

/// [`analyse`] into `stage/<sub>/`.
fn analyse_into(outcome: &StageOutcome, cfg: &Config, sub: &str) -> Result<PathBuf, StudyError> {
    let dir = outcome.dir.join(sub);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(|e| io_err(&dir, e))?;
    }
    let mut cfg = cfg.clone();
    let journal = outcome.dir.join("flow_state.csv");
    if !outcome.dir.join("trajectory.mcap").exists() && journal.exists() {
        // a long run whose early recording was not carried over: its flow guard's journal
        // starts the centroid series
        cfg.analysis.centroid.prefix = Some(journal);
    }
    let consumers = crate::report::outputs::build_consumers(&cfg.analysis, &dir);
    let (paths, from) = &outcome.recordings;
    if !paths.first().is_some_and(|p| p.exists()) {
        return Err(StudyError::Analysis {
            stage: outcome.name.clone(),
            msg: format!("no recording in {}", outcome.dir.display()),
        });
    }
    crate::record::replay_segments(paths, from, consumers).map_err(|e| StudyError::Analysis {
        stage: outcome.name.clone(),
        msg: e.to_string(),
    })?;
    Ok(dir)
}

fn read_json(p: &Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(p).ok()?).ok()
}

fn jf(v: &serde_json::Value, path: &[&str]) -> Option<f64> {
    let mut x = v;
    for k in path {
        x = x.get(k)?;
    }
    x.as_f64()
}

fn stat(s: &crate::analysis::common::Stat) -> Value {
    Value::with_err(s.mean, s.err)
}

/// `opts` with the graded run, the longest run-in and the averaging that its directory's
/// `study.toml` records, where `opts` leaves them to the defaults (`--dynamics`, `--run-in`,
/// `--average` not given). A study begun under older defaults keeps its durations (session 16
/// lengthened EV's and VV's); only the options lengthen it. (So `times`, the defaults, does not
/// change these three for an existing study; set the options.)
pub fn with_recorded_durations(opts: &StudyOptions) -> StudyOptions {
    let mut o = opts.clone();
    let recorded = std::fs::read_to_string(opts.out.join("study.toml"))
        .ok()
        .and_then(|text| super::identity::recorded_times(&text));
    if let Some(t) = recorded {
        o.dynamics = o.dynamics.or(Some(t.dynamics));
        o.steady_run_in = o.steady_run_in.or(Some(t.steady_run_in));
        o.steady_average = o.steady_average.or(Some(t.steady_average));
    }
    o
}

/// Run (or resume) the study and write its report; returns the summary.
pub fn run_study(opts: &StudyOptions, ctl: &StageControl) -> Result<StudySummary, StudyError> {
    let opts = &with_recorded_durations(opts);
    let (cfg, changes) = case_config(opts)?;
    let claim_note = claim_study_dir(opts)?;
    let _release = crate::support::dirlock::ReleaseOnDrop(&opts.out);
    let study = Study::new(opts, ctl, cfg);
    let report = opts.out.join("report");
    std::fs::create_dir_all(&report).map_err(|e| io_err(&report, e))?;
    let mut found = Findings::default();
    found.notes.extend(claim_note);
    if opts.parts.steady {
        steady_flow(&study, &mut found)?;
    }
    if opts.parts.dynamics {
        segregation_dynamics(&study, &mut found)?;
    }
    let copies = std::mem::take(&mut found.copies);
    let summary = study_summary(&study, changes, found);
    write_report(&report, &copies, &summary)?;
    Ok(summary)
}

/// What the stages of a study share: its options, the case's configuration and identity, and
/// the durations in use.
struct Study<'a> {
    opts: &'a StudyOptions,
    ctl: &'a StageControl,
    cfg: Config,
    /// The case name in capitals.
    case: String,
    /// Inclination of the steady and graded runs [deg].
    angle: f64,
    /// The durations, with the settling threshold per body.
    times: ProtocolTimes,
    /// Bodies of this study, and of the paper's case (the settling threshold's reference).
    n: usize,
    n_paper: usize,
}

impl<'a> Study<'a> {
    /// The study of `opts` with the case's configuration `cfg`.
    fn new(opts: &'a StudyOptions, ctl: &'a StageControl, cfg: Config) -> Study<'a> {
        let times = opts.final_times();
        // the settling threshold is for the paper's 11 760 bodies; keep it per body
        let n_paper: usize = presets::preset(&opts.case)
            .map(|p| p.config.species.iter().map(|s| s.count).sum())
            .unwrap_or(1);
        let n: usize = cfg.species.iter().map(|s| s.count).sum();
        let times = ProtocolTimes {
            settle_ke: times.settle_ke * n as f64 / n_paper as f64,
            ..times
        };
        Study {
            opts,
            ctl,
            angle: cfg.chute.angle_deg,
            case: opts.case.to_ascii_uppercase(),
            cfg,
            times,
            n,
            n_paper,
        }
    }

    /// Run the protocol `stages` in `DIR/<sub>/` (or, with `--report-only`, take them as
    /// recorded so far).
    fn stages(
        &self,
        stages: &[protocol::Stage],
        sub: &str,
    ) -> Result<Vec<StageOutcome>, StudyError> {
        let dir = self.opts.out.join(sub);
        Ok(if self.opts.report_only {
            protocol::recorded_stages(&self.cfg, stages, &dir)
        } else {
            protocol::run_stages(&self.cfg, stages, &dir, self.ctl)?
        })
    }
}

/// What the stages and their analyses found, gathered for the report.
#[derive(Default)]
struct Findings {
    notes: Vec<String>,
    /// (stage, wall seconds, steps) in stage order.
    stages_wall: Vec<(String, f64, u64)>,
    /// The steady profiles (`profiles.json`), their diffusivity and rotation analyses.
    steady_summary: Option<ProfileSummary>,
    diffusivity: Option<serde_json::Value>,
    rotation: Option<serde_json::Value>,
    /// The centroid fit of the graded run (`centroids.json`).
    centroids: Option<serde_json::Value>,
    /// Files to copy into the report: (source, name in the report).
    copies: Vec<(PathBuf, String)>,
    arrested: Vec<(String, f64)>,
    steady_reached_at: Option<f64>,
    graded_steady_from: Option<f64>,
    /// The steady run's analysis directory, where it was analysed.
    steady_dir: Option<PathBuf>,
    /// The two starts' steady profiles compared (finding 7), where both exist.
    both_starts: Option<super::both_starts::BothStarts>,
}

impl Findings {
    /// Records the wall time and steps of every stage in `done`.
    fn stage_walls(&mut self, done: &[StageOutcome]) {
        for o in done {
            self.stages_wall
                .push((o.name.clone(), o.wall_s, o.status.final_step));
        }
    }
}

/// The study directory's lock for this process (`runner::dirlock`), held until it ends: a second
/// study in the same directory is refused. A report (`--report-only`) reads a running study, so
/// it takes none.
fn hold_study_dir(opts: &StudyOptions) -> Result<(), StudyError> {
    if opts.report_only {
        return Ok(());
    }
    crate::support::dirlock::hold(&opts.out).map_err(|msg| StudyError::Busy {
        dir: opts.out.display().to_string(),
        msg,
    })
}

/// Claims the study directory for this study (`study.toml`), or checks that it holds this
/// study already. A directory written with another steadiness window (an older default), or
/// with a shorter graded run or longest run-in, is this study revised: `study.toml` takes
/// today's times, and its complete stages are tested again, or lengthened, when they are
/// reached (`super::recheck`); the notes say so.
fn claim_study_dir(opts: &StudyOptions) -> Result<Vec<String>, StudyError> {
    use super::identity::IdentityMatch;
    let out = &opts.out;
    let id_path = out.join("study.toml");
    let id = super::identity::StudyIdentity::of(opts);
    if !id_path.exists() {
        crate::runner::run::check_out(out, false).map_err(|e| io_err(out, e))?;
        std::fs::create_dir_all(out).map_err(|e| io_err(out, e))?;
        hold_study_dir(opts)?;
        std::fs::write(&id_path, id.to_toml()).map_err(|e| io_err(&id_path, e))?;
        return Ok(Vec::new());
    }
    hold_study_dir(opts)?;
    let found = std::fs::read_to_string(&id_path).map_err(|e| io_err(&id_path, e))?;
    match id.compare(&found) {
        IdentityMatch::Same => Ok(Vec::new()),
        IdentityMatch::Revised(notes) => {
            // a report of a directory that an older granflow may still be running leaves its
            // identity as it is (that granflow would refuse it otherwise)
            if !opts.report_only {
                std::fs::write(&id_path, id.to_toml()).map_err(|e| io_err(&id_path, e))?;
            }
            for n in &notes {
                log::info!("granflow: {n}");
            }
            Ok(notes)
        }
        IdentityMatch::Shortened(c) => Err(StudyError::Shortened {
            dir: out.display().to_string(),
            what: c.option,
            asked: c.asked,
            recorded: c.recorded,
        }),
        IdentityMatch::Other => Err(StudyError::Mismatch {
            dir: out.display().to_string(),
            found: found.replace('\n', "; "),
        }),
    }
}

/// The homogeneous protocol (mix, settle, initial period) and the steady run at the case's
/// angle, analysed from where it became steady, unless it arrested.
fn steady_flow(study: &Study, found: &mut Findings) -> Result<(), StudyError> {
    let stages = protocol::homogeneous(study.angle, &study.times);
    let done = study.stages(&stages, "homogeneous")?;
    if done.len() < stages.len() {
        found.notes.push(format!(
            "the steady run is not recorded yet ({} of {} stages): not analysed",
            done.len(),
            stages.len()
        ));
        return Ok(());
    }
    found.stage_walls(&done);
    note_settling(study, &done[1], &mut found.notes);
    note_flow_states(&done, &mut found.arrested, &mut found.notes);
    let last = done.last().expect("stages");
    let mut scfg = protocol::stage_config(&study.cfg, stages.last().expect("stages"));
    let flow = last.flow.clone().unwrap_or_default();
    if let Some(t) = flow.average_from {
        scfg.analysis.averaging.t_start = t;
    }
    found.steady_reached_at = flow.steady.as_ref().map(|v| v.reached_at);
    if let Some(t) = found.steady_reached_at {
        found.notes.push(format!(
            "the steady run met the steadiness criterion at t = {t:.1} and was averaged from there to t = {:.1} ({})",
            last.status.time, flow.criterion
        ));
    }
    found.notes.extend(flow.notes.iter().cloned());
    if flow.arrested_at.is_some() {
        found.notes.push(
            "the steady run arrested: it is not analysed (its profiles would be those of a static pile)"
                .into(),
        );
    }
    let dir = if flow.arrested_at.is_none() {
        let dir = analyse(last, &scfg)?;
        read_steady_analyses(last, &dir, found)?;
        note_recorded_span(scfg.analysis.averaging.t_start, found);
        found.steady_dir = Some(dir.clone());
        dir
    } else {
        last.dir.join("analysis")
    };
    for f in STEADY_ANALYSIS_FILES {
        found.copies.push((dir.join(f), format!("steady_{f}")));
    }
    stage_files(&mut found.copies, &last.dir, "steady");
    Ok(())
}

/// The note on a steady run whose recording starts after its averaging does (the early segments
/// of a run carried between machines, then averaged longer with `--average`): the profiles
/// average the recorded frames only.
fn note_recorded_span(t_start: f64, found: &mut Findings) {
    let Some(p) = found.steady_summary.as_ref() else {
        return;
    };
    if p.t_first > t_start + 1e-6 {
        found.notes.push(format!(
            "the steady run's recording starts at t = {:.1}, after its averaging does (t = {t_start:.1}; the earlier segments were not carried): the steady profiles average the frames of t = {:.1}–{:.1} only",
            p.t_first, p.t_first, p.t_last
        ));
    }
}

/// The note on the settling at 0°: where the kinetic energy ended against the threshold.
fn note_settling(study: &Study, settle: &StageOutcome, notes: &mut Vec<String>) {
    let (n, n_paper) = (study.n, study.n_paper);
    notes.push(format!(
        "settling at 0°: kinetic energy {:.3e} mgd at t = {:.2} ({}; threshold {:.3e} = 1e-5 x {n}/{n_paper} bodies)",
        settle.status.kinetic_energy,
        settle.status.time,
        if settle.status.settled { "below the threshold" } else { "threshold not reached in the longest settling time" },
        study.times.settle_ke
    ));
}

/// Reads the steady run's profiles (required), diffusivity and rotation from its analysis in
/// `dir`.
fn read_steady_analyses(
    last: &StageOutcome,
    dir: &Path,
    found: &mut Findings,
) -> Result<(), StudyError> {
    let text = std::fs::read_to_string(dir.join("profiles.json"))
        .map_err(|e| io_err(&dir.join("profiles.json"), e))?;
    found.steady_summary = Some(
        serde_json::from_str(&text).map_err(|e| StudyError::Analysis {
            stage: last.name.clone(),
            msg: e.to_string(),
        })?,
    );
    found.diffusivity = read_json(&dir.join("diffusivity.json"));
    found.rotation = read_json(&dir.join("rotation.json"));
    Ok(())
}

/// The normally graded start and the segregation dynamics at the case's angle: the centroid
/// fit, and steady profiles from the run's end when no steady run gave them.
fn segregation_dynamics(study: &Study, found: &mut Findings) -> Result<(), StudyError> {
    let b_below = !study.case.starts_with("EV");
    let stages = protocol::graded(study.angle, b_below, &study.times);
    let done = study.stages(&stages, "graded")?;
    if done.len() < stages.len() {
        found
            .notes
            .push("the graded run is not recorded yet: not analysed".into());
        return Ok(());
    }
    found.stage_walls(&done);
    note_flow_states(&done, &mut found.arrested, &mut found.notes);
    let last = done.last().expect("stages");
    let stage = stages.last().expect("stages");
    let gcfg = centroid_fit_config(study, stage, last, found);
    let dir = analyse(last, &gcfg)?;
    found.centroids = read_json(&dir.join("centroids.json"));
    if last.flow.is_none() {
        flow_state_from_replay(last, &dir, found);
    }
    if let Some(t0) = found
        .centroids
        .as_ref()
        .and_then(|c| jf(c, &["time_origin"]))
    {
        found.notes.push(format!(
            "the centroid fit starts at t = {t0:.2} of the graded run (t' = 0 there)"
        ));
    }
    for f in ["centroids.csv", "centroids.svg", "centroids.json"] {
        found.copies.push((dir.join(f), format!("dynamics_{f}")));
    }
    for f in ["flow_state.csv", "flow_state.json"] {
        found
            .copies
            .push((dir.join(f), format!("dynamics_replay_{f}")));
    }
    steady_profiles_from_graded_end(study, stage, last, found)?;
    stage_files(&mut found.copies, &last.dir, "dynamics");
    Ok(())
}

/// The analyses of the graded run: the centroid fit only (after the starting lattice's
/// collapse, before an arrest, with the steady run's δ where it has one).
fn centroid_fit_config(
    study: &Study,
    stage: &protocol::Stage,
    last: &StageOutcome,
    found: &mut Findings,
) -> Config {
    let mut gcfg = protocol::stage_config(&study.cfg, stage);
    gcfg.analysis.consumers.diffusivity = false;
    gcfg.analysis.consumers.rotation = false;
    gcfg.analysis.flow_state.window = study.times.steady_window;
    let flow = last.flow.clone().unwrap_or_default();
    if let Some(t) = flow.arrested_at {
        gcfg.analysis.centroid.fit_until = Some(t);
        found.notes.push(format!(
            "the graded run arrested at t = {t:.1}: the centroid fit uses the frames before that only"
        ));
    }
    found.graded_steady_from = flow.steady.as_ref().map(|v| v.steady_from);
    // leave the collapse of the starting lattice out of the fit
    gcfg.analysis.centroid.fit_from = 10.0 * study.opts.scale;
    gcfg.analysis.centroid.fit_after_collapse = true;
    if let Some(d) = found.steady_summary.as_ref().map(|s| s.delta.mean) {
        if d.is_finite() && d > 0.0 {
            gcfg.analysis.centroid.delta = Some(d);
        }
    }
    found.notes.push(format!(
        "centroid fit of the graded run from t = {} or later, once the starting lattice has collapsed (centroids.json notes when), δ {}",
        gcfg.analysis.centroid.fit_from,
        match gcfg.analysis.centroid.delta {
            Some(d) => format!("= {d:.3} from the steady run"),
            None => "from the graded run's own φ profile".into(),
        }
    ));
    gcfg
}

/// The graded run's flow state from its replay (in `dir`), for a run recorded without the
/// online guard (an older granflow, or still running): the replay's flow_state consumer has
/// the same tests on the same frame signals.
fn flow_state_from_replay(last: &StageOutcome, dir: &Path, found: &mut Findings) {
    if let Some(f) = read_json(&dir.join("flow_state.json")) {
        found.graded_steady_from = jf(&f, &["steady", "steady_from"]);
        if let Some(t) = jf(&f, &["arrested_at"]) {
            found.arrested.push((last.name.clone(), t));
            found.notes.push(format!(
                "warning: the replay finds the graded run arrested from t = {t:.1}; re-run the report with the fit cut there"
            ));
        }
        found
            .notes
            .push("flow state of the graded run from its replay (no online guard)".into());
    }
}

/// Steady profiles from the end of the graded run, once it is steady (the paper found both
/// starts give the same steady profiles): the case's steady profiles when no steady run gave
/// them, and otherwise compared with the steady run's (finding 7, [`super::both_starts`]).
fn steady_profiles_from_graded_end(
    study: &Study,
    stage: &protocol::Stage,
    last: &StageOutcome,
    found: &mut Findings,
) -> Result<(), StudyError> {
    let Some(t_s) = found.graded_steady_from else {
        found.notes.push(match found.steady_summary {
            None => "the graded run is not steady by the flow-state test: no steady profiles from its end".into(),
            Some(_) => "the graded run is not steady by the flow-state test: the two starts' steady profiles are not compared (finding 7)".into(),
        });
        return Ok(());
    };
    let mut ecfg = protocol::stage_config(&study.cfg, stage);
    ecfg.analysis.averaging.t_start = t_s;
    ecfg.analysis.consumers.centroids = false;
    let edir = analyse_into(last, &ecfg, "analysis-steady-end")?;
    for f in STEADY_ANALYSIS_FILES {
        found.copies.push((edir.join(f), format!("graded_end_{f}")));
    }
    match &found.steady_dir {
        None => {
            let p = edir.join("profiles.json");
            found.steady_summary = read_json(&p).and_then(|v| serde_json::from_value(v).ok());
            found.diffusivity = read_json(&edir.join("diffusivity.json"));
            found.rotation = read_json(&edir.join("rotation.json"));
            found.notes.push(format!(
                "steady profiles from the end of the graded run, averaged from t = {t_s:.1} where it became steady by the flow-state test (no steady run from the homogeneous start)"
            ));
        }
        Some(sdir) => match super::both_starts::compare_dirs(sdir, &edir, "B") {
            Ok(b) => {
                found.notes.push(format!(
                    "both starts (finding 7): the graded run's end, steady from t = {t_s:.1}, against the steady run: {} (both_starts.csv)",
                    b.verdict()
                ));
                found.both_starts = Some(b);
            }
            Err(e) => found
                .notes
                .push(format!("both starts (finding 7) not compared: {e}")),
        },
    }
    Ok(())
}

/// The summary of the case from what its stages found.
fn study_summary(study: &Study, changes: Vec<String>, mut found: Findings) -> StudySummary {
    let species = species_table(&study.cfg, &mut found);
    let dg_ratio = species[1].d_g / species[0].d_g;
    let rg_ratio = species[1]
        .r_g_table
        .zip(species[0].r_g_table)
        .map(|(b, a)| b / a);
    let mut summary = StudySummary {
        case: study.case.clone(),
        scale: study.opts.scale,
        time_scale: study.opts.time_factor(),
        changes,
        angle_deg: study.angle,
        box_xz: [study.cfg.chute.lx, study.cfg.chute.lz],
        dg_ratio,
        rg_ratio,
        rising_dynamics: rising_against_mixed_reference(&species),
        paper: paper_expectation(&study.case, study.angle),
        stages: std::mem::take(&mut found.stages_wall),
        steady_reached_at: found.steady_reached_at,
        graded_steady_from: found.graded_steady_from,
        arrested: std::mem::take(&mut found.arrested),
        both_starts: found.both_starts.take(),
        ..Default::default()
    };
    if let Some(p) = &found.steady_summary {
        steady_flow_values(&mut summary, p, &mut found.notes);
    }
    if let (Some(d), Some(m)) = (
        &found.diffusivity,
        found
            .steady_summary
            .as_ref()
            .and_then(|p| p.mid_slope.as_ref()),
    ) {
        let (v, e) = crate::analysis::mid_slope::segregation_flux(
            jf(d, &["mixture_dense", "value"]),
            jf(d, &["mixture_dense", "err"]),
            m,
        );
        summary.segregation_flux = Value { value: v, err: e };
    }
    summary.species = species;
    summary.notes = found.notes;
    summary
}

/// Which species rose in the graded run: the one that ends above the fully mixed reference
/// by more than two standard errors (where it ends up, not the direction it moved).
fn rising_against_mixed_reference(species: &[StudySpecies]) -> Option<String> {
    let risers: Vec<&StudySpecies> = species
        .iter()
        .filter(|s| s.verdict.as_deref() == Some("rises"))
        .collect();
    (risers.len() == 1).then(|| risers[0].letter.clone())
}

/// The steady run's bulk values (δ, μ, φ, I), its Péclet fit and mid-layer slope (and with it
/// the species rising in the steady profile), with notes on what could not be named.
fn steady_flow_values(summary: &mut StudySummary, p: &ProfileSummary, notes: &mut Vec<String>) {
    summary.delta = stat(&p.delta);
    summary.mu = stat(&p.mu);
    summary.phi = stat(&p.phi);
    summary.inertial_number = stat(&p.inertial_number);
    if let Some(m) = &p.mid_slope {
        summary.mid_slope = Value::with_err(m.value, m.err);
        let seg = p.segregation.as_ref();
        if let Some(e) = seg.and_then(|s| s.error.as_ref()) {
            notes.push(format!("Péclet fit: {e}"));
        } else if let Some(seg) = seg {
            summary.pe = Value::with_err(seg.pe, seg.pe_err);
        }
        if m.significant(2.0) {
            summary.rising_steady = Some(if m.value > 0.0 { "B" } else { "A" }.to_string());
        } else {
            notes.push(format!(
                "steady profile: the mid-layer slope d(phi_B/phi)/dy = {:.4} ± {:.4} per d is within two standard errors of 0, so no species is named as rising",
                m.value, m.err
            ));
        }
    }
    if p.inertial_number.mean.is_finite() && p.inertial_number.mean <= 1e-4 {
        notes.push(format!(
            "the steady run stopped flowing (depth-averaged I = {:.2e}): the layer is too thin for this angle (below h_stop); its profiles are those of a static pile",
            p.inertial_number.mean
        ));
    }
    notes.extend(p.notes.iter().filter(|n| n.contains("warning")).cloned());
}

/// The species table: each species' shape and size, its centroid fit in the graded run, and
/// its diffusivity, concentration and rotation in the steady run.
fn species_table(cfg: &Config, found: &mut Findings) -> Vec<StudySpecies> {
    let mut species = Vec::new();
    for (k, s) in cfg.species.iter().enumerate() {
        let mut sp = species_entry(k, s);
        if let Some(c) = &found.centroids {
            if let Some(e) = c["species"].get(k) {
                centroid_fit_values(&mut sp, c, e, &mut found.notes);
            }
        }
        if let Some(d) = &found.diffusivity {
            if let Some(e) = d["species"].get(k) {
                sp.diffusivity = Value {
                    value: jf(e, &["dense_pooled", "value"]),
                    err: jf(e, &["dense_pooled", "err"]),
                };
            }
        }
        if let Some(p) = &found.steady_summary {
            if let Some(e) = p.species.get(k) {
                sp.concentration = stat(&e.conc_dense);
            }
        }
        if let Some(e) = found.rotation.as_ref().and_then(|r| r["species"].get(k)) {
            sp.rotation_ratio = Value {
                value: jf(e, &["ratio_to_half_shear", "mean"]),
                err: jf(e, &["ratio_to_half_shear", "err"]),
            };
        }
        species.push(sp);
    }
    species
}

/// Species `k` of the configuration as the table has it, before any analysis: letter, name,
/// λ (1 for a sphere), d, N, d_g and the paper's r_g.
fn species_entry(k: usize, s: &crate::config::SpeciesConfig) -> StudySpecies {
    let lambda = if s.shape == ShapeKind::Sphere {
        1.0
    } else {
        s.lambda
    };
    let r_g_table = crate::study::tables::table_rg(s.diameter, Some(lambda));
    let letter = ["A", "B"][k.min(1)].to_string();
    StudySpecies {
        letter: letter.clone(),
        name: s.name.clone(),
        lambda,
        diameter: s.diameter,
        count: s.count,
        d_g: crate::geometry::shape::geometric_diameter(s.diameter, lambda),
        r_g_table,
        ..Default::default()
    }
}

/// A species' centroid fit `e` of the graded run (in `centroids`, whose δ converts the fitted
/// heights to d) against the fully mixed reference; its failures and warnings as notes.
fn centroid_fit_values(
    sp: &mut StudySpecies,
    centroids: &serde_json::Value,
    e: &serde_json::Value,
    notes: &mut Vec<String>,
) {
    let delta = jf(centroids, &["delta"]);
    sp.y_g0 = jf(e, &["fit", "y0"]).zip(delta).map(|(a, d)| a * d);
    sp.y_gf = jf(e, &["fit", "yf"]).zip(delta).map(|(a, d)| a * d);
    sp.tau_c = jf(e, &["fit", "tau_c"]);
    sp.tau_c_time = jf(e, &["tau_c_time"]);
    sp.xi_s = jf(e, &["xi_s"]);
    sp.y_g_start = jf(e, &["y_g_fit_start"]);
    sp.y_g_end = jf(e, &["y_g_last"]);
    sp.xi_s_mixed = jf(e, &["xi_s_mixed"]);
    sp.above_mixed = Value {
        value: e["above_mixed"].get(0).and_then(|v| v.as_f64()),
        err: e["above_mixed"].get(1).and_then(|v| v.as_f64()),
    };
    sp.verdict = e["verdict"].as_str().map(String::from);
    for key in ["error", "warning"] {
        if let Some(msg) = e[key].as_str() {
            notes.push(format!("centroid fit of {}: {msg}", sp.name));
        }
    }
}

/// The report: the analyses' files (time series thinned), `summary.json` and `summary.md`.
fn write_report(
    report: &Path,
    copies: &[(PathBuf, String)],
    summary: &StudySummary,
) -> Result<(), StudyError> {
    for (src, name) in copies {
        if src.exists() {
            let dst = report.join(name);
            copy_thinned(src, &dst, REPORT_MAX_ROWS).map_err(|e| io_err(&dst, e))?;
        }
    }
    let json = serde_json::to_string_pretty(summary).expect("plain struct") + "\n";
    let p = report.join("summary.json");
    std::fs::write(&p, json).map_err(|e| io_err(&p, e))?;
    let p = report.join("summary.md");
    std::fs::write(&p, summary_markdown(summary)).map_err(|e| io_err(&p, e))?;
    let p = report.join("both_starts.csv");
    match &summary.both_starts {
        Some(b) => std::fs::write(&p, b.csv()).map_err(|e| io_err(&p, e))?,
        // an earlier report's comparison does not stay beside this one
        None if p.exists() => std::fs::remove_file(&p).map_err(|e| io_err(&p, e))?,
        None => {}
    }
    Ok(())
}

/// The analysis files of a steady profile that the report copies.
const STEADY_ANALYSIS_FILES: [&str; 9] = [
    "profiles.csv",
    "profiles.svg",
    "profiles.json",
    "diffusivity.csv",
    "diffusivity.svg",
    "diffusivity.json",
    "rotation.csv",
    "rotation.svg",
    "rotation.json",
];

/// Queues a stage's own files (energy and flow state) for the report as `<prefix>_<file>`.
fn stage_files(copies: &mut Vec<(PathBuf, String)>, dir: &Path, prefix: &str) {
    for f in ["energy.csv", "flow_state.csv", "flow_state.json"] {
        copies.push((dir.join(f), format!("{prefix}_{f}")));
    }
}

/// Adds every stage's arrest to `arrested` and `notes`.
fn note_flow_states(
    done: &[protocol::StageOutcome],
    arrested: &mut Vec<(String, f64)>,
    notes: &mut Vec<String>,
) {
    for o in done {
        if let Some(t) = o.flow.as_ref().and_then(|f| f.arrested_at) {
            arrested.push((o.name.clone(), t));
            notes.push(format!(
                "warning: stage {} arrested at t = {t:.1} and stopped there ({})",
                o.name,
                o.status.ended_early.as_deref().unwrap_or("")
            ));
        }
        if let Some(n) = o.flow.as_ref().and_then(|f| drift_note(&o.name, f)) {
            notes.push(n);
        }
    }
}

/// What the last windows' test of a flowing stage still resolves, if any signal differs: how
/// far from steady a stage without a verdict still was; for a stage steady by the test, the
/// drift its last two windows still show at its end (over the averaging where that is two
/// windows long, as at full depth), which the averaged profiles include.
fn drift_note(stage: &str, f: &super::guard::FlowStateReport) -> Option<String> {
    let c = f.last_check.as_ref().filter(|_| f.arrested_at.is_none())?;
    if c.signals.iter().all(|p| p.agrees) {
        return None;
    }
    let what = c.describe_differing();
    Some(match &f.steady {
        None => format!(
            "stage {stage}: at t = {:.1} its two last windows still differ: {what}",
            c.at
        ),
        Some(v) => format!(
            "stage {stage}: steady by the test at t = {:.1}, but the same test at t = {:.1}, over its last two windows, still resolves a drift: {what}",
            v.reached_at, c.at
        ),
    })
}

/// Time series in the report (energy, centroids) keep at most this many rows; the stage
/// directories keep every row.
pub const REPORT_MAX_ROWS: usize = 1000;

/// Copy a file; a CSV with more than `max_rows` data rows keeps its header line(s) (the first
/// line and lines starting with '#') and every k-th row, the first and the last.
fn copy_thinned(src: &Path, dst: &Path, max_rows: usize) -> std::io::Result<()> {
    if src.extension().and_then(|e| e.to_str()) != Some("csv") {
        return std::fs::copy(src, dst).map(|_| ());
    }
    let text = std::fs::read_to_string(src)?;
    let mut lines = text.lines();
    let mut out: Vec<&str> = lines.next().into_iter().collect();
    let mut rows = Vec::new();
    for l in lines {
        if l.starts_with('#') {
            out.push(l);
        } else {
            rows.push(l);
        }
    }
    let every = rows.len().div_ceil(max_rows.max(1)).max(1);
    for (k, l) in rows.iter().enumerate() {
        if k % every == 0 || k + 1 == rows.len() {
            out.push(l);
        }
    }
    let mut s = out.join("\n");
    s.push('\n');
    std::fs::write(dst, s)
}

fn fmt_v(v: &Value, digits: usize) -> String {
    match (v.value, v.err) {
        (Some(x), Some(e)) => format!("{x:.digits$} ± {e:.digits$}"),
        (Some(x), None) => format!("{x:.digits$}"),
        _ => "–".into(),
    }
}

fn fmt_o(v: Option<f64>, digits: usize) -> String {
    v.map(|x| format!("{x:.digits$}"))
        .unwrap_or_else(|| "–".into())
}

/// The report's table, beside the paper's values and trends.
pub fn summary_markdown(s: &StudySummary) -> String {
    let mut m = String::new();
    md_scale(&mut m, s);
    md_species_table(&mut m, s);
    md_paper_table(&mut m, s);
    if let Some(b) = &s.both_starts {
        m.push_str(&b.markdown());
    }
    md_stages_and_notes(&mut m, s);
    let _ = writeln!(
        m,
        "\nFiles: steady_profiles.svg (the six-panel profile figure), steady_diffusivity.svg (D(y)), steady_rotation.svg (ω_z against γ̇), dynamics_centroids.svg (y_G(t) with its fit), and their CSV/JSON."
    );
    m
}

/// The report's title, scale, box and angle, and what the scale changed.
fn md_scale(m: &mut String, s: &StudySummary) {
    let _ = writeln!(m, "# granflow study {}\n", s.case);
    let _ = writeln!(
        m,
        "Scale {} (time scale {:.4}); box {} x {}; β = {}°.",
        s.scale, s.time_scale, s.box_xz[0], s.box_xz[1], s.angle_deg
    );
    if s.changes.is_empty() {
        let _ = writeln!(m, "Full scale: the paper's box, numbers and times.");
    } else {
        let _ = writeln!(m, "\nWhat the scale changed against the paper's setup:");
        for c in &s.changes {
            let _ = writeln!(m, "- {c}");
        }
    }
}

/// The species table: sizes, the centroid fit of the graded run against the fully mixed
/// reference, and the steady run's diffusivity, concentration and rotation.
fn md_species_table(m: &mut String, s: &StudySummary) {
    let _ = writeln!(m, "\n| species | λ | d | N | d_g | r_g (table) | y_G: fit start → end | y_Gf (fit) | τ_c [√(δ/g)] | τ_c [√(d/g)] | ξ_s | ξ_s if fully mixed | y′_G,end − y′_mix | vs mixed | D (dense) | φ_X/φ (dense) | abs(mean ω_z)/(½γ̇) |");
    let _ = writeln!(
        m,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for sp in &s.species {
        let _ = writeln!(
            m,
            "| {} | {} | {:.4} | {} | {:.4} | {} | {} → {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            if sp.name == sp.letter {
                sp.letter.clone()
            } else {
                format!("{} ({})", sp.letter, sp.name)
            },
            sp.lambda,
            sp.diameter,
            sp.count,
            sp.d_g,
            fmt_o(sp.r_g_table, 3),
            fmt_o(sp.y_g_start, 2),
            fmt_o(sp.y_g_end, 2),
            fmt_o(sp.y_gf, 2),
            fmt_o(sp.tau_c, 2),
            fmt_o(sp.tau_c_time, 1),
            fmt_o(sp.xi_s, 4),
            fmt_o(sp.xi_s_mixed, 4),
            fmt_v(&sp.above_mixed, 4),
            sp.verdict.as_deref().unwrap_or("–"),
            fmt_v(&sp.diffusivity, 4),
            fmt_v(&sp.concentration, 3),
            fmt_v(&sp.rotation_ratio, 3)
        );
    }
}

/// The table of quantities beside the paper's: angle, size ratios and the rising species,
/// then the steady flow and the flow states.
fn md_paper_table(m: &mut String, s: &StudySummary) {
    let p = &s.paper;
    let _ = writeln!(m, "\n| quantity | granflow | paper |");
    let _ = writeln!(m, "|---|---|---|");
    let _ = writeln!(
        m,
        "| β [deg] | {} | {} (caption) |",
        s.angle_deg, p.angle_deg
    );
    let _ = writeln!(m, "| d_g^B/d_g^A | {:.3} | |", s.dg_ratio);
    let _ = writeln!(m, "| r_g^B/r_g^A (table) | {} | |", fmt_o(s.rg_ratio, 3));
    let _ = writeln!(
        m,
        "| rising species, graded run (ends above the fully mixed reference by > 2 SE) | {} | {} ({}) |",
        s.rising_dynamics.as_deref().unwrap_or("–"),
        p.rising,
        p.note
    );
    let _ = writeln!(
        m,
        "| rising species, steady profile | {} | {} |",
        s.rising_steady.as_deref().unwrap_or("–"),
        p.rising
    );
    md_steady_flow_rows(m, s);
    md_flow_state_rows(m, s);
}

/// Rows of the steady flow: δ, Pe, the mid-layer slope, the segregation flux and the dense
/// region's μ, φ and I.
fn md_steady_flow_rows(m: &mut String, s: &StudySummary) {
    let p = &s.paper;
    let _ = writeln!(
        m,
        "| δ [d] | {} | ≈ 26–27 at full scale (docs/physics.md §6) |",
        fmt_v(&s.delta, 2)
    );
    let _ = writeln!(m, "| Pe | {} | |", fmt_v(&s.pe, 2));
    let _ = writeln!(
        m,
        "| mid-layer d(φ_B/φ)/dy [1/d] | {} | |",
        fmt_v(&s.mid_slope, 4)
    );
    let _ = writeln!(
        m,
        "| S = abs(D dφ_B/φ/dy) [√(gd)] | {} | |",
        fmt_v(&s.segregation_flux, 5)
    );
    let _ = writeln!(
        m,
        "| μ (dense region) | {} | tan β = {:.4} |",
        fmt_v(&s.mu, 4),
        s.angle_deg.to_radians().tan()
    );
    let _ = writeln!(
        m,
        "| φ (dense region) | {} | {} (derived from the paper's φ(I) parameters) |",
        fmt_v(&s.phi, 4),
        fmt_o(p.phi_derived, 3)
    );
    let _ = writeln!(
        m,
        "| I (dense region) | {} | {} (derived from the paper's μ(I) parameters) |",
        fmt_v(&s.inertial_number, 4),
        fmt_o(p.inertial_number_derived, 3)
    );
}

/// Rows of the flow states: when the steady and graded runs were steady, which stages
/// arrested.
fn md_flow_state_rows(m: &mut String, s: &StudySummary) {
    let _ = writeln!(
        m,
        "| steady run: steadiness reached at t | {} | |",
        fmt_o(s.steady_reached_at, 1)
    );
    let _ = writeln!(
        m,
        "| graded run: steady from t | {} | |",
        fmt_o(s.graded_steady_from, 1)
    );
    let _ = writeln!(
        m,
        "| arrested stages | {} | |",
        if s.arrested.is_empty() {
            "none".to_string()
        } else {
            s.arrested
                .iter()
                .map(|(n, t)| format!("{n} at t = {t:.1}"))
                .collect::<Vec<_>>()
                .join(", ")
        }
    );
}

/// The stages' wall times and steps, and the notes.
fn md_stages_and_notes(m: &mut String, s: &StudySummary) {
    let _ = writeln!(m, "\nStages (wall seconds over all invocations, steps):\n");
    for (name, w, steps) in &s.stages {
        let _ = writeln!(m, "- {name}: {w:.0} s, {steps} steps");
    }
    if !s.notes.is_empty() {
        let _ = writeln!(m, "\nNotes:\n");
        for n in &s.notes {
            let _ = writeln!(m, "- {n}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The report says what the last windows' test still resolves: for a stage without a
    /// verdict how far from steady it was, for a steady one the drift left over its averaging
    /// (the full-depth SS4 steady run: steady at t = 7 774.5, its centroids still drifting by
    /// ≈ 0.05 d per 1 000 time units at the end), and nothing when every signal agrees.
    #[test]
    fn the_report_notes_the_drift_the_last_test_still_resolves() {
        use crate::analysis::flow_state::{SteadyVerdict, WindowPair};
        use crate::study::guard::{FlowStateReport, LastCheck};
        let pair = |name: &str, agrees: bool| WindowPair {
            name: name.into(),
            mean_first: 10.54,
            se_first: 0.01,
            mean_second: 10.51,
            se_second: 0.01,
            trend_change: if agrees { 0.001 } else { -0.047 },
            trend_change_se: 0.009,
            agrees,
        };
        let check = |agrees: bool| LastCheck {
            at: 8774.5,
            signals: vec![pair("delta", true), pair("yG_A", agrees)],
        };
        let mut f = FlowStateReport {
            last_check: Some(check(false)),
            ..Default::default()
        };
        let n = drift_note("steady", &f).unwrap();
        assert!(
            n.contains("still differ") && n.contains("yG_A") && !n.contains("delta"),
            "{n}"
        );
        f.steady = Some(SteadyVerdict {
            steady_from: 6774.5,
            reached_at: 7774.5,
            signals: vec![],
        });
        let n = drift_note("steady", &f).unwrap();
        assert!(
            n.contains("steady by the test at t = 7774.5") && n.contains("t = 8774.5"),
            "{n}"
        );
        assert!(n.contains("yG_A"), "{n}");
        f.last_check = Some(check(true));
        assert_eq!(drift_note("steady", &f), None);
        f.last_check = Some(check(false));
        f.arrested_at = Some(100.0);
        assert_eq!(
            drift_note("steady", &f),
            None,
            "an arrested stage has its own note"
        );
    }

    /// A study begun under the older defaults (the full-depth EV2 carried since session 8,
    /// graded run and longest run-in 12 000, window 250) resumed with no `--dynamics` or
    /// `--run-in` keeps its durations: only the window is revised. Without the record's
    /// durations, today's EV defaults (30 000) would lengthen both.
    #[test]
    fn a_study_keeps_the_durations_it_recorded_unless_an_option_lengthens_them() {
        let dir = tempfile::tempdir().unwrap();
        let carried = include_str!("testdata/ev2-full-debug-text.toml");
        std::fs::write(dir.path().join("study.toml"), carried).unwrap();
        let opts = StudyOptions {
            box_side: Some(10.0),
            sample_every: 5000,
            ..StudyOptions::new("EV2", dir.path())
        };
        use super::super::identity::{IdentityMatch, StudyIdentity};
        let revised = |o: &StudyOptions| match StudyIdentity::of(o).compare(carried) {
            IdentityMatch::Revised(notes) => notes,
            other => panic!("{other:?}"),
        };
        let kept = with_recorded_durations(&opts);
        assert_eq!(kept.final_times().dynamics, 12000.0);
        assert_eq!(kept.final_times().steady_run_in, 12000.0);
        let notes = revised(&kept);
        assert!(notes.len() == 1 && notes[0].contains("window"), "{notes:?}");
        assert_eq!(
            revised(&opts).len(),
            3,
            "today's defaults would lengthen both"
        );
        // an option still lengthens
        let longer = StudyOptions {
            dynamics: Some(30000.0),
            ..opts.clone()
        };
        let notes = revised(&with_recorded_durations(&longer));
        assert!(
            notes.len() == 2 && notes[1].contains("graded run"),
            "{notes:?}"
        );
        // no record: the defaults
        let fresh = StudyOptions::new("EV2", &dir.path().join("new"));
        assert_eq!(
            with_recorded_durations(&fresh).final_times().dynamics,
            30000.0
        );
    }

    /// The graded run of a study follows τ_c of its family as measured at full depth
    /// (`protocol::graded_duration`): 12 000 for SS, 30 000 for EV and VV (the EV2 run's fitted
    /// τ of ≈ 10 000 and more; 12 000 was the default for every case before), with the
    /// longest run-in of the steady run as long, scaled by s² at reduced scale; `--dynamics`
    /// still replaces it.
    #[test]
    fn the_graded_run_lasts_three_measured_segregation_times_of_its_family() {
        let dynamics = |case: &str| {
            StudyOptions::new(case, "unused".as_ref())
                .final_times()
                .dynamics
        };
        assert_eq!(dynamics("SS4"), 12000.0);
        assert_eq!(dynamics("SS1"), 12000.0);
        for case in ["EV1", "EV2", "ev4", "VV1", "VV4"] {
            assert_eq!(dynamics(case), 30000.0, "{case}");
        }
        let mut reduced = StudyOptions::new("EV2", "unused".as_ref());
        reduced.scale = 0.4;
        assert!((reduced.final_times().dynamics - 30000.0 * 0.16).abs() < 1e-9);
        reduced.dynamics = Some(3000.0);
        assert_eq!(reduced.final_times().dynamics, 3000.0);
        // what `granflow study` announces counts only the parts it runs
        let mut full = StudyOptions::new("EV2", "unused".as_ref());
        let steady_part = 100.0 + 400.0 + 20.0 + 30000.0 + 1000.0;
        assert_eq!(full.longest_time(), steady_part + 30000.0);
        full.parts.dynamics = false;
        assert_eq!(full.longest_time(), steady_part);
        full.parts = Parts {
            steady: false,
            dynamics: true,
        };
        assert_eq!(full.longest_time(), 30000.0);
        // the longest run-in follows; the other durations are the same for every family
        let (ss, ev) = (
            ProtocolTimes::for_case("SS4"),
            ProtocolTimes::for_case("EV2"),
        );
        assert_eq!((ss.steady_run_in, ev.steady_run_in), (12000.0, 30000.0));
        let rest = |t: ProtocolTimes| ProtocolTimes {
            dynamics: 0.0,
            steady_run_in: 0.0,
            ..t
        };
        assert_eq!(rest(ss), rest(ev));
        // names too short for a family are not EV or VV (and never panic)
        for name in ["", "E", "é"] {
            assert_eq!(protocol::graded_duration(name), 12000.0, "{name:?}");
        }
    }

    /// Every row of every table in the report has as many cells as its header (a column added
    /// to the rows but not the header shifted every value one column over).
    #[test]
    fn report_tables_have_as_many_cells_as_headers() {
        let mut s = StudySummary {
            case: "SS4".into(),
            species: vec![StudySpecies::default(), StudySpecies::default()],
            ..Default::default()
        };
        s.species[0].verdict = Some("sinks".into());
        s.arrested = vec![("steady".into(), 12.0)];
        let md = summary_markdown(&s);
        let mut header: Option<usize> = None;
        for line in md.lines() {
            if !line.starts_with('|') {
                header = None;
                continue;
            }
            let cells = line.matches('|').count();
            match header {
                None => header = Some(cells),
                Some(h) => assert_eq!(cells, h, "{line}\n{md}"),
            }
        }
        assert!(md.contains("steady at t = 12.0"));
    }
}
