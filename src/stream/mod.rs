//! The frame stream: the solver publishes [`Message`]s (frames and contact records) into a
//! [`Hub`], which hands the same `Arc` to every [`Consumer`] (recorder, live statistics,
//! visualisation, ...), each running on its own thread behind a small bounded channel.
//!
//! Guarantees:
//! - no message is ever dropped: [`Hub::publish`] blocks while a consumer's channel is full, and
//!   the time spent blocked is accumulated and reported ([`HubReport::publish_wait_s`]);
//! - a consumer error stops the run: the next [`Hub::publish`] returns it, so the solver can
//!   stop; the failed consumer's channel is closed, so publishing never blocks on it;
//! - [`Consumer::finish`] is called exactly once on every consumer whose [`Consumer::start`] was
//!   called, also after errors (and panics) in any consumer, and also when the [`Hub`] is only
//!   dropped; its result is reported in the [`HubReport`].

mod hub;
pub mod proto;

pub use hub::{ConsumerReport, Hub, HubReport};

use std::sync::{Arc, Mutex};

/// A good default channel capacity (messages per consumer) for [`Hub::start`].
pub const DEFAULT_CAPACITY: usize = 4;

/// One item of the stream. Cloning is cheap (the payload is shared).
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    /// The state of all mobile bodies at one sample step.
    Frame(Arc<proto::Frame>),
    /// All contacts at one step (low rate, optional).
    Contacts(Arc<proto::ContactRecord>),
    /// The run's scalar state, every `run.thermo_every` steps (for plots).
    Thermo(Arc<proto::Thermo>),
}

impl Message {
    /// Time step index of the message.
    pub fn step(&self) -> u64 {
        match self {
            Message::Frame(f) => f.step,
            Message::Contacts(c) => c.step,
            Message::Thermo(t) => t.step,
        }
    }

    /// Simulation time of the message. Unit: tau = sqrt(d/g).
    pub fn time(&self) -> f64 {
        match self {
            Message::Frame(f) => f.time,
            Message::Contacts(c) => c.time,
            Message::Thermo(t) => t.time,
        }
    }

    /// The frame, if this is a frame.
    pub fn as_frame(&self) -> Option<&proto::Frame> {
        match self {
            Message::Frame(f) => Some(f),
            Message::Contacts(_) | Message::Thermo(_) => None,
        }
    }
}

impl From<proto::Frame> for Message {
    fn from(f: proto::Frame) -> Self {
        Message::Frame(Arc::new(f))
    }
}

impl From<proto::Thermo> for Message {
    fn from(t: proto::Thermo) -> Self {
        Message::Thermo(Arc::new(t))
    }
}

impl From<proto::ContactRecord> for Message {
    fn from(c: proto::ContactRecord) -> Self {
        Message::Contacts(Arc::new(c))
    }
}

/// Error raised by a consumer.
#[derive(Debug, thiserror::Error)]
pub enum ConsumerError {
    /// An I/O error (file creation, write, flush).
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// An error of the MCAP writer.
    #[error("MCAP error: {0}")]
    Mcap(#[from] mcap::McapError),
    /// Protobuf encoding failed.
    #[error("protobuf encoding failed: {0}")]
    Encode(#[from] prost::EncodeError),
    /// A message with inconsistent array lengths.
    #[error("malformed message: {0}")]
    Layout(#[from] proto::LayoutError),
    /// Data the consumer cannot accept (out-of-order steps, a message before `start`, ...).
    #[error("invalid input: {0}")]
    Invalid(String),
    /// The consumer panicked; the payload's message.
    #[error("consumer panicked: {0}")]
    Panicked(String),
    /// Any other error.
    #[error("{0}")]
    Other(String),
}

/// Error of the stream, as seen by the publisher.
#[derive(Debug, Clone, thiserror::Error)]
pub enum StreamError {
    /// A consumer failed while processing a message (or panicked).
    #[error("consumer '{name}' failed: {source}")]
    Consumer {
        /// The consumer's name.
        name: String,
        /// Its error.
        source: Arc<ConsumerError>,
    },
    /// A consumer's `start` failed; `Hub::start` then finished the consumers already started.
    #[error("consumer '{name}' failed to start: {source}{}", cleanup_suffix(.cleanup_errors))]
    Start {
        /// The consumer's name.
        name: String,
        /// Its error.
        source: Arc<ConsumerError>,
        /// Errors returned by `finish` of the consumers finished because of this failure.
        cleanup_errors: Vec<String>,
    },
    /// A consumer's `finish` failed (only reported when nothing failed before).
    #[error("consumer '{name}' failed to finish: {source}")]
    Finish {
        /// The consumer's name.
        name: String,
        /// Its error.
        source: Arc<ConsumerError>,
    },
    /// A consumer thread could not be spawned.
    #[error("cannot spawn the thread of consumer '{name}': {source}")]
    Spawn {
        /// The consumer's name.
        name: String,
        /// The OS error.
        source: Arc<std::io::Error>,
    },
    /// A consumer's channel closed without a recorded error (its thread died).
    #[error("consumer '{name}' disconnected unexpectedly")]
    Disconnected {
        /// The consumer's name.
        name: String,
    },
}

fn cleanup_suffix(errors: &[String]) -> String {
    if errors.is_empty() {
        String::new()
    } else {
        format!(" (and while finishing the others: {})", errors.join("; "))
    }
}

/// A sink of the stream. Each consumer runs on its own thread; it receives read-only data.
pub trait Consumer: Send {
    /// Short name, used in reports and errors (e.g. "recorder").
    fn name(&self) -> &str;
    /// Called once, on the publisher's thread, before any message.
    fn start(&mut self, header: &proto::RunHeader) -> Result<(), ConsumerError>;
    /// Called for every published message, in publish order, on the consumer's thread.
    fn message(&mut self, msg: &Message) -> Result<(), ConsumerError>;
    /// Finalise outputs (always called, also after errors elsewhere); returns a one-line human summary.
    fn finish(&mut self) -> Result<String, ConsumerError>;
    /// Whether the consumer may miss messages rather than slow the publisher (a live view); false
    /// for every consumer whose output must be complete (recorder, analyses).
    fn may_skip(&self) -> bool {
        false
    }
}

/// What a [`Collector`] received.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Collected {
    /// The header given to `start`.
    pub header: Option<proto::RunHeader>,
    /// Every message, in delivery order.
    pub messages: Vec<Message>,
    /// Whether `finish` was called.
    pub finished: bool,
}

/// A trivial consumer that keeps everything it receives (for tests and small tools). The
/// collected data stay readable through the handle returned by [`Collector::new`].
pub struct Collector {
    name: String,
    data: Arc<Mutex<Collected>>,
}

impl Collector {
    /// A collector and the shared handle to what it collects.
    pub fn new(name: impl Into<String>) -> (Self, Arc<Mutex<Collected>>) {
        let data = Arc::new(Mutex::new(Collected::default()));
        (
            Collector {
                name: name.into(),
                data: data.clone(),
            },
            data,
        )
    }
}

impl Consumer for Collector {
    fn name(&self) -> &str {
        &self.name
    }
    fn start(&mut self, header: &proto::RunHeader) -> Result<(), ConsumerError> {
        lock(&self.data).header = Some(header.clone());
        Ok(())
    }
    fn message(&mut self, msg: &Message) -> Result<(), ConsumerError> {
        lock(&self.data).messages.push(msg.clone());
        Ok(())
    }
    fn finish(&mut self) -> Result<String, ConsumerError> {
        let mut d = lock(&self.data);
        d.finished = true;
        Ok(format!(
            "{}: collected {} messages",
            self.name,
            d.messages.len()
        ))
    }
}

fn lock(m: &Mutex<Collected>) -> std::sync::MutexGuard<'_, Collected> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}
