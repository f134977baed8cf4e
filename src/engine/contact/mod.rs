//! Contact mechanics: the pure L3 force law ([`law`]) and the one owner of tangential history
//! ([`history`]).

mod gather;
pub mod history;
pub mod kernel;
pub mod lanes;
pub mod law;
pub mod near;
mod touch;

pub use history::ContactHistory;
pub use law::{DampingTable, LawParams};
