//! The measurement consumers on real runs: online and replayed analyses are identical; a static
//! column's stresses equal the overburden; a steady chute's μ equals tan β in the bulk.

use crate::common;

use granflow::config::{BaseKind, Config, SpeciesConfig};
use granflow::runner::publish::{replay_consumers, run_consumers, FramePublisher};
use granflow::runner::run::{make_solver, prepare_out, run_solver, RunOptions};
use std::collections::BTreeMap;
use std::path::Path;

fn run(cfg: &Config, out: &Path) {
    let opts = RunOptions {
        out: out.to_path_buf(),
        ..Default::default()
    };
    prepare_out(out, false).unwrap();
    let mut solver = make_solver(Some(cfg.clone()), &opts).unwrap();
    let mut publisher = FramePublisher::new(run_consumers(cfg, out, 0), cfg.run.sample_every)
        .with_contacts(cfg.record.contacts);
    run_solver(&mut solver, &opts, &mut publisher).unwrap();
}

/// Columns of a CSV with a `name [unit]` header line.
fn csv(path: &Path) -> BTreeMap<String, Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let names: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(|h| h.split(" [").next().unwrap().trim().to_string())
        .collect();
    let mut cols: BTreeMap<String, Vec<f64>> = names.iter().map(|n| (n.clone(), vec![])).collect();
    for l in lines {
        for (n, v) in names.iter().zip(l.split(',')) {
            cols.get_mut(n)
                .unwrap()
                .push(v.trim().parse().unwrap_or(f64::NAN));
        }
    }
    cols
}

#[test]
fn online_and_replayed_analyses_write_identical_files() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config::default();
    cfg.chute.base = BaseKind::Flat;
    cfg.chute.lx = 6.0;
    cfg.chute.lz = 6.0;
    cfg.species = vec![
        SpeciesConfig::sphere("A", 1.0, 80),
        SpeciesConfig::sphere("B", 1.1, 60),
    ];
    cfg.run.duration = 3.0;
    cfg.run.sample_every = 200;
    cfg.record.contacts = true;
    cfg.analysis.msd.sample_interval = 0.02;
    cfg.analysis.msd.max_lag_time = 1.0;
    cfg.analysis.msd.lag_window = (0.2, 1.0);
    let online = dir.path().join("online");
    run(&cfg, &online);
    let replayed = dir.path().join("replayed");
    std::fs::create_dir_all(&replayed).unwrap();
    granflow::record::replay(
        online.join("trajectory.mcap"),
        replay_consumers(&cfg, &replayed),
    )
    .unwrap();
    let mut names: Vec<_> = std::fs::read_dir(online.join("analysis"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    names.sort();
    assert!(names.len() >= 12, "too few analysis outputs: {names:?}");
    for n in names {
        let a = std::fs::read(online.join("analysis").join(&n)).unwrap();
        let b = std::fs::read(replayed.join("analysis").join(&n)).unwrap();
        assert!(
            a == b,
            "{n:?} differs between the online run and the replay"
        );
    }
}

#[test]
fn static_column_stresses_equal_the_overburden() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config::default();
    cfg.chute.lx = 8.0;
    cfg.chute.lz = 8.0;
    cfg.chute.angle_deg = 0.0;
    cfg.chute.base_cache = common::test_cache(dir.path());
    cfg.species = vec![SpeciesConfig::sphere("A", 1.0, 500)];
    cfg.run.duration = 14.0;
    cfg.run.sample_every = 200;
    cfg.record.enabled = false;
    cfg.record.contacts = true;
    cfg.analysis.averaging.t_start = 10.0;
    cfg.analysis.consumers.diffusivity = false;
    cfg.analysis.consumers.centroids = false;
    cfg.analysis.consumers.rotation = false;
    let out = dir.path().join("column");
    run(&cfg, &out);
    let p = csv(&out.join("analysis").join("profiles.csv"));
    let (y, phi, syy, pr) = (&p["y_mid"], &p["phi"], &p["sigma_yy"], &p["P"]);
    let rho = 6.0 / std::f64::consts::PI;
    // overburden W(y) = rho g ∫_y^h φ dy' at the slab centre: the slabs above plus half of this one
    let n = y.len();
    let mut checked = 0;
    for k in 0..n {
        let above: f64 = phi[k + 1..].iter().filter(|v| v.is_finite()).sum::<f64>() + 0.5 * phi[k];
        let w = rho * above;
        // every slab above the base surface (y_b ≈ 1.1), the lowest included: base contacts
        // count in full along their branch vectors; the loose top is excluded
        if y[k] < 1.0 || w < 0.25 * rho * phi.iter().filter(|v| v.is_finite()).sum::<f64>() {
            continue;
        }
        checked += 1;
        println!(
            "y {:.1}: sigma_yy/W {:.4}  P/W {:.4}",
            y[k],
            syy[k] / w,
            pr[k] / w
        );
        assert!(
            (syy[k] / w - 1.0).abs() < 0.02,
            "slab y = {}: sigma_yy {} vs overburden {w}",
            y[k],
            syy[k]
        );
        // P = tr σ/3 differs from σ_yy by the lateral stress ratio of a static pile (K < 1)
        assert!(
            pr[k] > 0.5 * w && pr[k] < 1.1 * w,
            "slab y = {}: P {} vs {w}",
            y[k],
            pr[k]
        );
    }
    assert!(checked >= 3, "too few bulk slabs checked ({checked})");
}
