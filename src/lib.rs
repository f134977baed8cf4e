//! granflow: discrete-element simulation of dense granular flows of spheres and rigid clumps
//! (dumbbells) down a rough, periodic inclined plane, after Mandal & Khakhar.
//!
//! Data flows one way: [`config`] → [`chute`]/[`state`] → [`solver`] → stream → consumers → files.
//! Units: length d, mass m, time √(d/g), force mg.
//!
//! # Dependency rule
//! The top-level modules form layers; a module imports only from its own layer or lower ones,
//! and there is no import cycle (`tests/architecture.rs` reads the `crate::…` paths of `src/`
//! and fails on either):
//!
//! | layer | modules |
//! |---|---|
//! | core | `vec3`, `rng`, `shape`, `proto`, `plot`, `lammps_data`, `team`, `progress` |
//! | schema | `config` (serde structs and their own ranges; depends on nothing of the crate) |
//! | geometry | `body` (species, mass properties) |
//! | engine | `state`, `neighbor`, `contact`, `integrate`, `dumbbell_lanes`, `fused`, `solver` |
//! | setup | `chute` (base, lattice, pour, cache), `checkpoint`, `validate` (the checks of a configuration that need bodies, law and lattice), `run` |
//! | stream | `stream` (frames, hub), `record` (MCAP writer and reader) |
//! | analysis | `analysis` (estimators and consumers) |
//! | publish | `publish` (the solver's frames to the consumers) |
//! | study | `bench`, `study` (protocols, study, sweep, tune, collect) |
//! | app | `fuzzing` (readers' entry points); the commands are `main.rs` |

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
pub mod validate;
pub mod vec3;
