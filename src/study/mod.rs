//! The paper's study: presets of its cases, preparation protocols, study cases with their
//! reports, angle tuning, sweeps and the cross-run collection.

pub mod collect;
pub mod presets;
pub mod summary;
pub mod sweep;
