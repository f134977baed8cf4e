//! The parameters of a time step, built once from a configuration and the species, and
//! validated once: the solver's own copy, private to the engine, which nothing changes after the
//! solver is built. The configuration check (`setup::validate`) builds them the same way, so the
//! limit on `run.dt` exists in one place ([`StepParams::new`]).

use crate::config::Config;
use crate::engine::contact::law::{DampingTable, LawParams};
use crate::geometry::body::Species;
use crate::support::vec3::V3;

/// `run.dt` above a tenth of the shortest binary contact time.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("time step run.dt = {dt} is too large for the contact time t_c = {tc:.3e}: allowed dt <= t_c/10 = {max:.3e}")]
pub struct TimeStepError {
    /// The time step [√(d/g)].
    pub dt: f64,
    /// The shortest binary contact time t_c [√(d/g)].
    pub tc: f64,
    /// The largest allowed time step, t_c/10 [√(d/g)].
    pub max: f64,
}

/// The time step against the shortest contact: `dt ≤ t_c/10`, t_c the shortest binary contact
/// time of the damping table (docs/physics.md §1; ten steps per contact at least).
fn time_step_limit(dt: f64, damping: &DampingTable) -> Result<(), TimeStepError> {
    let tc = damping.min_contact_time;
    if dt > tc / 10.0 {
        return Err(TimeStepError {
            dt,
            tc,
            max: tc / 10.0,
        });
    }
    Ok(())
}

/// Everything a time step needs besides the state.
#[derive(Debug, Clone)]
pub struct StepParams {
    /// Time step [√(d/g)].
    pub(super) dt: f64,
    /// Gravity g (sin β, −cos β, 0) [g].
    pub(super) gravity: V3,
    /// The L3 law's material constants.
    pub(super) law: LawParams,
    /// Damping coefficients per pair of species.
    pub(super) damping: DampingTable,
    /// Verlet skin [d].
    pub(super) skin: f64,
    /// Bodies are re-sorted by cell every this many neighbour builds.
    pub(super) sort_every: u64,
    /// The largest overlap allowed, as a fraction of the smaller diameter.
    pub(super) max_overlap: f64,
    /// Whether the flat plate y = 0 pushes spheres back.
    pub(super) wall: bool,
    /// A body above this height [d] has escaped.
    pub(super) escape_height: f64,
}

impl StepParams {
    /// The parameters of `cfg` for a system of `species`; refuses a time step above the limit.
    pub fn new(cfg: &Config, species: &[Species]) -> Result<StepParams, TimeStepError> {
        let damping = DampingTable::new(species, &cfg.contact);
        time_step_limit(cfg.run.dt, &damping)?;
        let b = cfg.chute.angle_deg.to_radians();
        let g = cfg.chute.gravity;
        Ok(StepParams {
            dt: cfg.run.dt,
            gravity: [g * libm::sin(b), -g * libm::cos(b), 0.0],
            law: LawParams::from_config(&cfg.contact),
            damping,
            skin: cfg.neighbor.skin,
            sort_every: cfg.neighbor.sort_every,
            max_overlap: cfg.run.max_overlap,
            wall: cfg.chute.wall,
            escape_height: cfg.chute.escape_height,
        })
    }

    /// Time step [√(d/g)].
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Gravity [g].
    pub fn gravity(&self) -> V3 {
        self.gravity
    }

    /// The damping table (its `description` says how damping was set).
    pub fn damping(&self) -> &DampingTable {
        &self.damping
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One limit on `run.dt`: the configuration check and the solver refuse the same time step,
    /// with the same largest allowed value, and accept the one just below it.
    #[test]
    fn the_configuration_and_the_solver_share_one_time_step_limit() {
        let mut cfg = Config::default();
        let species = crate::setup::chute::species_of(&cfg, cfg.chute.base_diameter).unwrap();
        let damping = DampingTable::new(&species, &cfg.contact);
        let max = damping.min_contact_time / 10.0;
        cfg.run.dt = max * (1.0 + 1e-9);
        let e = StepParams::new(&cfg, &species).unwrap_err();
        assert_eq!(e.max, max);
        let msg = cfg.validate().unwrap_err().to_string();
        assert!(
            msg.contains("run.dt") && msg.contains(&format!("{max:.3e}")),
            "{msg}"
        );
        cfg.run.dt = max;
        let p = StepParams::new(&cfg, &species).unwrap();
        assert_eq!(p.dt(), max);
        let b = cfg.chute.angle_deg.to_radians();
        assert_eq!(p.gravity(), [libm::sin(b), -libm::cos(b), 0.0]);
    }
}
