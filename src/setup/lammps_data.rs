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
        let mut header = Header {
            lo: [0.0; 3],
            hi: [0.0; 3],
            n_atoms: None,
        };
        let mut atoms: Vec<Atom> = Vec::new();
        let mut vel: Vec<(u64, [f64; 6])> = Vec::new();
        let mut sec = Section::Header;
        for (ln, raw) in text.lines().enumerate() {
            if ln == 0 {
                continue; // title line
            }
            let tok = match classify(raw) {
                LineKind::Starts(s) => {
                    sec = s;
                    continue;
                }
                LineKind::Blank => continue,
                LineKind::Numbers(tok) => tok,
            };
            let cols = Columns { path, ln, tok };
            match sec {
                Section::Header => header.read(&cols)?,
                Section::Atoms => atoms.push(cols.atom(&header)?),
                Section::Velocities => vel.push(cols.velocity()?),
                Section::Other => {}
            }
        }
        atoms.sort_by_key(|a| a.id);
        if let Some(n) = header.n_atoms {
            if n != atoms.len() {
                return Err(format_error(
                    path,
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
        Ok(DataFile {
            lo: header.lo,
            hi: header.hi,
            atoms,
        })
    }
}

/// A format error at 0-based line `ln` of `path` (reported 1-based).
fn format_error(path: &str, ln: usize, msg: String) -> DataError {
    DataError::Format {
        path: path.to_string(),
        line: ln + 1,
        msg,
    }
}

/// The part of a data file a line belongs to.
#[derive(PartialEq)]
enum Section {
    Header,
    Atoms,
    Velocities,
    /// Any other section (Masses, Bonds, ...), skipped.
    Other,
}

/// What one line of a data file (after the title) is.
enum LineKind<'a> {
    /// A section keyword: the lines after it belong to that section.
    Starts(Section),
    /// Empty or only a comment.
    Blank,
    /// A line of columns starting with a number (comment removed).
    Numbers(Vec<&'a str>),
}

/// Whether `raw` starts a section, is blank, or holds numeric columns.
fn classify(raw: &str) -> LineKind<'_> {
    let line = raw.split('#').next().unwrap_or("").trim();
    let head = raw.trim();
    if head.starts_with("Atoms") {
        return LineKind::Starts(Section::Atoms);
    }
    if head.starts_with("Velocities") {
        return LineKind::Starts(Section::Velocities);
    }
    if line.is_empty() {
        return LineKind::Blank;
    }
    let first = line.split_whitespace().next().unwrap_or("");
    if first.parse::<f64>().is_err() {
        // another section keyword (Masses, Bonds, ...)
        return LineKind::Starts(Section::Other);
    }
    LineKind::Numbers(line.split_whitespace().collect())
}

/// The header read so far: box bounds `lo`, `hi` [d] and the declared atom count.
struct Header {
    lo: [f64; 3],
    hi: [f64; 3],
    n_atoms: Option<usize>,
}

impl Header {
    /// A header line: `N atoms` or `lo hi xlo xhi` (and y, z); others are ignored.
    fn read(&mut self, cols: &Columns) -> Result<(), DataError> {
        let tok = &cols.tok;
        if tok.len() >= 2 && tok[1] == "atoms" {
            self.n_atoms = Some(cols.num(0)? as usize);
        } else if tok.len() >= 4 {
            let axis = match (tok[2], tok[3]) {
                ("xlo", "xhi") => Some(0),
                ("ylo", "yhi") => Some(1),
                ("zlo", "zhi") => Some(2),
                _ => None,
            };
            if let Some(a) = axis {
                self.lo[a] = cols.num(0)?;
                self.hi[a] = cols.num(1)?;
            }
        }
        Ok(())
    }
}

/// The columns of one numeric line, `ln` its 0-based line number in `path`.
struct Columns<'a> {
    path: &'a str,
    ln: usize,
    tok: Vec<&'a str>,
}

impl Columns<'_> {
    /// A format error at this line.
    fn err(&self, msg: String) -> DataError {
        format_error(self.path, self.ln, msg)
    }

    /// Column `k` (0-based) as a number.
    fn num(&self, k: usize) -> Result<f64, DataError> {
        self.tok
            .get(k)
            .ok_or_else(|| self.err(format!("missing column {}", k + 1)))?
            .parse::<f64>()
            .map_err(|e| self.err(format!("column {}: {e}", k + 1)))
    }

    /// An `Atoms` line `id type diameter density x y z [ix iy iz]`: the position unwrapped by
    /// the image counts, x + i·(hi − lo) [d], of the header's box.
    fn atom(&self, header: &Header) -> Result<Atom, DataError> {
        if self.tok.len() < 7 {
            return Err(self.err("an atom line needs id type diameter density x y z".into()));
        }
        let mut x = [self.num(4)?, self.num(5)?, self.num(6)?];
        if self.tok.len() >= 10 {
            for (a, xa) in x.iter_mut().enumerate() {
                *xa += self.num(7 + a)? * (header.hi[a] - header.lo[a]);
            }
        }
        Ok(Atom {
            id: self.num(0)? as u64,
            kind: self.num(1)? as u32,
            diameter: self.num(2)?,
            density: self.num(3)?,
            x,
            v: [0.0; 3],
            omega: [0.0; 3],
        })
    }

    /// A `Velocities` line `id vx vy vz wx wy wz`: the id and (v, ω).
    fn velocity(&self) -> Result<(u64, [f64; 6]), DataError> {
        if self.tok.len() < 7 {
            return Err(self.err("a velocity line needs id vx vy vz wx wy wz".into()));
        }
        Ok((
            self.num(0)? as u64,
            [
                self.num(1)?,
                self.num(2)?,
                self.num(3)?,
                self.num(4)?,
                self.num(5)?,
                self.num(6)?,
            ],
        ))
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
