//! Larger systems from a small one: a state repeated K × K times along the periodic directions,
//! as LAMMPS's `replicate K 1 K` does, for measuring how the cost grows with system size.

use crate::engine::state::System;

/// The largest K accepted (K² copies).
pub const MAX_TILE: usize = 16;

/// `sys` repeated `k` × `k` times along x and z: copy (i, j) is every body of `sys`, in its
/// order, shifted by (i·lx, 0, j·lz), with its orientation, velocity and angular velocity; the
/// box is k·lx × k·lz. Ids follow the order of addition (copy-major), so copy (0, 0) keeps the
/// original ids. `k = 1` gives the system unchanged.
pub fn tile(sys: &System, k: usize) -> System {
    if k <= 1 {
        return sys.clone();
    }
    let (lx, lz) = (sys.sim_box.lx, sys.sim_box.lz);
    let mut big = System::new(
        sys.species.clone(),
        crate::engine::state::SimBox {
            lx: k as f64 * lx,
            lz: k as f64 * lz,
        },
    );
    let b = &sys.bodies;
    for i in 0..k {
        for j in 0..k {
            for n in 0..sys.n_bodies() {
                let x = sys.unwrapped(n);
                // the copy's centre, wrapped into the larger box
                let x = [
                    (x[0] + i as f64 * lx).rem_euclid(big.sim_box.lx),
                    x[1],
                    (x[2] + j as f64 * lz).rem_euclid(big.sim_box.lz),
                ];
                big.add_body(b.species[n], x, b.q[n], b.v[n], b.omega[n]);
            }
        }
    }
    big
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    fn small() -> System {
        let mut cfg = Config::default();
        cfg.chute.base = crate::config::BaseKind::Flat;
        cfg.chute.lx = 6.0;
        cfg.chute.lz = 5.0;
        cfg.species[0].count = 20;
        crate::setup::chute::build_system(&cfg).unwrap()
    }

    #[test]
    fn each_copy_is_the_original_shifted_by_whole_boxes() {
        let s = small();
        let t = tile(&s, 3);
        let n = s.n_bodies();
        assert_eq!(t.n_bodies(), 9 * n);
        assert_eq!(t.n_spheres(), 9 * s.n_spheres());
        assert_eq!((t.sim_box.lx, t.sim_box.lz), (18.0, 15.0));
        t.check().unwrap();
        for c in 0..9 {
            let (i, j) = (c / 3, c % 3);
            for b in 0..n {
                let (o, k) = (s.unwrapped(b), t.unwrapped(c * n + b));
                assert!(
                    (k[0] - o[0] - i as f64 * 6.0).abs() < 1e-12,
                    "copy {c} body {b}"
                );
                assert_eq!(k[1], o[1]);
                assert!(
                    (k[2] - o[2] - j as f64 * 5.0).abs() < 1e-12,
                    "copy {c} body {b}"
                );
                assert_eq!(t.bodies.species[c * n + b], s.bodies.species[b]);
                assert_eq!(t.bodies.v[c * n + b], s.bodies.v[b]);
            }
        }
        assert_eq!(tile(&s, 1).bodies.x, s.bodies.x);
    }
}
