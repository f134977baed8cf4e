//! The engine: the state of bodies and spheres, the neighbour list, the L3 contact law with its
//! tangential history, the integrator, and the solver that runs one time step (with the fused
//! and vector paths of its hot loops).

pub mod blocks;
pub mod contact;
mod dumbbell_lanes;
mod fused;
pub mod integrate;
pub mod neighbor;
pub mod params;
pub mod rebuild;
pub mod solver;
pub mod state;
