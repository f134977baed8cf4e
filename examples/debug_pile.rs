use granflow::config::*;
fn main() {
    let mut cfg = Config::default();
    cfg.chute.base = BaseKind::Flat;
    cfg.chute.angle_deg = 0.0;
    cfg.chute.lx = 7.0;
    cfg.chute.lz = 7.0;
    cfg.species[0].count = 250;
    let sys = granflow::chute::build_system(&cfg).unwrap();
    let mut s = granflow::solver::Solver::new(cfg, sys).unwrap();
    for k in 0..20 {
        for _ in 0..10000 {
            s.step().unwrap();
        }
        let nc = s.pair_force.iter().filter(|f| **f != [0.0; 3]).count();
        let nw = s.wall_force.iter().filter(|f| **f != [0.0; 3]).count();
        println!(
            "t={} contacts={} wall={} ke={:.3e} builds={} base={:?}",
            k + 1,
            nc,
            nw,
            s.sys().kinetic_energy(),
            s.st.nlist.builds,
            s.st.base_force
        );
    }
}
