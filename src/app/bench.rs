//! Benchmark decks: the very states LAMMPS was timed in (`tools/lammps/data/`, built into the
//! binary), with the peers' fixed γ_n, and a poured mixture (`ev2`), built once and cached.

pub use crate::config::ListChoice;
use crate::config::{BaseKind, Config, DampingMode, InitMode, SpeciesConfig};
use crate::engine::contact::kernel::TeamSeconds;
use crate::engine::solver::{Solver, SolverState};
use crate::runner::run::RunError;
use crate::setup::checkpoint;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The decks `granflow bench` knows.
pub const DECKS: &[&str] = &["spheres", "dumbbells", "ev2"];

/// Result of one benchmark (printed as one JSON line).
#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    pub deck: String,
    pub threads: usize,
    pub bodies: usize,
    pub spheres: usize,
    pub steps: u64,
    pub warmup: u64,
    pub wall_s: f64,
    pub body_steps_per_s: f64,
    pub sphere_steps_per_s: f64,
    /// Body-steps per second of the stepping alone, without [`BenchResult::finish_s`].
    pub steady_body_steps_per_s: f64,
    /// The deck repeated `tile` × `tile` times along x and z (1: as it is).
    pub tile: usize,
    /// Every sphere of the system, the frozen base's included.
    pub all_spheres: usize,
    /// The peak resident memory of the process [bytes] (0 where not known), and that over
    /// `all_spheres`.
    pub peak_rss_bytes: u64,
    pub bytes_per_sphere: f64,
    /// The share of the listed pairs that the fused passes' distance tests saw: the near pairs
    /// (`engine::contact::near`), all of them with `--all-pairs` (NaN without a fused pass).
    pub pairs_tested_share: f64,
    /// `neighbor_s` over `neighbor_builds` (NaN without a build).
    pub neighbor_s_per_build: f64,
    pub neighbor_s: f64,
    /// The contact pass; in fused steps it includes the plate contacts and every body's time
    /// step (one pass over memory).
    pub contacts_s: f64,
    /// The separate integration passes of synchronised (unfused) steps.
    pub integrate_s: f64,
    /// Bringing the bodies up to date with their spheres before a neighbour build or a
    /// synchronised step.
    pub sync_s: f64,
    /// The frame publisher's time on the solver's thread (building frames, thermo and contact
    /// records, handing them to the stream, and any wait for a full channel); 0 without
    /// `--record`.
    pub output_s: f64,
    /// After the last step: the consumers draining the stream and writing their files.
    pub finish_s: f64,
    /// Of `output_s`: the solver blocked on a full channel (a consumer behind).
    pub publish_wait_s: f64,
    /// The CPU time of the thread that ran the steps (the first worker) while stepping, and the
    /// times the kernel took its core away (involuntary context switches); `stepping − cpu` is
    /// the time it waited off the core. NaN and 0 where not known.
    pub solver_cpu_s: f64,
    pub solver_preemptions: u64,
    /// The rest of the stepping time (the loop itself, clocks).
    pub other_s: f64,
    /// What the stage timers cover.
    pub stages: String,
    pub neighbor_builds: u64,
    /// Timed fused steps whose contact pass ran on one block, and on every thread
    /// (`engine::blocks::BlockChooser`).
    pub steps_on_one_block: u64,
    pub steps_on_pool: u64,
    /// Of the steps on the pool: the threaded passes' wall time, and per block (team member)
    /// the time from the pass's start to its own (a helper taking up the job), its busy time,
    /// its wait for the later blocks to read their cross springs, and its wait at the end of
    /// the pass for the slowest block (`team_pass_s − start − busy − cross wait`) [s].
    pub team_pass_s: f64,
    pub block_start_s: Vec<f64>,
    pub block_busy_s: Vec<f64>,
    pub cross_wait_s: Vec<f64>,
    pub end_wait_s: Vec<f64>,
    /// Listed pairs and touching pairs at the end.
    pub pairs: usize,
    pub contacts: usize,
    pub damping: String,
}

/// The benchmark states, in the repository as `tools/lammps/data/*.data.zst` and built into the
/// binary, so that `granflow bench` needs no flag and no checkout: (file name, zstd bytes).
const BENCH_DATA: [(&str, &[u8]); 4] = [
    (
        "base.data",
        include_bytes!("../../tools/lammps/data/base.data.zst"),
    ),
    (
        "base_L10.data",
        include_bytes!("../../tools/lammps/data/base_L10.data.zst"),
    ),
    (
        "spheres_poured.data",
        include_bytes!("../../tools/lammps/data/spheres_poured.data.zst"),
    ),
    (
        "dumbbells_poured.data",
        include_bytes!("../../tools/lammps/data/dumbbells_poured.data.zst"),
    ),
];

/// The directory of the benchmark's LAMMPS data files: `explicit` (`--data`), else the built-in
/// states written once into `cache/bench-data/`.
pub fn data_dir(explicit: Option<&Path>, cache: &Path) -> Result<PathBuf, RunError> {
    if let Some(p) = explicit {
        return Ok(p.to_path_buf());
    }
    let dir = cache.join("bench-data");
    let err = |p: &Path, e: std::io::Error| RunError::Output {
        path: p.display().to_string(),
        msg: e.to_string(),
    };
    std::fs::create_dir_all(&dir).map_err(|e| err(&dir, e))?;
    for (name, zst) in BENCH_DATA {
        let path = dir.join(name);
        if path.exists() {
            continue;
        }
        let text = zstd::decode_all(zst).map_err(|e| err(&path, e))?;
        // one temporary name per process: two benches may start at once
        let tmp = dir.join(format!("{name}.tmp-{}", std::process::id()));
        std::fs::write(&tmp, text)
            .and_then(|_| std::fs::rename(&tmp, &path))
            .map_err(|e| err(&path, e))?;
    }
    Ok(dir)
}

/// The configuration of a deck: the peers' contact parameters (fixed γ_n = 51.4275) and
/// granflow's own Verlet list (`[neighbor]`'s defaults: skin 0.1 d and the flow rule; LAMMPS's
/// deck lists with skin 0.2 and its displacement test, and `tools/peers_bench.sh` times it at
/// 0.1 too).
pub fn deck_config(deck: &str, data: &Path) -> Result<Config, RunError> {
    let mut cfg = Config::default();
    cfg.chute.lx = 20.0;
    cfg.chute.lz = 20.0;
    cfg.chute.angle_deg = 24.0;
    cfg.contact.damping = DampingMode::FixedGamma;
    cfg.contact.gamma_n = 51.4275;
    cfg.run.checkpoint_every = 0;
    match deck {
        "spheres" => {
            cfg.species = vec![SpeciesConfig::sphere("sphere", 1.0, 0)];
            cfg.chute.base = BaseKind::Lammps;
            cfg.chute.wall = false;
            cfg.init.mode = InitMode::Lammps;
            cfg.init.data_file = data.join("spheres_poured.data").display().to_string();
        }
        "dumbbells" => {
            cfg.species = vec![SpeciesConfig::dumbbell("dumbbell", 1.0, 1.4, 0)];
            cfg.chute.base = BaseKind::Lammps;
            cfg.chute.wall = false;
            cfg.init.mode = InitMode::Lammps;
            cfg.init.pair_bodies = true;
            cfg.init.data_file = data.join("dumbbells_poured.data").display().to_string();
        }
        "ev2" => {
            let d = crate::geometry::shape::equal_volume_diameter(1.4);
            cfg.species = vec![
                SpeciesConfig::sphere("A", 1.0, 5880),
                SpeciesConfig::dumbbell("B", d, 1.4, 5880),
            ];
            cfg.chute.base = BaseKind::Lammps;
            cfg.chute.wall = false;
            cfg.init.mode = InitMode::Lattice;
            cfg.init.data_file = data.join("base.data").display().to_string();
            cfg.init.spacing = 1.25; // a loose packing, as the peers' decks start from
        }
        other => {
            return Err(RunError::Output {
                path: other.into(),
                msg: format!("unknown deck; known decks: {}", DECKS.join(", ")),
            })
        }
    }
    Ok(cfg)
}

/// The solver of a run's checkpoint: `dir` is the run directory or its `checkpoint/`.
/// `list` and `sample_every` replace the run's values (a new skin or rule: the list is rebuilt
/// at the first step, the springs carried over, as for a deck); the rule is the
/// configuration's unless `list` names one.
pub fn checkpoint_solver(
    dir: &Path,
    list: ListChoice,
    sample_every: Option<u64>,
) -> Result<Solver, RunError> {
    let inner = dir.join("checkpoint");
    let dir = if inner.join("state.bin").is_file() {
        inner
    } else {
        dir.to_path_buf()
    };
    let (cfg, st) = checkpoint::load(&dir)?;
    // the configuration's rule unless told otherwise, also for a state written under another
    // one (a bench times what a run of this configuration does)
    let list = ListChoice {
        rebuild: list.rebuild.or(Some(cfg.neighbor.rebuild)),
        ..list
    };
    with_list_and_sampling(cfg, st, list, sample_every)
}

/// The solver of a loaded state with the list's settings `list` and `sample_every` [steps] in
/// place of its own (only the new skin is checked: the rest is the state's own configuration).
fn with_list_and_sampling(
    mut cfg: Config,
    mut st: SolverState,
    list: ListChoice,
    sample_every: Option<u64>,
) -> Result<Solver, RunError> {
    if let Some(n) = sample_every {
        cfg.run.sample_every = n;
    }
    list.apply(&mut cfg.neighbor);
    cfg.neighbor.check()?;
    if list.skin.is_some() {
        st.nlist.skin = cfg.neighbor.skin;
    }
    let changed = list.skin.is_some() || list.rebuild.is_some_and(|r| r != st.nlist.drift().rule);
    if let Some(r) = list.rebuild {
        st.nlist.drift.rule = r;
    }
    let mut solver = Solver::from_state(cfg, st)?;
    if changed {
        // The old list passes `from_state`'s check, so its springs are kept; it is marked for a
        // rebuild with the new skin or rule at the first step, which carries them over.
        solver.st.nlist.invalidate();
    }
    Ok(solver)
}

/// The starting solver of a deck; `ev2` is poured for 20 time units once and cached in `cache`.
/// `list` and `sample_every` replace the deck's values; `tile` > 1 repeats the deck's state
/// `tile` × `tile` times along x and z ([`crate::setup::tile::tile`]).
pub fn deck_solver(
    deck: &str,
    data: &Path,
    cache: &Path,
    list: ListChoice,
    sample_every: Option<u64>,
    tile: usize,
) -> Result<Solver, RunError> {
    let s = untiled_deck_solver(deck, data, cache, list, sample_every)?;
    tiled(s, tile)
}

/// `s`'s state repeated `tile` × `tile` times along x and z ([`crate::setup::tile::tile`]);
/// `s` itself for `tile` ≤ 1.
pub fn tiled(s: Solver, tile: usize) -> Result<Solver, RunError> {
    if tile <= 1 {
        return Ok(s);
    }
    let mut cfg = s.cfg().clone();
    cfg.chute.lx *= tile as f64;
    cfg.chute.lz *= tile as f64;
    let sys = crate::setup::tile::tile(s.sys(), tile);
    Ok(Solver::new(cfg, sys)?)
}

fn untiled_deck_solver(
    deck: &str,
    data: &Path,
    cache: &Path,
    list: ListChoice,
    sample_every: Option<u64>,
) -> Result<Solver, RunError> {
    let mut cfg = deck_config(deck, data)?;
    list.apply(&mut cfg.neighbor);
    if let Some(n) = sample_every {
        cfg.run.sample_every = n;
    }
    cfg.validate()?;
    if deck == "ev2" {
        let dir = cache.join("bench-ev2");
        // a cached deck of another checkpoint format or engine version is poured again; a
        // loaded one gets this bench's list (skin and rule), whatever it was poured with
        if let Ok((c, st)) = checkpoint::load(&dir) {
            let list = ListChoice {
                skin: Some(cfg.neighbor.skin),
                rebuild: Some(cfg.neighbor.rebuild),
            };
            return with_list_and_sampling(c, st, list, Some(cfg.run.sample_every));
        }
        log::info!(
            "bench: pouring the ev2 deck for 20 time units (once; cached in {})",
            dir.display()
        );
        let sys = crate::setup::chute::build_system(&cfg)?;
        let mut s = Solver::new(cfg.clone(), sys)?;
        let steps = (20.0 / cfg.run.dt).round() as u64;
        for _ in 0..steps {
            s.step()?;
        }
        s.st.step = 0;
        s.st.nlist.restart_step_count();
        checkpoint::save(&dir, &cfg, &s.st)?;
        return Ok(s);
    }
    let sys = crate::setup::chute::build_system(&cfg)?;
    Ok(Solver::new(cfg, sys)?)
}

/// Run `warmup` untimed then `steps` timed steps on the current rayon pool. With an observer
/// (the frame publisher of a recorded run with analyses), it sees every step it asks to sync on;
/// its time on the solver's thread and the end of its stream are timed apart
/// ([`BenchResult::output_s`], [`BenchResult::finish_s`]).
pub fn bench(
    deck: &str,
    solver: &mut Solver,
    warmup: u64,
    steps: u64,
    mut observer: Option<&mut dyn crate::runner::run::StepObserver>,
) -> Result<BenchResult, RunError> {
    for _ in 0..warmup {
        solver.step()?;
    }
    if let Some(o) = observer.as_deref_mut() {
        o.start(solver)?;
    }
    solver.timers = Default::default();
    let team0 = solver.team_seconds();
    let builds0 = solver.st.nlist.builds;
    let mut output = 0.0;
    let usage0 = crate::support::usage::thread_cpu_and_preemptions();
    let t0 = Instant::now();
    for k in 0..steps {
        let next = solver.step_count() + 1;
        let sync = k + 1 == steps || observer.as_deref().is_some_and(|o| o.needs_sync(next));
        if let Some(o) = observer.as_deref_mut() {
            let t = Instant::now();
            o.before_step(solver);
            output += t.elapsed().as_secs_f64();
        }
        if sync {
            solver.step()?;
            if let Some(o) = observer.as_deref_mut() {
                let t = Instant::now();
                o.after_step(solver)?;
                output += t.elapsed().as_secs_f64();
            }
        } else {
            solver.step_fused()?;
        }
    }
    let stepping = t0.elapsed().as_secs_f64();
    let usage = match (usage0, crate::support::usage::thread_cpu_and_preemptions()) {
        (Some((c0, p0)), Some((c1, p1))) => (c1 - c0, p1 - p0),
        _ => (f64::NAN, 0),
    };
    let wall = match observer {
        Some(o) => {
            o.finish(solver)?;
            t0.elapsed().as_secs_f64()
        }
        None => stepping,
    };
    let mut r = result(
        deck,
        solver,
        steps,
        warmup,
        builds0,
        [stepping, wall, output],
    );
    (r.solver_cpu_s, r.solver_preemptions) = usage;
    let t = team_split(team0, solver.team_seconds());
    r.team_pass_s = t.pass;
    r.end_wait_s = (0..t.busy.len())
        .map(|b| (t.pass - t.start[b] - t.busy[b] - t.cross_wait[b]).max(0.0))
        .collect();
    (r.block_start_s, r.block_busy_s, r.cross_wait_s) = (t.start, t.busy, t.cross_wait);
    Ok(r)
}

/// The team's times between two snapshots ([`Solver::team_seconds`]) [s]; empty without a
/// threaded pass.
fn team_split(before: Option<TeamSeconds>, after: Option<TeamSeconds>) -> TeamSeconds {
    let Some(after) = after else {
        return TeamSeconds::default();
    };
    let blocks = after.busy.len();
    let before = before
        .filter(|b| b.busy.len() == blocks)
        .unwrap_or_else(|| TeamSeconds {
            start: vec![0.0; blocks],
            busy: vec![0.0; blocks],
            cross_wait: vec![0.0; blocks],
            ..TeamSeconds::default()
        });
    let minus = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(a, b)| a - b).collect();
    TeamSeconds {
        passes: after.passes - before.passes,
        pass: after.pass - before.pass,
        start: minus(&after.start, &before.start),
        busy: minus(&after.busy, &before.busy),
        cross_wait: minus(&after.cross_wait, &before.cross_wait),
    }
}

/// The result of a bench of `steps` timed steps, from the solver's stage timers and the bench's
/// own clocks `[stepping, wall, output]` [s].
fn result(
    deck: &str,
    solver: &Solver,
    steps: u64,
    warmup: u64,
    builds0: u64,
    [stepping, wall, output]: [f64; 3],
) -> BenchResult {
    let (bodies, spheres) = solver.counts();
    let contacts = solver
        .st
        .history
        .shear
        .iter()
        .filter(|s| **s != [0.0; 3])
        .count();
    let tm = solver.timers;
    let peak = crate::support::usage::peak_rss_bytes().unwrap_or(0);
    let timed = tm.neighbor + tm.contacts + tm.integrate + tm.other + output;
    BenchResult {
        deck: deck.into(),
        threads: rayon::current_num_threads(),
        bodies,
        spheres,
        steps,
        warmup,
        wall_s: wall,
        body_steps_per_s: bodies as f64 * steps as f64 / wall,
        sphere_steps_per_s: spheres as f64 * steps as f64 / wall,
        steady_body_steps_per_s: bodies as f64 * steps as f64 / stepping,
        neighbor_s: tm.neighbor,
        contacts_s: tm.contacts,
        integrate_s: tm.integrate,
        sync_s: tm.other,
        output_s: output,
        finish_s: wall - stepping,
        publish_wait_s: 0.0,
        solver_cpu_s: f64::NAN,
        solver_preemptions: 0,
        other_s: (stepping - timed).max(0.0),
        neighbor_builds: solver.st.nlist.builds - builds0,
        steps_on_one_block: tm.steps_on_one_block,
        steps_on_pool: tm.steps_on_pool,
        pairs_tested_share: tm.pairs_tested as f64 / tm.pairs_listed as f64,
        team_pass_s: 0.0,
        block_start_s: vec![],
        block_busy_s: vec![],
        cross_wait_s: vec![],
        end_wait_s: vec![],
        tile: 1,
        all_spheres: solver.sys().n_spheres(),
        peak_rss_bytes: peak,
        bytes_per_sphere: peak as f64 / solver.sys().n_spheres().max(1) as f64,
        neighbor_s_per_build: tm.neighbor / (solver.st.nlist.builds - builds0) as f64,
        pairs: solver.st.nlist.n_pairs(),
        contacts,
        damping: solver.params().damping().description.clone(),
        stages: "fused steps: contacts_s includes the plate contacts and the body updates; \
                 integrate_s counts the synchronised steps only; output_s is the frame \
                 publisher's time on the solver's thread, finish_s the end of its stream"
            .into(),
    }
}
