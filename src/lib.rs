//! granflow: discrete-element simulation of dense granular flows of spheres and rigid clumps
//! (dumbbells) down a rough, periodic inclined plane, after Mandal & Khakhar.
//!
//! Data flows one way: [`config`] → [`setup`] (chute, starting state) → [`engine`] (the solver)
//! → [`runner`] (step loop, frames) → [`stream`] → consumers ([`record`], [`analysis`]) →
//! [`report`] (files).
//! Units: length d, mass m, time √(d/g), force mg.
//!
//! # Dependency rule
//! Each folder of `src/` is one layer. A module imports only from its own layer or lower ones,
//! and no two modules import each other, directly or through others (`tests/architecture.rs`
//! reads the `crate::…` paths of `src/` and fails on either, or on a source outside the
//! folders). Lowest first:
//!
//! | layer | what it holds |
//! |---|---|
//! | [`support`] | `vec3`, `rng`, `team` (worker threads), `priority` (background threads), `usage` (CPU time, memory), `progress` |
//! | [`config`] | the serde schema of a run and its own ranges (a leaf) |
//! | [`geometry`] | `shape` (clump templates, exact mass properties), `body` (species) |
//! | [`engine`] | `state`, `neighbor`, `contact` (law, history, kernels), `integrate`, `params` (the step's own parameters), `solver` (with the fused and dumbbell-lane paths) |
//! | [`setup`] | `chute` (base, lattice, pour, base cache), `lammps_data`, `checkpoint`, `tile` (a state repeated K × K), `validate` (the checks of a configuration that need bodies, law and lattice) |
//! | [`stream`] | `proto` (the recording schema), the frame hub and its consumers' trait |
//! | [`record`] | the MCAP writer, reader and Foxglove scene; `placement` (a body's spheres, wrapped whole), `export` (extended XYZ and VTK files), `live` (the live view over the Foxglove WebSocket protocol) |
//! | [`analysis`] | estimators and consumers; each returns its outcome as data and writes no file |
//! | [`report`] | results as files, in one place: `files` (CSV, JSON), `plot` (SVG), one writer per analysis, `outputs` (an analysis with its files; the consumers a configuration asks for) |
//! | [`runner`] | `run` (the step loop, checkpoints, clean stop), `frame` (the frame of a state), `publish` (header and frames to the consumers) |
//! | [`study`] | the paper's cases: presets, protocols, study (with `both_starts`, the two starts' steady profiles compared), sweep, tune, collect |
//! | [`app`] | `cli` (commands, exit codes), `commands`, `signals`, `terminal` (progress bar, log lines), `sweep`, `bench` (the benchmark decks), `fuzzing` (readers' entry points); `main.rs` only parses the arguments and calls `app::cli` |

// Every unsafe operation sits in its own `unsafe` block with a `SAFETY:` comment, also inside
// `unsafe fn`s.
#![deny(unsafe_op_in_unsafe_fn)]
#![deny(clippy::undocumented_unsafe_blocks)]

pub mod analysis;
pub mod app;
pub mod config;
pub mod engine;
pub mod geometry;
pub mod record;
pub mod report;
pub mod runner;
pub mod setup;
pub mod stream;
pub mod study;
pub mod support;
