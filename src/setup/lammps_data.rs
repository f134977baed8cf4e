//! Reading LAMMPS data files (`atom_style sphere`), so a run can start from exactly the state the
//! peers were timed or validated in.
//!
//! Format: a header with `N atoms` and `xlo xhi` / `ylo yhi` / `zlo zhi`; after `Atoms # sphere`
//! one line per atom `id type diameter density x y z [ix iy iz]`; after `Velocities` one line per
//! atom `id vx vy vz wx wy wz`.

use std::path::Path;

/// One atom of a data file.
#[derive(Clone, Debug, PartialEq)]
pub struct Atom {
    pub id: u64,
    pub kind: u32,
    pub diameter: f64,
    pub density: f64,
    /// Unwrapped position (image counts applied) [d].
    pub x: [f64; 3],
    pub v: [f64; 3],
    pub omega: [f64; 3],
}

/// The contents of a data file.
#[derive(Clone, Debug)]
pub struct DataFile {
    pub lo: [f64; 3],
    pub hi: [f64; 3],
    /// Sorted by id.
    pub atoms: Vec<Atom>,
}

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("LAMMPS data file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("LAMMPS data file {path}, line {line}: {msg}")]
    Format {
        path: String,
        line: usize,
        msg: String,
    },
}

impl DataFile {
    pub fn read(path: &Path) -> Result<DataFile, DataError> {
        let text = std::fs::read_to_string(path).map_err(|e| DataError::Io {
            path: path.display().to_string(),
            source: e,
        })?;
        DataFile::parse(&text, &path.display().to_string())
    }

    pub fn parse(text: &str, path: &str) -> Result<DataFile, DataError> {
        let err = |line: usize, msg: String| DataError::Format {
            path: path.to_string(),
            line: line + 1,
            msg,
        };
        let mut lo = [0.0; 3];
        let mut hi = [0.0; 3];
        let mut n_atoms: Option<usize> = None;
        let mut atoms: Vec<Atom> = Vec::new();
        let mut vel: Vec<(u64, [f64; 6])> = Vec::new();
        #[derive(PartialEq)]
        enum Sec {
            Header,
            Atoms,
            Velocities,
            Other,
        }
        let mut sec = Sec::Header;
        for (ln, raw) in text.lines().enumerate() {
            if ln == 0 {
                continue; // title line
            }
            let line = raw.split('#').next().unwrap_or("").trim();
            let head = raw.trim();
            if head.starts_with("Atoms") {
                sec = Sec::Atoms;
                continue;
            }
            if head.starts_with("Velocities") {
                sec = Sec::Velocities;
                continue;
            }
            if line.is_empty() {
                continue;
            }
            let first = line.split_whitespace().next().unwrap_or("");
            if first.parse::<f64>().is_err() {
                // another section keyword (Masses, Bonds, ...)
                sec = Sec::Other;
                continue;
            }
            let tok: Vec<&str> = line.split_whitespace().collect();
            let num = |k: usize| -> Result<f64, DataError> {
                tok.get(k)
                    .ok_or_else(|| err(ln, format!("missing column {}", k + 1)))?
                    .parse::<f64>()
                    .map_err(|e| err(ln, format!("column {}: {e}", k + 1)))
            };
            match sec {
                Sec::Header => {
                    if tok.len() >= 2 && tok[1] == "atoms" {
                        n_atoms = Some(num(0)? as usize);
                    } else if tok.len() >= 4 {
                        let axis = match (tok[2], tok[3]) {
                            ("xlo", "xhi") => Some(0),
                            ("ylo", "yhi") => Some(1),
                            ("zlo", "zhi") => Some(2),
                            _ => None,
                        };
                        if let Some(a) = axis {
                            lo[a] = num(0)?;
                            hi[a] = num(1)?;
                        }
                    }
                }
                Sec::Atoms => {
                    if tok.len() < 7 {
                        return Err(err(
                            ln,
                            "an atom line needs id type diameter density x y z".into(),
                        ));
                    }
                    let mut x = [num(4)?, num(5)?, num(6)?];
                    if tok.len() >= 10 {
                        for a in 0..3 {
                            x[a] += num(7 + a)? * (hi[a] - lo[a]);
                        }
                    }
                    atoms.push(Atom {
                        id: num(0)? as u64,
                        kind: num(1)? as u32,
                        diameter: num(2)?,
                        density: num(3)?,
                        x,
                        v: [0.0; 3],
                        omega: [0.0; 3],
                    });
                }
                Sec::Velocities => {
                    if tok.len() < 7 {
                        return Err(err(ln, "a velocity line needs id vx vy vz wx wy wz".into()));
                    }
                    vel.push((
                        num(0)? as u64,
                        [num(1)?, num(2)?, num(3)?, num(4)?, num(5)?, num(6)?],
                    ));
                }
                Sec::Other => {}
            }
        }
        atoms.sort_by_key(|a| a.id);
        if let Some(n) = n_atoms {
            if n != atoms.len() {
                return Err(err(
                    0,
                    format!("header says {n} atoms, found {}", atoms.len()),
                ));
            }
        }
        for (id, w) in vel {
            if let Ok(k) = atoms.binary_search_by_key(&id, |a| a.id) {
                atoms[k].v = [w[0], w[1], w[2]];
                atoms[k].omega = [w[3], w[4], w[5]];
            }
        }
        Ok(DataFile { lo, hi, atoms })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn parses_atoms_images_and_velocities() {
        let text = "title\n\n2 atoms\n2 atom types\n\n0 20 xlo xhi\n-1 60 ylo yhi\n0 10 zlo zhi\n\nAtoms # sphere\n\n2 2 1 1.9 1.0 2.0 3.0 1 0 -1\n1 1 1 1.9 0.5 0.5 0.5 0 0 0\n\nVelocities\n\n2 0.1 0.2 0.3 0 0 1\n1 0 0 0 0 0 0\n";
        let d = DataFile::parse(text, "t").unwrap();
        assert_eq!(d.atoms.len(), 2);
        assert_eq!(d.atoms[0].id, 1);
        assert_eq!(d.atoms[1].x, [21.0, 2.0, -7.0]);
        assert_eq!(d.atoms[1].v, [0.1, 0.2, 0.3]);
        assert_eq!(d.atoms[1].omega, [0.0, 0.0, 1.0]);
        assert!(DataFile::parse("t\n3 atoms\nAtoms\n1 1 1 1 0 0 0\n", "t").is_err());
    }
}
