//! The contact loop's explicit vector code (AVX-512 distance pass, vector lanes of the law) and
//! its scalar fallback give bit-identical trajectories, so a run is the same on a CPU with or
//! without those instructions. A process of its own: the switch is process-wide.

use crate::common::*;
use granflow::engine::contact::lanes::{force_scalar, Isa};
use granflow::engine::solver::Solver;

fn mixed_solver() -> Solver {
    let mut a = sphere_species("s", 1.0);
    a.count = 150;
    let mut b = dumbbell_species("d", 0.86, 1.4);
    b.count = 100;
    let mut cfg = empty_config(vec![a, b], 7.0);
    cfg.chute.angle_deg = 24.0;
    cfg.neighbor.sort_every = 2;
    cfg.run.checkpoint_every = 0;
    let sys = granflow::setup::chute::build_system(&cfg).unwrap();
    let mut s = Solver::new(cfg, sys).unwrap();
    // every step on every thread of the pool (the threaded pass is under test too)
    let pool = rayon::current_num_threads();
    s.set_block_chooser(granflow::engine::blocks::BlockChooser::whole_pool(pool));
    s
}

/// 4000 steps, plain and fused, on `threads` threads; the final state's bytes.
fn trajectory(threads: usize) -> Vec<u8> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(|| {
            let mut s = mixed_solver();
            for k in 0..4000 {
                if k % 7 == 0 {
                    s.step().unwrap();
                } else {
                    s.step_fused().unwrap();
                }
            }
            s.step().unwrap();
            assert!(s.st.nlist.builds > 3);
            granflow::setup::checkpoint::state_bytes(&s.st)
        })
}

#[test]
fn vector_and_scalar_contact_loops_give_the_same_bits() {
    println!("vector code here: {:?}", Isa::detect());
    for threads in [1, 2] {
        force_scalar(false);
        let vector = trajectory(threads);
        force_scalar(true);
        assert_eq!(Isa::detect(), Isa::Baseline);
        let scalar = trajectory(threads);
        force_scalar(false);
        assert!(
            vector == scalar,
            "{threads} threads: the trajectories differ"
        );
    }
}
