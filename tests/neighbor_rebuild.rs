//! The Verlet list's flow rule (`neighbor.rebuild = "flow"`, the default; `engine::rebuild`):
//! on a flowing chute with the default bumpy base the list holds every touching pair at every
//! step, and it is rebuilt far less often than under LAMMPS's displacement test at the same skin.

use granflow::config::RebuildRule;
use granflow::engine::solver::Solver;
use granflow::support::vec3;

/// EV2's graded run at full depth (10 × 10, default bumpy base, 2 940 bodies, t = 10 911.0): a
/// copy of the checkpoint carried in `examples/longruns/EV2-full` at 07:27 UTC on 2026-12-25
/// (format 2), kept here so that the test does not move with the carry. A dense flow down the chute, which the
/// lattice start of a small test system does not reach in affordable time (there the layer
/// falls and bounces, and both rules rebuild alike). Continued under `rule` at the default skin
/// 0.1 (its list rebuilt at once).
fn flowing(rule: RebuildRule) -> Solver {
    let dir = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/ev2-graded-state.bin.zst"
    );
    let bytes = zstd::decode_all(std::fs::File::open(dir).unwrap()).unwrap();
    let (mut cfg, st) =
        granflow::setup::checkpoint::decode(std::path::Path::new(dir), &bytes).unwrap();
    cfg.neighbor.rebuild = rule;
    cfg.neighbor.skin = 0.1; // the state's own configuration has the old default, 0.2
    let mut s = Solver::continue_with(cfg, st).unwrap();
    assert_eq!(
        s.st.nlist.skin, 0.1,
        "a continued state takes the configuration's skin"
    );
    assert_eq!(s.st.nlist.drift().rule, rule);
    s.step().unwrap();
    s
}

/// Every touching pair of the synchronised state is listed with the image that touches, and
/// the closest unlisted pair's gap |r| − (R_i + R_j) [d] (positive when the list is exact).
fn closest_unlisted_gap(s: &Solver) -> f64 {
    let sp = &s.sys().spheres;
    let bx = &s.sys().sim_box;
    let nl = &s.st.nlist;
    let mut closest = f64::INFINITY;
    for i in 0..sp.pos.len() {
        for j in i + 1..sp.pos.len() {
            let both_frozen = sp.kin[i].frozen != 0 && sp.kin[j].frozen != 0;
            if sp.body[i] == sp.body[j] || both_frozen {
                continue;
            }
            let d = vec3::sub(sp.pos[i].x, sp.pos[j].x);
            let r = vec3::norm(vec3::sub(d, bx.min_image_shift(d)));
            let gap = r - (sp.pos[i].r + sp.pos[j].r);
            match nl.find(i, j) {
                Some(k) => {
                    let listed = vec3::norm(vec3::sub(d, nl.shift(k)));
                    assert!(
                        gap >= 0.0 || (listed - r).abs() < 1e-9,
                        "pair ({i}, {j}) touches (gap {gap:.3e}) at another image than listed"
                    );
                }
                None => closest = closest.min(gap),
            }
        }
    }
    closest
}

/// The list stays exact on the flowing chute under the flow rule, fused steps and all: at every
/// 50th step (synchronised), every pair is checked, and no touching pair is missing. (Were the shear term or the frozen spheres' drift left out of
/// the bound, or a pass to measure from the plain build positions, pairs would close the skin
/// unseen.)
#[test]
fn the_flow_rule_keeps_every_touching_pair_listed() {
    let mut s = flowing(RebuildRule::Flow);
    let builds0 = s.st.nlist.builds;
    let mut closest = f64::INFINITY;
    for _ in 0..60 {
        for _ in 0..49 {
            s.step_fused().unwrap();
        }
        s.step().unwrap();
        closest = closest.min(closest_unlisted_gap(&s));
    }
    let builds = s.st.nlist.builds - builds0;
    eprintln!("flow rule: {builds} builds in 3 000 steps; closest unlisted gap {closest:.4} d");
    assert!(closest > 0.0, "an unlisted pair touched (gap {closest})");
    assert!(
        builds >= 2,
        "the list was rebuilt {builds} times: no flow to test"
    );
}

/// On the same flowing state and skin, the flow rule rebuilds at most half as often as the
/// displacement test (its whole point; 3–5 times less on the carried full-depth states).
#[test]
fn the_flow_rule_rebuilds_far_less_often_than_the_displacement_test() {
    let count = |rule| {
        let mut s = flowing(rule);
        let b0 = s.st.nlist.builds;
        for _ in 0..3_000 {
            s.step_fused().unwrap();
        }
        s.step().unwrap();
        s.st.nlist.builds - b0
    };
    let (flow, disp) = (count(RebuildRule::Flow), count(RebuildRule::Displacement));
    eprintln!("3 000 steps: {flow} builds (flow rule) against {disp} (displacement test)");
    assert!(
        disp >= 10,
        "only {disp} displacement rebuilds: the layer hardly flows"
    );
    assert!(2 * flow <= disp, "{flow} flow-rule builds against {disp}");
}

/// The near pairs (`engine::contact::near`): on the flowing chute the fused passes test only the
/// listed pairs whose gap at the build the list may have closed since (about two thirds of
/// them), under either rule, and the trajectory is the same bit for bit as with every pair
/// tested, on one block and on two, with synchronised steps (every pair, the list's own flags)
/// between the fused ones. Were a pair that can touch left out, or a flag or spring of a skipped
/// pair lost (the near pairs' flags not given back before a synchronised step), the bits would
/// part within a few steps.
#[test]
fn the_near_pairs_keep_the_bits_and_skip_the_wide_gaps() {
    let run = |rule, all_pairs: bool, threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let mut s = flowing(rule);
                s.set_all_pairs(all_pairs);
                s.set_block_chooser(granflow::engine::blocks::BlockChooser::whole_pool(threads));
                // synchronised steps (the passes over every pair, with the list's own flags)
                // now and then, as at a study's output steps, some keeping per-pair forces
                for k in 1..=1_500 {
                    if k % 97 == 0 {
                        s.keep_pair_forces = k % 2 == 0;
                        s.step().unwrap();
                    } else {
                        s.step_fused().unwrap();
                    }
                }
                s.step().unwrap();
                let t = s.timers;
                let share = t.pairs_tested as f64 / t.pairs_listed as f64;
                (granflow::setup::checkpoint::state_bytes(&s.st), share)
            })
    };
    for rule in [RebuildRule::Flow, RebuildRule::Displacement] {
        let (all, share_all) = run(rule, true, 1);
        assert_eq!(share_all, 1.0);
        for threads in [1, 2] {
            let (near, share) = run(rule, false, threads);
            eprintln!("{rule:?}, {threads} thread(s): {share:.3} of the listed pairs tested");
            assert!(near == all, "{rule:?}, {threads} thread(s): other bits");
            assert!(share < 0.85, "{rule:?}: {share} of the pairs tested");
        }
    }
}
