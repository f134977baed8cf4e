//! A resumed run may change its Verlet list (`granflow run --resume DIR --skin S --rebuild RULE`,
//! and `granflow study ... --skin S --rebuild RULE` for its stages), as LAMMPS may change
//! `neighbor` and `neigh_modify` after `read_restart`: from the checkpoint's step on the list has
//! the new settings, the springs are carried over, the change is noted in
//! `neighbor_changes.csv`, and later plain resumes keep it. On the default bumpy chute.

use crate::common;

use granflow::config::{Config, ListChoice, RebuildRule};
use granflow::engine::blocks::BlockChooser;
use granflow::engine::solver::SolverState;
use granflow::runner::run::{make_solver, prepare_out, run_solver, NoObserver, RunOptions};
use granflow::study::case::{run_study, Parts, StudyOptions};
use granflow::study::protocol::StageControl;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Steps of the source run before its interruption, and of the whole run.
const CUT: u64 = 50_000;
const TOTAL: u64 = 51_000;

fn exe() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_granflow"));
    c.env_remove("RUST_BACKTRACE");
    c
}

/// The default bumpy chute, 200 spheres in a 6 × 6 box, under the old list settings (skin
/// 0.2 d, LAMMPS's displacement test), interrupted at step [`CUT`] of [`TOTAL`] in `out`: the
/// spheres have fallen onto the base and hold springs.
fn interrupted_source(dir: &Path, out: &Path) -> Config {
    let mut cfg = Config::default();
    cfg.chute.lx = 6.0;
    cfg.chute.lz = 6.0;
    cfg.species[0].count = 200;
    cfg.run.duration = TOTAL as f64 * cfg.run.dt;
    cfg.record.enabled = false;
    cfg.neighbor.skin = 0.2;
    cfg.neighbor.rebuild = RebuildRule::Displacement;
    cfg.chute.base_cache = common::test_cache(dir);
    let opts = RunOptions {
        out: out.to_path_buf(),
        stop_after: Some(CUT),
        ..Default::default()
    };
    prepare_out(out, false).unwrap();
    let mut solver = make_solver(Some(cfg.clone()), &opts).unwrap();
    let s = run_solver(&mut solver, &opts, &mut NoObserver).unwrap();
    assert!(s.interrupted && s.final_step == CUT);
    cfg
}

/// A copy of the run directory `src` (files only) as `dst`.
fn copy_run(src: &Path, dst: &Path) -> PathBuf {
    std::fs::create_dir_all(dst.join("checkpoint")).unwrap();
    for sub in ["", "checkpoint"] {
        for e in std::fs::read_dir(src.join(sub)).unwrap() {
            let e = e.unwrap();
            if e.file_type().unwrap().is_file() && e.file_name() != ".granflow.lock" {
                std::fs::copy(e.path(), dst.join(sub).join(e.file_name())).unwrap();
            }
        }
    }
    dst.to_path_buf()
}

/// `granflow run --resume DIR` with `args`, to its end; its stderr.
fn resume(dir: &Path, args: &[&str]) -> String {
    let r = exe()
        .args(["run", "--resume"])
        .arg(dir)
        .args(args)
        .args(["--threads", "1", "--quiet"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&r.stderr).into_owned();
    assert!(r.status.success(), "{err}");
    err
}

fn state(dir: &Path) -> (Config, SolverState) {
    granflow::setup::checkpoint::load(&dir.join("checkpoint")).unwrap()
}

/// The data rows of `DIR/neighbor_changes.csv` (none without the file).
fn change_rows(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("neighbor_changes.csv"))
        .unwrap_or_default()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(str::to_string)
        .collect()
}

/// The largest distance between the same sphere (by id) in two states [d].
fn largest_shift(a: &SolverState, b: &SolverState) -> f64 {
    let at = |s: &SolverState| {
        let mut v = vec![[0.0; 3]; s.sys.n_spheres()];
        for (k, &id) in s.sys.spheres.id.iter().enumerate() {
            v[id as usize] = s.sys.spheres.pos[k].x;
        }
        v
    };
    let (pa, pb) = (at(a), at(b));
    pa.iter()
        .zip(&pb)
        .map(|(x, y)| {
            ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2) + (x[2] - y[2]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max)
}

fn same_bits(a: &SolverState, b: &SolverState) -> bool {
    postcard::to_allocvec(a).unwrap() == postcard::to_allocvec(b).unwrap()
}

#[test]
fn a_resumed_run_changes_its_list_and_keeps_the_change() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src");
    interrupted_source(dir.path(), &src);
    let (plain, changed) = (
        copy_run(&src, &dir.path().join("plain")),
        copy_run(&src, &dir.path().join("changed")),
    );
    resume(&plain, &[]);
    let log = resume(&changed, &["--skin", "0.1", "--rebuild", "flow"]);
    assert!(log.contains("the Verlet list has skin 0.1 d"), "{log}");

    // the change at the checkpoint's step, in the file and in the configuration that goes on
    assert_eq!(change_rows(&changed), ["50000,5,0.2,0.1,displacement,flow"]);
    assert!(change_rows(&plain).is_empty());
    let ((cp, sp), (cc, sc)) = (state(&plain), state(&changed));
    assert_eq!((sp.step, sc.step), (TOTAL, TOTAL));
    assert_eq!(
        (cp.neighbor.skin, cp.neighbor.rebuild),
        (0.2, RebuildRule::Displacement)
    );
    assert_eq!(
        (cc.neighbor.skin, cc.neighbor.rebuild),
        (0.1, RebuildRule::Flow)
    );
    assert_eq!(
        (sc.nlist.skin, sc.nlist.drift().rule),
        (0.1, RebuildRule::Flow)
    );
    let run_toml = std::fs::read_to_string(changed.join("config.toml")).unwrap();
    assert_eq!(Config::from_toml(&run_toml).unwrap(), cc);

    // the same physics: other bits, and the springs carried over (measured: the spheres part
    // by at most 2.3e-13 d over these 1 000 steps; with the springs zeroed at the change, by
    // 2.3e-3 d)
    assert!(!same_bits(&sp, &sc));
    let shift = largest_shift(&sp, &sc);
    assert!(shift > 0.0 && shift < 1e-9, "largest shift {shift:e} d");

    // the change on a pool of three threads, the contact pass alternating between one block
    // and three at every step (by its size the chooser would keep one), gives the same bits
    let three = copy_run(&src, &dir.path().join("three"));
    let opts = RunOptions {
        out: three.clone(),
        resume: true,
        list: ListChoice {
            skin: Some(0.1),
            rebuild: Some(RebuildRule::Flow),
        },
        ..Default::default()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    pool.install(|| {
        let mut solver = make_solver(None, &opts).unwrap();
        solver.set_block_chooser(BlockChooser::alternating(3));
        run_solver(&mut solver, &opts, &mut NoObserver).unwrap();
    });
    assert_eq!(change_rows(&three), change_rows(&changed));
    assert!(same_bits(&state(&three).1, &sc));

    // a plain resume keeps the new list, and asking for the list it has is no change: an
    // interruption after the change resumes to the uninterrupted change's bits
    let again = copy_run(&src, &dir.path().join("again"));
    let opts = RunOptions {
        out: again.clone(),
        resume: true,
        stop_after: Some(300),
        list: ListChoice {
            skin: Some(0.1),
            rebuild: Some(RebuildRule::Flow),
        },
        ..Default::default()
    };
    let mut solver = make_solver(None, &opts).unwrap();
    assert!(
        run_solver(&mut solver, &opts, &mut NoObserver)
            .unwrap()
            .interrupted
    );
    resume(&again, &["--skin", "0.1"]);
    assert_eq!(change_rows(&again), change_rows(&changed));
    assert!(same_bits(&state(&again).1, &sc));

    // killed between the change's checkpoint and its config.toml: the old [neighbor] there is
    // not a refusal, and the run goes on with the checkpoint's list
    let window = copy_run(&src, &dir.path().join("window"));
    let old_toml = std::fs::read_to_string(window.join("config.toml")).unwrap();
    let opts = RunOptions {
        out: window.clone(),
        stop_after: Some(0),
        ..opts
    };
    let mut solver = make_solver(None, &opts).unwrap();
    run_solver(&mut solver, &opts, &mut NoObserver).unwrap();
    std::fs::write(window.join("config.toml"), &old_toml).unwrap();
    let log = resume(&window, &[]);
    assert!(log.contains("is the list's before its change"), "{log}");
    assert!(same_bits(&state(&window).1, &sc));

    // killed after the change's row, before its checkpoint: the same command makes the same
    // change, and its row is not repeated
    let row_only = copy_run(&src, &dir.path().join("row-only"));
    std::fs::copy(
        changed.join("neighbor_changes.csv"),
        row_only.join("neighbor_changes.csv"),
    )
    .unwrap();
    resume(&row_only, &["--skin", "0.1", "--rebuild", "flow"]);
    assert_eq!(change_rows(&row_only), change_rows(&changed));
    assert!(same_bits(&state(&row_only).1, &sc));

    // a [neighbor] edited by hand, with no change recorded, is refused as any other edit
    let edited = copy_run(&src, &dir.path().join("edited"));
    let toml = edited.join("config.toml");
    let text = std::fs::read_to_string(&toml).unwrap();
    std::fs::write(&toml, text.replace("skin = 0.2", "skin = 0.1")).unwrap();
    let r = exe()
        .args(["run", "--resume"])
        .arg(&edited)
        .output()
        .unwrap();
    assert_eq!(r.status.code(), Some(3));
    let msg = String::from_utf8_lossy(&r.stderr);
    assert!(msg.contains("differs from checkpoint/config.toml"), "{msg}");
}

/// The names of the files in `dir` and its `checkpoint/`, with their contents.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v = Vec::new();
    for sub in ["", "checkpoint"] {
        for e in std::fs::read_dir(dir.join(sub)).unwrap() {
            let e = e.unwrap();
            if e.file_type().unwrap().is_file() && e.file_name() != ".granflow.lock" {
                let name = format!("{sub}/{}", e.file_name().to_string_lossy());
                v.push((name, std::fs::read(e.path()).unwrap()));
            }
        }
    }
    v.sort();
    v
}

#[test]
fn a_bad_skin_is_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src");
    interrupted_source(dir.path(), &src);
    let before = files(&src);
    // out of neighbor.skin's range, and a skin the 6 x 6 box cannot hold (L >= 3 (d + skin))
    for (skin, names) in [
        ("20", ["neighbor.skin", "(0, 10] d"]),
        ("2", ["chute.lx", "skin"]),
    ] {
        let r = exe()
            .args(["run", "--resume"])
            .arg(&src)
            .args(["--skin", skin, "--threads", "1", "--quiet"])
            .output()
            .unwrap();
        assert_eq!(r.status.code(), Some(3), "bad input");
        let msg = String::from_utf8_lossy(&r.stderr);
        assert!(names.iter().all(|n| msg.contains(n)), "{msg}");
        assert!(files(&src) == before, "nothing written");
    }
    // a study names the stage and the field, once
    let r = exe()
        .current_dir(dir.path())
        .args([
            "study", "SS4", "--scale", "0.3", "--only", "dynamics", "--skin", "2",
        ])
        .args(["--out", "study", "--threads", "1", "--quiet"])
        .output()
        .unwrap();
    assert_eq!(r.status.code(), Some(3), "bad input");
    let msg = String::from_utf8_lossy(&r.stderr);
    assert!(msg.contains("stage graded-dynamics"), "{msg}");
    assert_eq!(msg.matches("chute.lx").count(), 1, "{msg}");
}

#[test]
fn a_new_run_takes_the_skin_and_rule_it_is_given() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = Config::default();
    cfg.run.duration = 0.01;
    cfg.record.enabled = false;
    cfg.chute.base_cache = common::test_cache(dir.path());
    let path = common::write_config(dir.path(), &cfg);
    let out = dir.path().join("new");
    let r = exe()
        .args(["run", "--config"])
        .arg(&path)
        .args(["--skin", "0.15", "--rebuild", "displacement", "--out"])
        .arg(&out)
        .args(["--threads", "1", "--quiet"])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let (c, s) = state(&out);
    assert_eq!(
        (c.neighbor.skin, c.neighbor.rebuild),
        (0.15, RebuildRule::Displacement)
    );
    assert_eq!(
        (s.nlist.skin, s.nlist.drift().rule),
        (0.15, RebuildRule::Displacement)
    );
    assert!(
        change_rows(&out).is_empty(),
        "a new run has no change to note"
    );
}

/// The tiny SS4 study of `tests/study.rs`, its graded run only (60 000 steps).
fn graded_only(out: &Path) -> StudyOptions {
    let mut o = crate::study::tiny(out);
    o.parts = Parts {
        steady: false,
        dynamics: true,
    };
    o
}

#[test]
fn a_study_resumed_with_a_new_skin_changes_its_running_stage() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s");
    let stop = StageControl {
        stop_after: Some(20_000),
        ..Default::default()
    };
    assert!(run_study(&graded_only(&out), &stop).is_err(), "interrupted");
    let stage = out.join("graded/01-graded-dynamics");
    let (c0, s0) = state(&stage);
    assert_eq!((s0.step, c0.neighbor.skin), (20_000, 0.1));
    let list = ListChoice {
        skin: Some(0.15),
        rebuild: None,
    };
    let changed = StageControl {
        list,
        stop_after: Some(5_000),
        ..Default::default()
    };
    assert!(
        run_study(&graded_only(&out), &changed).is_err(),
        "interrupted"
    );
    assert_eq!(change_rows(&stage), ["20000,2,0.1,0.15,flow,flow"]);
    // resumed again without it: the stage keeps its new skin to the end
    run_study(&graded_only(&out), &StageControl::default()).unwrap();
    let (c, s) = state(&stage);
    assert_eq!(
        (s.step, c.neighbor.skin, s.nlist.skin),
        (60_000, 0.15, 0.15)
    );
    assert_eq!(change_rows(&stage).len(), 1);
}
