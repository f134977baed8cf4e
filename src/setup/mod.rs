//! Making a run's starting point: the chute (base, lattice, pour, base cache), LAMMPS data files,
//! checkpoints and new runs from them, the checks of a configuration that need bodies, law and lattice, and tiled
//! copies of a state for the scaling benches.

pub mod checkpoint;
pub mod chute;
pub mod lammps_data;
pub mod restart;
pub mod tile;
pub mod validate;
