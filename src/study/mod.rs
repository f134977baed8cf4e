//! The paper's study: presets of its cases, preparation protocols, study cases with their
//! reports, angle tuning, sweeps and the cross-run collection.

pub mod both_starts;
pub mod case;
pub mod collect;
pub mod guard;
pub mod identity;
pub mod presets;
pub mod protocol;
pub mod recheck;
pub mod rheology;
pub mod summary;
pub mod sweep;
pub mod tables;
pub mod tune;
