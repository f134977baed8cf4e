//! The lowest layer: small vectors and quaternions, the reproducible random generator, the
//! shared pieces of the explicit vector code, the worker team of the per-step passes, background threads that give way to it, progress
//! reporting and the resource use the benches report. Depends on nothing of the crate.

pub mod priority;
pub mod progress;
pub mod rng;
pub mod simd;
pub mod team;
pub mod usage;
pub mod vec3;
