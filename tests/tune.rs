//! `granflow tune` plumbing on a tiny chute (release mode, one thread): trial directories,
//! tune.json/tune.csv, and a resumed tune that reuses complete trials and reruns an incomplete one.

use crate::common;

use granflow::config::Config;
use granflow::study::tune::{self, StopReason, Target, TuneReport, TuneSettings};

fn small_chute(cache: &std::path::Path) -> Config {
    let mut cfg = Config::default();
    cfg.chute.lx = 6.0;
    cfg.chute.lz = 6.0;
    cfg.chute.base_cache = common::test_cache(cache);
    cfg.species[0].count = 150;
    cfg.run.sample_every = 200;
    cfg
}

#[test]
fn tune_writes_trials_and_resumes() {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        let root = tempfile::tempdir().unwrap();
        let base = small_chute(root.path());
        let s = TuneSettings {
            target: Target::Mu,
            value: 0.5, // μ(22°) = 0.472, μ(28°) = 0.553 on this chute
            bracket: (22.0, 28.0),
            duration: 10.0,
            average_from: 5.0,
            tol: 1e-6,
            angle_tol: tune::ANGLE_TOL_DEG,
            max_runs: 3,
        };
        let out = root.path().join("tune");
        let mut seen = Vec::new();
        let r = tune::tune(&base, &s, &out, false, &mut |t| seen.push(t.clone())).unwrap();
        assert_eq!(r.runs, 3, "{r:?}");
        assert_eq!(r.stop, StopReason::MaxRuns);
        assert!(seen.iter().all(|t| !t.reused));
        for k in 1..=3 {
            let d = out.join(format!("trial-{k:02}"));
            assert!(d.join("analysis").join("profiles.json").exists());
            assert!(!d.join("trajectory.mcap").exists());
            assert!(!d.join("analysis").join("centroids.json").exists());
            let c = Config::from_file(&d.join("config.toml")).unwrap();
            assert_eq!(c.chute.angle_deg, r.trials[k - 1].angle_deg);
            assert_eq!(c.run.duration, 10.0);
        }
        let rep = TuneReport::read(&out).unwrap();
        assert_eq!(rep.result, r);
        assert_eq!(rep.settings, s);
        let csv = std::fs::read_to_string(out.join("tune.csv")).unwrap();
        assert_eq!(csv.lines().count(), 4);
        assert!(csv.starts_with("trial,angle [deg],mu [-]\n1,22,"));

        // An interrupted third trial: the resumed tune reuses 1 and 2 and reruns 3, identically.
        std::fs::remove_file(out.join("trial-03").join("status.json")).unwrap();
        let mut again = Vec::new();
        let r2 = tune::tune(&base, &s, &out, false, &mut |t| again.push(t.reused)).unwrap();
        assert_eq!(again, vec![true, true, false]);
        assert_eq!(r2, r);

        // A non-empty directory that is no tune is refused.
        std::fs::write(root.path().join("other.txt"), "x").unwrap();
        assert!(tune::tune(&base, &s, root.path(), false, &mut |_| {}).is_err());
    });
}
