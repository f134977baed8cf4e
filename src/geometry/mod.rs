//! Shapes and species: clump templates (rigid unions of spheres) with their exact mass
//! properties, and the species built from them.

pub mod body;
pub mod shape;
