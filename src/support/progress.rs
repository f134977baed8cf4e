//! Progress of a long run for people: a bar with rate and ETA on a terminal, plain lines (one a
//! minute) in a batch log, where a bar would be unreadable.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// Interval of the plain progress lines when stderr is not a terminal.
const LINE_EVERY: Duration = Duration::from_secs(60);

/// Where progress goes.
enum Sink {
    Bar(indicatif::ProgressBar),
    Lines { last_line: Instant },
}

/// Progress of one run: steps done of `total`, body-steps/s, ETA and kinetic energy.
pub struct Progress {
    sink: Sink,
    total: u64,
    n_bodies: usize,
    last: Instant,
    last_step: u64,
    rate: f64,
}

impl Progress {
    /// Progress from `start_step` to `total`, or `None` when it is off.
    pub fn new(enabled: bool, total: u64, start_step: u64, n_bodies: usize) -> Option<Progress> {
        if !enabled {
            return None;
        }
        let sink = if std::io::stderr().is_terminal() {
            let b = indicatif::ProgressBar::new(total);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} steps  ETA {eta}  {msg}",
                )
                .expect("template"),
            );
            b.set_position(start_step);
            Sink::Bar(b)
        } else {
            Sink::Lines {
                last_line: Instant::now(),
            }
        };
        Some(Progress {
            sink,
            total,
            n_bodies,
            last: Instant::now(),
            last_step: start_step,
            rate: 0.0,
        })
    }

    /// After a synchronised step: update at most four times a second (a line a minute).
    pub fn update(&mut self, step: u64, time: f64, kinetic_energy: impl FnOnce() -> f64) {
        let dt = self.last.elapsed().as_secs_f64();
        if dt < 0.25 {
            return;
        }
        self.rate = (step - self.last_step) as f64 / dt;
        self.last = Instant::now();
        self.last_step = step;
        let body_rate = format_rate(self.rate * self.n_bodies as f64, "body-steps/s");
        match &mut self.sink {
            Sink::Bar(b) => {
                b.set_position(step);
                b.set_message(format!("{body_rate}  KE {:.4e}", kinetic_energy()));
            }
            Sink::Lines { last_line } => {
                if last_line.elapsed() < LINE_EVERY {
                    return;
                }
                *last_line = Instant::now();
                let left = self.total.saturating_sub(step) as f64 / self.rate.max(1e-9);
                eprintln!(
                    "granflow: step {step} of {} ({:.1} %), t = {}, {body_rate}, ETA {}, KE {:.4e}",
                    self.total,
                    100.0 * step as f64 / self.total.max(1) as f64,
                    fmt_time(time),
                    format_duration(left),
                    kinetic_energy()
                );
            }
        }
    }

    /// At the end of the run.
    pub fn finish(&self, step: u64) {
        if let Sink::Bar(b) = &self.sink {
            b.set_position(step);
            b.finish();
        }
    }
}

/// A rate with an SI prefix: "13.45 M body-steps/s", "812 body-steps/s".
pub fn format_rate(r: f64, unit: &str) -> String {
    if r >= 1e9 {
        format!("{:.2} G {unit}", r / 1e9)
    } else if r >= 1e6 {
        format!("{:.2} M {unit}", r / 1e6)
    } else if r >= 1e3 {
        format!("{:.2} k {unit}", r / 1e3)
    } else {
        format!("{r:.0} {unit}")
    }
}

/// Seconds as "2h 05m", "3m 20s" or "42s".
pub fn format_duration(s: f64) -> String {
    if !s.is_finite() {
        return "unknown".into();
    }
    let s = s.round() as u64;
    match (s / 3600, (s % 3600) / 60, s % 60) {
        (0, 0, sec) => format!("{sec}s"),
        (0, m, sec) => format!("{m}m {sec:02}s"),
        (h, m, _) => format!("{h}h {m:02}m"),
    }
}

/// A time for people: at most 6 significant digits, no float noise ("7.84", not
/// "7.840000000000001").
pub fn fmt_time(t: f64) -> String {
    let s = format!("{t:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_and_durations_read_well() {
        assert_eq!(format_rate(13451.8722, "steps/s"), "13.45 k steps/s");
        assert_eq!(format_rate(2.5e7, "body-steps/s"), "25.00 M body-steps/s");
        assert_eq!(format_rate(812.4, "x"), "812 x");
        assert_eq!(format_duration(42.2), "42s");
        assert_eq!(format_duration(200.0), "3m 20s");
        assert_eq!(format_duration(7500.0), "2h 05m");
        assert_eq!(format_duration(f64::INFINITY), "unknown");
    }
}
