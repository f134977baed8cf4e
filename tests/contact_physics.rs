//! Every term of the contact law against an analytic result.

use crate::common::*;
use granflow::config::DampingMode;
use granflow::engine::contact::law::{contact_time, gamma_for_restitution, restitution_for_gamma};
use granflow::engine::solver::Solver;

/// Two bodies approach along x; returns (measured restitution, measured contact time).
fn collide(d1: f64, d2: f64, frozen_second: bool, mode: DampingMode) -> (f64, f64, f64) {
    let mut species = vec![sphere_species("a", d1)];
    if !frozen_second {
        species.push(sphere_species("b", d2));
    }
    let mut cfg = empty_config(species, 20.0);
    cfg.run.dt = 1e-6;
    cfg.contact.damping = mode;
    cfg.contact.gamma_n = 50.0;
    let mut sys = system_with_frozen(&cfg, d2);
    let frozen_sp = (sys.species.len() - 1) as u16;
    let gap = 0.001;
    let r = 0.5 * (d1 + d2);
    let (v1, v2) = if frozen_second {
        (1.0, 0.0)
    } else {
        (1.0, -1.0)
    };
    sys.add_body(
        0,
        [5.0, 10.0, 5.0],
        [1.0, 0.0, 0.0, 0.0],
        [v1, 0.0, 0.0],
        [0.0; 3],
    );
    let second = if frozen_second { frozen_sp } else { 1 };
    sys.add_body(
        second,
        [5.0 + r + gap, 10.0, 5.0],
        [1.0, 0.0, 0.0, 0.0],
        [v2, 0.0, 0.0],
        [0.0; 3],
    );
    let m1 = sys.species[0].mass;
    let m2 = sys.species[second as usize].mass;
    let m_eff = if frozen_second {
        m1
    } else {
        m1 * m2 / (m1 + m2)
    };
    let mut s = Solver::new(cfg.clone(), sys).unwrap();
    let sep = |s: &Solver| {
        let x = &s.sys().bodies.x;
        let (ia, ib) = if s.sys().bodies.id[0] == 0 {
            (0, 1)
        } else {
            (1, 0)
        };
        x[ib][0] - x[ia][0] - r
    };
    let vrel = |s: &Solver| {
        let b = &s.sys().bodies;
        let (ia, ib) = if b.id[0] == 0 { (0, 1) } else { (1, 0) };
        b.v[ia][0] - b.v[ib][0]
    };
    let v_in = vrel(&s);
    let dt = cfg.run.dt;
    let (mut t_start, mut t_end) = (None, None);
    let mut prev = sep(&s);
    for k in 1..200_000u64 {
        s.step().unwrap();
        let now = sep(&s);
        let t = k as f64 * dt;
        if t_start.is_none() && now < 0.0 && prev >= 0.0 {
            t_start = Some(t - dt * now / (now - prev));
        }
        if t_start.is_some() && now >= 0.0 && prev < 0.0 {
            t_end = Some(t - dt * now / (now - prev));
            break;
        }
        prev = now;
    }
    for _ in 0..10 {
        s.step().unwrap();
    }
    let e = -vrel(&s) / v_in;
    (e, t_end.unwrap() - t_start.unwrap(), m_eff)
}

#[test]
fn binary_collision_equal_masses_restitution_and_contact_time() {
    let (e, tc, m) = collide(1.0, 1.0, false, DampingMode::Restitution);
    let g = gamma_for_restitution(2e5, m, 0.88);
    assert!((e - 0.88).abs() < 1e-3, "e = {e}");
    let tc_a = contact_time(2e5, m, g);
    assert!((tc - tc_a).abs() / tc_a < 1e-3, "tc {tc} vs {tc_a}");
}

#[test]
fn binary_collision_unequal_masses_both_damping_modes() {
    let (e, tc, m) = collide(1.0, 1.5, false, DampingMode::Restitution);
    assert!((e - 0.88).abs() < 1e-3, "e = {e}");
    let tc_a = contact_time(2e5, m, gamma_for_restitution(2e5, m, 0.88));
    assert!((tc - tc_a).abs() / tc_a < 1e-3, "tc {tc} vs {tc_a}");
    let (e, tc, m) = collide(1.0, 1.5, false, DampingMode::FixedGamma);
    let e_a = restitution_for_gamma(2e5, m, 50.0);
    assert!((e - e_a).abs() < 1e-3, "e = {e} vs {e_a}");
    assert!(
        (e_a - 0.88).abs() > 0.01,
        "fixed gamma must change e with mass"
    );
    let tc_a = contact_time(2e5, m, 50.0);
    assert!((tc - tc_a).abs() / tc_a < 1e-3, "tc {tc} vs {tc_a}");
}

#[test]
fn sphere_on_frozen_sphere_uses_the_mobile_mass() {
    let (e, tc, m) = collide(1.0, 1.0, true, DampingMode::Restitution);
    assert!((m - 1.0).abs() < 1e-12);
    assert!((e - 0.88).abs() < 1e-3, "e = {e}");
    let tc_a = contact_time(2e5, m, gamma_for_restitution(2e5, m, 0.88));
    assert!((tc - tc_a).abs() / tc_a < 1e-3, "tc {tc} vs {tc_a}");
    // LAMMPS' fixed gamma against the base gives e = 0.839 (docs/physics.md §1.2)
    let (e, _, _) = collide(1.0, 1.0, true, DampingMode::FixedGamma);
    assert!((e - 0.839).abs() < 1.5e-3, "e = {e}");
}

#[test]
fn sliding_sphere_on_flat_wall_rolls_at_five_sevenths() {
    let mut cfg = empty_config(vec![sphere_species("a", 1.0)], 10.0);
    cfg.chute.wall = true;
    cfg.chute.gravity = 1.0;
    cfg.chute.angle_deg = 0.0;
    let mut sys = system_with_frozen(&cfg, 1.0);
    let v0 = 1.0;
    let y = 0.5 - 1.0 / 2e5;
    sys.add_body(
        0,
        [5.0, y, 5.0],
        [1.0, 0.0, 0.0, 0.0],
        [v0, 0.0, 0.0],
        [0.0; 3],
    );
    let mut s = Solver::new(cfg, sys).unwrap();
    // sliding phase lasts (2/7) v0 / (mu g) = 0.571
    run(&mut s, 15_000);
    let v = s.sys().bodies.v[0][0];
    let w = s.sys().bodies.omega[0][2];
    assert!((v / v0 - 5.0 / 7.0).abs() < 0.01 * 5.0 / 7.0, "v = {v}");
    // rolling without slip: v = -omega_z R
    assert!((v + 0.5 * w).abs() < 0.01 * v, "v {v} omega {w}");
    // while sliding, the deceleration is mu g
    let mut cfg2 = empty_config(vec![sphere_species("a", 1.0)], 10.0);
    cfg2.chute.wall = true;
    cfg2.chute.gravity = 1.0;
    cfg2.chute.angle_deg = 0.0;
    let mut sys = system_with_frozen(&cfg2, 1.0);
    sys.add_body(
        0,
        [5.0, y, 5.0],
        [1.0, 0.0, 0.0, 0.0],
        [v0, 0.0, 0.0],
        [0.0; 3],
    );
    let mut s = Solver::new(cfg2, sys).unwrap();
    run(&mut s, 2000);
    let v = s.sys().bodies.v[0][0];
    assert!((v - (v0 - 0.5 * 0.2)).abs() < 2e-3, "v after 0.2 = {v}");
}
