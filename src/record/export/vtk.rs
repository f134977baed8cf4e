//! VTK for ParaView: one XML unstructured grid `DIR/frame_NNNNNN.vtu` per exported frame (NNNNNN
//! counts the exported frames from 0), written with the `vtkio` crate (binary, base64 inline,
//! doubles kept exactly), and the time series `DIR/trajectory.pvd` that lists them with their
//! times; open the `.pvd` in ParaView.
//!
//! Each `.vtu` has one point per component sphere (its centre [d], wrapped with its body,
//! [`crate::record::placement`]) and one vertex cell per point, so that every representation
//! (Points, Point Gaussian, Glyph) shows them. Point data:
//!
//! | array | type, components | unit | what |
//! |---|---|---|---|
//! | `radius` | Float64, 1 | d | sphere radius (scale a sphere glyph by it, factor 2 for the diameter) |
//! | `species` | Int32, 1 | – | species id of its body (the recording header's; `granflow info` lists them) |
//! | `frozen` | Int32, 1 | – | 1 for the frozen base's spheres (with `--base`), else 0 |
//! | `body` | UInt32, 1 | – | id of its body |
//! | `velocity` | Float64, 3 | √(gd) | its body's centre-of-mass velocity |
//! | `angular_velocity` | Float64, 3 | 1/τ | its body's angular velocity (space frame) |
//! | `orientation` | Float64, 4 | – | its body's unit quaternion x, y, z, w |
//!
//! The `.pvd` gives each file's time, step × dt [τ].

use std::io::Write;
use std::path::{Path, PathBuf};

use vtkio::model::{
    Attribute, Attributes, ByteOrder, CellType, Cells, DataSet, IOBuffer, UnstructuredGridPiece,
    Version, VertexNumbers, Vtk,
};

use super::extxyz::Num;
use super::{ExportError, ExportFrame, FrameWriter};

/// The file name of the time series.
pub const PVD_NAME: &str = "trajectory.pvd";

/// The file name of exported frame `k` (counted from 0).
pub fn frame_file_name(k: usize) -> String {
    format!("frame_{k:06}.vtu")
}

/// Writes one `.vtu` per frame into a directory, and the `.pvd` at the end.
pub struct VtkWriter {
    dir: PathBuf,
    /// (time [τ], file name) of each frame written.
    entries: Vec<(f64, String)>,
}

impl VtkWriter {
    /// A writer into `dir` (which exists).
    pub fn new(dir: &Path) -> VtkWriter {
        VtkWriter {
            dir: dir.to_path_buf(),
            entries: Vec::new(),
        }
    }
}

/// The point data of `frame` (see the module documentation).
fn point_data(frame: &ExportFrame) -> Vec<Attribute> {
    let s = &frame.spheres;
    let radius: Vec<f64> = s.iter().map(|p| p.radius).collect();
    let species: Vec<i32> = s.iter().map(|p| p.species as i32).collect();
    let frozen: Vec<i32> = s.iter().map(|p| i32::from(p.frozen)).collect();
    let body: Vec<u32> = s.iter().map(|p| p.body).collect();
    let velocity: Vec<f64> = s.iter().flat_map(|p| p.velocity).collect();
    let omega: Vec<f64> = s.iter().flat_map(|p| p.omega).collect();
    let orientation: Vec<f64> = s.iter().flat_map(|p| p.orientation).collect();
    vec![
        Attribute::scalars("radius", 1).with_data(radius),
        Attribute::scalars("species", 1).with_data(species),
        Attribute::scalars("frozen", 1).with_data(frozen),
        Attribute::scalars("body", 1).with_data(body),
        Attribute::vectors("velocity").with_data(velocity),
        Attribute::vectors("angular_velocity").with_data(omega),
        Attribute::scalars("orientation", 4).with_data(orientation),
    ]
}

/// The unstructured grid of `frame`: its spheres' centres as points, one vertex cell each.
fn grid(frame: &ExportFrame) -> Vtk {
    let n = frame.spheres.len() as u64;
    let points: Vec<f64> = frame.spheres.iter().flat_map(|p| p.position).collect();
    Vtk {
        version: Version::new((1, 0)),
        title: String::new(),
        byte_order: ByteOrder::LittleEndian,
        file_path: None,
        data: DataSet::inline(UnstructuredGridPiece {
            points: IOBuffer::F64(points),
            cells: Cells {
                cell_verts: VertexNumbers::XML {
                    connectivity: (0..n).collect(),
                    offsets: (1..=n).collect(),
                },
                types: vec![CellType::Vertex; frame.spheres.len()],
            },
            data: Attributes {
                point: point_data(frame),
                cell: vec![],
            },
        }),
    }
}

/// The `.pvd` collection of `entries` (time [τ], file name).
fn pvd_text(entries: &[(f64, String)]) -> String {
    let mut s = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\" byte_order=\"LittleEndian\">\n  <Collection>\n",
    );
    for (t, file) in entries {
        s.push_str(&format!(
            "    <DataSet timestep=\"{}\" group=\"\" part=\"0\" file=\"{file}\"/>\n",
            Num(*t)
        ));
    }
    s.push_str("  </Collection>\n</VTKFile>\n");
    s
}

impl FrameWriter for VtkWriter {
    fn write(&mut self, frame: &ExportFrame) -> Result<(), ExportError> {
        let name = frame_file_name(self.entries.len());
        let path = self.dir.join(&name);
        grid(frame)
            .export(&path)
            .map_err(|e| ExportError::write(&path, e))?;
        self.entries.push((frame.time, name));
        Ok(())
    }

    fn finish(self: Box<Self>) -> Result<(PathBuf, usize), ExportError> {
        let path = self.dir.join(PVD_NAME);
        let write = || -> std::io::Result<()> {
            let mut f = std::fs::File::create(&path)?;
            f.write_all(pvd_text(&self.entries).as_bytes())?;
            f.sync_all()
        };
        write().map_err(|e| ExportError::write(&path, e))?;
        Ok((path, self.entries.len() + 1))
    }
}
