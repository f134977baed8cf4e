//! `init.mode = "checkpoint"`: a new run from the state another run saved, at a new angle (as
//! LAMMPS's `read_restart` with new fixes), on the default bumpy chute.

use granflow::config::{Config, InitMode, SpeciesConfig};
use granflow::engine::solver::Solver;
use granflow::runner::run::{make_solver, prepare_out, run_solver, NoObserver, RunOptions};
use std::path::Path;

/// The mixture of the other tests (150 spheres and 100 dumbbells on the default bumpy base,
/// 6 × 6 box, 24°; not the built-in default, so that the species and the box taken from the
/// checkpoint are not the defaults), 0.3 time units into `out`; its configuration.
fn source_run(dir: &Path, out: &Path) -> Config {
    let mut cfg = super::common::small_mixture(dir, 0.3);
    cfg.record.enabled = false;
    run(&cfg, out);
    cfg
}

/// Run `cfg` to its end into `out`, with no consumers; the solver at the end.
fn run(cfg: &Config, out: &Path) -> Solver {
    let opts = RunOptions {
        out: out.to_path_buf(),
        ..Default::default()
    };
    prepare_out(out, false).unwrap();
    let mut solver = make_solver(Some(cfg.clone()), &opts).unwrap();
    run_solver(&mut solver, &opts, &mut NoObserver).unwrap();
    solver
}

/// A configuration that starts from the checkpoint of the run in `src` at `angle_deg`, for
/// `duration` time units, naming no species and no box.
fn from_checkpoint(src: &Path, angle_deg: f64, duration: f64) -> Config {
    let text = format!(
        "[run]\nduration = {duration}\n[chute]\nangle_deg = {angle_deg}\n[record]\nenabled = false\n\
         [init]\nmode = \"checkpoint\"\ncheckpoint = {:?}\n",
        src.display().to_string()
    );
    Config::from_toml(&text).unwrap()
}

/// The total x momentum of the mobile bodies [m √(gd)] and their mass [m].
fn momentum_x(s: &mut Solver) -> (f64, f64) {
    s.sync_bodies();
    let sys = s.sys();
    let base = (sys.species.len() - 1) as u16;
    let (mut p, mut m) = (0.0, 0.0);
    for (sp, v) in sys.bodies.species.iter().zip(&sys.bodies.v) {
        if *sp != base {
            let mass = sys.species[*sp as usize].mass;
            p += mass * v[0];
            m += mass;
        }
    }
    (p, m)
}

#[test]
fn a_run_from_a_checkpoint_starts_at_its_state_at_the_new_angle() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("source");
    let src_cfg = source_run(dir.path(), &src);
    let (_, saved) = granflow::setup::checkpoint::load(&src.join("checkpoint")).unwrap();
    assert!(saved.step > 0);

    // a run directory is named; the species, box and base are the checkpoint's
    let cfg = granflow::setup::restart::resolved(from_checkpoint(&src, 30.0, 0.001)).unwrap();
    assert_eq!(cfg.species, src_cfg.species);
    assert_eq!((cfg.chute.lx, cfg.chute.lz), (6.0, 6.0));
    assert_eq!(cfg.chute.angle_deg, 30.0);
    assert_eq!(cfg.init.mode, InitMode::Checkpoint);

    let steep = dir.path().join("steep");
    let opts = RunOptions {
        out: steep.clone(),
        ..Default::default()
    };
    prepare_out(&steep, false).unwrap();
    let mut s30 = make_solver(Some(cfg), &opts).unwrap();
    // the state is the saved one, the time counted from 0
    assert_eq!(s30.step_count(), 0);
    assert_eq!(s30.sys().bodies.x, saved.sys.bodies.x);
    assert_eq!(s30.sys().bodies.q, saved.sys.bodies.q);
    assert_eq!(s30.sys().bodies.id, saved.sys.bodies.id);

    // the same state at the source's own angle, to take the contacts out of the comparison
    let same_dir = dir.path().join("same");
    let same = RunOptions {
        out: same_dir.clone(),
        ..Default::default()
    };
    prepare_out(&same_dir, false).unwrap();
    let mut s24 = make_solver(Some(from_checkpoint(&src, 24.0, 0.001)), &same).unwrap();
    let (p30, m) = momentum_x(&mut s30);
    let (p24, _) = momentum_x(&mut s24);
    assert_eq!(p30, p24, "the same velocities at the start");
    // 10 steps: the base's reaction hardly differs yet, so the x momenta part by the extra
    // gravity impulse M g (sin 30° − sin 24°) t
    let steps = 10;
    for _ in 0..steps {
        s30.step().unwrap();
        s24.step().unwrap();
    }
    let t = steps as f64 * 1e-4;
    let want = m * (30f64.to_radians().sin() - 24f64.to_radians().sin()) * t;
    let (q30, _) = momentum_x(&mut s30);
    let (q24, _) = momentum_x(&mut s24);
    let got = (q30 - p30) - (q24 - p24);
    assert!(
        ((got - want) / want).abs() < 0.02,
        "x momentum parted by {got}, gravity alone {want}"
    );

    // and through the CLI's path: a whole run writes the merged configuration and its own
    // checkpoint, from which it resumes as any run
    let whole = dir.path().join("whole");
    let solver = run(&from_checkpoint(&src, 30.0, 0.01), &whole);
    assert_eq!(solver.step_count(), 100);
    let written = Config::from_file(&whole.join("config.toml")).unwrap();
    assert_eq!(written.species, src_cfg.species);
    assert_eq!(written.chute.angle_deg, 30.0);
    let (ck_cfg, ck) = granflow::setup::checkpoint::load(&whole.join("checkpoint")).unwrap();
    assert_eq!(ck.step, 100);
    assert_eq!(ck_cfg, written);
}

#[test]
fn a_checkpoint_start_names_the_field_it_refuses() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("source");
    source_run(dir.path(), &src);
    let err = |cfg: Config| {
        granflow::setup::restart::resolved(cfg)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default()
    };

    let mut other = from_checkpoint(&src, 24.0, 1.0);
    other.species = vec![SpeciesConfig::sphere("A", 1.0, 150)];
    let e = err(other);
    assert!(e.contains("[[species]]") && e.contains("B: 100"), "{e}");

    let mut wider = from_checkpoint(&src, 24.0, 1.0);
    wider.chute.lx = 12.0;
    let e = err(wider);
    assert!(e.contains("chute.lx") && e.contains("6 d"), "{e}");

    let e = err(from_checkpoint(&dir.path().join("nowhere"), 24.0, 1.0));
    assert!(
        e.contains("init.checkpoint") && e.contains("nowhere"),
        "{e}"
    );

    let mut unnamed = from_checkpoint(&src, 24.0, 1.0);
    unnamed.init.checkpoint.clear();
    let e = err(unnamed);
    assert!(e.contains("init.checkpoint"), "{e}");

    // the new run's own fields are still checked, by name
    let e = err(from_checkpoint(&src, 95.0, 1.0));
    assert!(e.contains("chute.angle_deg"), "{e}");
}

#[test]
fn a_sweep_of_angles_from_one_checkpoint_runs_each_from_its_state() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("source");
    let src_cfg = source_run(dir.path(), &src);
    std::fs::write(
        dir.path().join("from.toml"),
        from_checkpoint(&src, 24.0, 0.001).to_toml(),
    )
    .unwrap();
    let file = dir.path().join("angles.toml");
    std::fs::write(
        &file,
        "[sweep]\nname = \"angles\"\n[[run]]\nconfig = \"from.toml\"\nangle_deg = [23.0, 25.0]\n",
    )
    .unwrap();
    let sweep = granflow::study::sweep::Sweep::from_file(&file).unwrap();
    assert_eq!(sweep.jobs.len(), 2);
    let (_, saved) = granflow::setup::checkpoint::load(&src.join("checkpoint")).unwrap();
    for (job, angle) in sweep.jobs.iter().zip([23.0, 25.0]) {
        let granflow::study::sweep::JobKind::Run(cfg) = &job.kind else {
            panic!("{} is not a run", job.name);
        };
        assert_eq!(cfg.species, src_cfg.species, "{}", job.name);
        assert_eq!(cfg.chute.angle_deg, angle);
        let out = dir.path().join(&job.name);
        let solver = run(cfg, &out);
        assert_eq!(solver.step_count(), 10);
        assert_eq!(solver.sys().bodies.id, saved.sys.bodies.id);
    }
}
