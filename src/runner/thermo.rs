//! The run's scalar state for plots, [`proto::Thermo`], every `run.thermo_every` steps (the steps
//! of `energy.csv`): kinetic energy split into translation and rotation, the mean streamwise
//! velocity of all bodies and of each species, the flow height, the centroid heights, the
//! neighbour builds and the speed. The species fields and the flow height are those of the flow
//! guard ([`crate::analysis::flow_series::frame_sample`]), taken from the same frame the
//! consumers get, so a plot of the live topic and the flow-state journal agree.

use std::time::Instant;

use crate::analysis::common::RunInfo;
use crate::analysis::flow_series::frame_sample;
use crate::analysis::settings::DMixChoice;
use crate::engine::solver::Solver;
use crate::stream::proto;
use crate::stream::ConsumerError;

/// Makes the thermo samples of one run (or one resumed leg of it).
pub struct ThermoMeter {
    info: RunInfo,
    /// Wall clock and step of the previous sample, for the speed.
    last: Option<(Instant, u64)>,
}

impl ThermoMeter {
    /// A meter for the run described by `header`.
    pub fn new(header: &proto::RunHeader) -> Result<ThermoMeter, ConsumerError> {
        Ok(ThermoMeter {
            info: RunInfo::from_header(header, DMixChoice::Geometric)?,
            last: None,
        })
    }

    /// The sample of the solver's state; `frame` is its frame at this step. The speed is
    /// mobile bodies × steps / wall seconds since the previous sample (NaN at the first).
    pub fn sample(&mut self, solver: &Solver, frame: &proto::Frame) -> proto::Thermo {
        let (ke_t, ke_r) = solver.sys().kinetic_energy_parts();
        let flow = frame_sample(&self.info, frame);
        let (vx_species, ids) = self.species_mean_vx(frame);
        let step = solver.step_count();
        let now = Instant::now();
        let speed = match self.last {
            Some((t, s)) if step > s => {
                let wall = now.duration_since(t).as_secs_f64();
                frame.len() as f64 * (step - s) as f64 / wall
            }
            _ => f64::NAN,
        };
        self.last = Some((now, step));
        proto::Thermo {
            step,
            time: solver.time(),
            kinetic_energy_translational: ke_t,
            kinetic_energy_rotational: ke_r,
            mean_vx: flow[1],
            species_id: ids,
            mean_vx_species: vx_species,
            centroid_height: flow[3..].to_vec(),
            flow_height: flow[2],
            neighbor_builds: solver.st.nlist.builds,
            body_steps_per_second: speed,
        }
    }

    /// Number-mean v_x [√(gd)] of each mobile species (NaN for one with no body in the frame),
    /// and the species ids.
    fn species_mean_vx(&self, f: &proto::Frame) -> (Vec<f64>, Vec<u32>) {
        let ns = self.info.n_species();
        let mut sum = vec![(0.0, 0usize); ns];
        for k in 0..f.len() {
            if let Ok(s) = self.info.species_index(f.species[k]) {
                sum[s].0 += f.velocity[3 * k];
                sum[s].1 += 1;
            }
        }
        let vx = sum
            .iter()
            .map(|&(v, n)| if n > 0 { v / n as f64 } else { f64::NAN })
            .collect();
        (vx, self.info.species.iter().map(|s| s.id).collect())
    }
}
