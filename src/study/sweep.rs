//! Sweeps: many runs (and study cases) from one TOML file, run as child processes of the current
//! executable, at most `jobs` at once, restartable.
//!
//! A sweep file:
//! ```toml
//! [sweep]
//! name = "mu-I-spheres"      # sweep directory runs/sweeps/<name>/ unless --out
//! jobs = 2                   # runs at once (default: cores / threads_per_run)
//! threads_per_run = 1        # --threads of each child (default 1)
//! [[run]]                    # one run per angle
//! preset = "sphere"          # or config = "path.toml" (relative to the sweep file)
//! angle_deg = [22.0, 24.0]   # [deg]; omitted: the configuration's angle, one run
//! duration = 200.0           # run.duration [√(d/g)]
//! average_from = 100.0       # analysis.averaging.t_start [√(d/g)]
//! [[study]]                  # a study case: `granflow study CASE --scale S`
//! case = ["EV2", "SS4"]      # or "all" (the twelve mixtures)
//! scale = 0.4
//! ```
//! Optional run overrides: `name` (job-name stem), `seed`, `lx`, `lz` [d], `count_scale` (every
//! species count × this, rounded, at least 1), `record` (record.enabled), `base_cache`.
//!
//! Jobs are named `<stem>-b<angle>` (`sphere-b22.0`), `<stem>` without an angle list, and
//! `study-<CASE>` (`<name>-<CASE>` with a study `name`), in file order. Layout of the sweep
//! directory `SWEEP`: `configs/<job>.toml` (a run's full configuration), `<job>/` (the run or
//! study directory), `<job>.log` (the child's stdout and stderr), `sweep.json` ([`SweepRecord`]).
//!
//! Restart: a run whose `status.json` says complete, or a study whose `report/summary.json`
//! exists, is skipped; a run with a checkpoint is continued with `--resume`; a study directory
//! is rerun with the same `--out` (the study resumes itself); a run directory without a
//! checkpoint (killed before its first one) is moved aside to `<job>.stale-<k>/` and started
//! afresh.

// Units are written in brackets ("[d]"), which rustdoc would read as links.
#![allow(rustdoc::broken_intra_doc_links)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::runner::run::RunStatus;

/// A sweep error; messages name the sweep-file field at fault.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The file could not be read.
    #[error("sweep file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    /// TOML syntax or an unknown field.
    #[error("sweep file {path}: {msg}")]
    Parse { path: String, msg: String },
    /// A field with a bad value, e.g. `run[0].preset`.
    #[error("sweep file {path}: `{field}`: {msg}")]
    Field {
        path: String,
        field: String,
        msg: String,
    },
    /// Writing the sweep directory failed.
    #[error("sweep directory {path}: {msg}")]
    Output { path: String, msg: String },
    /// The current executable could not be found.
    #[error("finding the granflow executable: {0}")]
    Exe(String),
    /// The sweep was interrupted before every job started.
    #[error("interrupted: {0} jobs were not started (rerun the sweep to continue)")]
    Interrupted(usize),
    /// Some jobs failed (the others ran).
    #[error("{n} of {total} jobs failed: {list}")]
    Failed {
        n: usize,
        total: usize,
        list: String,
    },
}

/// `[sweep]`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSection {
    /// Name of the sweep (its directory is `runs/sweeps/<name>/` unless `--out`).
    pub name: String,
    /// Jobs at once (default: available cores / threads_per_run, at least 1).
    pub jobs: Option<usize>,
    /// Worker threads of each job (default 1).
    pub threads_per_run: Option<usize>,
}

/// `[[run]]`: one configuration, possibly at several angles.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunEntry {
    /// Stem of the job names (default: the preset name or the config file's stem).
    pub name: Option<String>,
    /// A preset (see `granflow presets`).
    pub preset: Option<String>,
    /// A configuration file, relative to the sweep file.
    pub config: Option<String>,
    /// Inclinations β [deg]: one job each.
    pub angle_deg: Option<Vec<f64>>,
    /// run.duration [√(d/g)].
    pub duration: Option<f64>,
    /// run.seed.
    pub seed: Option<u64>,
    /// chute.lx [d].
    pub lx: Option<f64>,
    /// chute.lz [d].
    pub lz: Option<f64>,
    /// Every species count × this (rounded, at least 1).
    pub count_scale: Option<f64>,
    /// analysis.averaging.t_start [√(d/g)].
    pub average_from: Option<f64>,
    /// record.enabled.
    pub record: Option<bool>,
    /// chute.base_cache (path).
    pub base_cache: Option<String>,
}

/// One case name or several.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Cases {
    /// One case, or "all".
    One(String),
    /// Several cases.
    Many(Vec<String>),
}

/// `[[study]]`: study cases of the paper (`granflow study CASE --scale S`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyEntry {
    /// Prefix of the job names (default "study").
    pub name: Option<String>,
    /// Case names (EV1..SS4) or "all".
    pub case: Cases,
    /// Geometric scale (default 1).
    pub scale: Option<f64>,
}

/// A sweep file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    /// `[sweep]`.
    pub sweep: SweepSection,
    /// `[[run]]` entries.
    #[serde(default)]
    pub run: Vec<RunEntry>,
    /// `[[study]]` entries.
    #[serde(default)]
    pub study: Vec<StudyEntry>,
}

/// What a job runs.
#[derive(Clone, Debug, PartialEq)]
pub enum JobKind {
    /// `granflow run` of this configuration.
    Run(Box<Config>),
    /// `granflow study CASE --scale S`.
    Study { case: String, scale: f64 },
}

/// One job of a sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct Job {
    /// Unique name, also the directory name.
    pub name: String,
    /// What it runs.
    pub kind: JobKind,
}

/// A sweep expanded into jobs.
#[derive(Clone, Debug, PartialEq)]
pub struct Sweep {
    /// `[sweep]`.
    pub section: SweepSection,
    /// The jobs, in file order.
    pub jobs: Vec<Job>,
}

/// Where a job stands before (or after) this invocation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Not started.
    New,
    /// Started, not complete: continue it.
    Resume,
    /// A run directory without a checkpoint: moved aside and started afresh.
    Stale,
    /// Complete: skipped.
    Complete,
}

impl std::fmt::Display for JobState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            JobState::New => "new",
            JobState::Resume => "resume",
            JobState::Stale => "stale",
            JobState::Complete => "complete",
        })
    }
}

fn field_err(path: &Path, field: impl Into<String>, msg: impl Into<String>) -> SweepError {
    SweepError::Field {
        path: path.display().to_string(),
        field: field.into(),
        msg: msg.into(),
    }
}

fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        && !s.starts_with('.')
}

/// The twelve mixtures of the paper (the study cases of `case = "all"`).
pub fn mixture_cases() -> Vec<String> {
    crate::study::presets::presets()
        .into_iter()
        .filter(|p| p.config.species.len() == 2)
        .map(|p| p.name.to_string())
        .collect()
}

impl Sweep {
    /// Reads and expands a sweep file (see the [module documentation](self)).
    pub fn from_file(path: &Path) -> Result<Sweep, SweepError> {
        let text = std::fs::read_to_string(path).map_err(|e| SweepError::Io {
            path: path.display().to_string(),
            source: e,
        })?;
        let base = path.parent().unwrap_or(Path::new(""));
        Sweep::from_toml(&text, path, base)
    }

    /// Expands sweep-file text; `path` names the file in messages, `base` is the directory that
    /// relative `config` paths start from.
    pub fn from_toml(text: &str, path: &Path, base: &Path) -> Result<Sweep, SweepError> {
        let file: SweepFile = toml::from_str(text).map_err(|e| SweepError::Parse {
            path: path.display().to_string(),
            msg: e.to_string(),
        })?;
        check_section(&file.sweep, path)?;
        let mut jobs = Vec::new();
        for (k, r) in file.run.iter().enumerate() {
            jobs.extend(expand_run(r, k, path, base)?);
        }
        for (k, st) in file.study.iter().enumerate() {
            jobs.extend(expand_study(st, k, path)?);
        }
        if jobs.is_empty() {
            return Err(field_err(
                path,
                "run",
                "the sweep has no [[run]] or [[study]] jobs",
            ));
        }
        check_job_names(&jobs, path)?;
        Ok(Sweep {
            section: file.sweep,
            jobs,
        })
    }
}

/// Checks `[sweep]`: a usable name, and `jobs`, `threads_per_run` at least 1 where given.
fn check_section(s: &SweepSection, path: &Path) -> Result<(), SweepError> {
    if !valid_name(&s.name) {
        return Err(field_err(
            path,
            "sweep.name",
            format!(
                "{:?}: must be a non-empty name of letters, digits, '-', '_', '.'",
                s.name
            ),
        ));
    }
    if s.jobs == Some(0) {
        return Err(field_err(path, "sweep.jobs", "must be at least 1"));
    }
    if s.threads_per_run == Some(0) {
        return Err(field_err(
            path,
            "sweep.threads_per_run",
            "must be at least 1",
        ));
    }
    Ok(())
}

/// The jobs of `[[study]]` entry `k`: one `<prefix>-<CASE>` per case (names matched without
/// regard to case, "all" for the twelve mixtures), at the entry's scale (> 0, default 1).
fn expand_study(st: &StudyEntry, k: usize, path: &Path) -> Result<Vec<Job>, SweepError> {
    let f = |n: &str| format!("study[{k}].{n}");
    let scale = st.scale.unwrap_or(1.0);
    if !(scale.is_finite() && scale > 0.0) {
        return Err(field_err(path, f("scale"), format!("{scale}: must be > 0")));
    }
    let all = mixture_cases();
    let cases = match &st.case {
        Cases::One(c) if c.eq_ignore_ascii_case("all") => all.clone(),
        Cases::One(c) => vec![c.clone()],
        Cases::Many(v) => v.clone(),
    };
    if cases.is_empty() {
        return Err(field_err(path, f("case"), "empty list"));
    }
    let prefix = st.name.clone().unwrap_or_else(|| "study".into());
    let mut jobs = Vec::new();
    for c in cases {
        let Some(case) = all.iter().find(|a| a.eq_ignore_ascii_case(&c)) else {
            return Err(field_err(
                path,
                f("case"),
                format!(
                    "unknown case {c:?}; the cases are {} or \"all\"",
                    all.join(", ")
                ),
            ));
        };
        jobs.push(Job {
            name: format!("{prefix}-{case}"),
            kind: JobKind::Study {
                case: case.clone(),
                scale,
            },
        });
    }
    Ok(jobs)
}

/// Checks that every job name is a usable directory name (not `configs`) and unique.
fn check_job_names(jobs: &[Job], path: &Path) -> Result<(), SweepError> {
    for (i, j) in jobs.iter().enumerate() {
        if !valid_name(&j.name) || j.name == "configs" {
            return Err(field_err(
                path,
                "name",
                format!("job name {:?} is not a usable directory name", j.name),
            ));
        }
        if jobs[..i].iter().any(|o| o.name == j.name) {
            return Err(field_err(
                path,
                "name",
                format!(
                    "two jobs are named {:?}; give the entries different `name`s",
                    j.name
                ),
            ));
        }
    }
    Ok(())
}

/// The name of field `n` of `[[run]]` entry `k` in messages: `run[k].n`.
fn run_field(k: usize, n: &str) -> String {
    format!("run[{k}].{n}")
}

/// The job-name stem and configuration of `[[run]]` entry `k`: its `preset`, or its `config`
/// file (relative to `base`; stem: the file stem), exactly one of the two.
fn run_base_config(
    r: &RunEntry,
    k: usize,
    path: &Path,
    base: &Path,
) -> Result<(String, Config), SweepError> {
    let f = |n: &str| run_field(k, n);
    match (&r.preset, &r.config) {
        (Some(_), Some(_)) => Err(field_err(
            path,
            f("preset"),
            "give `preset` or `config`, not both",
        )),
        (None, None) => Err(field_err(path, f("preset"), "give `preset` or `config`")),
        (Some(p), None) => {
            let pr = crate::study::presets::preset(p).ok_or_else(|| {
                field_err(
                    path,
                    f("preset"),
                    format!("unknown preset {p:?}; see `granflow presets`"),
                )
            })?;
            Ok((pr.name.to_string(), pr.config))
        }
        (None, Some(c)) => {
            let p = base.join(c);
            // a checkpoint start takes its species and box from the checkpoint
            let cfg = Config::from_file(&p)
                .map_err(|e| e.to_string())
                .and_then(|c| crate::setup::restart::resolved(c).map_err(|e| e.to_string()))
                .map_err(|e| field_err(path, f("config"), e))?;
            let stem = p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| format!("run{k}"));
            Ok((stem, cfg))
        }
    }
}

/// Applies the overrides of `[[run]]` entry `k` to `cfg`: duration and averaging start
/// [√(d/g)], seed, box sides lx, lz [d], species counts × `count_scale` (> 0; rounded, at
/// least 1), recording and base cache.
fn apply_run_overrides(
    r: &RunEntry,
    k: usize,
    path: &Path,
    cfg: &mut Config,
) -> Result<(), SweepError> {
    if cfg.init.mode == crate::config::InitMode::Checkpoint {
        // the species, box and base of a checkpoint start are the checkpoint's
        for (name, given) in [
            ("lx", r.lx.is_some()),
            ("lz", r.lz.is_some()),
            ("count_scale", r.count_scale.is_some()),
            ("base_cache", r.base_cache.is_some()),
        ] {
            if given {
                return Err(field_err(
                    path,
                    run_field(k, name),
                    "not with a config whose init.mode is \"checkpoint\" (its species, box \
                     and base are the checkpoint's)",
                ));
            }
        }
    }
    if let Some(d) = r.duration {
        cfg.run.duration = d;
    }
    if let Some(s) = r.seed {
        cfg.run.seed = s;
    }
    if let Some(v) = r.lx {
        cfg.chute.lx = v;
    }
    if let Some(v) = r.lz {
        cfg.chute.lz = v;
    }
    if let Some(c) = r.count_scale {
        if !(c.is_finite() && c > 0.0) {
            return Err(field_err(
                path,
                run_field(k, "count_scale"),
                format!("{c}: must be > 0"),
            ));
        }
        for s in &mut cfg.species {
            s.count = ((s.count as f64 * c).round() as usize).max(1);
        }
    }
    if let Some(t) = r.average_from {
        cfg.analysis.averaging.t_start = t;
    }
    if let Some(b) = r.record {
        cfg.record.enabled = b;
    }
    if let Some(b) = &r.base_cache {
        cfg.chute.base_cache = b.clone();
    }
    Ok(())
}

/// The jobs of `[[run]]` entry `k`: one `<stem>-b<angle>` per inclination β [deg] of
/// `angle_deg` (one `<stem>` without it), each configuration labelled and validated.
fn expand_run(r: &RunEntry, k: usize, path: &Path, base: &Path) -> Result<Vec<Job>, SweepError> {
    let f = |n: &str| run_field(k, n);
    let (stem, mut cfg) = run_base_config(r, k, path, base)?;
    let stem = r.name.clone().unwrap_or(stem);
    apply_run_overrides(r, k, path, &mut cfg)?;
    let angles: Vec<Option<f64>> = match &r.angle_deg {
        None => vec![None],
        Some(v) if v.is_empty() => {
            return Err(field_err(path, f("angle_deg"), "empty list of angles"))
        }
        Some(v) => v.iter().map(|&a| Some(a)).collect(),
    };
    let mut jobs = Vec::new();
    for a in angles {
        let mut c = cfg.clone();
        let name = match a {
            Some(a) => {
                c.chute.angle_deg = a;
                format!("{stem}-b{a:.1}")
            }
            None => stem.clone(),
        };
        c.analysis.label = name.clone();
        c.validate().map_err(|e| {
            let which = if a.is_some() { "angle_deg" } else { "preset" };
            field_err(path, f(which), format!("job {name}: {e}"))
        })?;
        jobs.push(Job {
            name,
            kind: JobKind::Run(Box::new(c)),
        });
    }
    Ok(jobs)
}

/// The directory of a sweep: `--out`, or `runs/sweeps/<name>`.
pub fn sweep_dir(sweep: &Sweep, out: Option<&Path>) -> PathBuf {
    out.map(Path::to_path_buf)
        .unwrap_or_else(|| Path::new("runs").join("sweeps").join(&sweep.section.name))
}

/// Paths of one job inside the sweep directory.
pub fn job_dir(sweep_dir: &Path, job: &Job) -> PathBuf {
    sweep_dir.join(&job.name)
}

/// `SWEEP/configs/<job>.toml`.
pub fn job_config_path(sweep_dir: &Path, job: &Job) -> PathBuf {
    sweep_dir.join("configs").join(format!("{}.toml", job.name))
}

/// `SWEEP/<job>.log`.
pub fn job_log_path(sweep_dir: &Path, job: &Job) -> PathBuf {
    sweep_dir.join(format!("{}.log", job.name))
}

/// Where a job stands, from its directory.
pub fn job_state(sweep_dir: &Path, job: &Job) -> JobState {
    let dir = job_dir(sweep_dir, job);
    match &job.kind {
        JobKind::Run(_) => {
            if RunStatus::read(&dir).is_some_and(|s| s.complete) {
                JobState::Complete
            } else if dir.join("checkpoint").join("state.bin").exists() {
                JobState::Resume
            } else if crate::support::dirlock::has_content(&dir).unwrap_or(false) {
                JobState::Stale
            } else {
                JobState::New
            }
        }
        JobKind::Study { .. } => {
            let done = std::fs::read_to_string(dir.join("report").join("summary.json"))
                .ok()
                .and_then(|t| serde_json::from_str::<super::summary::StudySummary>(&t).ok())
                .is_some();
            if done {
                JobState::Complete
            } else if dir.exists() {
                JobState::Resume
            } else {
                JobState::New
            }
        }
    }
}

/// The arguments (after the executable) that run `job` from `state`; None when complete.
pub fn job_args(
    sweep_dir: &Path,
    job: &Job,
    state: JobState,
    threads: usize,
) -> Option<Vec<String>> {
    let dir = job_dir(sweep_dir, job).display().to_string();
    let t = threads.to_string();
    match (&job.kind, state) {
        (_, JobState::Complete) => None,
        (JobKind::Run(_), JobState::Resume) => Some(
            ["run", "--resume", &dir, "--threads", &t, "--quiet"]
                .map(String::from)
                .to_vec(),
        ),
        (JobKind::Run(_), _) => {
            let cfg = job_config_path(sweep_dir, job).display().to_string();
            Some(
                [
                    "run",
                    "--config",
                    &cfg,
                    "--out",
                    &dir,
                    "--threads",
                    &t,
                    "--quiet",
                ]
                .map(String::from)
                .to_vec(),
            )
        }
        (JobKind::Study { case, scale }, _) => Some(
            [
                "study",
                case,
                "--scale",
                &scale.to_string(),
                "--out",
                &dir,
                "--threads",
                &t,
            ]
            .map(String::from)
            .to_vec(),
        ),
    }
}

/// A word for a POSIX shell (single-quoted when needed).
pub fn shell_word(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// Options of [`run_sweep`] and [`print_lines`].
#[derive(Clone, Debug)]
pub struct SweepOptions {
    /// The sweep directory (see [`sweep_dir`]).
    pub dir: PathBuf,
    /// Jobs at once (overrides the file).
    pub jobs: Option<usize>,
    /// Threads per job (overrides the file).
    pub threads_per_run: Option<usize>,
    /// The executable the jobs run (normally `std::env::current_exe()`).
    pub exe: PathBuf,
    /// The sweep file (recorded in `sweep.json`).
    pub file: PathBuf,
}

impl SweepOptions {
    /// Threads per job: option, file, else 1.
    pub fn threads(&self, sweep: &Sweep) -> usize {
        self.threads_per_run
            .or(sweep.section.threads_per_run)
            .unwrap_or(1)
            .max(1)
    }
    /// Jobs at once: option, file, else available cores / threads per job (at least 1).
    pub fn parallel(&self, sweep: &Sweep) -> usize {
        let cores = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
        self.jobs
            .or(sweep.section.jobs)
            .unwrap_or(cores / self.threads(sweep))
            .max(1)
    }
}

fn out_err(p: &Path, e: impl std::fmt::Display) -> SweepError {
    SweepError::Output {
        path: p.display().to_string(),
        msg: e.to_string(),
    }
}

/// Writes `SWEEP/configs/<job>.toml` of every run job (unchanged files are left alone, others
/// replaced atomically).
pub fn write_configs(sweep: &Sweep, dir: &Path) -> Result<(), SweepError> {
    let cdir = dir.join("configs");
    std::fs::create_dir_all(&cdir).map_err(|e| out_err(&cdir, e))?;
    for j in &sweep.jobs {
        if let JobKind::Run(cfg) = &j.kind {
            let p = job_config_path(dir, j);
            let text = cfg.to_toml();
            if std::fs::read_to_string(&p).is_ok_and(|t| t == text) {
                continue;
            }
            // Atomically (other array tasks may be reading it).
            let tmp = cdir.join(format!(".{}.toml.tmp-{}", j.name, std::process::id()));
            std::fs::write(&tmp, text).map_err(|e| out_err(&tmp, e))?;
            std::fs::rename(&tmp, &p).map_err(|e| out_err(&p, e))?;
        }
    }
    Ok(())
}

/// One shell command line per job, in job order (a complete job's line is `true  # <job>:
/// complete`, so line numbers stay job numbers; a stale run directory is moved aside by its own
/// line). Writes the configurations first; changes nothing else.
pub fn print_lines(sweep: &Sweep, opts: &SweepOptions) -> Result<Vec<String>, SweepError> {
    write_configs(sweep, &opts.dir)?;
    let t = opts.threads(sweep);
    let exe = shell_word(&opts.exe.display().to_string());
    Ok(sweep
        .jobs
        .iter()
        .map(|j| {
            let st = job_state(&opts.dir, j);
            match job_args(&opts.dir, j, st, t) {
                None => format!("true  # {}: complete", j.name),
                Some(a) => {
                    let words: Vec<String> = a.iter().map(|w| shell_word(w)).collect();
                    let line = format!("{exe} {}", words.join(" "));
                    if st == JobState::Stale {
                        // Only the task that runs this line touches the job's directory.
                        let d = shell_word(&job_dir(&opts.dir, j).display().to_string());
                        format!("mv {d} {d}.stale-$(date +%s) && {line}")
                    } else {
                        line
                    }
                }
            }
        })
        .collect())
}

/// One job's line of `--dry-run`: name, kind, state.
pub fn dry_run_lines(sweep: &Sweep, dir: &Path) -> Vec<String> {
    sweep
        .jobs
        .iter()
        .map(|j| {
            let kind = match &j.kind {
                JobKind::Run(c) => format!(
                    "run   beta = {} deg, duration {}, {} bodies",
                    c.chute.angle_deg,
                    c.run.duration,
                    c.species.iter().map(|s| s.count).sum::<usize>()
                ),
                JobKind::Study { case, scale } => format!("study {case} at scale {scale}"),
            };
            format!("{:<24} {:<9} {kind}", j.name, job_state(dir, j).to_string())
        })
        .collect()
}

/// What happened to one job (in `sweep.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    /// Job name.
    pub name: String,
    /// "run" or "study".
    pub kind: String,
    /// Its directory.
    pub dir: String,
    /// Its log.
    pub log: String,
    /// State before this invocation.
    pub state_before: JobState,
    /// "skipped", "done", "failed" or "not started" (interrupted sweep).
    pub outcome: String,
    /// The child's exit code (None if not run or killed by a signal).
    pub exit_code: Option<i32>,
    /// The command line run.
    pub command: Option<String>,
    /// Wall time of the job in this invocation [s].
    pub wall_s: f64,
}

/// `sweep.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepRecord {
    /// Sweep name.
    pub name: String,
    /// The sweep file.
    pub file: String,
    /// Jobs at once.
    pub parallel: usize,
    /// Threads per job.
    pub threads_per_run: usize,
    /// Wall time of this invocation [s].
    pub wall_s: f64,
    /// Every job, in job order.
    pub jobs: Vec<JobRecord>,
}

impl SweepRecord {
    /// The failed jobs.
    pub fn failed(&self) -> Vec<&JobRecord> {
        self.jobs.iter().filter(|j| j.outcome == "failed").collect()
    }
}

fn write_record(dir: &Path, r: &SweepRecord) -> Result<(), SweepError> {
    let p = dir.join("sweep.json");
    let text = serde_json::to_string_pretty(r).expect("plain struct") + "\n";
    std::fs::write(&p, text).map_err(|e| out_err(&p, e))
}

/// Moves a stale run directory aside to `<job>.stale-<k>`.
fn move_aside(dir: &Path) -> Result<(), SweepError> {
    for k in 1.. {
        let mut name = dir.as_os_str().to_owned();
        name.push(format!(".stale-{k}"));
        let to = PathBuf::from(name);
        if !to.exists() {
            return std::fs::rename(dir, &to).map_err(|e| out_err(dir, e));
        }
    }
    unreachable!()
}

/// A job to start: its index in the sweep and the arguments of its child process.
type PendingJob = (usize, Vec<String>);

/// A finished job: its index, how its child ended and its wall time [s].
type FinishedJob = (usize, ChildResult, f64);

/// The record of `job` before it runs: kind, paths, state, command line (None when complete,
/// then "skipped", else "not started").
fn initial_job_record(
    opts: &SweepOptions,
    dir: &Path,
    job: &Job,
    state: JobState,
    args: Option<&Vec<String>>,
) -> JobRecord {
    let command = args.map(|a| {
        let mut w = vec![shell_word(&opts.exe.display().to_string())];
        w.extend(a.iter().map(|s| shell_word(s)));
        w.join(" ")
    });
    JobRecord {
        name: job.name.clone(),
        kind: match job.kind {
            JobKind::Run(_) => "run".into(),
            JobKind::Study { .. } => "study".into(),
        },
        dir: job_dir(dir, job).display().to_string(),
        log: job_log_path(dir, job).display().to_string(),
        state_before: state,
        outcome: if args.is_some() {
            "not started".into()
        } else {
            "skipped".into()
        },
        exit_code: None,
        command,
        wall_s: 0.0,
    }
}

/// Plans the jobs: moves stale run directories aside, records every job in `record` and
/// returns the jobs to start, in job order (complete ones are skipped).
fn plan_jobs(
    sweep: &Sweep,
    opts: &SweepOptions,
    threads: usize,
    record: &mut SweepRecord,
) -> Result<Vec<PendingJob>, SweepError> {
    let dir = &opts.dir;
    let mut todo = Vec::new();
    for (k, j) in sweep.jobs.iter().enumerate() {
        let st = job_state(dir, j);
        if st == JobState::Stale {
            move_aside(&job_dir(dir, j))?;
        }
        let args = job_args(dir, j, st, threads);
        record
            .jobs
            .push(initial_job_record(opts, dir, j, st, args.as_ref()));
        match args {
            Some(a) => todo.push((k, a)),
            None => log::info!("sweep: {} is complete, skipped", j.name),
        }
    }
    Ok(todo)
}

/// Logs how a job's child ended.
fn log_job_outcome(job: &Job, res: &ChildResult, wall: f64, log: &Path) {
    match res {
        Ok((_, true)) => log::info!("sweep: {} done in {wall:.1} s", job.name),
        Ok((code, false)) => log::info!(
            "sweep: {} FAILED (exit code {}), log {}",
            job.name,
            code.map_or("none (signal)".to_string(), |c| c.to_string()),
            log.display()
        ),
        Err(e) => log::info!("sweep: {} FAILED to start: {e}", job.name),
    }
}

/// Runs the jobs `todo` as child processes, `parallel` at once (each worker takes the next
/// job until none is left or `interrupt` is set); returns the finished jobs in finishing order.
fn run_jobs(
    sweep: &Sweep,
    opts: &SweepOptions,
    todo: &[PendingJob],
    parallel: usize,
    interrupt: Option<Arc<AtomicBool>>,
) -> Vec<FinishedJob> {
    let dir = &opts.dir;
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<FinishedJob>> = Mutex::new(Vec::new());
    let n_todo = todo.len();
    std::thread::scope(|s| {
        for _ in 0..parallel.min(n_todo) {
            s.spawn(|| loop {
                if interrupt.as_ref().is_some_and(|f| f.load(Ordering::SeqCst)) {
                    return;
                }
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some((k, args)) = todo.get(i) else {
                    return;
                };
                let job = &sweep.jobs[*k];
                let log = job_log_path(dir, job);
                log::info!("sweep: [{}/{}] starting {}", i + 1, n_todo, job.name);
                let t = Instant::now();
                let res = run_child(&opts.exe, args, &log);
                let wall = t.elapsed().as_secs_f64();
                log_job_outcome(job, &res, wall, &log);
                results.lock().expect("no panics").push((*k, res, wall));
            });
        }
    });
    results.into_inner().expect("no panics")
}

/// Enters the finished jobs' wall times, exit codes and outcomes ("done" or "failed") into
/// `record`.
fn record_outcomes(record: &mut SweepRecord, results: Vec<FinishedJob>) {
    for (k, res, wall) in results {
        let r = &mut record.jobs[k];
        r.wall_s = wall;
        match res {
            Ok((code, ok)) => {
                r.exit_code = code;
                r.outcome = if ok { "done" } else { "failed" }.into();
            }
            Err(_) => r.outcome = "failed".into(),
        }
    }
}

/// Runs the sweep: writes the configurations, skips complete jobs, runs the others as child
/// processes of `opts.exe`, at most [`SweepOptions::parallel`] at once, and writes `sweep.json`
/// (at the start and at the end). A failed job does not stop the others; see
/// [`SweepRecord::failed`]. When `interrupt` becomes true no further job is started (running
/// children get the terminal's Ctrl-C themselves and checkpoint).
pub fn run_sweep(
    sweep: &Sweep,
    opts: &SweepOptions,
    interrupt: Option<Arc<AtomicBool>>,
) -> Result<SweepRecord, SweepError> {
    let dir = &opts.dir;
    std::fs::create_dir_all(dir).map_err(|e| out_err(dir, e))?;
    // one sweep process per sweep directory (its jobs are child processes, each holding its own)
    crate::support::dirlock::hold(dir).map_err(|e| out_err(dir, e))?;
    let _release = crate::support::dirlock::ReleaseOnDrop(dir);
    write_configs(sweep, dir)?;
    let threads = opts.threads(sweep);
    let parallel = opts.parallel(sweep);
    let t0 = Instant::now();
    let mut record = SweepRecord {
        name: sweep.section.name.clone(),
        file: opts.file.display().to_string(),
        parallel,
        threads_per_run: threads,
        wall_s: 0.0,
        jobs: Vec::new(),
    };
    let todo = plan_jobs(sweep, opts, threads, &mut record)?;
    write_record(dir, &record)?;
    let results = run_jobs(sweep, opts, &todo, parallel, interrupt);
    record_outcomes(&mut record, results);
    record.wall_s = t0.elapsed().as_secs_f64();
    write_record(dir, &record)?;
    Ok(record)
}

/// A child's exit code and success, or why it did not start.
type ChildResult = Result<(Option<i32>, bool), String>;

fn run_child(exe: &Path, args: &[String], log: &Path) -> ChildResult {
    let f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .map_err(|e| format!("{}: {e}", log.display()))?;
    let f2 = f.try_clone().map_err(|e| e.to_string())?;
    let status = Command::new(exe)
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(f)
        .stderr(f2)
        .status()
        .map_err(|e| format!("{}: {e}", exe.display()))?;
    Ok((status.code(), status.success()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Sweep, SweepError> {
        Sweep::from_toml(text, Path::new("test.toml"), Path::new("."))
    }

    const FILE: &str = r#"
[sweep]
name = "mu-I"
jobs = 2
[[run]]
preset = "sphere"
angle_deg = [22.0, 24.0, 26.5]
duration = 200.0
average_from = 100.0
seed = 7
lx = 10.0
lz = 12.0
count_scale = 0.5
record = false
[[study]]
case = ["ev2", "SS4"]
scale = 0.4
[[study]]
name = "all"
case = "all"
"#;

    #[test]
    fn expansion_names_overrides_and_order() {
        let s = parse(FILE).unwrap();
        let names: Vec<&str> = s.jobs.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(
            &names[..5],
            &[
                "sphere-b22.0",
                "sphere-b24.0",
                "sphere-b26.5",
                "study-EV2",
                "study-SS4"
            ]
        );
        assert_eq!(names.len(), 5 + 12);
        assert_eq!(names[5], "all-EV1");
        assert_eq!(names[16], "all-SS4");
        let sphere = crate::study::presets::preset("sphere").unwrap().config;
        let JobKind::Run(c) = &s.jobs[2].kind else {
            panic!()
        };
        assert_eq!(c.chute.angle_deg, 26.5);
        assert_eq!(c.run.duration, 200.0);
        assert_eq!(c.run.seed, 7);
        assert_eq!((c.chute.lx, c.chute.lz), (10.0, 12.0));
        assert_eq!(c.analysis.averaging.t_start, 100.0);
        assert_eq!(c.analysis.label, "sphere-b26.5");
        assert!(!c.record.enabled);
        assert_eq!(
            c.species[0].count,
            (sphere.species[0].count as f64 * 0.5).round() as usize
        );
        assert_eq!(
            s.jobs[3].kind,
            JobKind::Study {
                case: "EV2".into(),
                scale: 0.4
            }
        );
        assert_eq!(s, parse(FILE).unwrap(), "deterministic");
        assert_eq!(s.section.jobs, Some(2));
    }

    #[test]
    fn bad_files_name_the_field() {
        let msg = |t: &str| parse(t).unwrap_err().to_string();
        let m = msg("[sweep]\nname = \"x\"\n[[run]]\npreset = \"cube\"\n");
        assert!(m.contains("run[0].preset") && m.contains("cube"), "{m}");
        let m = msg("[sweep]\nname = \"x\"\n[[run]]\npreset = \"sphere\"\nangle_deg = []\n");
        assert!(m.contains("run[0].angle_deg") && m.contains("empty"), "{m}");
        let m = msg("[sweep]\nname = \"x\"\n[[run]]\npreset = \"sphere\"\nangle = [1.0]\n");
        assert!(m.contains("angle"), "{m}");
        let m = msg("[sweep]\nname = \"x\"\n[[study]]\ncase = \"EV9\"\n");
        assert!(m.contains("study[0].case") && m.contains("EV9"), "{m}");
        let m = msg("[sweep]\nname = \"x\"\n[[run]]\npreset = \"sphere\"\nangle_deg = [95.0]\n");
        assert!(
            m.contains("run[0].angle_deg") && m.contains("chute.angle_deg"),
            "{m}"
        );
        let m = msg(
            "[sweep]\nname = \"x\"\n[[run]]\npreset = \"sphere\"\n[[run]]\npreset = \"sphere\"\n",
        );
        assert!(m.contains("two jobs") && m.contains("sphere"), "{m}");
        let m = msg("[sweep]\nname = \"a b\"\n[[run]]\npreset = \"sphere\"\n");
        assert!(m.contains("sweep.name"), "{m}");
        let m = msg("[sweep]\nname = \"x\"\n");
        assert!(m.contains("no [[run]]"), "{m}");
        let m = msg("[sweep]\nname = \"x\"\n[[run]]\nconfig = \"nonexistent.toml\"\n");
        assert!(
            m.contains("run[0].config") && m.contains("nonexistent.toml"),
            "{m}"
        );
    }

    fn status(dir: &Path, complete: bool) {
        std::fs::create_dir_all(dir.join("checkpoint")).unwrap();
        std::fs::write(dir.join("checkpoint").join("state.bin"), b"x").unwrap();
        let st = RunStatus {
            final_step: 10,
            total_steps: 20,
            time: 0.001,
            complete,
            settled: false,
            ended_early: None,
            kinetic_energy: 1.0,
            wall_s: 0.0,
        };
        std::fs::write(dir.join("status.json"), serde_json::to_string(&st).unwrap()).unwrap();
    }

    #[test]
    fn restart_states_and_print_lines() {
        let tmp = tempfile::tempdir().unwrap();
        let text = "[sweep]\nname = \"x\"\nthreads_per_run = 2\n[[run]]\npreset = \"sphere\"\nangle_deg = [20.0, 21.0, 22.0, 23.0]\n[[study]]\ncase = [\"EV1\", \"EV2\"]\nscale = 0.5\n";
        let s = parse(text).unwrap();
        let d = tmp.path().join("sw");
        status(&d.join("sphere-b20.0"), true);
        status(&d.join("sphere-b21.0"), false);
        std::fs::create_dir_all(d.join("sphere-b22.0")).unwrap();
        std::fs::write(d.join("sphere-b22.0").join("energy.csv"), "x").unwrap();
        let summary = crate::study::summary::StudySummary::default();
        std::fs::create_dir_all(d.join("study-EV1").join("report")).unwrap();
        std::fs::write(
            d.join("study-EV1/report/summary.json"),
            serde_json::to_string(&summary).unwrap(),
        )
        .unwrap();
        std::fs::create_dir_all(d.join("study-EV2")).unwrap();
        let states: Vec<JobState> = s.jobs.iter().map(|j| job_state(&d, j)).collect();
        use JobState::*;
        assert_eq!(states, vec![Complete, Resume, Stale, New, Complete, Resume]);
        let opts = SweepOptions {
            dir: d.clone(),
            jobs: None,
            threads_per_run: None,
            exe: PathBuf::from("/opt/bin/granflow"),
            file: PathBuf::from("test.toml"),
        };
        let lines = print_lines(&s, &opts).unwrap();
        let ds = d.display();
        assert_eq!(lines.len(), 6);
        assert_eq!(lines[0], "true  # sphere-b20.0: complete");
        assert_eq!(
            lines[1],
            format!("/opt/bin/granflow run --resume {ds}/sphere-b21.0 --threads 2 --quiet")
        );
        assert_eq!(
            lines[2],
            format!("mv {ds}/sphere-b22.0 {ds}/sphere-b22.0.stale-$(date +%s) && /opt/bin/granflow run --config {ds}/configs/sphere-b22.0.toml --out {ds}/sphere-b22.0 --threads 2 --quiet")
        );
        assert_eq!(
            lines[3],
            format!("/opt/bin/granflow run --config {ds}/configs/sphere-b23.0.toml --out {ds}/sphere-b23.0 --threads 2 --quiet")
        );
        assert_eq!(lines[4], "true  # study-EV1: complete");
        assert_eq!(
            lines[5],
            format!("/opt/bin/granflow study EV2 --scale 0.5 --out {ds}/study-EV2 --threads 2")
        );
        // The printed configuration files exist and hold the job's configuration.
        let c = Config::from_file(&d.join("configs/sphere-b23.0.toml")).unwrap();
        assert_eq!(c.chute.angle_deg, 23.0);
        assert_eq!(shell_word("a b'c"), "'a b'\\''c'");
        let dry = dry_run_lines(&s, &d);
        assert!(
            dry[2].contains("stale") && dry[3].contains("new"),
            "{dry:?}"
        );
    }

    #[test]
    fn a_sweep_skips_complete_jobs_and_reports_failures() {
        // The "executable" is /bin/sh-like: `false` fails every job, so a New job is reported
        // failed with its exit code while the complete one is skipped.
        let tmp = tempfile::tempdir().unwrap();
        let s = parse(
            "[sweep]\nname = \"x\"\n[[run]]\npreset = \"sphere\"\nangle_deg = [20.0, 21.0, 22.0]\n",
        )
        .unwrap();
        let d = tmp.path().join("sw");
        status(&d.join("sphere-b20.0"), true);
        let opts = SweepOptions {
            dir: d.clone(),
            jobs: Some(2),
            threads_per_run: Some(1),
            exe: PathBuf::from("false"),
            file: PathBuf::from("test.toml"),
        };
        let r = run_sweep(&s, &opts, None).unwrap();
        let outcomes: Vec<&str> = r.jobs.iter().map(|j| j.outcome.as_str()).collect();
        assert_eq!(outcomes, vec!["skipped", "failed", "failed"]);
        assert_eq!(r.failed().len(), 2);
        assert_eq!(r.jobs[1].exit_code, Some(1));
        assert!(d.join("sphere-b21.0.log").exists());
        let back: SweepRecord =
            serde_json::from_str(&std::fs::read_to_string(d.join("sweep.json")).unwrap()).unwrap();
        assert_eq!(back, r);
    }
}
