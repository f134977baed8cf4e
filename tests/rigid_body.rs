//! Rigid clumps: torque-free rotation, gravity at the centre of mass, momentum conservation.

use crate::common::*;
use granflow::engine::solver::Solver;
use granflow::support::vec3;

#[test]
fn torque_free_tumbling_dumbbell_conserves_energy_and_angular_momentum() {
    let cfg = empty_config(vec![dumbbell_species("db", 1.0, 1.4)], 10.0);
    let mut sys = system_with_frozen(&cfg, 1.0);
    let q = vec3::qnormalize([0.9, 0.2, -0.3, 0.4]);
    sys.add_body(0, [5.0, 20.0, 5.0], q, [0.0; 3], [0.7, -1.3, 2.1]);
    let mut s = Solver::new(cfg, sys).unwrap();
    let ke0 = s.sys().kinetic_energy();
    let l0 = s.sys().bodies.l[0];
    let mut max_q_err: f64 = 0.0;
    let mut max_e_err: f64 = 0.0;
    for _ in 0..100 {
        run(&mut s, 1000);
        let b = &s.sys().bodies;
        let qn: f64 = b.q[0].iter().map(|c| c * c).sum::<f64>().sqrt();
        max_q_err = max_q_err.max((qn - 1.0).abs());
        max_e_err = max_e_err.max((s.sys().kinetic_energy() - ke0).abs() / ke0);
    }
    let l1 = s.sys().bodies.l[0];
    let dl = vec3::norm(vec3::sub(l1, l0)) / vec3::norm(l0);
    assert!(max_e_err < 1e-6, "energy drift {max_e_err}");
    assert!(dl < 1e-6, "angular momentum drift {dl}");
    assert!(max_q_err < 1e-12, "quaternion norm error {max_q_err}");
    // it really tumbles: the axis moved
    let q1 = s.sys().bodies.q[0];
    assert!((q1[0] - q[0]).abs() + (q1[1] - q[1]).abs() > 0.1);
}

/// A bent trimer of unequal spheres: three different principal moments.
fn trimer_species() -> granflow::config::SpeciesConfig {
    let mut sp = sphere_species("trimer", 1.0);
    sp.shape = granflow::config::ShapeKind::Clump;
    sp.components = vec![
        [0.0, 0.0, 0.0, 1.0],
        [0.55, 0.0, 0.0, 0.8],
        [0.0, 0.5, 0.1, 0.9],
    ];
    sp
}

#[test]
fn torque_free_asymmetric_clump_conserves_energy_and_angular_momentum() {
    // a bent trimer of unequal spheres: three different principal moments (NO_SQUISH splitting)
    let sp = trimer_species();
    let cfg = empty_config(vec![sp], 10.0);
    let mut sys = system_with_frozen(&cfg, 1.0);
    assert!(sys.species[0].symmetry_axis.is_none());
    sys.add_body(
        0,
        [5.0, 20.0, 5.0],
        vec3::qnormalize([0.3, 0.5, -0.1, 0.8]),
        [0.0; 3],
        [1.1, -0.4, 1.7],
    );
    let mut s = Solver::new(cfg, sys).unwrap();
    let ke0 = s.sys().kinetic_energy();
    let l0 = s.sys().bodies.l[0];
    let mut max_e_err: f64 = 0.0;
    for _ in 0..100 {
        run(&mut s, 1000);
        max_e_err = max_e_err.max((s.sys().kinetic_energy() - ke0).abs() / ke0);
    }
    let dl = vec3::norm(vec3::sub(s.sys().bodies.l[0], l0)) / vec3::norm(l0);
    let qn: f64 = s.sys().bodies.q[0]
        .iter()
        .map(|c| c * c)
        .sum::<f64>()
        .sqrt();
    assert!(max_e_err < 1e-6, "energy drift {max_e_err}");
    assert!(dl < 1e-12, "angular momentum drift {dl}");
    assert!((qn - 1.0).abs() < 1e-12);
}

#[test]
fn gravity_acts_at_the_centre_of_mass_of_a_clump() {
    // an asymmetric clump in free fall: no torque, so it must not start to rotate
    let sp = trimer_species();
    let mut cfg = empty_config(vec![sp, dumbbell_species("db", 1.0, 1.4)], 10.0);
    cfg.chute.gravity = 1.0;
    cfg.chute.angle_deg = 24.0;
    let mut sys = system_with_frozen(&cfg, 1.0);
    let q0 = vec3::qnormalize([0.3, 0.5, -0.1, 0.8]);
    sys.add_body(0, [3.0, 200.0, 5.0], q0, [0.0; 3], [0.0; 3]);
    sys.add_body(1, [7.0, 200.0, 5.0], q0, [0.0; 3], [0.0; 3]);
    let mut s = Solver::new(cfg, sys).unwrap();
    run(&mut s, 10_000);
    for b in 0..2 {
        assert_eq!(
            s.sys().bodies.omega[b],
            [0.0; 3],
            "body {b} started to rotate"
        );
        let dq: f64 = (0..4).map(|k| (s.sys().bodies.q[b][k] - q0[k]).abs()).sum();
        assert!(dq < 1e-12, "body {b} turned: {dq}");
        // and it falls at g: v = g t along (sin b, -cos b)
        let v = s.sys().bodies.v[b];
        assert!((v[1] + 24f64.to_radians().cos()).abs() < 1e-9, "{v:?}");
    }
}

#[test]
fn dumbbell_resting_on_frozen_spheres_does_not_rotate() {
    let mut cfg = empty_config(vec![dumbbell_species("db", 1.0, 1.4)], 10.0);
    cfg.chute.gravity = 1.0;
    cfg.chute.angle_deg = 0.0;
    let mut sys = system_with_frozen(&cfg, 1.0);
    let fz = (sys.species.len() - 1) as u16;
    // two rows of frozen spheres (z = 4, 5) at x = 3.5 and 4.5 cradle a horizontal dumbbell whose
    // spheres (x = 3.8, 4.2) each lean on one column: a symmetric equilibrium that a torque from
    // gravity applied anywhere but the centre of mass would break.
    for x in [2.5, 3.5, 4.5, 5.5] {
        for z in [4.0, 5.0] {
            sys.add_body(fz, [x, 0.5, z], [1.0, 0.0, 0.0, 0.0], [0.0; 3], [0.0; 3]);
        }
    }
    let dy = (1.0f64 - 0.3 * 0.3 - 0.5 * 0.5).sqrt();
    sys.add_body(
        0,
        [4.0, 0.5 + dy - 1e-5, 4.5],
        [1.0, 0.0, 0.0, 0.0],
        [0.0; 3],
        [0.0; 3],
    );
    let mut s = Solver::new(cfg, sys).unwrap();
    run(&mut s, 30_000);
    let b = &s.sys().bodies;
    let k = (0..b.id.len()).find(|&k| b.species[k] == 0).unwrap();
    let w = vec3::norm(b.omega[k]);
    let v = vec3::norm(b.v[k]);
    assert!(w < 1e-6 && v < 1e-3, "omega {w} v {v}");
    // still horizontal
    let r = vec3::qmat(b.q[k]);
    let axis = vec3::mat_vec(&r, [1.0, 0.0, 0.0]);
    let sp = &s.sys().species[0];
    let body_axis = vec3::sub(sp.offsets[1], sp.offsets[0]);
    let world_axis = vec3::mat_vec(&r, vec3::scale(body_axis, 1.0 / vec3::norm(body_axis)));
    assert!(
        world_axis[1].abs() < 1e-4,
        "tilted: {world_axis:?} {axis:?}"
    );
}

#[test]
fn colliding_spheres_and_dumbbells_conserve_linear_momentum() {
    let mut sa = sphere_species("s", 1.0);
    sa.count = 60;
    let mut sb = dumbbell_species("d", 0.9, 1.5);
    sb.count = 60;
    let mut cfg = empty_config(vec![sa, sb], 6.0);
    cfg.init.velocity_amplitude = 2.0;
    cfg.init.spacing = 1.0;
    let sys = granflow::setup::chute::build_system(&cfg).unwrap();
    let mut s = Solver::new(cfg, sys).unwrap();
    let p = |s: &Solver| {
        let sys = s.sys();
        let mut p = [0.0; 3];
        let mut scale = 0.0;
        for b in 0..sys.n_bodies() {
            let sp = &sys.species[sys.bodies.species[b] as usize];
            if sp.frozen {
                continue;
            }
            p = vec3::add(p, vec3::scale(sys.bodies.v[b], sp.mass));
            scale += sp.mass * vec3::norm(sys.bodies.v[b]);
        }
        (p, scale)
    };
    let (p0, scale) = p(&s);
    let ke0 = s.sys().kinetic_energy();
    run(&mut s, 10_000);
    let (p1, _) = p(&s);
    let ke1 = s.sys().kinetic_energy();
    assert!(ke1 < 0.95 * ke0, "too few collisions: KE {ke0} -> {ke1}");
    let dp = vec3::norm(vec3::sub(p1, p0));
    assert!(dp < 1e-12 * scale, "momentum drift {dp} (scale {scale})");
}
