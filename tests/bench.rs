//! `granflow bench`: its JSON splits the time into phases that add up to the wall time, and with
//! `--record` it times the stream apart (the frame publisher on the solver's thread, and the
//! end of the stream) while recording every 100th step (issue 15 item 2, issue 14 item 6).

use serde_json::Value;
use std::path::Path;
use std::process::Command;

fn granflow(dir: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_granflow"))
        .args(["bench", "--deck", "spheres", "--threads", "1"])
        .args(["--steps", "200", "--warmup", "0"])
        .args(extra)
        .current_dir(dir)
        .output()
        .unwrap()
}

/// `granflow bench --deck spheres --threads 1 --steps 200 --warmup 0 EXTRA...` in `dir`; its JSON.
fn bench(dir: &Path, extra: &[&str]) -> Value {
    let o = granflow(dir, extra);
    assert!(
        o.status.success(),
        "bench failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let out = String::from_utf8(o.stdout).unwrap();
    serde_json::from_str(out.lines().last().unwrap()).unwrap()
}

fn secs(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

const PHASES: [&str; 7] = [
    "neighbor_s",
    "contacts_s",
    "integrate_s",
    "sync_s",
    "output_s",
    "finish_s",
    "other_s",
];

/// The phases add up to the wall time (each is measured apart; `other_s` is the rest).
fn assert_phases_add_up(v: &Value) {
    let sum: f64 = PHASES.iter().map(|k| secs(v, k)).sum();
    let wall = secs(v, "wall_s");
    assert!(PHASES.iter().all(|k| secs(v, k) >= 0.0), "{v}");
    assert!(
        (sum - wall).abs() < 1e-6 * wall.max(1.0) + 1e-9,
        "{sum} != {wall}: {v}"
    );
    let rate = v["bodies"].as_f64().unwrap() * v["steps"].as_f64().unwrap() / wall;
    assert!((secs(v, "body_steps_per_s") / rate - 1.0).abs() < 1e-9);
}

#[test]
fn a_plain_bench_has_no_stream_time() {
    let dir = tempfile::tempdir().unwrap();
    let v = bench(dir.path(), &[]);
    assert_phases_add_up(&v);
    assert_eq!(v["bodies"], 11760);
    assert!(secs(&v, "contacts_s") > 0.5 * secs(&v, "wall_s"), "{v}");
    assert_eq!(secs(&v, "output_s"), 0.0, "{v}");
    assert_eq!(secs(&v, "finish_s"), 0.0, "{v}");
    assert_eq!(
        secs(&v, "steady_body_steps_per_s"),
        secs(&v, "body_steps_per_s")
    );
}

#[test]
fn a_recorded_bench_times_its_stream_and_records_every_100th_step() {
    let dir = tempfile::tempdir().unwrap();
    let v = bench(dir.path(), &["--record", "rec"]);
    assert_phases_add_up(&v);
    assert!(secs(&v, "output_s") > 0.0, "{v}");
    assert!(secs(&v, "finish_s") > 0.0, "{v}");
    assert!(secs(&v, "steady_body_steps_per_s") > secs(&v, "body_steps_per_s"));
    let mut rec = granflow::record::open(dir.path().join("rec/trajectory.mcap")).unwrap();
    let steps: Vec<u64> = rec.frames().map(|f| f.unwrap().step).collect();
    assert_eq!(steps, vec![0, 100, 200]);
    assert!(dir.path().join("rec/analysis").is_dir());
}

/// `--tile K` repeats the deck K × K times: K² times the bodies and spheres, the memory per
/// sphere reported; a K out of range is refused by name.
#[test]
fn a_tiled_bench_has_k_squared_times_the_deck() {
    let dir = tempfile::tempdir().unwrap();
    let one = bench(dir.path(), &[]);
    let two = bench(dir.path(), &["--tile", "2"]);
    assert_phases_add_up(&two);
    assert_eq!(
        (one["tile"].as_u64(), two["tile"].as_u64()),
        (Some(1), Some(2))
    );
    for key in ["bodies", "spheres", "all_spheres"] {
        assert_eq!(
            two[key].as_u64().unwrap(),
            4 * one[key].as_u64().unwrap(),
            "{key}"
        );
    }
    assert!(
        one["all_spheres"].as_u64() > one["spheres"].as_u64(),
        "the base counts"
    );
    let (m1, m2) = (
        secs(&one, "bytes_per_sphere"),
        secs(&two, "bytes_per_sphere"),
    );
    assert!(m1 > 100.0 && m2 > 100.0 && m2 < 1e5, "{m1} {m2}");
    // bytes_per_sphere is peak RSS / spheres, so the product returns the RSS to within
    // the rounding of one division and one product (2 ulp).
    let rss = two["peak_rss_bytes"].as_f64().unwrap();
    let back = m2 * two["all_spheres"].as_f64().unwrap();
    assert!((back / rss - 1.0).abs() < 1e-14, "{rss} {back}");
    let o = granflow(dir.path(), &["--tile", "17"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--tile") && err.contains("1..=16"), "{err}");
}

/// Issue 15 item 4: with more threads than free cores the contact pass moves to one block, so
/// the run costs about what one thread costs. Every core but one is kept busy by a spinning
/// thread of this test, and the bench asks for two threads more than the one free core.
/// Measured alone (README "Threads"): within 5 % of one thread; the bound here is loose because
/// the suite's other tests share the machine.
#[test]
fn more_threads_than_free_cores_cost_little_more_than_one() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    let dir = tempfile::tempdir().unwrap();
    bench(dir.path(), &[]); // the deck's cache, outside the timing
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let stop = Arc::new(AtomicBool::new(false));
    let busy: Vec<_> = (1..cores)
        .map(|_| {
            let stop = Arc::clone(&stop);
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    std::hint::spin_loop();
                }
            })
        })
        .collect();
    let run = |threads: usize| -> Value {
        let o = Command::new(env!("CARGO_BIN_EXE_granflow"))
            .args([
                "bench", "--deck", "spheres", "--steps", "2000", "--warmup", "0",
            ])
            .args(["--threads", &threads.to_string()])
            .current_dir(dir.path())
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_str(String::from_utf8(o.stdout).unwrap().lines().last().unwrap()).unwrap()
    };
    let many = 3;
    let (mut one, mut more) = (f64::INFINITY, f64::INFINITY);
    let mut pool_steps = vec![];
    for _ in 0..2 {
        one = one.min(secs(&run(1), "wall_s"));
        let v = run(many);
        more = more.min(secs(&v, "wall_s"));
        pool_steps.push(v["steps_on_pool"].as_u64().unwrap());
        assert_eq!(
            v["steps_on_pool"].as_u64().unwrap() + v["steps_on_one_block"].as_u64().unwrap(),
            1999,
            "every fused step counted once (the last step is synchronised): {v}"
        );
    }
    stop.store(true, Ordering::Relaxed);
    busy.into_iter().for_each(|b| b.join().unwrap());
    // the start (about 13 steps), probes of about 8 steps at about twice the steps seen and
    // then 512 apart, and a flip checked 32 steps later: 45 to 85 in 60 benches (beside a
    // shell loop, src/engine/blocks.rs); before the check, 533 or more in 4 of 50
    assert!(
        pool_steps.iter().all(|&p| p <= 128),
        "steps on the pool: {pool_steps:?}"
    );
    assert!(
        more <= 1.5 * one,
        "{many} threads {more:.3} s against one {one:.3} s"
    );
}

/// `bench --from RUN_DIR` times the state a run left (its checkpoint and configuration), as
/// it is, tiled or with another skin; a directory without a checkpoint is refused with its path.
#[test]
fn a_bench_from_a_run_times_its_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    // the default chute, smaller and shorter to keep the suite fast: a flat base (no base to
    // pour into the cache), 120 spheres, 0.05 time units
    let mut cfg = granflow::config::Config::default();
    cfg.chute.base = granflow::config::BaseKind::Flat;
    cfg.species[0].count = 120;
    cfg.run.duration = 0.05;
    std::fs::write(dir.path().join("small.toml"), cfg.to_toml()).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_granflow"))
        .args(["run", "--config", "small.toml", "--out", "r", "--quiet"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let one = bench(dir.path(), &["--from", "r"]);
    assert_phases_add_up(&one);
    assert_eq!(one["bodies"], 120);
    assert_eq!(one["deck"], "from r");
    let four = bench(dir.path(), &["--from", "r/checkpoint", "--tile", "2"]);
    assert_eq!(four["bodies"], 480);
    // another skin: the run's list is rebuilt with it at the first step (it panicked before),
    // and a smaller skin needs more builds over the same steps
    let (thin, thick) = (
        bench(dir.path(), &["--from", "r", "--skin", "0.02"]),
        bench(dir.path(), &["--from", "r", "--skin", "0.4"]),
    );
    assert_phases_add_up(&thin);
    let builds = |v: &Value| v["neighbor_builds"].as_u64().unwrap();
    assert!(builds(&thin) >= 1 && builds(&thick) >= 1, "{thin} {thick}");
    assert!(builds(&thin) > builds(&thick), "{thin} {thick}");
    assert!(
        thin["pairs"].as_u64() < thick["pairs"].as_u64(),
        "{thin} {thick}"
    );
    let o = granflow(dir.path(), &["--from", "nowhere"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("nowhere"), "{err}");
}

/// Issue 15 item 1: on two threads with every step on both, the JSON splits the team's time:
/// each block's start (from the pass's), busy time and waits (at the cross springs, at the end of
/// the pass) add up to the passes' wall time; the passes are part of the contact time.
#[test]
fn a_threaded_bench_splits_the_team_time() {
    let dir = tempfile::tempdir().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_granflow"))
        .args([
            "bench", "--deck", "spheres", "--steps", "200", "--warmup", "0",
        ])
        .args(["--threads", "2", "--whole-pool"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value =
        serde_json::from_str(String::from_utf8(o.stdout).unwrap().lines().last().unwrap()).unwrap();
    assert_phases_add_up(&v);
    assert_eq!(v["steps_on_pool"], 199, "{v}");
    let pass = secs(&v, "team_pass_s");
    assert!(pass > 0.0 && pass <= secs(&v, "contacts_s"), "{v}");
    let list = |k: &str| -> Vec<f64> {
        v[k].as_array()
            .unwrap_or_else(|| panic!("{k} missing in {v}"))
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let (start, busy, cross, end) = (
        list("block_start_s"),
        list("block_busy_s"),
        list("cross_wait_s"),
        list("end_wait_s"),
    );
    assert_eq!(
        (start.len(), busy.len(), cross.len(), end.len()),
        (2, 2, 2, 2)
    );
    // the helper takes up its block after the caller has handed the job out
    assert!(start[0] >= 0.0 && start[1] > 0.0, "{v}");
    for b in 0..2 {
        assert!(busy[b] > 0.0 && cross[b] >= 0.0 && end[b] >= 0.0, "{v}");
        let sum = start[b] + busy[b] + cross[b] + end[b];
        assert!(
            (sum - pass).abs() <= 1e-6 + 1e-3 * pass,
            "block {b}: {sum} != {pass}"
        );
    }
    // one thread: no team
    let one = bench(dir.path(), &[]);
    assert_eq!(secs(&one, "team_pass_s"), 0.0);
    assert!(one["block_busy_s"].as_array().unwrap().is_empty());
}
