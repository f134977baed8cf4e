//! Extended XYZ (`DIR/trajectory.extxyz`, all frames in one file), read by OVITO and by
//! `ase.io.read(path, index=":")`.
//!
//! Each frame is the number of spheres, a comment line
//!
//! ```text
//! Lattice="lx 0 0 0 ly 0 0 0 lz" Properties=species:S:1:pos:R:3:species_name:S:1:radius:R:1:body:I:1:velo:R:3:omega:R:3:orientation:R:4 Time=t Step=s pbc="T F T"
//! ```
//!
//! and one row per component sphere, with the columns of `Properties`:
//!
//! | column | unit | what |
//! |---|---|---|
//! | `species` | – | a chemical-element symbol standing for the species: the mobile species in id order are `H`, `He`, `Li`, ..., the frozen base the next symbol. ase accepts only element symbols in this column, so the species' own name is the next column |
//! | `pos` | d | sphere centre, its body's centre wrapped into the box ([`crate::record::placement`]) |
//! | `species_name` | – | the species' name from the recording (`base` for the frozen base; whitespace and `"` replaced by `_`) |
//! | `radius` | d | sphere radius |
//! | `body` | – | id of its body (the spheres of a clump share it) |
//! | `velo` | √(gd) | its body's centre-of-mass velocity |
//! | `omega` | 1/τ | its body's angular velocity (space frame) |
//! | `orientation` | – | its body's unit quaternion x, y, z, w (OVITO's order) |
//!
//! `Lattice` is the recording's box (`ly` its nominal height), `pbc` its periodic flags (y never
//! periodic), `Time` the frame's time step × dt [τ], `Step` its step. Numbers are written in
//! the shortest form that reads back to the same double. OVITO maps `species` to its particle
//! types and `pos`, `velo`, `omega`, `radius`, `orientation` to its standard properties (the
//! names of the QUIP/ase convention); versions without string properties skip `species_name`.

use std::collections::BTreeMap;
use std::fmt;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use super::{ExportError, ExportFrame, FrameWriter};
use crate::stream::proto;

/// The file name of the export.
pub const FILE_NAME: &str = "trajectory.extxyz";

/// The `Properties` of every frame.
pub const PROPERTIES: &str =
    "species:S:1:pos:R:3:species_name:S:1:radius:R:1:body:I:1:velo:R:3:omega:R:3:orientation:R:4";

/// The species name of the frozen base's spheres.
pub const BASE_NAME: &str = "base";

/// Element symbols, by atomic number − 1: the `species` column's stand-ins for the species.
pub const ELEMENTS: [&str; 118] = [
    "H", "He", "Li", "Be", "B", "C", "N", "O", "F", "Ne", "Na", "Mg", "Al", "Si", "P", "S", "Cl",
    "Ar", "K", "Ca", "Sc", "Ti", "V", "Cr", "Mn", "Fe", "Co", "Ni", "Cu", "Zn", "Ga", "Ge", "As",
    "Se", "Br", "Kr", "Rb", "Sr", "Y", "Zr", "Nb", "Mo", "Tc", "Ru", "Rh", "Pd", "Ag", "Cd", "In",
    "Sn", "Sb", "Te", "I", "Xe", "Cs", "Ba", "La", "Ce", "Pr", "Nd", "Pm", "Sm", "Eu", "Gd", "Tb",
    "Dy", "Ho", "Er", "Tm", "Yb", "Lu", "Hf", "Ta", "W", "Re", "Os", "Ir", "Pt", "Au", "Hg", "Tl",
    "Pb", "Bi", "Po", "At", "Rn", "Fr", "Ra", "Ac", "Th", "Pa", "U", "Np", "Pu", "Am", "Cm", "Bk",
    "Cf", "Es", "Fm", "Md", "No", "Lr", "Rf", "Db", "Sg", "Bh", "Hs", "Mt", "Ds", "Rg", "Cn", "Nh",
    "Fl", "Mc", "Lv", "Ts", "Og",
];

/// A double in the shortest decimal form that reads back to the same bits: plain for
/// magnitudes in [1e-4, 1e15) (and zero), with an exponent otherwise.
#[derive(Debug, Clone, Copy)]
pub struct Num(pub f64);

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let a = self.0.abs();
        if a == 0.0 || (1e-4..1e15).contains(&a) || !a.is_finite() {
            write!(f, "{}", self.0)
        } else {
            write!(f, "{:e}", self.0)
        }
    }
}

/// A name usable as one whitespace-separated column: whitespace and `"` become `_`.
fn column_safe(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_whitespace() || c == '"' {
                '_'
            } else {
                c
            }
        })
        .collect();
    if s.is_empty() {
        "_".into()
    } else {
        s
    }
}

/// (element symbol, name) of each species id, and of the frozen base.
#[derive(Debug, Clone, PartialEq)]
pub struct Labels {
    by_id: BTreeMap<u32, (&'static str, String)>,
    base: &'static str,
}

impl Labels {
    /// The mobile species in id order get `H`, `He`, ...; the base the next symbol; frozen
    /// species (only met if a mobile body has one) the symbols after it, with their own names.
    /// Past 118 species the symbols repeat (the names stay distinct).
    pub fn new(species: &[proto::Species]) -> Labels {
        let mut sorted: Vec<&proto::Species> = species.iter().collect();
        sorted.sort_by_key(|s| (s.frozen, s.id));
        let symbol = |k: usize| ELEMENTS[k % ELEMENTS.len()];
        let mobile = sorted.iter().filter(|s| !s.frozen).count();
        let by_id = sorted
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let rank = if s.frozen { k + 1 } else { k };
                (s.id, (symbol(rank), column_safe(&s.name)))
            })
            .collect();
        Labels {
            by_id,
            base: symbol(mobile),
        }
    }

    /// (symbol, name) of a sphere of species `id`, or of the base if `frozen`.
    pub fn of(&self, id: u32, frozen: bool) -> (&str, &str) {
        match (frozen, self.by_id.get(&id)) {
            (false, Some((sym, name))) => (sym, name),
            _ => (self.base, BASE_NAME),
        }
    }
}

/// Writes `DIR/trajectory.extxyz`.
pub struct ExtXyzWriter {
    path: PathBuf,
    out: BufWriter<File>,
    labels: Labels,
    /// The comment line's `Lattice=... Properties=...` part.
    lattice: String,
    /// The comment line's `pbc="..."` part.
    pbc: String,
}

impl ExtXyzWriter {
    /// Creates `dir/trajectory.extxyz` for the recording of `header`.
    pub fn create(dir: &Path, header: &proto::RunHeader) -> Result<ExtXyzWriter, ExportError> {
        let path = dir.join(FILE_NAME);
        let file = File::create(&path).map_err(|e| ExportError::write(&path, e))?;
        let b = header.r#box.unwrap_or_default();
        let tf = |p: bool| if p { "T" } else { "F" };
        Ok(ExtXyzWriter {
            out: BufWriter::new(file),
            labels: Labels::new(&header.species),
            lattice: format!(
                "Lattice=\"{} 0 0 0 {} 0 0 0 {}\" Properties={PROPERTIES}",
                Num(b.lx),
                Num(b.ly),
                Num(b.lz)
            ),
            pbc: format!("pbc=\"{} F {}\"", tf(b.periodic_x), tf(b.periodic_z)),
            path,
        })
    }

    fn write_frame(&mut self, frame: &ExportFrame) -> std::io::Result<()> {
        let o = &mut self.out;
        writeln!(o, "{}", frame.spheres.len())?;
        writeln!(
            o,
            "{} Time={} Step={} {}",
            self.lattice,
            Num(frame.time),
            frame.step,
            self.pbc
        )?;
        for s in &frame.spheres {
            let (sym, name) = self.labels.of(s.species, s.frozen);
            let [x, y, z] = s.position.map(Num);
            let [vx, vy, vz] = s.velocity.map(Num);
            let [wx, wy, wz] = s.omega.map(Num);
            let [qx, qy, qz, qw] = s.orientation.map(Num);
            writeln!(
                o,
                "{sym} {x} {y} {z} {name} {} {} {vx} {vy} {vz} {wx} {wy} {wz} {qx} {qy} {qz} {qw}",
                Num(s.radius),
                s.body
            )?;
        }
        Ok(())
    }
}

impl FrameWriter for ExtXyzWriter {
    fn write(&mut self, frame: &ExportFrame) -> Result<(), ExportError> {
        self.write_frame(frame)
            .map_err(|e| ExportError::write(&self.path, e))
    }

    fn finish(mut self: Box<Self>) -> Result<(PathBuf, usize), ExportError> {
        self.out
            .flush()
            .and_then(|()| self.out.get_ref().sync_all())
            .map_err(|e| ExportError::write(&self.path, e))?;
        Ok((self.path.clone(), 1))
    }
}
