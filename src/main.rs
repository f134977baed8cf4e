//! The granflow command line.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use granflow::config::Config;
use granflow::runner::run::{self, RunOptions};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

#[derive(Parser)]
#[command(
    name = "granflow",
    version,
    about = "Discrete-element simulation of dense granular chute flows of spheres and dumbbells"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a simulation (with no arguments: a small sphere chute at 24 degrees for 5 time units).
    Run {
        /// The run's TOML configuration (see README for every field).
        #[arg(long, conflicts_with = "preset")]
        config: Option<PathBuf>,
        /// One of the paper's cases (see `granflow presets`), e.g. EV2.
        #[arg(long)]
        preset: Option<String>,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Output directory (default: the next free runs/run-NNNN).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Write the recording here instead of DIR/trajectory.mcap (must not exist).
        #[arg(long)]
        record: Option<PathBuf>,
        /// Continue the run in this directory from its checkpoint.
        #[arg(long, conflicts_with_all = ["config", "out"])]
        resume: Option<PathBuf>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Time a fixed deck and print one JSON line of throughput and per-stage seconds.
    Bench {
        /// spheres, dumbbells or ev2.
        #[arg(long, default_value = "spheres")]
        deck: String,
        #[arg(long, default_value_t = 1)]
        threads: usize,
        #[arg(long, default_value_t = 10_000)]
        steps: u64,
        #[arg(long, default_value_t = 1_000)]
        warmup: u64,
        /// Directory of LAMMPS data files to use instead of the built-in states
        /// (tools/lammps/data/*.data.zst, decompressed once into CACHE/bench-data/).
        #[arg(long)]
        data: Option<PathBuf>,
        /// Also record every 100 steps and run the analyses, into this (new) directory, to
        /// measure what the stream costs.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Verlet skin [d] (default: the peers' 0.2).
        #[arg(long)]
        skin: Option<f64>,
        /// Where the poured ev2 deck is cached.
        #[arg(long, default_value = "runs/cache")]
        cache: PathBuf,
    },
    /// List the paper's cases; with --write DIR, write each as DIR/NAME.toml to copy and edit.
    Presets {
        #[arg(long)]
        write: Option<PathBuf>,
    },
    /// Print mass properties of the paper's dumbbells next to the paper's table.
    Shapes,
    /// Feed a recording through the analysis consumers again (offline), writing into --out.
    Replay {
        /// The recording (trajectory.mcap) to feed through the analyses, or a run directory: then
        /// every segment of a resumed run (trajectory.mcap, trajectory-from-STEP.mcap, ...) in
        /// order, as one stream.
        recording: PathBuf,
        /// Output directory; the analyses go to OUT/analysis/ (must be absent or empty).
        #[arg(long)]
        out: PathBuf,
        /// A TOML file whose [analysis] section replaces the recorded run's.
        #[arg(long)]
        analysis: Option<PathBuf>,
    },
    /// Describe a recording: duration, frames, bodies, species, topics, sizes, completeness.
    Info {
        /// The recording (.mcap) to summarise.
        recording: PathBuf,
    },
    /// Check a configuration file and print the resolved configuration.
    Check {
        /// The TOML configuration file.
        config: PathBuf,
    },
    /// Run one case of the paper end to end (preparation, steady state, segregation dynamics)
    /// and write its report; the same command again resumes an interrupted study.
    Study {
        /// EV1-4, VV1-4 or SS1-4.
        case: String,
        /// Box sides and layer depth x SCALE (body numbers x SCALE^3), 0 < SCALE <= 1.
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// Every duration x this (default SCALE^2).
        #[arg(long)]
        time_scale: Option<f64>,
        /// Box side L_x = L_z [d] instead of 20 x SCALE (numbers follow the area).
        #[arg(long = "box")]
        box_side: Option<f64>,
        /// Longest run-in of the steady run before averaging [sqrt(d/g)] (replaces the scaled 12000); the run-in ends earlier once the flow is steady.
        #[arg(long)]
        run_in: Option<f64>,
        /// Averaging time of the steady run, in 4 sets [sqrt(d/g)] (replaces the scaled 1000).
        #[arg(long)]
        average: Option<f64>,
        /// Duration of the graded run [sqrt(d/g)] (replaces the scaled 12000).
        #[arg(long)]
        dynamics: Option<f64>,
        /// Study directory (default runs/study-CASE[-sSCALE]).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Only one part: "steady" (homogeneous protocol and steady run) or "dynamics" (graded
        /// start and segregation dynamics).
        #[arg(long)]
        only: Option<String>,
        /// A frame every this many steps.
        #[arg(long, default_value_t = 1000)]
        sample_every: u64,
        /// Seed of the lattices and velocities.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// No progress bars.
        #[arg(long)]
        quiet: bool,
        /// Run nothing: analyse what the study's stages have recorded so far (an interrupted or
        /// running stage up to its last complete frame) and write the report.
        #[arg(long)]
        report_only: bool,
    },
    /// Find the inclination at which short steady runs reach a target bulk response.
    Tune {
        /// The base TOML configuration.
        #[arg(long, conflicts_with = "preset", required_unless_present = "preset")]
        config: Option<PathBuf>,
        /// The base preset (see `granflow presets`).
        #[arg(long)]
        preset: Option<String>,
        /// mu, inertial-number or stress-gradient-ratio.
        #[arg(long)]
        target: granflow::study::tune::Target,
        /// The target response [-].
        #[arg(long)]
        value: f64,
        /// The angle bracket [deg].
        #[arg(long, num_args = 2, value_names = ["LO", "HI"], default_values_t = [20.0, 30.0])]
        bracket: Vec<f64>,
        /// Simulated duration of each trial [sqrt(d/g)].
        #[arg(long, default_value_t = 100.0)]
        duration: f64,
        /// Averaging start of each trial [sqrt(d/g)].
        #[arg(long, default_value_t = 50.0)]
        average_from: f64,
        /// Absolute tolerance on the response [-].
        #[arg(long, default_value_t = 0.005)]
        tol: f64,
        /// The most trials.
        #[arg(long, default_value_t = 8)]
        max_runs: usize,
        /// Output directory (default: the next free runs/tune-NNNN; a previous tune resumes).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// No progress bars.
        #[arg(long)]
        quiet: bool,
    },
    /// Run the jobs of a sweep file (see README "Sweeps"), restartable.
    Sweep {
        /// The sweep file (TOML with [[run]] and [[study]] tables; see examples/sweeps/).
        file: PathBuf,
        /// Jobs at once (default: the file's, else cores / threads per run).
        #[arg(long)]
        jobs: Option<usize>,
        /// Threads of each job (default: the file's, else 1).
        #[arg(long)]
        threads_per_run: Option<usize>,
        /// Sweep directory (default: runs/sweeps/<name>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print one shell command per job (for a cluster scheduler) and exit.
        #[arg(long, conflicts_with = "dry_run")]
        print: bool,
        /// List the jobs and their state; run nothing.
        #[arg(long)]
        dry_run: bool,
    },
    /// Collect study reports and runs of DIRs (and their subdirectories) into a table and figures.
    Collect {
        /// Study or run directories, searched with their subdirectories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Output directory (must be absent or empty).
        #[arg(long, default_value = "collect")]
        out: PathBuf,
    },
}

/// Run `f` on a pool of `n` threads (default: all cores). The caller's work runs on a pool
/// thread, so with one thread every parallel loop runs inline, without hand-offs.
fn with_threads<T: Send>(n: Option<usize>, f: impl FnOnce() -> Result<T> + Send) -> Result<T> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(n) = n {
        if n == 0 {
            bail!("--threads must be at least 1");
        }
        b = b.num_threads(n);
    }
    let pool = b.build().context("setting up the thread pool")?;
    pool.install(f)
}

/// A flag set by the first Ctrl-C (the run then finishes its outputs and checkpoints); a second
/// Ctrl-C exits at once.
/// SIGTERM and SIGHUP (sent by `timeout`, Slurm and closed terminals) act as Ctrl-C.
fn interrupt_flag() -> Result<Arc<AtomicBool>> {
    let interrupt = Arc::new(AtomicBool::new(false));
    let flag = interrupt.clone();
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            eprintln!("second interrupt: exiting without finishing");
            std::process::exit(exit::INTERRUPTED.into());
        }
        eprintln!("interrupt: finishing outputs and writing a checkpoint (Ctrl-C again to abort)");
    })
    .context("installing the Ctrl-C handler")?;
    Ok(interrupt)
}

/// Exit codes (README "Exit codes"): 0 done, 1 a failure while running, 2 a usage error (from
/// clap), 3 bad input (a configuration, recording, checkpoint or run directory refused), 130
/// interrupted by SIGINT, SIGTERM or SIGHUP after finishing the outputs and writing a checkpoint.
mod exit {
    pub const FAILURE: u8 = 1;
    pub const BAD_INPUT: u8 = 3;
    pub const INTERRUPTED: u8 = 130;
}

/// The run stopped on a signal, cleanly (outputs finished, checkpoint written).
#[derive(Debug, thiserror::Error)]
#[error("interrupted: the outputs are finished and a checkpoint is written; {resume}")]
struct Interrupted {
    resume: String,
}

fn main() -> std::process::ExitCode {
    quiet_on_closed_pipe();
    granflow::app::terminal::install();
    let cli = Cli::parse();
    let threads = match &cli.cmd {
        Cmd::Run { threads, .. } | Cmd::Tune { threads, .. } => *threads,
        Cmd::Bench { threads, .. } => Some(*threads),
        Cmd::Study { threads, .. } => *threads,
        _ => None,
    };
    match with_threads(threads, move || command(cli)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // The error chain, never a backtrace: these are the user's errors, not the program's
            // (a panic keeps its backtrace).
            eprintln!("granflow: error: {e:#}");
            std::process::ExitCode::from(exit_code(&e))
        }
    }
}

/// `granflow info a.mcap | head -1`: when the reader of stdout goes away, stop quietly with the
/// shell's code for SIGPIPE (as `cat` does), instead of a panic about printing.
fn quiet_on_closed_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.contains("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        default(info)
    }));
}

/// The exit code of an error: interrupted, bad input, or another failure.
fn exit_code(e: &anyhow::Error) -> u8 {
    use granflow::study::{case::StudyError, protocol::ProtocolError};
    let interrupted = e.chain().any(|c| {
        c.is::<Interrupted>()
            || c.downcast_ref::<StudyError>()
                .is_some_and(StudyError::is_interrupted)
            || matches!(
                c.downcast_ref::<ProtocolError>(),
                Some(ProtocolError::Interrupted { .. })
            )
    });
    let bad_input = e.chain().any(|c| {
        c.is::<granflow::config::ConfigError>()
            || c.is::<granflow::setup::checkpoint::CheckpointError>()
            || c.is::<granflow::record::RecordError>()
            || c.downcast_ref::<granflow::runner::run::RunError>()
                .is_some_and(|r| r.is_bad_input())
            || c.downcast_ref::<ProtocolError>()
                .is_some_and(|p| p.is_bad_input())
            || c.downcast_ref::<StudyError>()
                .is_some_and(|s| s.is_bad_input())
    });
    if interrupted {
        exit::INTERRUPTED
    } else if bad_input {
        exit::BAD_INPUT
    } else {
        exit::FAILURE
    }
}

fn command(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Run {
            config,
            preset,
            out,
            resume,
            quiet,
            record,
            ..
        } => {
            if let Some(r) = &record {
                if r.exists() {
                    bail!(
                        "--record {}: the file exists (nothing was overwritten)",
                        r.display()
                    );
                }
            }
            let cfg = match (&config, &preset) {
                (Some(p), _) => Some(Config::from_file(p)?),
                (None, Some(name)) => Some(
                    granflow::study::presets::preset(name)
                        .with_context(|| format!("unknown preset {name}; see `granflow presets`"))?
                        .config,
                ),
                (None, None) => None,
            };
            if let Some(c) = &cfg {
                c.validate()?;
            }
            let (out, is_resume) = match resume {
                Some(d) => (d, true),
                None => (
                    out.unwrap_or_else(|| run::default_out_dir(std::path::Path::new("runs"))),
                    false,
                ),
            };
            run::check_out(&out, is_resume)?;
            let interrupt = interrupt_flag()?;
            let opts = RunOptions {
                out: out.clone(),
                resume: is_resume,
                progress: !quiet,
                stop_after: None,
                stop_below_ke: None,
                interrupt: Some(interrupt),
            };
            if !is_resume && cfg.is_none() {
                eprintln!("granflow: no --config given; running the built-in default (800 unit spheres on a 10 x 10 bumpy base at 24 degrees, 5 time units)");
            }
            let mut solver = run::make_solver(cfg, &opts)?;
            run::prepare_out(&out, is_resume)?;
            let (nb, ns) = solver.counts();
            eprintln!(
                "granflow: {} mobile bodies ({} spheres), {} base bodies, box {} x {}, beta = {} deg, dt = {}, {} steps to t = {}",
                nb,
                ns,
                solver.sys().n_bodies() - nb,
                solver.cfg().chute.lx,
                solver.cfg().chute.lz,
                solver.cfg().chute.angle_deg,
                solver.dt(),
                solver.cfg().steps(),
                solver.cfg().run.duration
            );
            eprintln!("granflow: {}", solver.params().damping().description);
            eprintln!("granflow: writing to {}", out.display());
            if solver.cfg().record.enabled || record.is_some() {
                let path = record.clone().unwrap_or_else(|| {
                    granflow::runner::publish::recording_path(&out, solver.step_count())
                });
                eprintln!(
                    "granflow: recording to {} (about {:.1} MB)",
                    path.display(),
                    granflow::runner::publish::recording_estimate(&solver) as f64 / 1e6
                );
            }
            let consumers = granflow::runner::publish::run_consumers_recording_to(
                solver.cfg(),
                &out,
                solver.step_count(),
                record.as_deref(),
            );
            let mut publisher = granflow::runner::publish::FramePublisher::new(
                consumers,
                solver.cfg().run.sample_every,
            )
            .with_contacts(solver.cfg().record.contacts);
            let summary = run::run_solver(&mut solver, &opts, &mut publisher)?;
            for l in &summary.lines {
                println!("{l}");
            }
            println!(
                "{} steps in {:.1} s: {:.2} M body-steps/s, {:.2} M sphere-steps/s (neighbour {:.1} s, contacts {:.1} s, integration {:.1} s){}",
                summary.steps_done,
                summary.wall_s,
                summary.body_steps_per_s / 1e6,
                summary.sphere_steps_per_s / 1e6,
                summary.timers.neighbor,
                summary.timers.contacts,
                summary.timers.integrate,
                if summary.interrupted { "; interrupted" } else { "" }
            );
            println!("outputs in {}", out.display());
            if summary.interrupted {
                return Err(Interrupted {
                    resume: format!("continue with `granflow run --resume {}`", out.display()),
                }
                .into());
            }
        }
        Cmd::Bench {
            deck,
            threads,
            steps,
            warmup,
            data,
            cache,
            skin,
            record,
        } => {
            let data = granflow::app::bench::data_dir(data.as_deref(), &cache)?;
            // with --record, a frame every 100 steps
            let sample_every = record.as_ref().map(|_| 100);
            let mut solver =
                granflow::app::bench::deck_solver(&deck, &data, &cache, skin, sample_every)?;
            let r = match &record {
                None => granflow::app::bench::bench(&deck, &mut solver, warmup, steps, None)?,
                Some(dir) => {
                    run::prepare_out(dir, false)?;
                    let consumers = granflow::runner::publish::run_consumers(solver.cfg(), dir, 0);
                    let mut publisher =
                        granflow::runner::publish::FramePublisher::new(consumers, 100);
                    granflow::app::bench::bench(
                        &deck,
                        &mut solver,
                        warmup,
                        steps,
                        Some(&mut publisher),
                    )?
                }
            };
            eprintln!(
                "{}: {:.2} M body-steps/s, {:.2} M sphere-steps/s on {} thread(s)",
                deck,
                r.body_steps_per_s / 1e6,
                r.sphere_steps_per_s / 1e6,
                threads
            );
            println!("{}", serde_json::to_string(&r)?);
        }
        Cmd::Replay {
            recording,
            out,
            analysis,
        } => {
            run::prepare_out(&out, false)?;
            // a run directory: all its segments (a resumed run) as one stream
            let (paths, from) = if recording.is_dir() {
                granflow::study::protocol::recording_segments(&recording)
            } else {
                (vec![recording.clone()], vec![])
            };
            let rec = granflow::record::open(&paths[0])?;
            let mut cfg = Config::from_toml(&rec.header().config_toml)
                .context("the recording's embedded configuration")?;
            if let Some(p) = analysis {
                let text = std::fs::read_to_string(&p)
                    .with_context(|| format!("reading {}", p.display()))?;
                #[derive(serde::Deserialize)]
                struct OnlyAnalysis {
                    #[serde(default)]
                    analysis: granflow::analysis::settings::AnalysisConfig,
                }
                let parsed: OnlyAnalysis =
                    toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
                parsed
                    .analysis
                    .validate()
                    .map_err(|e| anyhow::anyhow!("{}: [analysis] {e}", p.display()))?;
                cfg.analysis = parsed.analysis;
            }
            drop(rec);
            let consumers = granflow::runner::publish::replay_consumers(&cfg, &out);
            if paths.len() > 1 {
                eprintln!(
                    "granflow: replaying {} segments of {}",
                    paths.len(),
                    recording.display()
                );
            }
            let report = granflow::record::replay_segments(&paths, &from, consumers)?;
            for w in &report.warnings {
                eprintln!("warning: {w}");
            }
            println!("{}", report.hub);
        }
        Cmd::Info { recording } => {
            let info = granflow::record::info(&recording)?;
            print!("{info}");
        }
        Cmd::Presets { write } => {
            for p in granflow::study::presets::presets() {
                println!("{}", p.description);
                if let Some(dir) = &write {
                    std::fs::create_dir_all(dir)?;
                    let path = dir.join(format!("{}.toml", p.name));
                    if path.exists() {
                        bail!("{} exists (nothing was overwritten)", path.display());
                    }
                    std::fs::write(&path, p.config.to_toml())?;
                }
            }
            println!("VV and SS numbers: option 1 of docs/physics.md §6 (the same total solid volume as EV, 6157.5 d^3).");
        }
        Cmd::Shapes => {
            print!("{}", granflow::geometry::shape::shapes_report());
        }
        Cmd::Study {
            case,
            scale,
            time_scale,
            box_side,
            run_in,
            average,
            dynamics,
            out,
            only,
            sample_every,
            seed,
            quiet,
            report_only,
            ..
        } => {
            use granflow::study::case::{run_study, Parts, StudyOptions};
            let out = out.unwrap_or_else(|| {
                let name = if scale == 1.0 {
                    format!("study-{}", case.to_ascii_uppercase())
                } else {
                    format!("study-{}-s{scale}", case.to_ascii_uppercase())
                };
                PathBuf::from("runs").join(name)
            });
            let mut opts = StudyOptions::new(&case, &out);
            opts.scale = scale;
            opts.time_scale = time_scale;
            opts.box_side = box_side;
            opts.steady_run_in = run_in;
            opts.steady_average = average;
            opts.dynamics = dynamics;
            opts.sample_every = sample_every;
            opts.seed = seed;
            opts.report_only = report_only;
            opts.parts = match only.as_deref() {
                None => Parts {
                    steady: true,
                    dynamics: true,
                },
                Some("steady") => Parts {
                    steady: true,
                    dynamics: false,
                },
                Some("dynamics") => Parts {
                    steady: false,
                    dynamics: true,
                },
                Some(o) => bail!("--only {o}: allowed \"steady\" or \"dynamics\""),
            };
            let ctl = granflow::study::protocol::StageControl {
                progress: !quiet,
                interrupt: Some(interrupt_flag()?),
                stop_after: None,
            };
            eprintln!(
                "granflow: study {} in {}",
                case.to_ascii_uppercase(),
                out.display()
            );
            if let Ok((cfg, _)) = granflow::study::case::case_config(&opts) {
                let t = opts.final_times();
                let longest = t.mix
                    + t.settle_max
                    + t.initial
                    + t.steady_run_in
                    + t.steady_average
                    + t.dynamics;
                let n: usize = cfg.species.iter().map(|s| s.count).sum();
                eprintln!(
                    "granflow: {n} bodies in a {} x {} box; at most {longest:.0} time units ({:.2e} steps) in all stages",
                    cfg.chute.lx,
                    cfg.chute.lz,
                    longest / cfg.run.dt
                );
            }
            let summary = run_study(&opts, &ctl)?;
            print!("{}", granflow::study::case::summary_markdown(&summary));
            println!("report in {}", out.join("report").display());
        }
        Cmd::Tune {
            config,
            preset,
            target,
            value,
            bracket,
            duration,
            average_from,
            tol,
            max_runs,
            out,
            quiet,
            ..
        } => {
            use granflow::study::tune;
            let base = tune::base_config(preset.as_deref(), config.as_deref())?;
            let s = tune::TuneSettings {
                target,
                value,
                bracket: (bracket[0], bracket[1]),
                duration,
                average_from,
                tol,
                angle_tol: tune::ANGLE_TOL_DEG,
                max_runs,
            };
            let out = out.unwrap_or_else(|| tune::default_out_dir(std::path::Path::new("runs")));
            eprintln!(
                "granflow tune: {target} = {value} in [{}, {}] deg, writing to {}",
                s.bracket.0,
                s.bracket.1,
                out.display()
            );
            let r = tune::tune(&base, &s, &out, !quiet, &mut |t| println!("{t}"))?;
            println!(
                "beta = {:.4} deg: {target} = {:.5} (target {value}), converged {}, {} runs ({})",
                r.angle_deg,
                r.value,
                r.converged,
                r.runs,
                r.stop.as_str()
            );
        }
        Cmd::Sweep {
            file,
            jobs,
            threads_per_run,
            out,
            print,
            dry_run,
        } => granflow::app::sweep::run_cli(&file, jobs, threads_per_run, out, print, dry_run)?,
        Cmd::Collect { dirs, out } => {
            let r = granflow::study::collect::collect(&dirs, &out)?;
            for w in &r.warnings {
                eprintln!("warning: {w}");
            }
            println!("{} inputs collected into {}", r.rows.len(), out.display());
        }
        Cmd::Check { config } => {
            let cfg = Config::from_file(&config)?;
            cfg.validate()?;
            print!("{}", cfg.to_toml());
        }
    }
    Ok(())
}
