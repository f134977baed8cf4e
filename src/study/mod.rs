//! The paper's study: presets of its cases (more to come: protocols, tuning, sweeps).

pub mod presets;
