//! The integration tests, as one test binary: one link of the release build instead of one per
//! file, which was most of the suite's time. Each module is one file of `tests/`;
//! `cargo test --release --test suite MODULE::` runs one of them.

mod common;

mod analysis_stream;
mod architecture;
mod base_cache;
mod bench;
mod chute_flow;
mod config_errors;
mod config_property;
mod contact_physics;
mod determinism;
mod export;
mod kill_resume;
mod list_change;
mod live;
mod neighbor_rebuild;
mod reader_mutation;
mod record_roundtrip;
mod restart_from;
mod rigid_body;
mod simd_paths;
mod study;
mod sweep;
mod tools;
mod tune;
