//! Driving a run: output directory, start or resume, the step loop with thermo output, periodic
//! checkpoints and a clean stop on Ctrl-C or error (a checkpoint is always written on the way out).

use crate::config::{Config, ConfigError, ListChoice};
use crate::engine::solver::{ListChange, Solver, SolverError, SolverState, StageTimers};
use crate::setup::checkpoint::{self, CheckpointError};
use crate::setup::chute::{self, ChuteError};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Chute(#[from] ChuteError),
    #[error(transparent)]
    Solver(#[from] SolverError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// A checkpoint start refused (boxed: the largest variant otherwise).
    #[error(transparent)]
    Start(Box<crate::setup::restart::StartError>),
    #[error("output directory {path}: {msg}")]
    Output { path: String, msg: String },
    /// The run directory cannot be used as asked (not empty, complete, edited): bad input.
    #[error("{path}: {msg}")]
    Refused { path: String, msg: String },
    #[error("{0}")]
    Stream(String),
}

impl RunError {
    /// Whether the error is the user's input (a configuration, data file, checkpoint or run
    /// directory refused), not a failure while running.
    pub fn is_bad_input(&self) -> bool {
        match self {
            RunError::Config(_) | RunError::Refused { .. } => true,
            // the checkpoint a new run starts from is input, unreadable or not
            RunError::Start(_) => true,
            // a checkpoint refused when read; not a failure to write one
            RunError::Checkpoint(c) => !matches!(c, CheckpointError::Io { .. }),
            RunError::Chute(c) => !matches!(c, ChuteError::Solver(_) | ChuteError::Cache { .. }),
            _ => false,
        }
    }
}

impl From<crate::setup::restart::StartError> for RunError {
    fn from(e: crate::setup::restart::StartError) -> RunError {
        RunError::Start(Box::new(e))
    }
}

fn refused(p: &Path, msg: impl std::fmt::Display) -> RunError {
    RunError::Refused {
        path: p.display().to_string(),
        msg: msg.to_string(),
    }
}

/// A hook called after every step with the solver (read-only); used to publish frames.
pub trait StepObserver {
    /// Called once before the first step (also on resume).
    fn start(&mut self, _solver: &Solver) -> Result<(), RunError> {
        Ok(())
    }
    /// Called before each step (may ask the solver to keep per-pair forces).
    fn before_step(&mut self, _solver: &mut Solver) {}
    /// Whether the state after `step` must be synchronised for this observer (it reads it then).
    /// The default is every step.
    fn needs_sync(&self, _step: u64) -> bool {
        true
    }
    /// Called after each synchronised step.
    fn after_step(&mut self, solver: &Solver) -> Result<(), RunError>;
    /// Called once at the end, also after an error or interrupt; returns summary lines.
    fn finish(&mut self, _solver: &Solver) -> Result<Vec<String>, RunError> {
        Ok(vec![])
    }
    /// Asked after each synchronised step: `Some(reason)` ends the run there, as complete (a
    /// flow guard: the flow arrested, or a steady run has averaged long enough).
    fn stop(&self) -> Option<String> {
        None
    }
}

/// How a run is driven.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Output directory; it must not exist or be empty (unless resuming into it).
    pub out: PathBuf,
    /// Continue from the checkpoint in this run directory.
    pub resume: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// Stop after this many steps of this invocation (tests; simulates an interruption).
    pub stop_after: Option<u64>,
    /// Set to true (e.g. by Ctrl-C) to stop at the next step.
    pub interrupt: Option<Arc<AtomicBool>>,
    /// Stop (as complete) at the first thermo step where the total kinetic energy of the mobile
    /// bodies is below this [mgd] (the paper's "settle at 0° until KE ~ 1e-5").
    pub stop_below_ke: Option<f64>,
    /// A resumed run changes its Verlet list to this skin and rule before its first step
    /// ([`make_solver`], [`Solver::change_list`]; a new run takes them in its configuration
    /// instead).
    pub list: ListChoice,
}

/// What a run did.
#[derive(Clone, Debug)]
pub struct RunSummary {
    pub steps_done: u64,
    pub final_step: u64,
    pub wall_s: f64,
    pub timers: StageTimers,
    pub interrupted: bool,
    /// The run ended early because the kinetic energy fell below `stop_below_ke`.
    pub settled: bool,
    pub body_steps_per_s: f64,
    pub sphere_steps_per_s: f64,
    pub lines: Vec<String>,
}

/// `status.json`, written at the end of every invocation of a run: whether it is complete (a
/// sweep skips complete runs and resumes the others).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunStatus {
    /// Step reached.
    pub final_step: u64,
    /// Steps of the configured duration.
    pub total_steps: u64,
    /// Simulated time reached [√(d/g)].
    pub time: f64,
    /// The run reached its end (duration, or the kinetic-energy stop); false if interrupted.
    pub complete: bool,
    /// It ended on the kinetic-energy stop.
    pub settled: bool,
    /// It ended before its duration because an observer asked (the reason, e.g. "arrested at
    /// t = 12.3").
    #[serde(default)]
    pub ended_early: Option<String>,
    /// Total kinetic energy of the mobile bodies at the end [mgd].
    pub kinetic_energy: f64,
    /// Wall time of all invocations of the run so far [s].
    #[serde(default)]
    pub wall_s: f64,
}

impl RunStatus {
    /// The status of the run in `dir`, if it has one.
    pub fn read(dir: &Path) -> Option<RunStatus> {
        let text = std::fs::read_to_string(dir.join("status.json")).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// Writes `dir/status.json`.
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).expect("plain struct") + "\n";
        std::fs::write(dir.join("status.json"), text)
    }
}

/// The next free `runs/run-NNNN` directory.
pub fn default_out_dir(root: &Path) -> PathBuf {
    for k in 1.. {
        let p = root.join(format!("run-{k:04}"));
        if !p.exists() {
            return p;
        }
    }
    unreachable!()
}

fn out_err(p: &Path, msg: impl std::fmt::Display) -> RunError {
    RunError::Output {
        path: p.display().to_string(),
        msg: msg.to_string(),
    }
}

/// Check that the output directory can be used (absent or empty; when resuming, it holds a
/// checkpoint), without creating anything.
pub fn check_out(out: &Path, resume: bool) -> Result<(), RunError> {
    if resume {
        if !out.join("checkpoint").join("state.bin").exists() {
            return Err(refused(out, "no checkpoint/state.bin to resume from"));
        }
        if let Some(st) = RunStatus::read(out).filter(|s| s.complete) {
            return Err(refused(
                out,
                format!(
                    "the run is complete (step {} of {}, t = {}); there is nothing to resume \
                     (to run on from its end, start a new run from its state: init.mode = \
                     \"checkpoint\", init.checkpoint = this directory)",
                    st.final_step,
                    st.total_steps,
                    fmt_time(st.time)
                ),
            ));
        }
        return Ok(());
    }
    if crate::support::dirlock::has_content(out).map_err(|e| out_err(out, e))? {
        return Err(refused(
            out,
            "exists and is not empty; choose another --out (nothing was overwritten)",
        ));
    }
    Ok(())
}

/// Create (or, when resuming, open) the output directory and take its lock for this process
/// ([`super::dirlock`], given up when [`run_solver`] ends); refuses to overwrite anything, and
/// a directory another granflow process is writing.
pub fn prepare_out(out: &Path, resume: bool) -> Result<(), RunError> {
    check_out(out, resume)?;
    if !resume {
        std::fs::create_dir_all(out).map_err(|e| out_err(out, e))?;
    }
    crate::support::dirlock::hold(out).map_err(|msg| refused(out, msg))
}

pub use crate::support::progress::fmt_time;

/// The run's own `config.toml` must be the configuration of its checkpoint: an edited copy in
/// either place is refused, with the first differing line. The one exception is a list changed
/// on resuming, killed before config.toml was written again: its skin and rule may be the old
/// ones where the last row of `neighbor_changes.csv` made the checkpoint's.
fn check_run_config(out: &Path, ck: &Config) -> Result<(), RunError> {
    let path = out.join("config.toml");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(()); // written again from the checkpoint's config
    };
    let run_cfg = Config::from_toml(&text)?;
    if &run_cfg == ck {
        return Ok(());
    }
    let mut same_but_list = run_cfg.clone();
    same_but_list.neighbor.skin = ck.neighbor.skin;
    same_but_list.neighbor.rebuild = ck.neighbor.rebuild;
    if &same_but_list == ck && last_list_change_is(out, ck) {
        // the list was changed on resuming (`neighbor_changes.csv`) and the run killed before
        // config.toml was written again: it goes on with the checkpoint's list
        log::warn!(
            "{}: [neighbor] is the list's before its change in neighbor_changes.csv; the run \
             goes on with the changed list",
            path.display()
        );
        return Ok(());
    }
    let (a, b) = (run_cfg.to_toml(), ck.to_toml());
    let diff = a
        .lines()
        .zip(b.lines())
        .find(|(x, y)| x != y)
        .map(|(x, y)| format!("config.toml has `{x}`, the checkpoint `{y}`"))
        .unwrap_or_else(|| "they differ".into());
    Err(refused(
        &path,
        format!(
            "differs from checkpoint/config.toml ({diff}); a run continues only with the \
             configuration it started with"
        ),
    ))
}

/// Write `text` to `path` through a temporary file and a rename, unless the file holds it already
/// (a kill while writing then never leaves a torn config.toml).
fn write_if_changed(path: &Path, text: &str) -> Result<(), RunError> {
    if std::fs::read_to_string(path).is_ok_and(|t| t == text) {
        return Ok(());
    }
    let tmp = path.with_extension("toml.tmp");
    std::fs::write(&tmp, text)
        .and_then(|_| std::fs::rename(&tmp, path))
        .map_err(|e| out_err(path, e))
}

/// Drop the rows of `energy.csv` past `step` (written after the checkpoint a resumed run starts
/// from, by a run that was killed), and any torn last line, so that a resumed run never repeats a
/// row. Returns whether the file (still) begins with its complete header line.
fn truncate_thermo(path: &Path, step: u64) -> Result<bool, RunError> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(false);
    };
    let keep: String = text
        .split_inclusive('\n')
        .filter(|l| {
            l.ends_with('\n')
                && (l.starts_with('#')
                    || l.split(',')
                        .next()
                        .and_then(|v| v.trim().parse::<u64>().ok())
                        .is_some_and(|s| s <= step))
        })
        .collect();
    if keep.len() != text.len() {
        let tmp = path.with_extension("csv.tmp");
        std::fs::write(&tmp, &keep)
            .and_then(|_| std::fs::rename(&tmp, path))
            .map_err(|e| out_err(path, e))?;
    }
    Ok(keep.starts_with(THERMO_HEADER))
}

/// The header line of `energy.csv`.
const THERMO_HEADER: &str = "# step, time [sqrt(d/g)], kinetic_energy [mgd], base_force_x [mg], base_force_y [mg], base_force_z [mg], neighbor_builds";

/// Build the solver of a new run, or load it from the run directory's checkpoint.
pub fn make_solver(cfg: Option<Config>, opts: &RunOptions) -> Result<Solver, RunError> {
    if opts.resume {
        let (cfg, state) = checkpoint::load(&opts.out.join("checkpoint"))?;
        cfg.validate_resumed()?;
        check_run_config(&opts.out, &cfg)?;
        if state.step == 0 {
            // killed before its first step's outputs were complete: start again exactly as the
            // run started (the same frame 0, with its contact stresses, as an uninterrupted run),
            // with the list asked for
            let mut c = cfg;
            let from = (c.neighbor.skin, c.neighbor.rebuild);
            opts.list.apply(&mut c.neighbor);
            c.validate_resumed()?;
            let to = (c.neighbor.skin, c.neighbor.rebuild);
            let mut solver = restart_at_step_zero(c, &state)?;
            if to != from {
                solver.list_change = Some(ListChange {
                    step: 0,
                    skin: (from.0, to.0),
                    rebuild: (from.1, to.1),
                });
            }
            return Ok(solver);
        }
        return resumed_with_list(cfg, state, opts.list);
    }
    let cfg = cfg.unwrap_or_default();
    cfg.validate()?;
    new_solver(cfg)
}

/// The solver continuing exactly from a saved state, with the Verlet list of `list` where it
/// asks for other settings than the state's ([`Solver::change_list`], recorded by
/// [`run_solver`]). The whole configuration is checked with the new skin first (the box must
/// hold it), so a bad one is refused before anything is written.
pub fn resumed_with_list(
    cfg: Config,
    st: SolverState,
    list: ListChoice,
) -> Result<Solver, RunError> {
    let mut cfg = cfg;
    if !list.is_empty() {
        let mut c = cfg.clone();
        c.neighbor.skin = st.nlist.skin;
        c.neighbor.rebuild = st.nlist.drift().rule;
        list.apply(&mut c.neighbor);
        c.validate_resumed()?;
        if list.rebuild.is_some_and(|r| r != st.nlist.drift().rule) {
            // the state's own rule until the change (no note that the state keeps it)
            cfg.neighbor.rebuild = st.nlist.drift().rule;
        }
    }
    let mut solver = Solver::from_state(cfg, st)?;
    solver.change_list(list)?;
    Ok(solver)
}

/// A run killed at its step 0, made again as it started. A checkpoint start is made again from
/// its source, which must still hold the state the run saved (else the resumed run would not
/// be the run that started).
fn restart_at_step_zero(cfg: Config, saved: &SolverState) -> Result<Solver, RunError> {
    let solver = new_solver(cfg)?;
    if solver.cfg().init.mode == crate::config::InitMode::Checkpoint
        && !crate::setup::restart::same_bodies(&solver.st, saved)
    {
        return Err(refused(
            Path::new(&solver.cfg().init.checkpoint),
            "no longer holds the state this run started from (it went on, or was replaced); \
             start the run again in a new directory",
        ));
    }
    Ok(solver)
}

/// The solver at the start of a new run of `cfg`: a new system, or the state of the checkpoint
/// `init.checkpoint` names, continued as the study continues a stage from the one before it.
fn new_solver(cfg: Config) -> Result<Solver, RunError> {
    if cfg.init.mode == crate::config::InitMode::Checkpoint {
        let (cfg, st) = crate::setup::restart::start_state(cfg)?;
        return Ok(Solver::continue_with(cfg, st)?);
    }
    let sys = chute::build_system(&cfg)?;
    Ok(Solver::new(cfg, sys)?)
}

/// Run to the configured duration. Thermo lines go to `energy.csv`; checkpoints to
/// `checkpoint/`. The solver is returned with the summary so callers can inspect the final state.
pub fn run_solver(
    solver: &mut Solver,
    opts: &RunOptions,
    observer: &mut dyn StepObserver,
) -> Result<RunSummary, RunError> {
    let out = &opts.out;
    // the directory's lock, if this process took it (`prepare_out`), is given up however the
    // run ends
    let _release = crate::support::dirlock::ReleaseOnDrop(out);
    let ck_dir = out.join("checkpoint");
    if let Some(change) = solver.list_change.take() {
        // the row first, then the checkpoint, then config.toml: a kill between the row and the
        // checkpoint makes the same change again (its row is not repeated), one after the
        // checkpoint leaves a config.toml that [`check_run_config`] lets differ by this change
        note_list_change(out, &change, solver.dt())?;
        checkpoint::save(&ck_dir, solver.cfg(), &solver.st)?;
    }
    let cfg = solver.cfg().clone();
    write_if_changed(&out.join("config.toml"), &cfg.to_toml())?;
    let total = cfg.steps();
    let start_step = solver.step_count();
    let thermo_path = out.join("energy.csv");
    let thermo = open_thermo(&thermo_path, start_step)?;
    let (n_bodies, n_spheres) = solver.counts();
    let progress =
        crate::support::progress::Progress::new(opts.progress, total, start_step, n_bodies);
    let t0 = Instant::now();
    let mut result: Result<(), RunError> = observer.start(solver);
    if result.is_ok() && !opts.resume {
        // a state to resume from, whenever the run is killed
        result = checkpoint::save(&ck_dir, &cfg, &solver.st).map_err(RunError::from);
    }
    let mut run = StepLoop {
        opts,
        cfg: &cfg,
        ck_dir: &ck_dir,
        thermo_path: &thermo_path,
        total,
        start_step,
        thermo,
        progress,
        last_ck: Instant::now(),
    };
    let (end, result) = if result.is_ok() {
        run.step_loop(solver, observer)
    } else {
        (LoopEnd::default(), result)
    };
    let (wall, ck, fin) = run.close(solver, observer, t0, end.step_failed)?;
    result?;
    ck?;
    let lines = fin?;
    let steps_done = solver.step_count() - start_step;
    write_status(opts, solver, total, wall, &end)?;
    Ok(RunSummary {
        steps_done,
        final_step: solver.step_count(),
        wall_s: wall,
        timers: solver.timers,
        interrupted: end.interrupted,
        settled: end.settled,
        body_steps_per_s: steps_done as f64 * n_bodies as f64 / wall.max(1e-12),
        sphere_steps_per_s: steps_done as f64 * n_spheres as f64 / wall.max(1e-12),
        lines,
    })
}

/// Whether the last row of `DIR/neighbor_changes.csv` changed the list to `ck`'s skin and rule.
fn last_list_change_is(out: &Path, ck: &Config) -> bool {
    let text = std::fs::read_to_string(out.join("neighbor_changes.csv")).unwrap_or_default();
    let Some(row) = text.lines().rfind(|l| !l.starts_with('#')) else {
        return false;
    };
    let f: Vec<&str> = row.split(',').collect();
    f.len() == 6
        && f[3].parse::<f64>().ok() == Some(ck.neighbor.skin)
        && f[5] == ck.neighbor.rebuild.name()
}

/// The header line of `neighbor_changes.csv`.
const LIST_CHANGES_HEADER: &str =
    "# step, time [sqrt(d/g)], skin_before [d], skin_after [d], rebuild_before, rebuild_after";

/// Append a change of the Verlet list (made on resuming) to `DIR/neighbor_changes.csv`, and say
/// so in the log: the trajectory's bits differ from an unchanged continuation from this step.
fn note_list_change(out: &Path, c: &ListChange, dt: f64) -> Result<(), RunError> {
    let path = out.join("neighbor_changes.csv");
    let time = c.step as f64 * dt;
    let row = format!(
        "{},{time},{},{},{},{}",
        c.step,
        c.skin.0,
        c.skin.1,
        c.rebuild.0.name(),
        c.rebuild.1.name()
    );
    let text = std::fs::read_to_string(&path).unwrap_or_default();
    if text.lines().last() == Some(row.as_str()) {
        return Ok(()); // written before a kill that came before the change's checkpoint
    }
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(|e| out_err(&path, e))?;
    let head = if text.is_empty() {
        format!("{LIST_CHANGES_HEADER}\n")
    } else {
        String::new()
    };
    writeln!(f, "{head}{row}").map_err(|e| out_err(&path, e))?;
    log::info!(
        "granflow: from step {} (t = {time}) the Verlet list has skin {} d and neighbor.rebuild = \
         \"{}\" (were {} d, \"{}\"): the same physics, other bits (neighbor_changes.csv)",
        c.step,
        c.skin.1,
        c.rebuild.1.name(),
        c.skin.0,
        c.rebuild.0.name()
    );
    Ok(())
}

/// Open `energy.csv` for appending after dropping its rows past `start_step` (see
/// [`truncate_thermo`]); a file without its header line is started again with one.
fn open_thermo(thermo_path: &Path, start_step: u64) -> Result<std::fs::File, RunError> {
    let has_header = truncate_thermo(thermo_path, start_step)?;
    let mut thermo = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(thermo_path)
        .map_err(|e| out_err(thermo_path, e))?;
    if !has_header {
        if std::fs::metadata(thermo_path).is_ok_and(|m| m.len() > 0) {
            // rows without a header (a header torn by a kill): start the file again
            thermo.set_len(0).map_err(|e| out_err(thermo_path, e))?;
        }
        writeln!(thermo, "{THERMO_HEADER}").map_err(|e| out_err(thermo_path, e))?;
    }
    Ok(thermo)
}

/// Write `status.json` at the end of an invocation: the step and time reached, whether the run
/// is complete, and the wall time of all invocations so far (this one took `wall` s).
fn write_status(
    opts: &RunOptions,
    solver: &Solver,
    total: u64,
    wall: f64,
    end: &LoopEnd,
) -> Result<(), RunError> {
    let out = &opts.out;
    let earlier_wall = if opts.resume {
        RunStatus::read(out).map_or(0.0, |s| s.wall_s)
    } else {
        0.0
    };
    let status = RunStatus {
        wall_s: earlier_wall + wall,
        final_step: solver.step_count(),
        total_steps: total,
        time: solver.time(),
        complete: !end.interrupted,
        settled: end.settled,
        ended_early: end.ended_early.clone(),
        kinetic_energy: solver.sys().kinetic_energy(),
    };
    status
        .write(out)
        .map_err(|e| out_err(&out.join("status.json"), e))
}

/// How the step loop of [`run_solver`] ended (besides an error).
#[derive(Default)]
struct LoopEnd {
    /// Stopped before the duration by an interrupt or `stop_after`.
    interrupted: bool,
    /// Stopped because the kinetic energy fell below `stop_below_ke`.
    settled: bool,
    /// Stopped, as complete, because the observer asked (its reason).
    ended_early: Option<String>,
    /// A step failed (a blow-up, an escaped body): its half-done state is not checkpointed.
    step_failed: bool,
}

/// What the step loop of [`run_solver`] works with.
struct StepLoop<'a> {
    opts: &'a RunOptions,
    cfg: &'a Config,
    ck_dir: &'a Path,
    thermo_path: &'a Path,
    /// Steps of the configured duration.
    total: u64,
    /// Step at the start of this invocation.
    start_step: u64,
    /// `energy.csv`, open for appending.
    thermo: std::fs::File,
    progress: Option<crate::support::progress::Progress>,
    /// When the last checkpoint was written (for `run.checkpoint_wall_s`).
    last_ck: Instant,
}

impl StepLoop<'_> {
    /// Step until the duration, an interrupt, a stop or an error. Between the steps whose state
    /// an output reads, the solver fuses each step's second half kick with the next one's first.
    /// Returns how it ended and the first error (of a step, the observer or a checkpoint).
    fn step_loop(
        &mut self,
        solver: &mut Solver,
        observer: &mut dyn StepObserver,
    ) -> (LoopEnd, Result<(), RunError>) {
        let mut end = LoopEnd::default();
        let mut result = Ok(());
        while solver.step_count() < self.total {
            if self.stop_requested(solver) {
                end.interrupted = true;
                break;
            }
            observer.before_step(solver);
            // Outputs read the state only at synchronised steps; between them the solver fuses
            // each step's second half kick with the next step's first (same bits, less memory
            // traffic).
            let sync = self.must_sync(solver.step_count() + 1, &*observer);
            let stepped = if sync {
                solver.step()
            } else {
                solver.step_fused()
            };
            if let Err(e) = stepped {
                end.step_failed = true;
                result = Err(e.into());
                break;
            }
            if !solver.is_synced() {
                continue;
            }
            match self.after_synced_step(solver, observer, &mut end) {
                Ok(false) => {}
                Ok(true) => break,
                Err(e) => {
                    result = Err(e);
                    break;
                }
            }
        }
        (end, result)
    }

    /// The end of an invocation, also after an error: finish the progress bar, read the wall
    /// time since `t0` [s], then leave a restartable checkpoint (after a failed step (a blow-up,
    /// an escaped body) the last good one stays, not the half-done state) and finalised outputs.
    /// Returns the wall time, the checkpoint's result and the observer's summary lines, or the
    /// error of flushing `energy.csv`.
    #[allow(clippy::type_complexity)]
    fn close(
        mut self,
        solver: &mut Solver,
        observer: &mut dyn StepObserver,
        t0: Instant,
        step_failed: bool,
    ) -> Result<
        (
            f64,
            Result<(), CheckpointError>,
            Result<Vec<String>, RunError>,
        ),
        RunError,
    > {
        if let Some(p) = self.progress.as_mut() {
            p.finish(solver.step_count());
        }
        let wall = t0.elapsed().as_secs_f64();
        solver.sync_bodies();
        let _ = self.thermo.sync_data();
        let ck = if step_failed {
            Ok(())
        } else {
            checkpoint::save(self.ck_dir, self.cfg, &solver.st)
        };
        let fin = observer.finish(solver);
        self.thermo
            .flush()
            .map_err(|e| out_err(self.thermo_path, e))?;
        Ok((wall, ck, fin))
    }

    /// An interrupt or `stop_after` asks to stop before the next step (only at a synchronised
    /// state).
    fn stop_requested(&self, solver: &Solver) -> bool {
        if let Some(flag) = self.opts.interrupt.as_ref().filter(|_| solver.is_synced()) {
            if flag.load(Ordering::Relaxed) {
                return true;
            }
        }
        if let Some(n) = self.opts.stop_after.filter(|_| solver.is_synced()) {
            if solver.step_count() - self.start_step >= n {
                return true;
            }
        }
        false
    }

    /// Whether the state after step `next` must be synchronised: the last step, a thermo or
    /// checkpoint step, one the observer reads, or one the run may stop after.
    fn must_sync(&self, next: u64, observer: &dyn StepObserver) -> bool {
        let cfg = self.cfg;
        let opts = self.opts;
        let ck = cfg.run.checkpoint_every;
        next >= self.total
            || next.is_multiple_of(cfg.run.thermo_every)
            || (ck > 0 && next.is_multiple_of(ck))
            || observer.needs_sync(next)
            || opts.stop_after.is_some_and(|n| next - self.start_step >= n)
            || opts
                .interrupt
                .as_ref()
                .is_some_and(|f| f.load(Ordering::Relaxed))
    }

    /// The outputs of a synchronised step: the thermo row, the observer, the stops (kinetic
    /// energy, observer), the checkpoint and the progress bar. Returns whether to stop, or the
    /// error of the observer or the checkpoint.
    fn after_synced_step(
        &mut self,
        solver: &mut Solver,
        observer: &mut dyn StepObserver,
        end: &mut LoopEnd,
    ) -> Result<bool, RunError> {
        let cfg = self.cfg;
        let step = solver.step_count();
        let mut thermo_ke = None;
        let thermo_step = step.is_multiple_of(cfg.run.thermo_every);
        // the wall clock is read at thermo steps only, not every step
        let wall_ck = cfg.run.checkpoint_wall_s;
        let wall_due =
            thermo_step && wall_ck > 0.0 && self.last_ck.elapsed().as_secs_f64() >= wall_ck;
        if thermo_step {
            thermo_ke = Some(write_thermo_row(&mut self.thermo, solver, step));
        }
        observer.after_step(solver)?;
        if let (Some(ke_max), Some(ke)) = (self.opts.stop_below_ke, thermo_ke) {
            if ke < ke_max {
                end.settled = true;
                return Ok(true);
            }
        }
        if let Some(reason) = observer.stop() {
            end.ended_early = Some(reason);
            return Ok(true);
        }
        if wall_due
            || (cfg.run.checkpoint_every > 0 && step.is_multiple_of(cfg.run.checkpoint_every))
        {
            solver.sync_bodies();
            // the rows up to the checkpoint reach the disk before it does
            let _ = self.thermo.sync_data();
            checkpoint::save(self.ck_dir, cfg, &solver.st)?;
            self.last_ck = Instant::now();
        }
        if let Some(p) = self.progress.as_mut() {
            p.update(step, solver.time(), || solver.sys().kinetic_energy());
        }
        Ok(false)
    }
}

/// Append the thermo row of `step` to `energy.csv` (time, kinetic energy [mgd], base force
/// [mg], neighbour builds); returns the kinetic energy.
fn write_thermo_row(thermo: &mut std::fs::File, solver: &Solver, step: u64) -> f64 {
    let f = solver.st.base_force;
    let ke = solver.sys().kinetic_energy();
    let _ = writeln!(
        thermo,
        "{step},{:.6},{:.9e},{:.9e},{:.9e},{:.9e},{}",
        solver.time(),
        ke,
        f[0],
        f[1],
        f[2],
        solver.st.nlist.builds
    );
    ke
}

/// An observer that does nothing.
pub struct NoObserver;
impl StepObserver for NoObserver {
    fn needs_sync(&self, _step: u64) -> bool {
        false
    }
    fn after_step(&mut self, _solver: &Solver) -> Result<(), RunError> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// After a kill, `energy.csv` keeps its header and the rows up to the checkpoint's step; a
    /// torn last row, rows past the step and a torn header line are dropped.
    #[test]
    fn thermo_truncation_drops_rows_past_the_step_and_torn_lines() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("energy.csv");
        std::fs::write(&p, format!("{THERMO_HEADER}\n0, 0\n10, 1\n20, 2\n30, 3")).unwrap();
        assert!(truncate_thermo(&p, 20).unwrap());
        assert_eq!(
            std::fs::read_to_string(&p).unwrap(),
            format!("{THERMO_HEADER}\n0, 0\n10, 1\n20, 2\n")
        );
        assert!(truncate_thermo(&p, 10).unwrap());
        assert!(std::fs::read_to_string(&p).unwrap().ends_with("\n10, 1\n"));
        // a header torn by the kill: no header is reported, and nothing of it is kept
        std::fs::write(&p, &THERMO_HEADER[..20]).unwrap();
        assert!(!truncate_thermo(&p, 0).unwrap());
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "");
        assert!(!truncate_thermo(&dir.path().join("none.csv"), 0).unwrap());
    }
}
