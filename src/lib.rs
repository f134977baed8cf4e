//! granflow: discrete-element simulation of dense granular flows of spheres and rigid clumps
//! (dumbbells) down a rough, periodic inclined plane, after Mandal & Khakhar.
//!
//! Data flows one way: [`config`] → [`chute`]/[`state`] → [`solver`] → stream → consumers → files.
//! Units: length d, mass m, time √(d/g), force mg.

// Every unsafe operation sits in its own `unsafe` block with a `SAFETY:` comment, also inside
// `unsafe fn`s.
#![deny(unsafe_op_in_unsafe_fn)]
#![deny(clippy::undocumented_unsafe_blocks)]

pub mod analysis;
pub mod bench;
pub mod body;
pub mod checkpoint;
pub mod chute;
pub mod config;
pub mod contact;
mod dumbbell_lanes;
mod fused;
#[doc(hidden)]
pub mod fuzzing;
pub mod integrate;
pub mod lammps_data;
pub mod neighbor;
pub mod plot;
pub mod progress;
pub mod proto;
pub mod publish;
pub mod record;
pub mod rng;
pub mod run;
pub mod shape;
pub mod solver;
pub mod state;
pub mod stream;
pub mod study;
pub mod team;
pub mod vec3;
