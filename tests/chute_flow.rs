//! A small steady chute (release mode): base traction against the weight, bulk volume fraction,
//! velocity profile.

use granflow::config::Config;
use granflow::solver::Solver;

#[test]
fn steady_chute_base_traction_balances_weight() {
    let mut cfg = Config::default();
    cfg.chute.lx = 8.0;
    cfg.chute.lz = 8.0;
    cfg.chute.angle_deg = 24.0;
    cfg.chute.base_cache = std::env::temp_dir()
        .join("granflow-test-cache")
        .display()
        .to_string();
    cfg.species[0].count = 640;
    cfg.validate().unwrap();
    let sys = granflow::chute::build_system(&cfg).unwrap();
    let mut s = Solver::new(cfg.clone(), sys).unwrap();
    let beta = cfg.chute.angle_deg.to_radians();
    let steps = |t: f64| (t / cfg.run.dt).round() as u64;
    let (t_settle, t_avg) = (40.0, 40.0);
    for _ in 0..steps(t_settle) {
        s.step().unwrap();
    }
    let mass: f64 = {
        let sys = s.sys();
        (0..sys.n_bodies())
            .map(|b| &sys.species[sys.bodies.species[b] as usize])
            .filter(|sp| !sp.frozen)
            .map(|sp| sp.mass)
            .sum()
    };
    let nbins = 40;
    let mut phi = vec![0.0; nbins];
    let mut vx = vec![0.0; nbins];
    let mut cnt = vec![0.0; nbins];
    let (mut fx, mut fy, mut n) = (0.0, 0.0, 0.0);
    let mut ke = Vec::new();
    let area = cfg.chute.lx * cfg.chute.lz;
    for k in 0..steps(t_avg) {
        s.step().unwrap();
        fx += s.st.base_force[0];
        fy += s.st.base_force[1];
        n += 1.0;
        if k % 500 == 0 {
            let sys = s.sys();
            ke.push(sys.kinetic_energy());
            for b in 0..sys.n_bodies() {
                let sp = &sys.species[sys.bodies.species[b] as usize];
                if sp.frozen {
                    continue;
                }
                let y = sys.bodies.x[b][1];
                let bin = y.floor() as usize;
                if bin < nbins {
                    phi[bin] += sp.volume / area;
                    vx[bin] += sys.bodies.v[b][0];
                    cnt[bin] += 1.0;
                }
            }
        }
    }
    let frames = ke.len() as f64;
    let (fx, fy) = (fx / n, fy / n);
    let w = mass * cfg.chute.gravity;
    println!(
        "base force per weight: normal {:.4}, tangential {:.4}",
        -fy / (w * beta.cos()),
        fx / (w * beta.sin())
    );
    println!(
        "traction ratio {:.4} vs tan beta {:.4}",
        fx / -fy,
        beta.tan()
    );
    let phi: Vec<f64> = phi.iter().map(|p| p / frames).collect();
    let v: Vec<f64> = vx
        .iter()
        .zip(&cnt)
        .map(|(v, c)| if *c > 0.0 { v / c } else { 0.0 })
        .collect();
    for k in 0..14 {
        println!("y {k}..{}: phi {:.3} vx {:.3}", k + 1, phi[k], v[k]);
    }
    println!(
        "KE first/last of window: {:.2} {:.2}",
        ke[0],
        ke[ke.len() - 1]
    );
    // normal traction equals the weight per area (1 %), tangential/normal equals tan beta (2 %)
    assert!((-fy / (w * beta.cos()) - 1.0).abs() < 0.01);
    assert!((fx / -fy / beta.tan() - 1.0).abs() < 0.02);
    // bulk volume fraction (slabs 2..6 above the base) and a velocity that grows with height
    let bulk: f64 = phi[3..7].iter().sum::<f64>() / 4.0;
    assert!((0.56..0.61).contains(&bulk), "bulk phi {bulk}");
    for k in 2..8 {
        assert!(v[k + 1] > v[k], "vx not increasing at y = {k}: {v:?}");
    }
}
