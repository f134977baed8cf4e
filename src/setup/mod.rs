//! Making a run's starting point: the chute (base, lattice, pour, base cache), LAMMPS data files,
//! checkpoints, the checks of a configuration that need bodies, law and lattice, and tiled
//! copies of a state for the scaling benches.

pub mod checkpoint;
pub mod chute;
pub mod lammps_data;
pub mod tile;
pub mod validate;
