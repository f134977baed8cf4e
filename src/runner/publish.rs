//! The solver side of the stream: the run header and the frames built from the solver state, and
//! the [`FramePublisher`] that sends them to the consumers (recorder, analyses) through a
//! [`Hub`]. The solver knows nothing of MCAP or plots; consumers never reach back into it.

use crate::config::Config;
use crate::engine::solver::Solver;
use crate::record::{estimate_size_bytes, Recorder, RecorderOptions};
use crate::runner::run::{RunError, StepObserver};
use crate::runner::thermo::ThermoMeter;
use crate::stream::proto;
use crate::stream::{Consumer, Hub, Message};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The run header: configuration, species table, box and frozen base.
pub fn run_header(solver: &Solver) -> proto::RunHeader {
    let sys = solver.sys();
    let cfg = solver.cfg();
    let species = sys
        .species
        .iter()
        .enumerate()
        .map(|(k, s)| proto::Species {
            id: k as u32,
            name: s.name.clone(),
            mass: s.mass,
            volume: s.volume,
            inertia: s.inertia.to_vec(),
            components: s
                .offsets
                .iter()
                .zip(&s.radii)
                .map(|(o, r)| proto::Component {
                    offset: o.to_vec(),
                    diameter: 2.0 * r,
                })
                .collect(),
            frozen: s.frozen,
            geometric_diameter: s.d_g,
        })
        .collect();
    let mut base = proto::FrozenBase::default();
    let mut order: Vec<usize> = (0..sys.n_bodies()).collect();
    order.sort_by_key(|&b| sys.bodies.id[b]);
    for &b in &order {
        let sp = sys.bodies.species[b];
        if !sys.species[sp as usize].frozen {
            continue;
        }
        base.id.push(sys.bodies.id[b]);
        base.species.push(sp as u32);
        base.position.extend_from_slice(&sys.unwrapped(b));
        base.orientation.extend_from_slice(&xyzw(sys.bodies.q[b]));
    }
    proto::RunHeader {
        schema_version: proto::SCHEMA_VERSION,
        granflow_version: env!("CARGO_PKG_VERSION").to_string(),
        config_toml: cfg.to_toml(),
        dt: solver.dt(),
        sample_every: cfg.run.sample_every,
        damping: solver.params().damping().description.clone(),
        r#box: Some(proto::SimBox {
            lx: sys.sim_box.lx,
            ly: cfg.chute.escape_height,
            lz: sys.sim_box.lz,
            periodic_x: true,
            periodic_z: true,
        }),
        gravity: solver.params().gravity().to_vec(),
        species,
        base: Some(base),
        mobile_count: sys.n_mobile() as u32,
        inclination_deg: cfg.chute.angle_deg,
        bins: Some(proto::SlabBins {
            bin_dy: cfg.analysis.slabs.bin_dy,
            y_min: cfg.analysis.slabs.y_min,
        }),
    }
}

pub use crate::runner::frame::frame;
use crate::runner::frame::{xyzw, FrameBuilder};

/// The consumers of a run: the recorder (unless `record.enabled = false`) writing
/// `trajectory.mcap` — or `trajectory-from-<step>.mcap` when a resumed run starts at `step` — into
/// `out`.
pub fn run_consumers(cfg: &Config, out: &Path, start_step: u64) -> Vec<Box<dyn Consumer>> {
    run_consumers_recording_to(cfg, out, start_step, None)
}

/// [`run_consumers`], with the recording written to `record` instead of the default name.
pub fn run_consumers_recording_to(
    cfg: &Config,
    out: &Path,
    start_step: u64,
    record: Option<&Path>,
) -> Vec<Box<dyn Consumer>> {
    let mut v: Vec<Box<dyn Consumer>> = Vec::new();
    if cfg.record.enabled || record.is_some() {
        let path = match record {
            Some(p) => p.to_path_buf(),
            None => {
                let p = recording_path(out, start_step);
                set_aside(&p);
                p
            }
        };
        v.push(Box::new(Recorder::new(RecorderOptions {
            path,
            flush_every: cfg.record.flush_every,
            viz_every: cfg.record.viz_every,
            contacts: cfg.record.contacts,
            zstd_level: cfg.record.zstd_level,
        })));
    }
    v.extend(analysis_consumers(cfg, out, start_step));
    v
}

/// Only the recorder (if `cfg.record.enabled`), writing the recording of a run that starts at
/// `start_step` into `out`; the analyses are left to a replay of the recording(s).
pub fn recorder_consumers(cfg: &Config, out: &Path, start_step: u64) -> Vec<Box<dyn Consumer>> {
    let mut only = cfg.clone();
    only.analysis.consumers = crate::analysis::settings::ConsumerSwitches {
        profiles: false,
        centroids: false,
        diffusivity: false,
        rotation: false,
        flow_state: false,
    };
    run_consumers(&only, out, start_step)
}

/// The analysis consumers of `cfg.analysis`, writing into `out/analysis` (or
/// `out/analysis-from-<step>` for a resumed run).
pub fn analysis_consumers(cfg: &Config, out: &Path, start_step: u64) -> Vec<Box<dyn Consumer>> {
    let dir = if start_step == 0 {
        out.join("analysis")
    } else {
        out.join(format!("analysis-from-{start_step}"))
    };
    crate::report::outputs::build_consumers(&cfg.analysis, &dir)
}

/// The consumers of an offline replay: the analyses of `cfg.analysis` into `out/analysis`.
pub fn replay_consumers(cfg: &Config, out: &Path) -> Vec<Box<dyn Consumer>> {
    analysis_consumers(cfg, out, 0)
}

/// The contacts of the last step: body ids, the force on the first body, and the centroid
/// separation x_i − x_j (minimum image) [mg, d]. Needs the pair forces of the last step.
pub fn contact_record(solver: &Solver) -> proto::ContactRecord {
    let sys = solver.sys();
    let nl = &solver.st.nlist;
    let sp = &sys.spheres;
    let mut rec = proto::ContactRecord {
        step: solver.step_count(),
        time: solver.time(),
        ..Default::default()
    };
    if !solver.pair_forces_valid {
        return rec;
    }
    for k in 0..nl.n_pairs() {
        if !solver.pair_touch[k] {
            continue;
        }
        let (bi, bj) = (
            sp.body[nl.pair_i[k] as usize] as usize,
            sp.body[nl.pair_j[k] as usize] as usize,
        );
        let branch = crate::support::vec3::sub(
            crate::support::vec3::sub(sys.bodies.x[bi], sys.bodies.x[bj]),
            nl.shift(k),
        );
        rec.body_i.push(sys.bodies.id[bi]);
        rec.body_j.push(sys.bodies.id[bj]);
        rec.force.extend_from_slice(&solver.pair_force[k]);
        rec.branch.extend_from_slice(&branch);
    }
    rec
}

/// A segment that a killed attempt from the same checkpoint left is kept, renamed to
/// `<name>.superseded-<k>.mcap` (the resumed run writes the same frames again, bit for bit).
fn set_aside(path: &Path) {
    if !path.exists() {
        return;
    }
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("trajectory");
    for k in 1.. {
        let p = path.with_file_name(format!("{stem}.superseded-{k}.mcap"));
        if !p.exists() {
            let _ = std::fs::rename(path, &p);
            return;
        }
    }
}

/// Where a run's recording goes.
pub fn recording_path(out: &Path, start_step: u64) -> PathBuf {
    if start_step == 0 {
        out.join("trajectory.mcap")
    } else {
        out.join(format!("trajectory-from-{start_step}.mcap"))
    }
}

/// A rough size of the recording of the rest of a run [bytes].
pub fn recording_estimate(solver: &Solver) -> u64 {
    let cfg = solver.cfg();
    let sys = solver.sys();
    let (nb, ns) = solver.counts();
    let remaining = cfg.steps().saturating_sub(solver.step_count());
    let frames = remaining / cfg.run.sample_every + 1;
    let base_spheres = (sys.n_spheres() - ns) as u64;
    estimate_size_bytes(
        nb as u64,
        frames,
        frames / cfg.record.viz_every + 1,
        ns as f64 / nb.max(1) as f64,
        base_spheres,
        0,
        0,
    )
}

/// Publishes the header and every `run.sample_every`-th frame to a set of consumers.
pub struct FramePublisher {
    consumers: Option<Vec<Box<dyn Consumer>>>,
    hub: Option<Hub>,
    sample_every: u64,
    capacity: usize,
    frames: u64,
    contacts: bool,
    contacts_every: u64,
    header: Option<Arc<proto::RunHeader>>,
    last: Option<Arc<proto::Frame>>,
    /// A [`proto::Thermo`] every this many steps (0: none).
    thermo_every: u64,
    thermo: Option<ThermoMeter>,
    frames_of: FrameBuilder,
    /// The solver's time blocked on full channels, once the stream has finished [s].
    waited_s: f64,
}

impl FramePublisher {
    /// The run header published at the start (None before it).
    pub fn header(&self) -> Option<&Arc<proto::RunHeader>> {
        self.header.as_ref()
    }

    /// The latest published frame (None before the first).
    pub fn last_frame(&self) -> Option<&Arc<proto::Frame>> {
        self.last.as_ref()
    }

    pub fn new(consumers: Vec<Box<dyn Consumer>>, sample_every: u64) -> FramePublisher {
        FramePublisher {
            consumers: Some(consumers),
            hub: None,
            sample_every,
            capacity: crate::stream::DEFAULT_CAPACITY,
            frames: 0,
            contacts: false,
            contacts_every: 1,
            header: None,
            last: None,
            thermo_every: 0,
            thermo: None,
            frames_of: FrameBuilder::default(),
            waited_s: 0.0,
        }
    }

    /// How long the solver was blocked on full channels [s] (known once the stream finished).
    pub fn publish_wait_s(&self) -> f64 {
        self.waited_s
    }

    /// Also publish a [`proto::Thermo`] every `k` steps (0: none).
    pub fn with_thermo_every(mut self, k: u64) -> FramePublisher {
        self.thermo_every = k;
        self
    }

    /// Also publish a [`proto::ContactRecord`] after every frame.
    pub fn with_contacts(mut self, on: bool) -> FramePublisher {
        self.contacts = on;
        self
    }

    /// A contact record with every `k`-th frame only (by step, so a resumed run records the
    /// same ones).
    pub fn with_contacts_every(mut self, k: u64) -> FramePublisher {
        self.contacts_every = k.max(1);
        self
    }

    /// The publisher of a run of `cfg`: its frame interval and contact records.
    pub fn for_config(consumers: Vec<Box<dyn Consumer>>, cfg: &Config) -> FramePublisher {
        FramePublisher::new(consumers, cfg.run.sample_every)
            .with_contacts(cfg.record.contacts)
            .with_contacts_every(cfg.record.contacts_every)
            .with_thermo_every(cfg.run.thermo_every)
    }

    /// Whether `step` is a thermo step.
    fn is_thermo_step(&self, step: u64) -> bool {
        self.thermo_every > 0 && step.is_multiple_of(self.thermo_every)
    }

    /// Publishes the thermo sample of this step (with the frame just published at a sample step,
    /// else a frame made for it).
    fn publish_thermo(&mut self, solver: &Solver) -> Result<(), RunError> {
        let (Some(meter), Some(hub)) = (self.thermo.as_mut(), self.hub.as_mut()) else {
            return Ok(());
        };
        let f = match &self.last {
            Some(f) if f.step == solver.step_count() => f.clone(),
            _ => Arc::new(self.frames_of.frame(solver)),
        };
        let th = meter.sample(solver, &f);
        hub.publish(Message::Thermo(Arc::new(th)))
            .map_err(|e| RunError::Stream(e.to_string()))
    }

    fn publish(&mut self, solver: &Solver) -> Result<(), RunError> {
        let hub = self.hub.as_mut().expect("started");
        let f = Arc::new(self.frames_of.frame(solver));
        self.last = Some(f.clone());
        hub.publish(Message::Frame(f))
            .map_err(|e| RunError::Stream(e.to_string()))?;
        let frame_no = solver.step_count() / self.sample_every.max(1);
        if self.contacts && frame_no.is_multiple_of(self.contacts_every) {
            hub.publish(Message::Contacts(Arc::new(contact_record(solver))))
                .map_err(|e| RunError::Stream(e.to_string()))?;
        }
        self.frames += 1;
        Ok(())
    }
}

impl StepObserver for FramePublisher {
    fn start(&mut self, solver: &Solver) -> Result<(), RunError> {
        let header = Arc::new(run_header(solver));
        self.header = Some(header.clone());
        let consumers = self.consumers.take().unwrap_or_default();
        let hub = Hub::start(header.clone(), consumers, self.capacity)
            .map_err(|e| RunError::Stream(e.to_string()))?;
        self.hub = Some(hub);
        if self.thermo_every > 0 {
            let meter = ThermoMeter::new(&header).map_err(|e| RunError::Stream(e.to_string()))?;
            self.thermo = Some(meter);
        }
        if solver.step_count() == 0 {
            self.publish(solver)?;
            self.publish_thermo(solver)?;
        }
        Ok(())
    }

    fn before_step(&mut self, solver: &mut Solver) {
        if (solver.step_count() + 1).is_multiple_of(self.sample_every) {
            solver.request_pair_forces();
        }
    }

    fn needs_sync(&self, step: u64) -> bool {
        step.is_multiple_of(self.sample_every) || self.is_thermo_step(step)
    }

    fn after_step(&mut self, solver: &Solver) -> Result<(), RunError> {
        let step = solver.step_count();
        if step.is_multiple_of(self.sample_every) {
            self.publish(solver)?;
        }
        if self.is_thermo_step(step) {
            self.publish_thermo(solver)?;
        }
        Ok(())
    }

    fn finish(&mut self, _solver: &Solver) -> Result<Vec<String>, RunError> {
        let Some(hub) = self.hub.take() else {
            return Ok(vec![]);
        };
        let report = hub.finish();
        self.waited_s = report.publish_wait_s;
        let mut lines: Vec<String> = report.consumers.iter().map(|c| c.line()).collect();
        lines.push(format!(
            "stream: {} frames published; the solver waited {:.2} s for consumers",
            report.published_frames, report.publish_wait_s
        ));
        report
            .into_result()
            .map_err(|e| RunError::Stream(e.to_string()))?;
        Ok(lines)
    }
}
