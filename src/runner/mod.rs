//! Driving a run: the step loop with thermo, checkpoints and a clean stop ([`run`]), and the
//! solver side of the stream, which builds the header and frames and sends them to the consumers
//! ([`publish`]); one process per output directory ([`dirlock`]).

pub mod dirlock;
pub mod frame;
pub mod publish;
pub mod run;
pub mod thermo;
