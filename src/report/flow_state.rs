//! The flow state's files: `flow_state.csv` (the journal: step, time and every signal) and
//! `flow_state.json` (arrest and steadiness verdicts).

use std::path::Path;

use super::files;
use crate::analysis::flow_series::FlowSeriesOutcome;
use crate::stream::ConsumerError;

/// Writes `flow_state.csv` and `flow_state.json` into `dir`.
pub fn write(o: &FlowSeriesOutcome, dir: &Path) -> Result<(), ConsumerError> {
    files::write_csv(&dir.join("flow_state.csv"), &o.columns)?;
    files::write_json(&dir.join("flow_state.json"), &o.report)
}
