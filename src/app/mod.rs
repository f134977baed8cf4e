//! The commands' library side: the benchmark decks, and the entry points of the readers of
//! untrusted files for the fuzzers.

pub mod bench;
pub mod cli;
pub mod commands;
#[doc(hidden)]
pub mod fuzzing;
pub mod signals;
pub mod sweep;
pub mod terminal;
