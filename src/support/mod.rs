//! The lowest layer: small vectors and quaternions, the reproducible random generator, the
//! shared pieces of the explicit vector code, the worker team of the per-step passes, background threads that give way to it, progress
//! reporting, the resource use the benches report and the lock of an output directory. Depends on nothing of the crate.

pub mod dirlock;
pub mod priority;
pub mod progress;
pub mod rng;
pub mod simd;
pub mod team;
pub mod usage;
pub mod vec3;
