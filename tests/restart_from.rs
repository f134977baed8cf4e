//! `init.mode = "checkpoint"`: a new run from the state another run saved, at a new angle (as
//! LAMMPS's `read_restart` with new fixes), on the default bumpy chute.

use granflow::config::{Config, InitMode, SpeciesConfig};
use granflow::engine::solver::Solver;
use granflow::runner::run::{
    make_solver, prepare_out, run_solver, NoObserver, RunError, RunOptions, StepObserver,
};
use std::path::Path;

/// The mixture of the other tests (150 spheres and 100 dumbbells on the default bumpy base,
/// 6 × 6 box, 24°; not the built-in default, so that the species and the box taken from the
/// checkpoint are not the defaults), 5 time units into `out` (the lattice has fallen onto the
/// base: the bodies touch and hold springs); its configuration.
fn source_run(dir: &Path, out: &Path) -> Config {
    let mut cfg = super::common::small_mixture(dir, 5.0);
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
    // the saved velocities, not new ones: the start adds only the half kick of its first
    // forces, about g sin β dt / 2 per unit mass
    let p_saved: f64 = saved
        .sys
        .bodies
        .species
        .iter()
        .zip(&saved.sys.bodies.v)
        .filter(|(sp, _)| (**sp as usize) < saved.sys.species.len() - 1)
        .map(|(sp, v)| saved.sys.species[*sp as usize].mass * v[0])
        .sum();
    assert!(p_saved.abs() > 1.0, "the source flows: {p_saved}");
    assert!(
        (p30 - p_saved).abs() < 1e-3 * p_saved.abs(),
        "{p30} against the saved {p_saved}"
    );
    // the springs are the saved ones: as many, of the same total length to 5 % (the first
    // force evaluation projects each onto its contact's current tangent plane, as the study's
    // stages do)
    let springs = |h: &[[f64; 3]]| {
        let live: Vec<f64> = h
            .iter()
            .filter(|s| **s != [0.0; 3])
            .map(|s| (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt())
            .collect();
        (live.len(), live.iter().sum::<f64>())
    };
    let (n_carried, len_carried) = springs(&s30.st.history.shear);
    let (n_saved, len_saved) = springs(&saved.history.shear);
    assert!(n_carried > 50, "{n_carried} springs");
    assert_eq!(n_carried, n_saved);
    assert!(
        (len_carried - len_saved).abs() < 0.05 * len_saved,
        "{len_carried} against {len_saved}"
    );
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
    assert!(
        e.contains("chute.lx") && e.contains("the checkpoint's, 6 "),
        "{e}"
    );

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

    let mut thicker = from_checkpoint(&src, 24.0, 1.0);
    thicker.chute.base_thickness = 2.0;
    let e = err(thicker);
    assert!(e.contains("chute.base_thickness"), "{e}");

    // a checkpoint named without the mode is not silently ignored
    let mut lattice = super::common::small_mixture(dir.path(), 1.0);
    lattice.init.checkpoint = src.display().to_string();
    let e = lattice
        .validate()
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        e.contains("init.checkpoint") && e.contains("init.mode"),
        "{e}"
    );

    // through the CLI: bad input, exit code 3, the field named, no backtrace
    let mut other = from_checkpoint(&src, 24.0, 1.0);
    other.chute.lz = 7.0;
    let file = dir.path().join("other.toml");
    std::fs::write(&file, other.to_toml()).unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_granflow"))
        .arg("check")
        .arg(&file)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(3), "{stderr}");
    assert!(
        stderr.contains("chute.lz") && !stderr.contains("backtrace"),
        "{stderr}"
    );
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

/// An observer that fails after step `at`, as a crash would.
struct FailAt(u64);

impl StepObserver for FailAt {
    fn after_step(&mut self, solver: &Solver) -> Result<(), RunError> {
        if solver.step_count() == self.0 {
            return Err(RunError::Stream("crash for the test".into()));
        }
        Ok(())
    }
}

/// A checkpoint start checkpoints and resumes as any run: interrupted at step 50 (its last
/// checkpoint at 40) and resumed, it ends with the uninterrupted run's bits; killed at its
/// step 0 it is made again from its source, and refused once the source holds another state.
#[test]
fn a_checkpoint_start_resumes_to_the_uninterrupted_bits() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("source");
    source_run(dir.path(), &src);
    let mut cfg = from_checkpoint(&src, 26.0, 0.01);
    cfg.run.checkpoint_every = 20;
    let state_of = |out: &Path| {
        let (_, st) = granflow::setup::checkpoint::load(&out.join("checkpoint")).unwrap();
        granflow::setup::checkpoint::state_bytes(&st)
    };
    let whole = dir.path().join("whole");
    run(&cfg, &whole);

    let cut = dir.path().join("cut");
    let opts = RunOptions {
        out: cut.clone(),
        ..Default::default()
    };
    prepare_out(&cut, false).unwrap();
    let mut solver = make_solver(Some(cfg.clone()), &opts).unwrap();
    assert!(run_solver(&mut solver, &opts, &mut FailAt(50)).is_err());
    let resume = RunOptions {
        out: cut.clone(),
        resume: true,
        ..Default::default()
    };
    let mut solver = make_solver(None, &resume).unwrap();
    assert!(solver.step_count() > 0 && solver.step_count() < 100);
    run_solver(&mut solver, &resume, &mut NoObserver).unwrap();
    assert_eq!(state_of(&cut), state_of(&whole));

    // killed right after its first checkpoint (step 0)
    let zero = dir.path().join("zero");
    prepare_out(&zero, false).unwrap();
    let first = make_solver(Some(cfg.clone()), &opts).unwrap();
    std::fs::write(zero.join("config.toml"), first.cfg().to_toml()).unwrap();
    granflow::setup::checkpoint::save(&zero.join("checkpoint"), first.cfg(), &first.st).unwrap();
    let at_zero = RunOptions {
        out: zero.clone(),
        resume: true,
        ..Default::default()
    };
    let mut solver = make_solver(None, &at_zero).unwrap();
    run_solver(&mut solver, &at_zero, &mut NoObserver).unwrap();
    assert_eq!(state_of(&zero), state_of(&whole));

    // the source went on: a run killed at its step 0 is not made again from another state
    let zero2 = dir.path().join("zero2");
    prepare_out(&zero2, false).unwrap();
    std::fs::write(zero2.join("config.toml"), first.cfg().to_toml()).unwrap();
    granflow::setup::checkpoint::save(&zero2.join("checkpoint"), first.cfg(), &first.st).unwrap();
    let mut later = first;
    later.step().unwrap();
    let (src_cfg, _) = granflow::setup::checkpoint::load(&src.join("checkpoint")).unwrap();
    granflow::setup::checkpoint::save(&src.join("checkpoint"), &src_cfg, &later.st).unwrap();
    let e = make_solver(
        None,
        &RunOptions {
            out: zero2,
            resume: true,
            ..Default::default()
        },
    )
    .err()
    .map(|e| e.to_string())
    .unwrap_or_default();
    assert!(e.contains("no longer holds the state"), "{e}");
}
