//! Driving a run: the step loop with thermo, checkpoints and a clean stop ([`run`]), and the
//! solver side of the stream, which builds the header and frames and sends them to the consumers
//! ([`publish`]).

pub mod frame;
pub mod publish;
pub mod run;
pub mod thermo;
