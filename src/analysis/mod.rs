//! Measurements on the frame stream (each a [`crate::stream::Consumer`], online or in replay) and
//! the estimators behind them. An analysis returns data ([`Analysis::outcome`]); it writes no
//! file: `crate::report` turns outcomes into CSV, JSON and SVG.

pub mod centroid;
pub mod common;
pub mod diffusivity;
pub mod fit;
pub mod flow_series;
pub mod flow_state;
pub mod mid_slope;
pub mod msd;
pub mod profiles;
pub mod rotation;
pub mod segregation;
pub mod settings;
#[cfg(test)]
pub(crate) mod testutil;

use crate::stream::Consumer;

/// A consumer of frames whose outcome is data (tables and reports), written by the report layer.
/// Its [`Consumer::finish`] returns [`finish_summary`] and writes nothing.
pub trait Analysis: Consumer {
    /// What the analysis found, ready to be written.
    type Outcome;
    /// The outcome of what was received so far (None before `start`).
    fn outcome(&self) -> Option<Self::Outcome>;
    /// One line about an outcome, for the run's summary.
    fn summary(&self, outcome: &Self::Outcome) -> String;
}

/// What [`Consumer::finish`] of an analysis returns: the summary of its outcome, or a note that
/// it never started.
pub fn finish_summary<A: Analysis>(a: &A) -> String {
    match a.outcome() {
        Some(o) => a.summary(&o),
        None => "never started, nothing written".into(),
    }
}
