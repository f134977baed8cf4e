//! The same config and seed give the same bits with 1 and 2 threads, and across a restart.

use crate::common::*;
use granflow::engine::blocks::BlockChooser;
use granflow::engine::solver::Solver;
use granflow::runner::run::{make_solver, run_solver, NoObserver, RunOptions};

fn mixed_chute() -> granflow::config::Config {
    let mut a = sphere_species("s", 1.0);
    a.count = 150;
    let mut b = dumbbell_species("d", 0.86, 1.4);
    b.count = 100;
    let mut cfg = empty_config(vec![a, b], 7.0);
    cfg.chute.gravity = 1.0;
    cfg.chute.angle_deg = 24.0;
    cfg.chute.wall = true;
    cfg.neighbor.sort_every = 2;
    cfg.run.duration = 6.0;
    cfg.run.checkpoint_every = 0;
    cfg
}

fn state_bytes(s: &Solver) -> Vec<u8> {
    granflow::setup::checkpoint::state_bytes(&s.st)
}

/// The mixed chute's solver at t = 0, its contact pass on every thread of the current pool at
/// every step (by its size the chooser would run it on one block but for probes, and these
/// tests are about the threaded pass).
fn mixed_solver() -> Solver {
    let cfg = mixed_chute();
    let sys = granflow::setup::chute::build_system(&cfg).unwrap();
    let mut s = Solver::new(cfg, sys).unwrap();
    s.set_block_chooser(BlockChooser::whole_pool(rayon::current_num_threads()));
    s
}

/// `f` on a rayon pool of `n` threads.
fn with_threads<R: Send>(n: usize, f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
        .install(f)
}

fn run_with_threads(n: usize, steps: u64) -> Vec<u8> {
    with_threads(n, || {
        let mut s = mixed_solver();
        run(&mut s, steps);
        assert!(
            s.st.nlist.builds > 3,
            "the test must cross neighbour rebuilds and sorts"
        );
        state_bytes(&s)
    })
}

#[test]
fn one_and_two_threads_give_identical_bits() {
    let a = run_with_threads(1, 15000);
    let b = run_with_threads(2, 15000);
    assert!(a == b, "trajectories differ between 1 and 2 threads");
}

#[test]
fn restart_continues_bit_identically() {
    let dir = tempfile::tempdir().unwrap();
    let straight = dir.path().join("straight");
    let split = dir.path().join("split");
    let mut cfg = mixed_chute();
    cfg.chute.angle_deg = 5.0; // a settling pile: many lasting contacts at the stop
                               // the uninterrupted run
    let opts = RunOptions {
        out: straight.clone(),
        ..Default::default()
    };
    granflow::runner::run::prepare_out(&opts.out, false).unwrap();
    let mut s1 = make_solver(Some(cfg.clone()), &opts).unwrap();
    run_solver(&mut s1, &opts, &mut NoObserver).unwrap();
    // stopped after 50021 steps (mid-contact: many contacts are open), then resumed
    let opts = RunOptions {
        out: split.clone(),
        stop_after: Some(50021),
        ..Default::default()
    };
    granflow::runner::run::prepare_out(&opts.out, false).unwrap();
    let mut s2 = make_solver(Some(cfg.clone()), &opts).unwrap();
    let sum = run_solver(&mut s2, &opts, &mut NoObserver).unwrap();
    assert!(sum.interrupted);
    let open = s2
        .st
        .history
        .shear
        .iter()
        .filter(|s| **s != [0.0; 3])
        .count()
        + s2.st
            .sys
            .spheres
            .wall_shear
            .iter()
            .filter(|s| **s != [0.0; 3])
            .count();
    assert!(
        open > 10,
        "the stop must fall in the middle of contacts ({open} open)"
    );
    drop(s2);
    let opts = RunOptions {
        out: split.clone(),
        resume: true,
        ..Default::default()
    };
    let mut s3 = make_solver(None, &opts).unwrap();
    assert_eq!(s3.step_count(), 50021);
    run_solver(&mut s3, &opts, &mut NoObserver).unwrap();
    assert_eq!(s1.step_count(), s3.step_count());
    assert!(state_bytes(&s1) == state_bytes(&s3), "resumed run differs");
    // and the thermo log continues where it stopped
    let a = std::fs::read_to_string(straight.join("energy.csv")).unwrap();
    let b = std::fs::read_to_string(split.join("energy.csv")).unwrap();
    assert_eq!(a, b);
}

#[test]
fn fused_steps_give_the_same_bits_as_plain_steps() {
    for threads in [1, 2] {
        let (a, b) = with_threads(threads, || {
            let mut a = mixed_solver();
            let mut b = mixed_solver();
            run(&mut a, 12000);
            for k in 0..12000 {
                if k % 1000 == 999 {
                    b.step().unwrap();
                    assert!(b.is_synced());
                } else {
                    b.step_fused().unwrap();
                }
            }
            (state_bytes(&a), state_bytes(&b))
        });
        assert!(
            a == b,
            "fused stepping changed the trajectory ({threads} threads)"
        );
    }
}

/// The fused pass runs on a worker team of one member per thread: 1, 2 and 3 members (three
/// blocks, whose bounds must not split a dumbbell) give the same bits.
#[test]
fn fused_steps_agree_for_one_two_and_three_threads() {
    let states: Vec<Vec<u8>> = [1, 2, 3]
        .iter()
        .map(|&threads| {
            with_threads(threads, || {
                let mut s = mixed_solver();
                for _ in 0..8000 {
                    s.step_fused().unwrap();
                }
                s.step().unwrap();
                assert!(s.st.nlist.builds > 3);
                state_bytes(&s)
            })
        })
        .collect();
    assert!(states[0] == states[1], "1 and 2 threads differ");
    assert!(states[0] == states[2], "1 and 3 threads differ");
}

/// The contact pass may change its block count at any step ([`BlockChooser`], one block
/// where another job holds a core or the system is small): a run that alternates one and three
/// blocks at every step has the bits of a run on one thread.
#[test]
fn switching_the_block_count_at_every_step_keeps_the_bits() {
    // plain steps (the separate passes), then fused ones (the one-pass kernel)
    let steps = |threads: usize, alternate: bool| {
        with_threads(threads, || {
            let mut s = mixed_solver();
            if alternate {
                s.set_block_chooser(BlockChooser::alternating(threads));
            }
            run(&mut s, 4000);
            for _ in 0..6000 {
                s.step_fused().unwrap();
            }
            s.step().unwrap();
            assert!(
                s.st.nlist.builds > 6,
                "the test must cross several rebuilds"
            );
            state_bytes(&s)
        })
    };
    assert!(
        steps(1, false) == steps(3, true),
        "switching block counts changed the trajectory"
    );
}

/// The block cut of the threaded pass: no body split; before `split` no row names a later
/// block, and row `split` does; `cross` lists exactly the spheres with a partner in an earlier
/// block; a plan made after timing a slow first block gives that block fewer pairs.
#[test]
fn block_plan_splits_and_cross_lists_match_the_list() {
    use granflow::engine::contact::kernel::BlockPlan;
    // the falling lattice at step 200 with a skin of 0.2 d: listed pairs along the whole sphere
    // range (with the default 0.1 the first rows have none yet, and the cut gives block 0 no
    // sphere)
    let mut cfg = mixed_chute();
    cfg.neighbor.skin = 0.2;
    let sys = granflow::setup::chute::build_system(&cfg).unwrap();
    let mut s = Solver::new(cfg, sys).unwrap();
    s.set_block_chooser(BlockChooser::whole_pool(rayon::current_num_threads()));
    run(&mut s, 200);
    s.sync_bodies();
    let nl = &s.st.nlist;
    let body = &s.st.sys.spheres.body;
    let n = body.len();
    let row = |i: usize| nl.row_start()[i] as usize..nl.row_start()[i + 1] as usize;
    for blocks in [2usize, 3] {
        let plan = BlockPlan::new(nl, n, blocks, Some(body), None);
        assert_eq!(plan.bounds().len(), blocks + 1);
        for b in 0..blocks {
            let (lo, hi) = (plan.bounds()[b], plan.bounds()[b + 1]);
            assert!(lo < hi, "empty block {b}: {:?}", plan.bounds());
            assert!(
                lo == 0 || body[lo] != body[lo - 1],
                "block {b} splits a body"
            );
            let later = |i: usize| row(i).any(|k| nl.pair_j()[k] as usize >= hi);
            let split = plan.split()[b];
            assert!((lo..split).all(|i| !later(i)));
            assert!(split == hi || later(split));
            let cross: Vec<u32> = (lo..hi)
                .filter(|&j| (0..lo).any(|i| row(i).any(|k| nl.pair_j()[k] as usize == j)))
                .map(|j| j as u32)
                .collect();
            assert_eq!(plan.cross()[b], cross, "block {b}");
        }
        if blocks == 2 {
            assert!(
                plan.split()[0] < plan.bounds()[1],
                "some pair crosses the cut"
            );
            // block 0 measured three times slower per pair: it gets fewer pairs
            let pairs0 = nl.row_start()[plan.bounds()[1]] as u64;
            let pairs1 = nl.n_pairs() as u64 - pairs0;
            plan.add_busy(0, 3 * pairs0 * 100, 100);
            plan.add_busy(1, pairs1 * 100, 0);
            let next = BlockPlan::new(nl, n, blocks, Some(body), Some(&plan));
            assert!(
                next.bounds()[1] < plan.bounds()[1],
                "{:?} -> {:?}",
                plan.bounds(),
                next.bounds()
            );
            assert!(next.fits(nl, 2) && !next.fits(nl, 3));
        }
    }
}

/// The force loop reads the list's indices without bounds checks, so it trusts only a list it
/// built or validated: a deserialized list is unmarked, a damaged one fails validation, and a
/// step with an unvalidated list put into the solver's public state panics instead of reading
/// out of bounds.
#[test]
fn force_loop_trusts_only_lists_it_built_or_validated() {
    use granflow::engine::neighbor::NeighborList;
    let mut s = mixed_solver();
    run(&mut s, 50);
    let n = s.st.sys.n_spheres();
    assert_eq!(s.st.nlist.valid_for(), Some(n));
    let text = serde_json::to_string(&s.st.nlist).unwrap();
    let mut back: NeighborList = serde_json::from_str(&text).unwrap();
    assert_eq!(back.valid_for(), None, "a deserialized list is not trusted");
    assert!(back.validate(n) && back.valid_for() == Some(n));
    assert!(
        !back.clone().validate(n + 1),
        "validated for another sphere count"
    );
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["pair_j"][0] = serde_json::json!(n + 1000);
    let mut bad: NeighborList = serde_json::from_value(v).unwrap();
    assert!(!bad.validate(n), "a partner out of range passed validation");
    s.st.nlist = bad;
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| s.step()));
    assert!(r.is_err(), "a step ran with an unvalidated list");
}

/// A sphere whose state turns non-finite during fused steps stops the run with an error that
/// names its body, on one block and on two (the fused pass merges the spheres' displacements as
/// one maximum and names a non-finite sphere apart).
#[test]
fn a_non_finite_sphere_in_fused_steps_is_named() {
    for threads in [1, 2] {
        let (err, want) = with_threads(threads, || {
            let mut s = mixed_solver();
            for _ in 0..200 {
                s.step_fused().unwrap();
            }
            let sys = &s.st.sys;
            let k = (0..sys.n_spheres())
                .rev()
                .find(|&k| {
                    sys.species[sys.bodies.species[sys.spheres.body[k] as usize] as usize].spherical
                })
                .unwrap();
            let want = sys.bodies.id[sys.spheres.body[k] as usize];
            s.st.sys.spheres.kin[k].v[1] = f64::NAN;
            let err = (0..3).find_map(|_| s.step_fused().err());
            (err, want)
        });
        match err {
            Some(granflow::engine::solver::SolverError::NonFinite { body, .. }) => {
                assert_eq!(body, want, "{threads} threads")
            }
            other => panic!("{threads} threads: expected a non-finite error, got {other:?}"),
        }
    }
}
