//! Recording runs as MCAP files, and reading them back.
//!
//! Layout of a granflow recording (MCAP, zstd chunks, message indexes and summary):
//!
//! | topic | schema (encoding `protobuf`) | content |
//! |---|---|---|
//! | `/granflow/header` | `granflow.v1.RunHeader` | one message, log time 0 |
//! | `/granflow/frame` | `granflow.v1.Frame` | every published frame |
//! | `/granflow/contacts` | `granflow.v1.ContactRecord` | contact records (if enabled) |
//! | `/viz/particles` | `foxglove.SceneUpdate` | every `viz_every`-th frame, for Foxglove's 3D panel |
//! | `/granflow/thermo` | `granflow.v1.Thermo` | every `thermo_every` steps: KE, mean v_x, flow height, centroids, speed (for plots) |
//!
//! Schemas are binary `FileDescriptorSet`s ([`crate::stream::proto::FILE_DESCRIPTOR_SET`] and the one
//! shipped by the `foxglove` crate). Message log time = publish time = simulation time in
//! integer nanoseconds, [`sim_time_ns`]`(step, dt)`; 1 tau = 1 s on the MCAP clock. The run
//! configuration is stored as the metadata record `run_config` and the attachment
//! `config.toml`.
//!
//! - [`Recorder`] ([`writer`]) is the [`crate::stream::Consumer`] that writes recordings;
//! - [`open`], [`replay`] and [`info`] ([`reader`]) read them back, streaming, with checks;
//! - [`export()`] ([`export`]) writes a recording's frames as files for OVITO (extended XYZ) and
//!   ParaView (VTK), its bodies placed as their component spheres ([`placement`], shared with
//!   the Foxglove scene of [`viz`]).

pub mod export;
pub mod live;
pub mod placement;
pub mod reader;
pub mod viz;
pub mod writer;

pub use export::{export, ExportError, ExportFormat, ExportOptions, ExportSummary};
pub use reader::{
    info, open, replay, replay_segments, Info, Recording, Recovered, ReplayReport, SpeciesCount,
    TopicInfo,
};
pub use writer::{estimate_size_bytes, Recorder, RecorderOptions};

use std::path::PathBuf;

/// Topic of the single [`crate::stream::proto::RunHeader`] message.
pub const TOPIC_HEADER: &str = "/granflow/header";
/// Topic of the [`crate::stream::proto::Frame`] messages.
pub const TOPIC_FRAME: &str = "/granflow/frame";
/// Topic of the [`crate::stream::proto::ContactRecord`] messages.
pub const TOPIC_CONTACTS: &str = "/granflow/contacts";
/// Topic of the [`crate::stream::proto::Thermo`] messages.
pub const TOPIC_THERMO: &str = "/granflow/thermo";
/// Topic of the `foxglove.SceneUpdate` messages.
pub const TOPIC_VIZ: &str = "/viz/particles";
/// Schema and message encoding of every topic.
pub const ENCODING: &str = "protobuf";
/// Schema name of the visualisation topic.
pub const SCENE_UPDATE_NAME: &str = "foxglove.SceneUpdate";
/// Name of the metadata record with key scalars of the run.
pub const METADATA_NAME: &str = "run_config";
/// Name of the attachment holding the run configuration.
pub const CONFIG_ATTACHMENT: &str = "config.toml";
/// Media type of [`CONFIG_ATTACHMENT`].
pub const CONFIG_MEDIA_TYPE: &str = "application/toml";

/// MCAP log time of step `step`: `round(step * dt * 1e9)` nanoseconds (ties to even, as
/// Python's `round`), i.e. simulation time with 1 tau = 1 s. Equals `step * round(dt * 1e9)`
/// whenever `dt` is a whole number of nanoseconds. `None` if `dt` is not positive and finite
/// or the result does not fit in a `u64`.
pub fn sim_time_ns(step: u64, dt: f64) -> Option<u64> {
    if !(dt.is_finite() && dt > 0.0) {
        return None;
    }
    let t = (step as f64 * dt * 1e9).round_ties_even();
    // u64::MAX as f64 rounds up to 2^64, which does not fit.
    if t.is_finite() && t >= 0.0 && t < u64::MAX as f64 {
        Some(t as u64)
    } else {
        None
    }
}

/// Error reading a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file cannot be opened or read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is damaged: bad magic, CRC mismatch, bad opcode, undecodable message, ...
    #[error("corrupt recording {path} at byte {offset}: {detail}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// Offset of the end of the last intact record before the damage.
        offset: u64,
        /// What is wrong.
        detail: String,
    },
    /// The recording uses another schema (or schema version) than this granflow reads.
    #[error("wrong schema: the recording has {found}, this granflow reads {expected}")]
    WrongSchema {
        /// What the file has.
        found: String,
        /// What this granflow expects.
        expected: String,
    },
    /// The file is a valid MCAP but not a granflow recording (e.g. no run header).
    #[error("{path} is not a granflow recording: {detail}")]
    NotGranflow {
        /// The file.
        path: PathBuf,
        /// Why.
        detail: String,
    },
    /// The file was cut before anything usable (the run header) was complete.
    #[error("truncated recording {path}: {detail}")]
    Truncated {
        /// The file.
        path: PathBuf,
        /// What is missing.
        detail: String,
    },
    /// Replay: the stream failed (a consumer's error).
    #[error("replay failed: {0}")]
    Stream(#[from] crate::stream::StreamError),
}

#[cfg(test)]
mod tests;
