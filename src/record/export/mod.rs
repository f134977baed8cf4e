//! Exports a recording's frames as files that other programs read: extended XYZ for OVITO and
//! ase ([`extxyz`]), VTK XML unstructured grids with a `.pvd` time series for ParaView and
//! meshio ([`vtk`]).
//!
//! - **One row (point) per component sphere**: each body of a frame becomes its component spheres
//!   at `wrapped(x) + R(q) offset` ([`super::placement`], the rule of the Foxglove scene): the
//!   centre of mass is wrapped into the box along the periodic directions and the spheres keep
//!   their rigid offsets, so a body is never split across a boundary. Each sphere carries its
//!   species, radius, body id, and its body's velocity, angular velocity and orientation.
//!   Units: length d, velocity √(gd), angular velocity 1/τ, time τ = √(d/g).
//! - **The frozen base** is left out unless [`ExportOptions::base`]; then its spheres are in
//!   every frame (velocity and angular velocity zero).
//! - **Frame selection** ([`Selection`]): the frames whose time `step × dt` lies in
//!   `[from, to]` (to within half a time step), and of those the first and every `every`-th after
//!   it.
//! - **Damaged input**: a truncated recording (a killed run) is exported up to its last complete
//!   chunk, with the reader's warnings, which are also logged (`log::warn!`); a corrupt one stops
//!   the export with an error once the frames before the damage are written and the files
//!   finished. Bad options are errors naming the flag ([`ExportError::Flag`]), never panics.
//! - Progress goes to [`crate::support::progress::TaskProgress`] (bytes of the recording read,
//!   frames written), which the application shows.

pub mod extxyz;
pub mod vtk;

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use super::placement::{self, Component, Placement};
use super::reader::{self, Recording, Recovered};
use super::RecordError;
use crate::stream::proto;
use crate::stream::Message;
use crate::support::progress::TaskProgress;

/// An output format of `granflow export`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExportFormat {
    /// Extended XYZ, one multi-frame file `trajectory.extxyz` (OVITO, ase).
    ExtXyz,
    /// VTK XML unstructured grids, one `frame_NNNNNN.vtu` per frame, and `trajectory.pvd`
    /// (ParaView, meshio).
    Vtk,
}

impl FromStr for ExportFormat {
    type Err = ExportError;
    fn from_str(s: &str) -> Result<Self, ExportError> {
        match s {
            "extxyz" => Ok(ExportFormat::ExtXyz),
            "vtk" => Ok(ExportFormat::Vtk),
            other => Err(ExportError::Flag {
                flag: "--format",
                detail: format!("{other}: unknown format (allowed: extxyz, vtk)"),
            }),
        }
    }
}

impl fmt::Display for ExportFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ExportFormat::ExtXyz => "extxyz",
            ExportFormat::Vtk => "vtk",
        })
    }
}

/// What to export and where.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportOptions {
    /// The output format.
    pub format: ExportFormat,
    /// Output directory: must be absent or empty (nothing is overwritten).
    pub out: PathBuf,
    /// Every `every`-th frame of the time window (at least 1).
    pub every: u64,
    /// Start of the time window (inclusive); `None`: the first frame. Unit: τ = √(d/g).
    pub from: Option<f64>,
    /// End of the time window (inclusive); `None`: the last frame. Unit: τ.
    pub to: Option<f64>,
    /// Also export the frozen base's spheres, in every frame.
    pub base: bool,
    /// Report progress (to the view the application installs).
    pub progress: bool,
}

impl ExportOptions {
    /// Every frame, no base, no progress.
    pub fn new(format: ExportFormat, out: impl Into<PathBuf>) -> ExportOptions {
        ExportOptions {
            format,
            out: out.into(),
            every: 1,
            from: None,
            to: None,
            base: false,
            progress: false,
        }
    }

    /// Checks `every`, `from` and `to`; the error names the flag.
    pub fn check(&self) -> Result<(), ExportError> {
        let flag = |flag, detail: String| Err(ExportError::Flag { flag, detail });
        if self.every == 0 {
            return flag("--every", "0: must be at least 1 (every frame)".into());
        }
        for (name, v) in [("--from", self.from), ("--to", self.to)] {
            if let Some(t) = v.filter(|t| !t.is_finite()) {
                return flag(name, format!("{t}: must be a finite time"));
            }
        }
        if let (Some(a), Some(b)) = (self.from, self.to) {
            if a > b {
                return flag(
                    "--from",
                    format!("{a} is after --to {b}: the window is empty"),
                );
            }
        }
        Ok(())
    }
}

/// Error of an export.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A bad option or argument; `flag` names it (`--format`, `--every`, `--out`, ...).
    #[error("{flag} {detail}")]
    Flag {
        /// The flag (or argument) at fault.
        flag: &'static str,
        /// What is wrong.
        detail: String,
    },
    /// The recording cannot be opened (missing, not a recording, wrong schema, ...).
    #[error(transparent)]
    Record(#[from] RecordError),
    /// The recording is damaged after some frames; those were exported and the files finished.
    #[error("{source} ({frames} frames before the damage were exported)")]
    Damaged {
        /// Frames exported before the damage.
        frames: u64,
        /// The reader's error.
        source: RecordError,
    },
    /// The recording is inconsistent (a body of a species the header lacks, ...).
    #[error("{0}")]
    Invalid(String),
    /// An output file cannot be written.
    #[error("cannot write {path}: {detail}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        detail: String,
    },
}

impl ExportError {
    /// The user's input is at fault (an option, the recording), not the machine.
    pub fn is_bad_input(&self) -> bool {
        !matches!(self, ExportError::Write { .. })
    }

    /// A write error on `path`.
    pub(crate) fn write(path: &Path, e: impl fmt::Display) -> ExportError {
        ExportError::Write {
            path: path.to_path_buf(),
            detail: e.to_string(),
        }
    }
}

/// One exported component sphere.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sphere {
    /// Species id of its body (the header's).
    pub species: u32,
    /// The body is part of the frozen base.
    pub frozen: bool,
    /// Id of its body.
    pub body: u32,
    /// Centre, wrapped with its body ([`super::placement`]). Unit: d.
    pub position: [f64; 3],
    /// Radius. Unit: d.
    pub radius: f64,
    /// Velocity of its body's centre of mass. Unit: √(gd).
    pub velocity: [f64; 3],
    /// Angular velocity of its body, space frame. Unit: 1/τ.
    pub omega: [f64; 3],
    /// Orientation of its body, unit quaternion `[x, y, z, w]` (body to space).
    pub orientation: [f64; 4],
}

/// The spheres of one exported frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportFrame {
    /// Time step index.
    pub step: u64,
    /// Time, `step × dt`. Unit: τ.
    pub time: f64,
    /// The spheres: the mobile bodies' in frame (id) order, each body's in component order,
    /// then the base's if exported.
    pub spheres: Vec<Sphere>,
}

/// The shape of one species.
#[derive(Debug, Clone)]
struct Shape {
    id: u32,
    frozen: bool,
    components: Vec<Component>,
}

/// One body to place: id, species, centre `x` [d], orientation `q`, velocity `v` [√(gd)] and
/// angular velocity `w` [1/τ].
struct Body {
    id: u32,
    species: u32,
    x: [f64; 3],
    q: [f64; 4],
    v: [f64; 3],
    w: [f64; 3],
}

/// Turns frames into spheres: the species shapes, the box, and the base's spheres (if exported).
#[derive(Debug, Clone)]
pub struct Spheres {
    placement: Placement,
    /// Sorted by species id.
    shapes: Vec<Shape>,
    base: Vec<Sphere>,
}

impl Spheres {
    /// From the run header; with `base`, the frozen base's spheres are placed once here.
    pub fn new(header: &proto::RunHeader, base: bool) -> Result<Spheres, ExportError> {
        let mut shapes: Vec<Shape> = header
            .species
            .iter()
            .map(|s| Shape {
                id: s.id,
                frozen: s.frozen,
                components: placement::components(s),
            })
            .collect();
        shapes.sort_by_key(|s| s.id);
        if let Some(w) = shapes.windows(2).find(|w| w[0].id == w[1].id) {
            return Err(ExportError::Invalid(format!(
                "species id {} appears twice in the header",
                w[0].id
            )));
        }
        let mut spheres = Spheres {
            placement: Placement::of_header(header),
            shapes,
            base: Vec::new(),
        };
        if let (true, Some(b)) = (base, &header.base) {
            spheres.base = spheres.base_spheres(b)?;
        }
        Ok(spheres)
    }

    fn shape(&self, species: u32, body: u32) -> Result<&Shape, ExportError> {
        self.shapes
            .binary_search_by_key(&species, |s| s.id)
            .map(|i| &self.shapes[i])
            .map_err(|_| {
                ExportError::Invalid(format!(
                    "body {body} has species {species}, which is not in the header's species table"
                ))
            })
    }

    /// Appends the spheres of `body` to `out`; `frozen` marks them as the base's.
    fn push_body(
        &self,
        out: &mut Vec<Sphere>,
        body: &Body,
        frozen: bool,
    ) -> Result<(), ExportError> {
        let shape = self.shape(body.species, body.id)?;
        self.placement
            .place(&shape.components, body.x, body.q, |c, d| {
                out.push(Sphere {
                    species: body.species,
                    frozen: frozen || shape.frozen,
                    body: body.id,
                    position: c,
                    radius: 0.5 * d,
                    velocity: body.v,
                    omega: body.w,
                    orientation: body.q,
                })
            });
        Ok(())
    }

    fn base_spheres(&self, b: &proto::FrozenBase) -> Result<Vec<Sphere>, ExportError> {
        let mut out = Vec::new();
        for k in 0..b.id.len() {
            let o = &b.orientation[4 * k..4 * k + 4];
            let body = Body {
                id: b.id[k],
                species: b.species[k],
                x: [
                    b.position[3 * k],
                    b.position[3 * k + 1],
                    b.position[3 * k + 2],
                ],
                q: [o[0], o[1], o[2], o[3]],
                v: [0.0; 3],
                w: [0.0; 3],
            };
            self.push_body(&mut out, &body, true)?;
        }
        Ok(out)
    }

    /// Number of base spheres added to every frame.
    pub fn base_count(&self) -> usize {
        self.base.len()
    }

    /// The spheres of `frame` at time `time` [τ] (the base's last, if exported).
    pub fn of_frame(&self, frame: &proto::Frame, time: f64) -> Result<ExportFrame, ExportError> {
        let mut spheres = Vec::with_capacity(frame.len() + self.base.len());
        let v3 = |a: &[f64], k: usize| [a[3 * k], a[3 * k + 1], a[3 * k + 2]];
        for k in 0..frame.len() {
            let body = Body {
                id: frame.id[k],
                species: frame.species[k],
                x: frame.position_of(k),
                q: frame.orientation_of(k),
                v: v3(&frame.velocity, k),
                w: v3(&frame.angular_velocity, k),
            };
            self.push_body(&mut spheres, &body, false)?;
        }
        spheres.extend_from_slice(&self.base);
        Ok(ExportFrame {
            step: frame.step,
            time,
            spheres,
        })
    }
}

/// What [`Selection::pick`] says of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pick {
    /// Export it.
    Take,
    /// Leave it out.
    Skip,
    /// Past the window: no later frame is taken.
    Done,
}

/// Which frames are exported: those at times in `[from, to]` (to within `tol`), and of them the
/// first and every `every`-th after it. Frames come in time order.
#[derive(Debug, Clone, PartialEq)]
pub struct Selection {
    every: u64,
    from: f64,
    to: f64,
    tol: f64,
    in_window: u64,
}

impl Selection {
    /// The selection of `opts` for a recording of time step `dt` [τ] (tolerance dt/2).
    pub fn new(opts: &ExportOptions, dt: f64) -> Selection {
        Selection {
            every: opts.every.max(1),
            from: opts.from.unwrap_or(f64::NEG_INFINITY),
            to: opts.to.unwrap_or(f64::INFINITY),
            tol: 0.5 * dt,
            in_window: 0,
        }
    }

    /// The verdict on the next frame, at time `t` [τ].
    pub fn pick(&mut self, t: f64) -> Pick {
        if t > self.to + self.tol {
            return Pick::Done;
        }
        if t < self.from - self.tol {
            return Pick::Skip;
        }
        let k = self.in_window;
        self.in_window += 1;
        if k.is_multiple_of(self.every) {
            Pick::Take
        } else {
            Pick::Skip
        }
    }
}

/// A format's writer: frames in, files out.
pub trait FrameWriter {
    /// Writes one frame.
    fn write(&mut self, frame: &ExportFrame) -> Result<(), ExportError>;
    /// Finishes the files (flushes, writes indexes); returns the main file and the number of
    /// files written.
    fn finish(self: Box<Self>) -> Result<(PathBuf, usize), ExportError>;
}

/// What an export did.
#[derive(Debug, Clone)]
pub struct ExportSummary {
    /// The format written.
    pub format: ExportFormat,
    /// The main output file (`trajectory.extxyz`, `trajectory.pvd`).
    pub main_file: PathBuf,
    /// Files written (the main file included).
    pub files: usize,
    /// Frames read from the recording, up to the last one in the window.
    pub frames_read: u64,
    /// Frames exported.
    pub frames_exported: u64,
    /// Time of the first and the last exported frame. Unit: τ.
    pub times: Option<(f64, f64)>,
    /// Spheres in the last exported frame (the base's included, if exported).
    pub spheres: usize,
    /// Base spheres among them.
    pub base_spheres: usize,
    /// The recording's warnings (truncation, clock mismatches) and the export's.
    pub warnings: Vec<String>,
    /// Set if the recording was truncated: how much was read.
    pub recovered: Option<Recovered>,
}

impl fmt::Display for ExportSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let t = |x: f64| crate::support::progress::fmt_time(x);
        write!(
            f,
            "exported {} of {} frames read",
            self.frames_exported, self.frames_read
        )?;
        if let Some((a, b)) = self.times {
            write!(f, " (t = {} .. {})", t(a), t(b))?;
        }
        writeln!(
            f,
            ", {} spheres a frame ({} of the base), as {}: {} ({} file{})",
            self.spheres,
            self.base_spheres,
            self.format,
            self.main_file.display(),
            self.files,
            if self.files == 1 { "" } else { "s" }
        )?;
        if let Some(r) = &self.recovered {
            writeln!(f, "recovered: {r}")?;
        }
        for w in &self.warnings {
            writeln!(f, "warning: {w}")?;
        }
        Ok(())
    }
}

/// `out` is absent or an empty directory (then created); the error names `--out`.
fn prepare_out(out: &Path) -> Result<(), ExportError> {
    let refuse = |detail: String| ExportError::Flag {
        flag: "--out",
        detail,
    };
    if out.exists() {
        let empty = !crate::support::dirlock::has_content(out)
            .map_err(|e| refuse(format!("{}: {e}", out.display())))?;
        if !empty {
            return Err(refuse(format!(
                "{} is not empty (nothing is overwritten)",
                out.display()
            )));
        }
    }
    std::fs::create_dir_all(out).map_err(|e| refuse(format!("{}: {e}", out.display())))
}

/// Counters of the pass over the frames.
#[derive(Debug, Default)]
struct Pass {
    read: u64,
    exported: u64,
    times: Option<(f64, f64)>,
    spheres: usize,
}

/// Reads the frames of `rec`, writes the selected ones; a read error is returned with the
/// counts so far (the caller finishes the files first).
fn pump(
    rec: &mut Recording,
    spheres: &Spheres,
    sel: &mut Selection,
    writer: &mut dyn FrameWriter,
    progress: &mut Option<TaskProgress>,
) -> (Pass, Result<(), ExportError>) {
    let mut pass = Pass::default();
    let dt = rec.header().dt;
    while let Some(m) = rec.next_message() {
        let frame = match m {
            Ok(Message::Frame(f)) => f,
            Ok(Message::Contacts(_)) | Ok(Message::Thermo(_)) => continue,
            Err(e) => return (pass, Err(e.into())),
        };
        let time = frame.step as f64 * dt;
        let pick = sel.pick(time);
        if pick == Pick::Done {
            break;
        }
        pass.read += 1;
        if let Some(p) = progress.as_mut() {
            p.update(rec.bytes_read(), pass.exported, time);
        }
        if pick == Pick::Skip {
            continue;
        }
        let result = spheres
            .of_frame(&frame, time)
            .and_then(|ef| writer.write(&ef).map(|()| ef.spheres.len()));
        match result {
            Ok(n) => pass.spheres = n,
            Err(e) => return (pass, Err(e)),
        }
        pass.exported += 1;
        pass.times = Some((pass.times.map_or(time, |t| t.0), time));
    }
    (pass, Ok(()))
}

/// The writer of `format` into directory `out`.
fn writer_for(
    format: ExportFormat,
    out: &Path,
    header: &proto::RunHeader,
) -> Result<Box<dyn FrameWriter>, ExportError> {
    Ok(match format {
        ExportFormat::ExtXyz => Box::new(extxyz::ExtXyzWriter::create(out, header)?),
        ExportFormat::Vtk => Box::new(vtk::VtkWriter::new(out)),
    })
}

/// Exports the recording at `path` as `opts` says (see the module documentation). The
/// recording's warnings are logged (`log::warn!`) and returned in the summary.
pub fn export(path: &Path, opts: &ExportOptions) -> Result<ExportSummary, ExportError> {
    opts.check()?;
    if !path.is_file() {
        return Err(ExportError::Flag {
            flag: "FILE.mcap",
            detail: format!("{}: no such recording", path.display()),
        });
    }
    let mut rec = reader::open(path)?;
    let header = rec.header().clone();
    let spheres = Spheres::new(&header, opts.base)?;
    prepare_out(&opts.out)?;
    let mut writer = writer_for(opts.format, &opts.out, &header)?;
    let mut sel = Selection::new(opts, header.dt);
    let mut progress = TaskProgress::new(opts.progress, "export", rec.bytes_total());
    let (pass, outcome) = pump(&mut rec, &spheres, &mut sel, writer.as_mut(), &mut progress);
    let finished = writer.finish();
    if let Some(p) = progress.as_mut() {
        let t = pass.times.map_or(0.0, |t| t.1);
        p.finish(rec.bytes_read(), pass.exported, t);
    }
    let mut warnings = rec.warnings().to_vec();
    if pass.exported == 0 {
        warnings.push(format!(
            "no frame exported: none of the {} frames read is in the window",
            pass.read
        ));
    }
    for w in &warnings {
        log::warn!("granflow: export: {w}");
    }
    outcome.map_err(|e| match e {
        ExportError::Record(source) => ExportError::Damaged {
            frames: pass.exported,
            source,
        },
        other => other,
    })?;
    let (main_file, files) = finished?;
    Ok(ExportSummary {
        format: opts.format,
        main_file,
        files,
        frames_read: pass.read,
        frames_exported: pass.exported,
        times: pass.times,
        spheres: pass.spheres,
        base_spheres: spheres.base_count(),
        warnings,
        recovered: rec.recovered(),
    })
}

#[cfg(test)]
mod tests;
