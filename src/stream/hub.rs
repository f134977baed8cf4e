//! The [`Hub`]: one thread and one bounded channel per consumer.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{bounded, Receiver, Sender, TrySendError};

use super::{Consumer, ConsumerError, Message, StreamError};
use crate::stream::proto;

/// The first failure of any consumer: (consumer index, error).
type FirstFailure = Arc<OnceLock<(usize, Arc<ConsumerError>)>>;

/// What happened to one consumer.
#[derive(Debug, Clone)]
pub struct ConsumerReport {
    /// The consumer's name.
    pub name: String,
    /// Frames delivered: `message` was called and returned `Ok`.
    pub frames: u64,
    /// Contact records delivered.
    pub contacts: u64,
    /// Messages skipped because the consumer's channel was full (only a consumer that
    /// [`Consumer::may_skip`]; 0 for every other).
    pub skipped: u64,
    /// The error raised while processing messages (or a panic), if any.
    pub error: Option<Arc<ConsumerError>>,
    /// The result of `finish`: its one-line summary, or its error.
    pub finish: Result<String, Arc<ConsumerError>>,
}

impl ConsumerReport {
    /// True if the consumer neither failed while running nor in `finish`.
    pub fn is_ok(&self) -> bool {
        self.error.is_none() && self.finish.is_ok()
    }

    /// One line: `name: summary` or `name: FAILED: error`.
    pub fn line(&self) -> String {
        match (&self.error, &self.finish) {
            (None, Ok(s)) if self.skipped > 0 => {
                format!("{}: {} ({} messages skipped)", self.name, s, self.skipped)
            }
            (None, Ok(s)) => format!("{}: {}", self.name, s),
            (Some(e), Ok(s)) => format!("{}: FAILED: {e} (finished: {s})", self.name),
            (None, Err(f)) => format!("{}: FAILED to finish: {f}", self.name),
            (Some(e), Err(f)) => format!("{}: FAILED: {e}; and to finish: {f}", self.name),
        }
    }
}

/// Result of [`Hub::finish`].
#[derive(Debug, Clone)]
pub struct HubReport {
    /// One report per consumer, in the order they were given to [`Hub::start`].
    pub consumers: Vec<ConsumerReport>,
    /// Frames published.
    pub published_frames: u64,
    /// Contact records published.
    pub published_contacts: u64,
    /// Total wall-clock time [`Hub::publish`] spent blocked on full channels. Unit: seconds.
    pub publish_wait_s: f64,
    /// The first error: the first consumer failure in time, else the first `finish` failure in
    /// consumer order. `None` if everything succeeded.
    pub first_error: Option<StreamError>,
}

impl HubReport {
    /// `Ok(self)` if no consumer failed, else the first error (everything is already finalised).
    pub fn into_result(self) -> Result<HubReport, StreamError> {
        match self.first_error {
            Some(e) => Err(e),
            None => Ok(self),
        }
    }

    /// Frames delivered to the consumer named `name`.
    pub fn frames_delivered(&self, name: &str) -> Option<u64> {
        self.consumers
            .iter()
            .find(|c| c.name == name)
            .map(|c| c.frames)
    }
}

impl std::fmt::Display for HubReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "stream: {} frames, {} contact records published, {:.3} s blocked on full channels",
            self.published_frames, self.published_contacts, self.publish_wait_s
        )?;
        for c in &self.consumers {
            writeln!(f, "  {}", c.line())?;
        }
        Ok(())
    }
}

struct Slot {
    name: String,
    tx: Option<Sender<Message>>,
    handle: Option<JoinHandle<ConsumerReport>>,
    /// The consumer may miss messages: a full channel skips it rather than wait.
    may_skip: bool,
    skipped: u64,
}

/// Fan-out of the stream: one thread and one bounded channel per consumer.
///
/// Call [`Hub::finish`] at the end of the run (also after an error) to get the report; dropping
/// a `Hub` without it still closes the channels, joins the threads and finishes every consumer,
/// but discards the report.
pub struct Hub {
    header: Arc<proto::RunHeader>,
    slots: Vec<Slot>,
    failure: FirstFailure,
    wait: Duration,
    published_frames: u64,
    published_contacts: u64,
    finished: bool,
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "non-string panic payload".to_string()
    }
}

/// Runs `f`, turning a panic into [`ConsumerError::Panicked`].
fn guarded<T>(f: impl FnOnce() -> Result<T, ConsumerError>) -> Result<T, ConsumerError> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(payload) => Err(ConsumerError::Panicked(panic_message(payload.as_ref()))),
    }
}

fn consumer_thread(
    index: usize,
    name: String,
    mut consumer: Box<dyn Consumer>,
    rx: Receiver<Message>,
    failure: FirstFailure,
) -> ConsumerReport {
    crate::support::priority::yield_to_solver();
    let mut frames = 0;
    let mut contacts = 0;
    let mut error = None;
    for msg in rx.iter() {
        match guarded(|| consumer.message(&msg)) {
            Ok(()) => match msg {
                Message::Frame(_) => frames += 1,
                Message::Contacts(_) => contacts += 1,
                Message::Thermo(_) => {}
            },
            Err(e) => {
                let e = Arc::new(e);
                let _ = failure.set((index, e.clone()));
                error = Some(e);
                break;
            }
        }
    }
    // Disconnect before finishing, so that the publisher never blocks on a failed consumer.
    drop(rx);
    let finish = guarded(|| consumer.finish()).map_err(Arc::new);
    ConsumerReport {
        name,
        frames,
        contacts,
        skipped: 0,
        error,
        finish,
    }
}

impl Hub {
    /// Starts the consumers (calling [`Consumer::start`] on each, in order, on this thread) and
    /// spawns one thread with a bounded channel of `capacity` messages per consumer
    /// (`capacity` 0 makes every publish a rendezvous with each consumer).
    ///
    /// If a `start` fails, `finish` is called on that consumer and on those already started, and
    /// the error is returned; later consumers are neither started nor finished.
    pub fn start(
        header: Arc<proto::RunHeader>,
        consumers: Vec<Box<dyn Consumer>>,
        capacity: usize,
    ) -> Result<Hub, StreamError> {
        let mut started: Vec<Box<dyn Consumer>> = Vec::with_capacity(consumers.len());
        for mut c in consumers {
            if let Err(e) = guarded(|| c.start(&header)) {
                let name = c.name().to_string();
                let mut cleanup_errors = Vec::new();
                for other in started.iter_mut().chain(std::iter::once(&mut c)) {
                    if let Err(fe) = guarded(|| other.finish()) {
                        cleanup_errors.push(format!("{}: {fe}", other.name()));
                    }
                }
                return Err(StreamError::Start {
                    name,
                    source: Arc::new(e),
                    cleanup_errors,
                });
            }
            started.push(c);
        }

        let mut hub = Hub {
            header,
            slots: Vec::with_capacity(started.len()),
            failure: Arc::new(OnceLock::new()),
            wait: Duration::ZERO,
            published_frames: 0,
            published_contacts: 0,
            finished: false,
        };
        for (index, consumer) in started.into_iter().enumerate() {
            let name = consumer.name().to_string();
            let may_skip = consumer.may_skip();
            let (tx, rx) = bounded(capacity);
            let failure = hub.failure.clone();
            let thread_name = name.clone();
            let spawned = std::thread::Builder::new()
                .name(format!("granflow-{name}"))
                .spawn(move || consumer_thread(index, thread_name, consumer, rx, failure));
            match spawned {
                Ok(handle) => hub.slots.push(Slot {
                    name,
                    tx: Some(tx),
                    handle: Some(handle),
                    may_skip,
                    skipped: 0,
                }),
                Err(e) => {
                    // The consumers already running are finished when `hub` is dropped.
                    return Err(StreamError::Spawn {
                        name,
                        source: Arc::new(e),
                    });
                }
            }
        }
        Ok(hub)
    }

    /// The run header given to the consumers.
    pub fn header(&self) -> &Arc<proto::RunHeader> {
        &self.header
    }

    /// Total time spent blocked in [`Hub::publish`] so far.
    pub fn publish_wait(&self) -> Duration {
        self.wait
    }

    fn failure_error(&self) -> Option<StreamError> {
        self.failure.get().map(|(i, e)| StreamError::Consumer {
            name: self.slots[*i].name.clone(),
            source: e.clone(),
        })
    }

    /// Sends the same Arc to every consumer, blocking when a channel is full (never drops),
    /// except to a consumer that [`Consumer::may_skip`], which misses the message instead (it is
    /// counted); accumulates time spent blocked. Returns Err as soon as any consumer has failed (its
    /// error), so the solver can stop. A failed consumer gets no further message; the others
    /// still do if publishing goes on.
    pub fn publish(&mut self, msg: Message) -> Result<(), StreamError> {
        if let Some(e) = self.failure_error() {
            return Err(e);
        }
        let mut disconnected = None;
        for slot in self.slots.iter_mut() {
            let Some(tx) = &slot.tx else { continue };
            let ok = match tx.try_send(msg.clone()) {
                Ok(()) => true,
                Err(TrySendError::Full(_)) if slot.may_skip => {
                    slot.skipped += 1;
                    true
                }
                Err(TrySendError::Full(m)) => {
                    let t0 = Instant::now();
                    let r = tx.send(m);
                    self.wait += t0.elapsed();
                    r.is_ok()
                }
                Err(TrySendError::Disconnected(_)) => false,
            };
            if !ok {
                slot.tx = None;
                disconnected.get_or_insert_with(|| slot.name.clone());
            }
        }
        match msg {
            Message::Frame(_) => self.published_frames += 1,
            Message::Contacts(_) => self.published_contacts += 1,
            Message::Thermo(_) => {}
        }
        if let Some(e) = self.failure_error() {
            return Err(e);
        }
        if let Some(name) = disconnected {
            return Err(StreamError::Disconnected { name });
        }
        Ok(())
    }

    fn finish_inner(&mut self) -> HubReport {
        self.finished = true;
        for slot in &mut self.slots {
            slot.tx = None;
        }
        let mut consumers = Vec::with_capacity(self.slots.len());
        for slot in &mut self.slots {
            let report = match slot.handle.take().map(|h| h.join()) {
                Some(Ok(r)) => ConsumerReport {
                    skipped: slot.skipped,
                    ..r
                },
                Some(Err(payload)) => {
                    let e = Arc::new(ConsumerError::Panicked(panic_message(payload.as_ref())));
                    ConsumerReport {
                        name: slot.name.clone(),
                        frames: 0,
                        contacts: 0,
                        skipped: slot.skipped,
                        error: Some(e.clone()),
                        finish: Err(e),
                    }
                }
                None => continue,
            };
            consumers.push(report);
        }
        let first_error = self.failure_error().or_else(|| {
            consumers.iter().find_map(|c| match (&c.error, &c.finish) {
                (Some(e), _) => Some(StreamError::Consumer {
                    name: c.name.clone(),
                    source: e.clone(),
                }),
                (None, Err(e)) => Some(StreamError::Finish {
                    name: c.name.clone(),
                    source: e.clone(),
                }),
                _ => None,
            })
        });
        HubReport {
            consumers,
            published_frames: self.published_frames,
            published_contacts: self.published_contacts,
            publish_wait_s: self.wait.as_secs_f64(),
            first_error,
        }
    }

    /// Closes channels, joins all threads, calls finish on every consumer even if one failed;
    /// returns a [`HubReport`] with per-consumer summary or error, frames delivered per consumer,
    /// the total publish wait, and the first error (see [`HubReport::into_result`]).
    pub fn finish(mut self) -> HubReport {
        self.finish_inner()
    }
}

impl Drop for Hub {
    fn drop(&mut self) {
        if !self.finished {
            let _ = self.finish_inner();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stream::Collector;
    use std::sync::atomic::{AtomicBool, Ordering};

    fn frame(step: u64) -> Message {
        Message::from(proto::Frame {
            step,
            time: step as f64 * 1e-3,
            id: vec![0],
            species: vec![0],
            position: vec![step as f64, 0.0, 0.0],
            orientation: vec![0.0, 0.0, 0.0, 1.0],
            velocity: vec![0.0; 3],
            angular_velocity: vec![0.0; 3],
            ..Default::default()
        })
    }

    struct Slow {
        delay: Duration,
        seen: Vec<u64>,
        out: Arc<std::sync::Mutex<Vec<u64>>>,
    }
    impl Consumer for Slow {
        fn name(&self) -> &str {
            "slow"
        }
        fn start(&mut self, _: &proto::RunHeader) -> Result<(), ConsumerError> {
            Ok(())
        }
        fn message(&mut self, msg: &Message) -> Result<(), ConsumerError> {
            std::thread::sleep(self.delay);
            self.seen.push(msg.step());
            Ok(())
        }
        fn finish(&mut self) -> Result<String, ConsumerError> {
            *self.out.lock().unwrap() = std::mem::take(&mut self.seen);
            Ok("slow done".into())
        }
    }

    struct Failing {
        fail_at: u64,
        finished: Arc<AtomicBool>,
        panic: bool,
    }
    impl Consumer for Failing {
        fn name(&self) -> &str {
            "failing"
        }
        fn start(&mut self, _: &proto::RunHeader) -> Result<(), ConsumerError> {
            Ok(())
        }
        fn message(&mut self, msg: &Message) -> Result<(), ConsumerError> {
            if msg.step() == self.fail_at {
                if self.panic {
                    panic!("deliberate panic at step {}", self.fail_at);
                }
                return Err(ConsumerError::Other(format!(
                    "deliberate failure at step {}",
                    self.fail_at
                )));
            }
            Ok(())
        }
        fn finish(&mut self) -> Result<String, ConsumerError> {
            self.finished.store(true, Ordering::SeqCst);
            Ok("failing finished".into())
        }
    }

    /// The consumers run as background threads (`SCHED_BATCH`, nicer than the solver), so that
    /// waking at a frame they do not take the solver's core ([`crate::support::priority`]).
    #[cfg(target_os = "linux")]
    #[test]
    fn consumers_run_as_background_threads() {
        struct Policy(Arc<std::sync::Mutex<Vec<(i32, i32)>>>);
        impl Consumer for Policy {
            fn name(&self) -> &str {
                "policy"
            }
            fn start(&mut self, _: &proto::RunHeader) -> Result<(), ConsumerError> {
                Ok(())
            }
            fn message(&mut self, _: &Message) -> Result<(), ConsumerError> {
                let seen = crate::support::priority::own_policy_and_nice();
                self.0.lock().unwrap().push(seen);
                Ok(())
            }
            fn finish(&mut self) -> Result<String, ConsumerError> {
                Ok(String::new())
            }
        }
        let nice = crate::support::priority::own_policy_and_nice().1;
        let seen = Arc::new(std::sync::Mutex::new(vec![]));
        let c: Vec<Box<dyn Consumer>> = vec![Box::new(Policy(seen.clone()))];
        let mut hub = Hub::start(Arc::new(proto::RunHeader::default()), c, 4).unwrap();
        hub.publish(frame(1)).unwrap();
        hub.finish().into_result().unwrap();
        let want = (
            libc::SCHED_BATCH,
            (nice + crate::support::priority::BACKGROUND_NICE).min(19),
        );
        assert_eq!(*seen.lock().unwrap(), vec![want]);
    }

    /// A consumer that may skip (a live view) and is slow never holds up the publisher: it misses
    /// messages, which are counted, while a complete consumer beside it gets every one.
    #[test]
    fn a_consumer_that_may_skip_never_blocks_and_counts_what_it_missed() {
        struct Lossy(Slow);
        impl Consumer for Lossy {
            fn name(&self) -> &str {
                "live"
            }
            fn start(&mut self, h: &proto::RunHeader) -> Result<(), ConsumerError> {
                self.0.start(h)
            }
            fn message(&mut self, msg: &Message) -> Result<(), ConsumerError> {
                self.0.message(msg)
            }
            fn finish(&mut self) -> Result<String, ConsumerError> {
                self.0.finish()
            }
            fn may_skip(&self) -> bool {
                true
            }
        }
        let out = Arc::new(std::sync::Mutex::new(Vec::new()));
        let lossy = Lossy(Slow {
            delay: Duration::from_millis(20),
            seen: vec![],
            out: out.clone(),
        });
        let (all, got) = Collector::new("all");
        let consumers: Vec<Box<dyn Consumer>> = vec![Box::new(lossy), Box::new(all)];
        let mut hub = Hub::start(Arc::new(proto::RunHeader::default()), consumers, 1).unwrap();
        let t0 = Instant::now();
        for s in 0..100 {
            hub.publish(frame(s)).unwrap();
        }
        let publishing = t0.elapsed();
        let report = hub.finish();
        assert!(report.first_error.is_none());
        // 100 messages at 20 ms each would take 2 s; the publisher did not wait for them
        assert!(publishing < Duration::from_millis(1000), "{publishing:?}");
        let live = &report.consumers[0];
        assert!(live.skipped > 0, "{live:?}");
        assert_eq!(live.frames + live.skipped, 100);
        let seen = out.lock().unwrap().clone();
        assert_eq!(seen.len() as u64, live.frames);
        assert!(seen.windows(2).all(|w| w[0] < w[1]), "in order: {seen:?}");
        assert!(live.line().contains("messages skipped"), "{}", live.line());
        assert_eq!(report.consumers[1].skipped, 0);
        assert_eq!(got.lock().unwrap().messages.len(), 100);
    }

    #[test]
    fn slow_consumer_loses_nothing_and_wait_is_measured() {
        let out = Arc::new(std::sync::Mutex::new(Vec::new()));
        let slow = Slow {
            delay: Duration::from_millis(3),
            seen: vec![],
            out: out.clone(),
        };
        let (fast, fast_data) = Collector::new("fast");
        let mut hub = Hub::start(
            Arc::new(proto::RunHeader::default()),
            vec![Box::new(slow), Box::new(fast)],
            2,
        )
        .unwrap();
        for s in 0..60 {
            hub.publish(frame(s)).unwrap();
        }
        let report = hub.finish();
        assert!(report.first_error.is_none(), "{report}");
        let expected: Vec<u64> = (0..60).collect();
        assert_eq!(*out.lock().unwrap(), expected);
        let fast = fast_data.lock().unwrap();
        assert!(fast.finished);
        assert_eq!(
            fast.messages.iter().map(|m| m.step()).collect::<Vec<_>>(),
            expected
        );
        assert_eq!(report.frames_delivered("slow"), Some(60));
        assert_eq!(report.frames_delivered("fast"), Some(60));
        assert_eq!(report.published_frames, 60);
        // 60 messages x 3 ms through a channel of 2: the publisher must have waited ~170 ms.
        assert!(
            report.publish_wait_s > 0.05,
            "wait {}",
            report.publish_wait_s
        );
        assert!(report.consumers.iter().all(|c| c.is_ok()));
    }

    fn run_failing(panic: bool) {
        let finished = Arc::new(AtomicBool::new(false));
        let failing = Failing {
            fail_at: 5,
            finished: finished.clone(),
            panic,
        };
        let (good, good_data) = Collector::new("good");
        let mut hub = Hub::start(
            Arc::new(proto::RunHeader::default()),
            vec![Box::new(good), Box::new(failing)],
            1,
        )
        .unwrap();
        let mut err = None;
        for s in 0..1000 {
            if let Err(e) = hub.publish(frame(s)) {
                err = Some((s, e));
                break;
            }
        }
        let (at, err) = err.expect("publish must report the consumer failure");
        // The failure is seen within a few messages (channel capacity 1, plus the one in flight).
        assert!((5..=8).contains(&at), "failure reported at step {at}");
        let text = err.to_string();
        assert!(text.contains("failing"), "{text}");
        assert!(text.contains("deliberate"), "{text}");
        let report = hub.finish();
        assert!(
            finished.load(Ordering::SeqCst),
            "the failed consumer must be finished"
        );
        let g = good_data.lock().unwrap();
        assert!(g.finished, "the other consumer must be finished");
        assert_eq!(g.messages.len() as u64, report.published_frames);
        let f = report
            .consumers
            .iter()
            .find(|c| c.name == "failing")
            .unwrap();
        assert!(f.error.is_some());
        assert_eq!(f.frames, 5);
        assert!(f.finish.is_ok());
        let first = report.into_result().unwrap_err();
        assert!(matches!(first, StreamError::Consumer { ref name, .. } if name == "failing"));
    }

    #[test]
    fn failing_consumer_stops_publish_and_others_finish() {
        run_failing(false);
    }

    #[test]
    fn panicking_consumer_is_reported_and_finished() {
        run_failing(true);
    }

    #[test]
    fn failed_start_finishes_started_consumers() {
        struct BadStart;
        impl Consumer for BadStart {
            fn name(&self) -> &str {
                "bad"
            }
            fn start(&mut self, _: &proto::RunHeader) -> Result<(), ConsumerError> {
                Err(ConsumerError::Other("no way".into()))
            }
            fn message(&mut self, _: &Message) -> Result<(), ConsumerError> {
                Ok(())
            }
            fn finish(&mut self) -> Result<String, ConsumerError> {
                Ok(String::new())
            }
        }
        let (c, data) = Collector::new("first");
        let err = Hub::start(
            Arc::new(proto::RunHeader::default()),
            vec![Box::new(c), Box::new(BadStart)],
            4,
        )
        .err()
        .expect("start must fail");
        assert!(err.to_string().contains("no way"), "{err}");
        assert!(data.lock().unwrap().finished);
    }

    #[test]
    fn dropping_the_hub_finishes_consumers() {
        let (c, data) = Collector::new("c");
        let mut hub =
            Hub::start(Arc::new(proto::RunHeader::default()), vec![Box::new(c)], 4).unwrap();
        hub.publish(frame(1)).unwrap();
        drop(hub);
        let d = data.lock().unwrap();
        assert!(d.finished);
        assert_eq!(d.messages.len(), 1);
    }
}
