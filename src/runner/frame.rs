//! The frame of the solver's current state ([`proto::Frame`]): the mobile bodies in id order,
//! centres unwrapped, each with its share of the contact virial.
//!
//! The solver keeps its bodies in cell order, so id order is a permutation of memory order.
//! [`FrameBuilder`] walks the bodies in memory order and writes each to its place in the frame
//! (a scatter, not a gather: the reads stream through memory, and the writes do not stall), and
//! it keeps that permutation from frame to frame: the solver reorders its bodies only at some
//! neighbour builds, so the permutation is rebuilt only when the ids in memory order changed.
//! The frame's contents do not depend on the cache: a fresh builder gives the same bits.

use crate::engine::solver::Solver;
use crate::engine::state::System;
use crate::stream::proto;

/// Not a mobile body (frozen base bodies have no place in a frame).
const NO_PLACE: u32 = u32::MAX;

/// (w, x, y, z) → (x, y, z, w), the frame's quaternion order.
pub fn xyzw(q: [f64; 4]) -> [f64; 4] {
    [q[1], q[2], q[3], q[0]]
}

/// Builds frames, remembering where each body goes between them.
#[derive(Clone, Debug, Default)]
pub struct FrameBuilder {
    /// The body ids in memory order when `place` was made.
    ids: Vec<u32>,
    /// Per body in memory order: its index in the frame (id order of the mobile bodies), or
    /// [`NO_PLACE`].
    place: Vec<u32>,
    /// Mobile bodies.
    n: usize,
}

impl FrameBuilder {
    /// Makes `place` again if the bodies were reordered (or on the first frame).
    fn refresh(&mut self, sys: &System) {
        if self.ids == sys.bodies.id && self.place.len() == sys.n_bodies() {
            return;
        }
        let mut order: Vec<usize> = (0..sys.n_bodies())
            .filter(|&b| !sys.species[sys.bodies.species[b] as usize].frozen)
            .collect();
        // ids are unique, so the unstable sort has one result
        order.sort_unstable_by_key(|&b| sys.bodies.id[b]);
        self.place = vec![NO_PLACE; sys.n_bodies()];
        for (k, &b) in order.iter().enumerate() {
            self.place[b] = k as u32;
        }
        self.ids.clone_from(&sys.bodies.id);
        self.n = order.len();
    }

    /// The frame of the current state. The contact stresses are included when the pair forces
    /// of the last step were kept ([`Solver::request_pair_forces`]).
    pub fn frame(&mut self, solver: &Solver) -> proto::Frame {
        let sys = solver.sys();
        self.refresh(sys);
        let n = self.n;
        let mut f = proto::Frame {
            step: solver.step_count(),
            time: solver.time(),
            id: vec![0; n],
            species: vec![0; n],
            position: vec![0.0; 3 * n],
            orientation: vec![0.0; 4 * n],
            velocity: vec![0.0; 3 * n],
            angular_velocity: vec![0.0; 3 * n],
            contact_stress: vec![],
            kinetic_energy: sys.kinetic_energy(),
            base_force: solver.st.base_force.to_vec(),
        };
        let b = &sys.bodies;
        for (k, &at) in self.place.iter().enumerate() {
            if at == NO_PLACE {
                continue;
            }
            let at = at as usize;
            f.id[at] = b.id[k];
            f.species[at] = b.species[k] as u32;
            f.position[3 * at..3 * at + 3].copy_from_slice(&sys.unwrapped(k));
            f.orientation[4 * at..4 * at + 4].copy_from_slice(&xyzw(b.q[k]));
            f.velocity[3 * at..3 * at + 3].copy_from_slice(&b.v[k]);
            f.angular_velocity[3 * at..3 * at + 3].copy_from_slice(&b.omega[k]);
        }
        if solver.pair_forces_valid {
            f.contact_stress = vec![0.0; 9 * n];
            let place = &self.place;
            solver.for_each_body_contact_stress(|k, s| {
                if place[k] != NO_PLACE {
                    let at = place[k] as usize;
                    f.contact_stress[9 * at..9 * at + 9].copy_from_slice(&s);
                }
            });
        }
        f
    }
}

/// The frame of the current state, by a fresh [`FrameBuilder`].
pub fn frame(solver: &Solver) -> proto::Frame {
    FrameBuilder::default().frame(solver)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    /// Each body's ½ Σ F ⊗ x over the touching pairs, by one loop over the pairs (half to each
    /// body): a reference that shares no code with the per-sphere pass.
    fn pairwise_stress(solver: &Solver) -> Vec<[f64; 9]> {
        let sys = solver.sys();
        let nl = &solver.st.nlist;
        let mut out = vec![[0.0; 9]; sys.n_bodies()];
        for k in (0..nl.n_pairs()).filter(|&k| solver.pair_touch[k]) {
            let bi = sys.spheres.body[nl.pair_i[k] as usize] as usize;
            let bj = sys.spheres.body[nl.pair_j[k] as usize] as usize;
            let (f, s) = (solver.pair_force[k], nl.shift(k));
            for a in 0..3 {
                for c in 0..3 {
                    let x = sys.bodies.x[bi][c] - sys.bodies.x[bj][c] - s[c];
                    out[bi][3 * a + c] += 0.5 * f[a] * x;
                    out[bj][3 * a + c] += 0.5 * f[a] * x;
                }
            }
        }
        out
    }

    /// The frame as it was built before the builder: a gather in id order.
    fn gathered(solver: &Solver) -> proto::Frame {
        let sys = solver.sys();
        let mut order: Vec<usize> = (0..sys.n_bodies())
            .filter(|&b| !sys.species[sys.bodies.species[b] as usize].frozen)
            .collect();
        order.sort_by_key(|&b| sys.bodies.id[b]);
        let stress = pairwise_stress(solver);
        let mut f = proto::Frame {
            step: solver.step_count(),
            time: solver.time(),
            kinetic_energy: sys.kinetic_energy(),
            base_force: solver.st.base_force.to_vec(),
            ..Default::default()
        };
        for &k in &order {
            f.id.push(sys.bodies.id[k]);
            f.species.push(sys.bodies.species[k] as u32);
            f.position.extend_from_slice(&sys.unwrapped(k));
            f.orientation.extend_from_slice(&xyzw(sys.bodies.q[k]));
            f.velocity.extend_from_slice(&sys.bodies.v[k]);
            f.angular_velocity.extend_from_slice(&sys.bodies.omega[k]);
            if solver.pair_forces_valid {
                f.contact_stress.extend_from_slice(&stress[k]);
            }
        }
        f
    }

    /// The default run (its bumpy base, its mixture).
    fn default_solver() -> Solver {
        let cfg = Config::default();
        let sys = crate::setup::chute::build_system(&cfg).unwrap();
        Solver::new(cfg, sys).unwrap()
    }

    #[test]
    fn a_kept_builder_gives_the_frame_of_a_gather_across_reorders() {
        let mut s = default_solver();
        let mut kept = FrameBuilder::default();
        let mut reorders = 0;
        let mut ids = s.sys().bodies.id.clone();
        for k in 0..60 {
            for _ in 0..199 {
                s.step().unwrap();
            }
            s.request_pair_forces();
            s.step().unwrap();
            if s.sys().bodies.id != ids {
                reorders += 1;
                ids = s.sys().bodies.id.clone();
            }
            let mut want = gathered(&s);
            assert!(!want.contact_stress.is_empty());
            for mut got in [kept.frame(&s), frame(&s)] {
                // the reference sums in pair order: equal to rounding
                let scale = want
                    .contact_stress
                    .iter()
                    .fold(0.0f64, |m, v| m.max(v.abs()));
                for (g, w) in got.contact_stress.iter().zip(&want.contact_stress) {
                    assert!(
                        (g - w).abs() <= 1e-12 * scale,
                        "frame {k}: stress {g} vs {w}"
                    );
                }
                assert_eq!(got.contact_stress.len(), want.contact_stress.len());
                got.contact_stress.clear();
                want.contact_stress.clear();
                assert_eq!(got, want, "frame {k}");
                want = gathered(&s);
            }
        }
        assert!(reorders > 0, "the bodies were never reordered");
    }
}
