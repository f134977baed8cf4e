//! The granflow command line: the commands and their arguments (clap), and how a command's
//! error becomes a message and an exit code. `main.rs` only parses the arguments and calls
//! [`main`]; the long commands are in [`super::commands`].

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use super::commands::{self, BenchArgs, ExportArgs, ReplayArgs, RunArgs, StudyArgs, TuneArgs};
use super::signals::{exit, Interrupted};
use crate::config::Config;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "granflow",
    version,
    about = "Discrete-element simulation of dense granular chute flows of spheres and dumbbells"
)]
pub struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a simulation (with no arguments: a small sphere chute at 24 degrees for 5 time units).
    Run(RunArgs),
    /// Time a fixed deck and print one JSON line of throughput and per-stage seconds.
    Bench(BenchArgs),
    /// List the paper's cases; with --write DIR, write each as DIR/NAME.toml to copy and edit.
    Presets {
        #[arg(long)]
        write: Option<PathBuf>,
    },
    /// Print mass properties of the paper's dumbbells next to the paper's table.
    Shapes,
    /// Feed a recording through the analysis consumers again (offline), writing into --out.
    Replay(ReplayArgs),
    /// Export a recording's frames for OVITO (extended XYZ) or ParaView (VTK), one row or point
    /// per component sphere.
    Export(ExportArgs),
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
    Study(StudyArgs),
    /// Find the inclination at which short steady runs reach a target bulk response.
    Tune(TuneArgs),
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

/// Runs the parsed command: installs the progress view, the logger and the pipe hook, then
/// runs the command on a pool of its threads and turns its error into a message and exit code.
pub fn main(cli: Cli) -> std::process::ExitCode {
    quiet_on_closed_pipe();
    super::terminal::install();
    let threads = match &cli.cmd {
        Cmd::Run(a) => a.threads,
        Cmd::Tune(a) => a.threads,
        Cmd::Bench(a) => Some(a.threads),
        Cmd::Study(a) => a.threads,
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
    use crate::study::{case::StudyError, protocol::ProtocolError};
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
        c.is::<crate::config::ConfigError>()
            || c.is::<crate::setup::checkpoint::CheckpointError>()
            || c.is::<crate::setup::restart::StartError>()
            || c.is::<crate::record::RecordError>()
            || c.downcast_ref::<crate::record::ExportError>()
                .is_some_and(|x| x.is_bad_input())
            || c.downcast_ref::<crate::runner::run::RunError>()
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
        Cmd::Run(a) => commands::run(a)?,
        Cmd::Bench(a) => commands::bench(a)?,
        Cmd::Replay(a) => commands::replay(a)?,
        Cmd::Export(a) => commands::export(a)?,
        Cmd::Info { recording } => {
            let info = crate::record::info(&recording)?;
            print!("{info}");
        }
        Cmd::Presets { write } => {
            for p in crate::study::presets::presets() {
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
            print!("{}", crate::study::tables::shapes_report());
        }
        Cmd::Study(a) => commands::study(a)?,
        Cmd::Tune(a) => commands::tune(a)?,
        Cmd::Sweep {
            file,
            jobs,
            threads_per_run,
            out,
            print,
            dry_run,
        } => crate::app::sweep::run_cli(&file, jobs, threads_per_run, out, print, dry_run)?,
        Cmd::Collect { dirs, out } => {
            let r = crate::study::collect::collect(&dirs, &out)?;
            for w in &r.warnings {
                eprintln!("warning: {w}");
            }
            println!("{} inputs collected into {}", r.rows.len(), out.display());
        }
        Cmd::Check { config } => {
            // with `init.mode = "checkpoint"`: the species and box of the checkpoint
            let cfg = crate::setup::restart::resolved(Config::from_file(&config)?)?;
            cfg.validate()?;
            print!("{}", cfg.to_toml());
        }
    }
    Ok(())
}
