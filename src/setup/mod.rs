//! Making a run's starting point: the chute (base, lattice, pour, base cache), LAMMPS data files,
//! checkpoints, and the checks of a configuration that need bodies, law and lattice.

pub mod checkpoint;
pub mod chute;
pub mod lammps_data;
pub mod validate;
