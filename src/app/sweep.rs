//! `granflow sweep`: prints a sweep's job lines, or runs it with Ctrl-C stopping the start of
//! further jobs. The sweep itself is [`crate::study::sweep`]; this is its terminal side.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use crate::study::sweep::{
    dry_run_lines, print_lines, run_sweep, sweep_dir, Sweep, SweepError, SweepOptions,
};

/// `granflow sweep FILE [--jobs J] [--threads-per-run T] [--out DIR] [--print] [--dry-run]`:
/// prints the lines of `--print` or `--dry-run`, or runs the sweep (Ctrl-C: no further job is
/// started) and fails if any job failed.
pub fn run_cli(
    file: &Path,
    jobs: Option<usize>,
    threads_per_run: Option<usize>,
    out: Option<PathBuf>,
    print: bool,
    dry_run: bool,
) -> Result<(), SweepError> {
    if jobs == Some(0) || threads_per_run == Some(0) {
        return Err(SweepError::Exe(
            "--jobs and --threads-per-run must be at least 1".into(),
        ));
    }
    let sweep = Sweep::from_file(file)?;
    let dir = sweep_dir(&sweep, out.as_deref());
    if dry_run {
        println!(
            "sweep {} in {}: {} jobs",
            sweep.section.name,
            dir.display(),
            sweep.jobs.len()
        );
        for l in dry_run_lines(&sweep, &dir) {
            println!("{l}");
        }
        return Ok(());
    }
    let exe = std::env::current_exe().map_err(|e| SweepError::Exe(e.to_string()))?;
    let opts = SweepOptions {
        dir,
        jobs,
        threads_per_run,
        exe,
        file: file.to_path_buf(),
    };
    if print {
        for l in print_lines(&sweep, &opts)? {
            println!("{l}");
        }
        return Ok(());
    }
    let flag = stop_flag();
    eprintln!(
        "sweep {}: {} jobs, {} at once, {} thread(s) each, in {}",
        sweep.section.name,
        sweep.jobs.len(),
        opts.parallel(&sweep),
        opts.threads(&sweep),
        opts.dir.display()
    );
    let r = run_sweep(&sweep, &opts, Some(flag))?;
    report(&r, &opts.dir)
}

/// A flag set by Ctrl-C: no further job is started. Children share the terminal's process group
/// and checkpoint on Ctrl-C themselves.
fn stop_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    {
        let f = flag.clone();
        // Children share the terminal's process group and checkpoint on Ctrl-C themselves.
        let _ = ctrlc::set_handler(move || {
            if !f.swap(true, Ordering::SeqCst) {
                eprintln!("sweep: interrupt: no further job is started");
            }
        });
    }
    flag
}

/// The sweep's closing line, and an error if any job failed or was not started.
fn report(r: &crate::study::sweep::SweepRecord, dir: &Path) -> Result<(), SweepError> {
    let failed = r.failed();
    let counts = |o: &str| r.jobs.iter().filter(|j| j.outcome == o).count();
    println!(
        "sweep {}: {} done, {} skipped (complete), {} failed, {} not started, {:.1} s; {}",
        r.name,
        counts("done"),
        counts("skipped"),
        failed.len(),
        counts("not started"),
        r.wall_s,
        dir.join("sweep.json").display()
    );
    if !failed.is_empty() {
        return Err(SweepError::Failed {
            n: failed.len(),
            total: r.jobs.len(),
            list: failed
                .iter()
                .map(|j| {
                    format!(
                        "{} (exit code {}, log {})",
                        j.name,
                        j.exit_code.map_or("none".into(), |c| c.to_string()),
                        j.log
                    )
                })
                .collect::<Vec<_>>()
                .join("; "),
        });
    }
    if counts("not started") > 0 {
        return Err(SweepError::Interrupted(counts("not started")));
    }
    Ok(())
}
