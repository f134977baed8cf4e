//! Measurements on the frame stream (each a [`crate::stream::Consumer`], online or in replay) and
//! the estimators behind them.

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
