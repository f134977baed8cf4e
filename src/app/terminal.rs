//! What the commands show people: the progress view (a bar with rate and ETA on a terminal, a
//! plain line a minute in a batch log, where a bar would be unreadable) and the logger that
//! writes the library's notices (`log` records) to stderr. Installed once by `main.rs`; the
//! library below this layer never writes to the terminal itself.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

use crate::support::progress::{
    self, fmt_time, format_duration, format_rate, ProgressSink, ProgressUpdate,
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
    if log::set_logger(&STDERR).is_ok() {
        log::set_max_level(log::LevelFilter::Info);
    }
}
