//! What the commands show people: the progress views of runs and of tasks such as an export (a
//! bar with rate and ETA on a terminal, a plain line a minute in a batch log, where a bar would
//! be unreadable) and the logger that writes the library's notices (`log` records) to stderr. Installed once by `main.rs`; the
//! library below this layer never writes to the terminal itself.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

use crate::support::progress::{
    self, fmt_time, format_duration, format_rate, ProgressSink, ProgressUpdate, TaskSink,
    TaskUpdate,
};

/// Interval of the plain progress lines when stderr is not a terminal.
const LINE_EVERY: Duration = Duration::from_secs(60);

/// A progress bar on a terminal.
struct Bar(indicatif::ProgressBar);

impl ProgressSink for Bar {
    fn update(&mut self, u: &ProgressUpdate) {
        self.0.set_position(u.step);
        self.0.set_message(format!(
            "{}  KE {:.4e}",
            format_rate(u.body_rate, "body-steps/s"),
            u.kinetic_energy
        ));
    }
    fn finish(&mut self, step: u64) {
        self.0.set_position(step);
        self.0.finish();
    }
}

/// One plain line a minute, for batch logs.
struct Lines {
    last_line: Instant,
}

impl ProgressSink for Lines {
    fn update(&mut self, u: &ProgressUpdate) {
        if self.last_line.elapsed() < LINE_EVERY {
            return;
        }
        self.last_line = Instant::now();
        eprintln!(
            "granflow: step {} of {} ({:.1} %), t = {}, {}, ETA {}, KE {:.4e}",
            u.step,
            u.total,
            100.0 * u.step as f64 / u.total.max(1) as f64,
            fmt_time(u.time),
            format_rate(u.body_rate, "body-steps/s"),
            format_duration(u.eta_s),
            u.kinetic_energy
        );
    }
    fn finish(&mut self, _step: u64) {}
}

/// The sink for a run of `total` steps from `start_step`: a bar on a terminal, lines otherwise.
fn sink(total: u64, start_step: u64) -> Box<dyn ProgressSink> {
    if std::io::stderr().is_terminal() {
        let b = indicatif::ProgressBar::new(total);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} steps  ETA {eta}  {msg}")
                .expect("template"),
        );
        b.set_position(start_step);
        Box::new(Bar(b))
    } else {
        Box::new(Lines {
            last_line: Instant::now(),
        })
    }
}

/// A task's bar on a terminal: bytes of the input read, ETA, items and time.
struct TaskBar(indicatif::ProgressBar, String);

impl TaskSink for TaskBar {
    fn update(&mut self, u: &TaskUpdate) {
        self.0.set_position(u.done);
        self.0.set_message(format!(
            "{}: {} frames, t = {}",
            self.1,
            u.items,
            fmt_time(u.time)
        ));
    }
    fn finish(&mut self, u: &TaskUpdate) {
        self.update(u);
        self.0.finish();
    }
}

/// A task's plain line a minute, for batch logs.
struct TaskLines {
    what: String,
    last_line: Instant,
}

impl TaskSink for TaskLines {
    fn update(&mut self, u: &TaskUpdate) {
        if self.last_line.elapsed() < LINE_EVERY {
            return;
        }
        self.last_line = Instant::now();
        eprintln!(
            "granflow: {}: {:.1} % read, {} frames, t = {}, ETA {}",
            self.what,
            100.0 * u.done as f64 / u.total.max(1) as f64,
            u.items,
            fmt_time(u.time),
            format_duration(u.eta_s)
        );
    }
    fn finish(&mut self, _u: &TaskUpdate) {}
}

/// The sink of task `what` over `total` bytes: a bar on a terminal, lines otherwise.
fn task_sink(what: &str, total: u64) -> Box<dyn TaskSink> {
    if std::io::stderr().is_terminal() {
        let b = indicatif::ProgressBar::new(total);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30} {bytes}/{total_bytes}  ETA {eta}  {msg}",
            )
            .expect("template"),
        );
        Box::new(TaskBar(b, what.to_string()))
    } else {
        Box::new(TaskLines {
            what: what.to_string(),
            last_line: Instant::now(),
        })
    }
}

/// Writes each `log` record's message to stderr as it is (the messages carry their own
/// `granflow:`, `sweep:` or `bench:` prefix). Written here rather than taken from a logging
/// crate because the output is one plain line per notice, with no level, time or target.
struct Stderr;

impl log::Log for Stderr {
    fn enabled(&self, m: &log::Metadata) -> bool {
        m.level() <= log::Level::Info
    }
    fn log(&self, r: &log::Record) {
        if self.enabled(r.metadata()) {
            let _ = writeln!(std::io::stderr().lock(), "{}", r.args());
        }
    }
    fn flush(&self) {}
}

static STDERR: Stderr = Stderr;

/// Installs the progress view and the logger, once, at the start of `main`.
pub fn install() {
    progress::set_view(Box::new(sink));
    progress::set_task_view(Box::new(task_sink));
    if log::set_logger(&STDERR).is_ok() {
        log::set_max_level(log::LevelFilter::Info);
    }
}
