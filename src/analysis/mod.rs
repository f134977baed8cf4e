//! Measurements on the frame stream and the estimators behind them.

pub mod fit;
pub mod msd;
