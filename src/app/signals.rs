//! Signals and exit codes of the commands: the Ctrl-C/SIGTERM/SIGHUP flag that makes a run finish
//! its outputs and checkpoint, and the exit code of each kind of ending.

use anyhow::{Context, Result};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A flag set by the first Ctrl-C (the run then finishes its outputs and checkpoints); a second
/// Ctrl-C exits at once.
/// SIGTERM and SIGHUP (sent by `timeout`, Slurm and closed terminals) act as Ctrl-C.
pub fn interrupt_flag() -> Result<Arc<AtomicBool>> {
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

/// Exit codes (README "Crashes, checkpoints and exit codes"): 0 done, 1 a failure while running, 2 a usage error (from
/// clap), 3 bad input (a configuration, recording, checkpoint or run directory refused), 130
/// interrupted by SIGINT, SIGTERM or SIGHUP after finishing the outputs and writing a checkpoint.
pub mod exit {
    pub const FAILURE: u8 = 1;
    pub const BAD_INPUT: u8 = 3;
    pub const INTERRUPTED: u8 = 130;
}

/// The run stopped on a signal, cleanly (outputs finished, checkpoint written).
#[derive(Debug, thiserror::Error)]
#[error("interrupted: the outputs are finished and a checkpoint is written; {resume}")]
pub struct Interrupted {
    /// How to continue.
    pub resume: String,
}
