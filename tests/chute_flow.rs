//! A small steady chute (release mode): base traction against the weight, bulk volume fraction,
//! velocity profile.

use crate::common;

use granflow::config::Config;
use granflow::engine::solver::Solver;
use granflow::runner::publish::FramePublisher;
use granflow::runner::run::StepObserver;

#[test]
fn steady_chute_base_traction_balances_weight() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config::default();
    cfg.chute.lx = 8.0;
    cfg.chute.lz = 8.0;
    cfg.chute.angle_deg = 24.0;
    cfg.chute.base_cache = common::test_cache(dir.path());
    cfg.species[0].count = 640;
    cfg.analysis.averaging.t_start = 40.0;
    cfg.run.duration = 80.0; // stepped by hand below: 40 to settle, 40 averaged
    cfg.analysis.consumers.centroids = false;
    cfg.analysis.consumers.diffusivity = false;
    cfg.analysis.consumers.rotation = false;
    cfg.run.sample_every = 200;
    cfg.validate().unwrap();
    let sys = granflow::setup::chute::build_system(&cfg).unwrap();
    let mut s = Solver::new(cfg.clone(), sys).unwrap();
    // the profiles consumer measures mu = |tau_xy|/P online, from the frames
    let consumers = granflow::runner::publish::analysis_consumers(&cfg, dir.path(), 0);
    let mut publisher = FramePublisher::new(consumers, cfg.run.sample_every).with_contacts(true);
    publisher.start(&s).unwrap();
    let beta = cfg.chute.angle_deg.to_radians();
    let steps = |t: f64| (t / cfg.run.dt).round() as u64;
    let (t_settle, t_avg) = (40.0, 40.0);
    for _ in 0..steps(t_settle) {
        publisher.before_step(&mut s);
        s.step().unwrap();
        publisher.after_step(&s).unwrap();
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
        publisher.before_step(&mut s);
        s.step().unwrap();
        publisher.after_step(&s).unwrap();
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
    // the profiles consumer: depth-averaged mu over the dense region equals tan beta (3 %)
    publisher.finish(&s).unwrap();
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("analysis").join("profiles.json")).unwrap(),
    )
    .unwrap();
    let mu = summary["mu"]["mean"].as_f64().unwrap();
    println!(
        "profiles: mu = {mu:.4} (tan beta {:.4}), phi = {}, I = {}",
        beta.tan(),
        summary["phi"]["mean"],
        summary["inertial_number"]["mean"]
    );
    // the exact balance: |sigma_xy| / sigma_yy = tan beta at every depth, so in the dense region
    let text = std::fs::read_to_string(dir.path().join("analysis").join("profiles.csv")).unwrap();
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let head: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(|h| h.split(" [").next().unwrap().trim().to_string())
        .collect();
    let col = |name: &str| head.iter().position(|h| h == name).unwrap();
    let (cy, cxy, cyy) = (col("y_mid"), col("tau_xy"), col("sigma_yy"));
    let lo = summary["dense_region"][0].as_f64().unwrap();
    let hi = summary["dense_region"][1].as_f64().unwrap();
    let (mut txy, mut syy) = (0.0, 0.0);
    for l in lines {
        let v: Vec<f64> = l
            .split(',')
            .map(|x| x.trim().parse().unwrap_or(f64::NAN))
            .collect();
        if v[cy] >= lo && v[cy] <= hi {
            txy += v[cxy].abs();
            syy += v[cyy];
        }
    }
    println!(
        "dense region {lo:.2}..{hi:.2}: |tau_xy|/sigma_yy = {:.4}",
        txy / syy
    );
    assert!(
        (txy / syy / beta.tan() - 1.0).abs() < 0.03,
        "|tau_xy|/sigma_yy {} vs tan beta",
        txy / syy
    );
    // mu = |tau_xy|/P with P = tr(sigma)/3 is larger by the normal-stress differences (~3 %)
    assert!(
        (mu / beta.tan() - 1.0).abs() < 0.05,
        "bulk mu {mu} vs tan beta {}",
        beta.tan()
    );
}
