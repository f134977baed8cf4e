//! Progress of a long run for people: steps done, rate, ETA and kinetic energy. The library
//! only measures; what shows it (a bar on a terminal, plain lines in a batch log) is installed
//! once by the application with [`set_view`]. With no view installed nothing is shown, so the
//! library never writes to the terminal itself.

use std::sync::OnceLock;
use std::time::Instant;

/// One reading of a run's progress, at most four a second.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgressUpdate {
    /// Steps done (counted from the run's first step, also across a resume).
    pub step: u64,
    /// Steps of the whole run.
    pub total: u64,
    /// Simulated time [√(d/g)].
    pub time: f64,
    /// Body-steps per wall-clock second over the last reading.
    pub body_rate: f64,
    /// Wall-clock seconds left at that rate.
    pub eta_s: f64,
    /// Kinetic energy [m g d].
    pub kinetic_energy: f64,
}

/// What shows one run's progress (the application's terminal bar or log lines).
pub trait ProgressSink: Send {
    /// A new reading.
    fn update(&mut self, u: &ProgressUpdate);
    /// The run ended at `step`.
    fn finish(&mut self, step: u64);
}

/// Makes the sink of a run of `total` steps that starts at `start_step`.
pub type ProgressView = dyn Fn(u64, u64) -> Box<dyn ProgressSink> + Send + Sync;

static VIEW: OnceLock<Box<ProgressView>> = OnceLock::new();

/// Installs how progress is shown, once per process (later calls are ignored and return false).
pub fn set_view(view: Box<ProgressView>) -> bool {
    VIEW.set(view).is_ok()
}

/// Progress of one run: steps done of `total`, body-steps/s, ETA and kinetic energy.
pub struct Progress {
    sink: Box<dyn ProgressSink>,
    total: u64,
    n_bodies: usize,
    last: Instant,
    last_step: u64,
}

impl Progress {
    /// Progress from `start_step` to `total`, or `None` when it is off or no view is installed.
    pub fn new(enabled: bool, total: u64, start_step: u64, n_bodies: usize) -> Option<Progress> {
        let view = VIEW.get().filter(|_| enabled)?;
        Some(Progress {
            sink: view(total, start_step),
            total,
            n_bodies,
            last: Instant::now(),
            last_step: start_step,
        })
    }

    /// After a synchronised step: a reading at most four times a second.
    pub fn update(&mut self, step: u64, time: f64, kinetic_energy: impl FnOnce() -> f64) {
        let dt = self.last.elapsed().as_secs_f64();
        if dt < 0.25 {
            return;
        }
        let rate = (step - self.last_step) as f64 / dt;
        self.last = Instant::now();
        self.last_step = step;
        self.sink.update(&ProgressUpdate {
            step,
            total: self.total,
            time,
            body_rate: rate * self.n_bodies as f64,
            eta_s: self.total.saturating_sub(step) as f64 / rate.max(1e-9),
            kinetic_energy: kinetic_energy(),
        });
    }

    /// At the end of the run.
    pub fn finish(&mut self, step: u64) {
        self.sink.finish(step);
    }
}

/// One reading of a task that works through a file (an export): bytes read of the file, items
/// (frames) written, at most four a second.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskUpdate {
    /// Bytes of the input read so far. Unit: bytes.
    pub done: u64,
    /// Bytes of the whole input. Unit: bytes.
    pub total: u64,
    /// Items written so far (frames, for an export).
    pub items: u64,
    /// Simulated time of the last item [√(d/g)].
    pub time: f64,
    /// Wall-clock seconds left at the average rate so far.
    pub eta_s: f64,
}

/// What shows a task's progress (the application's terminal bar or log lines).
pub trait TaskSink: Send {
    /// A new reading.
    fn update(&mut self, u: &TaskUpdate);
    /// The task ended with this reading.
    fn finish(&mut self, u: &TaskUpdate);
}

/// Makes the sink of a task named `what` (e.g. "export") over an input of `total` bytes.
pub type TaskView = dyn Fn(&str, u64) -> Box<dyn TaskSink> + Send + Sync;

static TASK_VIEW: OnceLock<Box<TaskView>> = OnceLock::new();

/// Installs how task progress is shown, once per process (later calls are ignored and return
/// false).
pub fn set_task_view(view: Box<TaskView>) -> bool {
    TASK_VIEW.set(view).is_ok()
}

/// Progress of a task through an input of `total` bytes, with an ETA from the average rate.
pub struct TaskProgress {
    sink: Box<dyn TaskSink>,
    total: u64,
    start: Instant,
    last: Instant,
}

impl TaskProgress {
    /// Progress of task `what` through `total` bytes, or `None` when it is off or no view is
    /// installed.
    pub fn new(enabled: bool, what: &str, total: u64) -> Option<TaskProgress> {
        let view = TASK_VIEW.get().filter(|_| enabled)?;
        let now = Instant::now();
        Some(TaskProgress {
            sink: view(what, total),
            total,
            start: now,
            last: now,
        })
    }

    fn reading(&self, done: u64, items: u64, time: f64) -> TaskUpdate {
        let elapsed = self.start.elapsed().as_secs_f64();
        let left = self.total.saturating_sub(done) as f64;
        TaskUpdate {
            done,
            total: self.total,
            items,
            time,
            eta_s: if done > 0 {
                elapsed * left / done as f64
            } else {
                f64::INFINITY
            },
        }
    }

    /// After an item: `done` bytes read, `items` written, the last at simulated time `time`; a
    /// reading at most four times a second.
    pub fn update(&mut self, done: u64, items: u64, time: f64) {
        if self.last.elapsed().as_secs_f64() < 0.25 {
            return;
        }
        self.last = Instant::now();
        let u = self.reading(done, items, time);
        self.sink.update(&u);
    }

    /// At the end of the task.
    pub fn finish(&mut self, done: u64, items: u64, time: f64) {
        let u = self.reading(done, items, time);
        self.sink.finish(&u);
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
