//! The default bumpy chute gives the same bits from a cold and a warm base cache, on 1 and on 2
//! threads: the path every user takes (the first run pours the base, later runs read it).

use granflow::config::Config;
use granflow::runner::publish::{run_consumers, FramePublisher};
use granflow::runner::run::{make_solver, prepare_out, run_solver, RunOptions};
use granflow::stream::Message;
use std::path::Path;

/// The default run (800 spheres, 10 x 10 bumpy base, 24°), shortened to 2 time units to keep the
/// suite fast (still 20 000 steps and many neighbour rebuilds), with its cache in `cache`.
fn default_chute(cache: &Path) -> Config {
    let mut cfg = Config::default();
    cfg.chute.base_cache = cache.display().to_string();
    cfg.run.duration = 2.0;
    cfg
}

/// Run `cfg` on `threads` threads into `out`; the recorded frames (encoded) and the final
/// checkpoint's state.
fn run_into(cfg: &Config, out: &Path, threads: usize) -> (Vec<Vec<u8>>, Vec<u8>) {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(|| {
            let opts = RunOptions {
                out: out.to_path_buf(),
                ..Default::default()
            };
            prepare_out(out, false).unwrap();
            let mut solver = make_solver(Some(cfg.clone()), &opts).unwrap();
            let publisher = FramePublisher::new(run_consumers(cfg, out, 0), cfg.run.sample_every);
            let mut publisher = publisher;
            run_solver(&mut solver, &opts, &mut publisher).unwrap();
        });
    let mut rec = granflow::record::open(out.join("trajectory.mcap")).unwrap();
    let mut frames = Vec::new();
    while let Some(m) = rec.next_message() {
        if let Message::Frame(f) = m.unwrap() {
            frames.push(prost::Message::encode_to_vec(&*f));
        }
    }
    // the state alone: the checkpoint file also holds the config, whose cache path differs
    let (_, st) = granflow::setup::checkpoint::load(&out.join("checkpoint")).unwrap();
    let state = granflow::setup::checkpoint::state_bytes(&st);
    (frames, state)
}

#[test]
fn cold_and_warm_cache_on_one_and_two_threads_give_the_same_bits() {
    let dir = tempfile::tempdir().unwrap();
    let (cache_a, cache_b) = (dir.path().join("cache-a"), dir.path().join("cache-b"));
    let cfg = default_chute(&cache_a);
    let cold_1 = run_into(&cfg, &dir.path().join("cold-1"), 1);
    let files: Vec<_> = std::fs::read_dir(&cache_a).unwrap().collect();
    assert_eq!(files.len(), 1, "the cold run cached one base");
    let warm_1 = run_into(&cfg, &dir.path().join("warm-1"), 1);
    let warm_2 = run_into(&cfg, &dir.path().join("warm-2"), 2);
    let cold_2 = run_into(&default_chute(&cache_b), &dir.path().join("cold-2"), 2);
    assert_eq!(cold_1.0.len(), 201, "frames at steps 0, 100, ..., 20000");
    for (name, other) in [
        ("warm, 1 thread", &warm_1),
        ("warm, 2 threads", &warm_2),
        ("cold, 2 threads", &cold_2),
    ] {
        let first = cold_1.0.iter().zip(&other.0).position(|(a, b)| a != b);
        assert_eq!(
            first, None,
            "{name}: frame {first:?} differs from the cold 1-thread run"
        );
        assert_eq!(cold_1.0.len(), other.0.len(), "{name}: frame count");
        assert!(cold_1.1 == other.1, "{name}: final state differs");
    }
    // the two caches hold the same bytes
    let bytes = |d: &Path| {
        let f = std::fs::read_dir(d)
            .unwrap()
            .next()
            .unwrap()
            .unwrap()
            .path();
        std::fs::read(f).unwrap()
    };
    assert!(bytes(&cache_a) == bytes(&cache_b));
}

#[test]
fn a_corrupt_cache_file_is_poured_again_not_trusted() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = default_chute(&dir.path().join("cache"));
    cfg.chute.lx = 5.0;
    cfg.chute.lz = 5.0;
    let first = granflow::setup::chute::bumpy_base(&cfg).unwrap();
    let path = granflow::setup::chute::base_cache_path(&cfg);
    let mut bytes = std::fs::read(&path).unwrap();
    let k = bytes.len() / 2;
    bytes[k] ^= 0x10; // one flipped bit in a coordinate
    std::fs::write(&path, &bytes).unwrap();
    let again = granflow::setup::chute::bumpy_base(&cfg).unwrap();
    assert_eq!(first, again);
    assert_ne!(
        std::fs::read(&path).unwrap(),
        bytes,
        "the corrupt file was replaced"
    );
}

#[test]
fn the_cache_key_covers_every_input_of_the_pour() {
    let dir = tempfile::tempdir().unwrap();
    let base = default_chute(&dir.path().join("cache"));
    let key = granflow::setup::chute::base_cache_path;
    let mut changed: Vec<(&str, Config)> = Vec::new();
    let mut push = |name, f: &dyn Fn(&mut Config)| {
        let mut c = base.clone();
        f(&mut c);
        changed.push((name, c));
    };
    push("contact.damping", &|c| {
        c.contact.damping = granflow::config::DampingMode::FixedGamma
    });
    push("contact.gamma_n", &|c| c.contact.gamma_n = 51.0);
    push("contact.gamma_t", &|c| c.contact.gamma_t = 1.0);
    push("contact.kn", &|c| c.contact.kn = 1e5);
    push("chute.gravity", &|c| c.chute.gravity = 0.9);
    push("chute.base_seed", &|c| c.chute.base_seed = 7);
    push("neighbor.skin", &|c| c.neighbor.skin = 0.3);
    push("neighbor.sort_every", &|c| c.neighbor.sort_every = 3);
    push("init.spacing", &|c| c.init.spacing = 1.1);
    push("init.velocity_amplitude", &|c| {
        c.init.velocity_amplitude = 0.4
    });
    push("run.dt", &|c| c.run.dt = 5e-5);
    for (name, c) in &changed {
        assert_ne!(key(c), key(&base), "{name} must change the key");
    }
    // what the pour does not read leaves the key alone
    let mut same = base.clone();
    same.chute.angle_deg = 30.0;
    same.run.duration = 100.0;
    same.species[0].count = 5;
    same.run.seed = 99;
    assert_eq!(key(&same), key(&base));
}
