//! The lowest layer: small vectors and quaternions, the reproducible random generator, the
//! worker team of the per-step passes and progress reporting. Depends on nothing of the crate.

pub mod progress;
pub mod rng;
pub mod team;
pub mod vec3;
