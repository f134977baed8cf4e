//! Crash safety of `granflow run` as a user meets it: the process is killed (SIGKILL) at random
//! moments, or stopped by SIGTERM, and resumed with `--resume` until it completes. The final state
//! and `energy.csv` equal an uninterrupted run's bit for bit, every replayed frame equals the
//! uninterrupted run's frame of the same step, and a complete run refuses `--resume`.

use crate::common;

use granflow::config::Config;
use granflow::stream::{Collector, Message};
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

fn exe() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_granflow"));
    c.env_remove("RUST_BACKTRACE");
    c
}

/// The default bumpy chute, smaller and shorter (80 000 steps, about 1.5 s) so that a trial
/// takes seconds; checkpoints every 4 000 steps, so kills land between checkpoints.
fn config(dir: &Path) -> PathBuf {
    let mut cfg = Config::default();
    cfg.chute.lx = 6.0;
    cfg.chute.lz = 6.0;
    cfg.species[0].count = 200;
    cfg.run.duration = 8.0;
    cfg.run.checkpoint_every = 4000;
    cfg.record.flush_every = 4;
    cfg.chute.base_cache = common::test_cache(dir);
    let path = dir.join("chute.toml");
    std::fs::write(&path, cfg.to_toml()).unwrap();
    path
}

fn start(args: &[&str]) -> Child {
    exe()
        .args(args)
        .args(["--threads", "1", "--quiet"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap()
}

/// Every frame of the run's recording segments, as (step, encoded frame), replayed as one stream.
fn replayed_frames(dir: &Path) -> Vec<(u64, Vec<u8>)> {
    let (paths, from) = granflow::study::protocol::recording_segments(dir);
    let (c, data) = Collector::new("replay");
    granflow::record::replay_segments(&paths, &from, vec![Box::new(c)]).unwrap();
    let d = data.lock().unwrap();
    d.messages
        .iter()
        .filter_map(|m| match m {
            Message::Frame(f) => Some((f.step, prost::Message::encode_to_vec(&**f))),
            _ => None,
        })
        .collect()
}

#[test]
fn killed_at_random_moments_and_resumed_gives_the_uninterrupted_bits() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let whole = run_whole(dir.path(), &cfg);
    let cfg = cfg.to_str().unwrap();
    let reference = replayed_frames(&whole);
    assert_eq!(reference.len(), 801);

    // kill times from a fixed seed: the trials repeat, and land at different moments of a step,
    // a checkpoint or a flush
    let mut rng = granflow::support::rng::Rng::new(7);
    for trial in 0..3 {
        let out = dir.path().join(format!("killed-{trial}"));
        let o = out.to_str().unwrap();
        let mut child = start(&["run", "--config", cfg, "--out", o]);
        let mut kills = 0;
        loop {
            // wait until a checkpoint exists (the first is written at step 0), then a random delay
            wait_for_checkpoint(&out);
            std::thread::sleep(Duration::from_millis(rng.range(0.0, 400.0) as u64));
            let finished = child.try_wait().unwrap().is_some();
            if finished || kills == 3 {
                let st = child.wait().unwrap();
                assert!(
                    st.success(),
                    "trial {trial}: the last attempt failed: {st:?}"
                );
                break;
            }
            child.kill().unwrap(); // SIGKILL
            child.wait().unwrap();
            kills += 1;
            let done = granflow::runner::run::RunStatus::read(&out).is_some_and(|s| s.complete);
            if done {
                break; // it finished between the check and the kill
            }
            child = start(&["run", "--resume", o]);
        }
        eprintln!("trial {trial}: {kills} kills");
        assert!(kills >= 1, "trial {trial}: the run ended before any kill");
        let same =
            |f: &str| std::fs::read(whole.join(f)).unwrap() == std::fs::read(out.join(f)).unwrap();
        assert!(
            same("checkpoint/state.bin"),
            "trial {trial} ({kills} kills): final state differs"
        );
        assert!(
            same("energy.csv"),
            "trial {trial} ({kills} kills): energy.csv differs (a repeated or lost row)"
        );
        // the recording: every replayed frame is the uninterrupted run's frame of that step, in
        // order, ending with the last
        let frames = replayed_frames(&out);
        let mut k = 0;
        for (step, bytes) in &frames {
            while k < reference.len() && reference[k].0 < *step {
                k += 1;
            }
            assert!(
                k < reference.len() && reference[k].0 == *step,
                "trial {trial}: step {step} twice or out of order"
            );
            assert!(
                &reference[k].1 == bytes,
                "trial {trial}: frame at step {step} differs"
            );
            k += 1;
        }
        // frames lost between a segment's last flush and its checkpoint are the only gaps
        assert!(
            frames.len() + 60 * kills >= reference.len(),
            "trial {trial}: {} of {} frames",
            frames.len(),
            reference.len()
        );
        assert_eq!(frames.last().unwrap().0, 80_000);
        // `granflow replay DIR` reads every segment as one stream, like the study does
        let re = dir.path().join(format!("replayed-{trial}"));
        let r = exe()
            .args(["replay", o, "--out"])
            .arg(&re)
            .output()
            .unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        let msg = String::from_utf8_lossy(&r.stdout);
        assert!(msg.contains(&format!("{} frames", frames.len())), "{msg}");
        assert!(re.join("analysis/profiles.json").exists());
        // a complete run refuses --resume, with a clear word, and leaves its files alone
        let before = std::fs::read(out.join("energy.csv")).unwrap();
        let r = exe().args(["run", "--resume", o]).output().unwrap();
        assert_eq!(r.status.code(), Some(3), "bad input");
        let msg = String::from_utf8_lossy(&r.stderr);
        assert!(msg.contains("the run is complete"), "{msg}");
        assert!(!msg.contains("stack backtrace"), "{msg}");
        assert_eq!(std::fs::read(out.join("energy.csv")).unwrap(), before);
    }
}

/// The uninterrupted run of `cfg`, in `dir`/whole.
fn run_whole(dir: &Path, cfg: &Path) -> PathBuf {
    let whole = dir.join("whole");
    let st = exe()
        .args(["run", "--config"])
        .arg(cfg)
        .arg("--out")
        .arg(&whole)
        .args(["--threads", "1", "--quiet"])
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    whole
}

/// Start a new run of [`config`] into `out` and wait until its first checkpoint exists.
fn start_new_run(dir: &Path, out: &Path) -> Child {
    let cfg = config(dir);
    let child = start(&[
        "run",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    wait_for_checkpoint(out);
    child
}

/// Wait (at most a minute) until `out` has a checkpoint.
fn wait_for_checkpoint(out: &Path) {
    let t0 = Instant::now();
    while !out.join("checkpoint/state.bin").exists() {
        assert!(
            t0.elapsed().as_secs() < 60,
            "no checkpoint in {}",
            out.display()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn sigterm_finishes_the_recording_and_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("term");
    let o = out.to_str().unwrap();
    let mut child = start_new_run(dir.path(), &out);
    std::thread::sleep(Duration::from_millis(300));
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let st = child.wait().unwrap();
    assert_eq!(st.code(), Some(130), "interrupted");
    let info = granflow::record::info(out.join("trajectory.mcap")).unwrap();
    assert!(info.complete && info.indexed, "the recording is finished");
    let status = granflow::runner::run::RunStatus::read(&out).unwrap();
    assert!(!status.complete);
    let (_, state) = granflow::setup::checkpoint::load(&out.join("checkpoint")).unwrap();
    assert_eq!(state.step, status.final_step);
    assert!(state.step > 0 && state.step < 80_000);
    assert!(exe()
        .args(["run", "--resume", o, "--threads", "1", "--quiet"])
        .status()
        .unwrap()
        .success());
}

#[test]
fn an_edited_run_config_is_refused_on_resume() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("edited");
    let o = out.to_str().unwrap();
    let mut child = start_new_run(dir.path(), &out);
    child.kill().unwrap();
    child.wait().unwrap();
    let path = out.join("config.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, text.replace("angle_deg = 24.0", "angle_deg = 30.0")).unwrap();
    let r = exe().args(["run", "--resume", o]).output().unwrap();
    assert_eq!(r.status.code(), Some(3));
    let msg = String::from_utf8_lossy(&r.stderr);
    assert!(
        msg.contains("differs from checkpoint/config.toml") && msg.contains("angle_deg"),
        "{msg}"
    );
}

/// Killed right after its first checkpoint (step 0), a run resumed from it starts again exactly
/// as it started: frame 0 carries the same contact stresses as an uninterrupted run's.
#[test]
fn killed_at_its_first_checkpoint_resumes_to_the_same_frames() {
    let dir = tempfile::tempdir().unwrap();
    let whole = run_whole(dir.path(), &config(dir.path()));
    let out = dir.path().join("early");
    let mut child = start_new_run(dir.path(), &out);
    child.kill().unwrap();
    child.wait().unwrap();
    let (_, state) = granflow::setup::checkpoint::load(&out.join("checkpoint")).unwrap();
    assert!(state.step <= 4000, "killed at step {}", state.step);
    let o = out.to_str().unwrap();
    let r = exe()
        .args(["run", "--resume", o, "--threads", "1", "--quiet"])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let (a, b) = (replayed_frames(&whole), replayed_frames(&out));
    assert!(a[0] == b[0], "frame 0 differs");
    assert_eq!(b.last().unwrap().0, 80_000);
    let same =
        |f: &str| std::fs::read(whole.join(f)).unwrap() == std::fs::read(out.join(f)).unwrap();
    assert!(same("checkpoint/state.bin") && same("energy.csv"));
}

/// With step checkpoints off, wall-time checkpoints alone keep a killed run resumable from past
/// its start.
#[test]
fn wall_time_checkpoints_are_written() {
    let dir = tempfile::tempdir().unwrap();
    let path = config(dir.path());
    let mut cfg = Config::from_file(&path).unwrap();
    cfg.run.checkpoint_every = 0;
    cfg.run.checkpoint_wall_s = 0.2;
    std::fs::write(&path, cfg.to_toml()).unwrap();
    let out = dir.path().join("wall");
    let mut child = start(&[
        "run",
        "--config",
        path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    wait_for_checkpoint(&out);
    std::thread::sleep(Duration::from_millis(600));
    assert!(
        child.try_wait().unwrap().is_none(),
        "the run ended before the kill"
    );
    child.kill().unwrap();
    child.wait().unwrap();
    let (_, state) = granflow::setup::checkpoint::load(&out.join("checkpoint")).unwrap();
    assert!(
        state.step > 0 && state.step % 1000 == 0,
        "last checkpoint at step {}",
        state.step
    );
}

/// A `--resume` of a run that is still going (the mistake of resuming a run one believes
/// stopped) is refused with the holder's pid, and writes nothing: the first run's journal and
/// recording go on alone.
#[test]
fn a_resume_of_a_run_still_going_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("busy");
    let o = out.to_str().unwrap();
    // the run of `config`, ten times longer, so that it is surely still going
    let cfg = config(dir.path());
    let mut c = Config::from_file(&cfg).unwrap();
    c.run.duration = 80.0;
    std::fs::write(&cfg, c.to_toml()).unwrap();
    let mut child = start(&["run", "--config", cfg.to_str().unwrap(), "--out", o]);
    wait_for_checkpoint(&out);
    let rows = || {
        std::fs::read_to_string(out.join("energy.csv"))
            .map(|t| t.lines().count())
            .unwrap_or(0)
    };
    let t0 = Instant::now();
    while rows() < 4 {
        assert!(t0.elapsed().as_secs() < 60, "no thermo rows");
        std::thread::sleep(Duration::from_millis(5));
    }
    let listing = || {
        let mut v: Vec<_> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        v.sort();
        v
    };
    let before = listing();
    let second = exe()
        .args(["run", "--resume", o, "--threads", "1", "--quiet"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&second.stderr);
    let after = listing();
    let still_going = child.try_wait().unwrap().is_none();
    assert!(Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap()
        .success());
    assert_eq!(child.wait().unwrap().code(), Some(130));
    assert!(still_going, "the run ended before the resume was tried");
    assert_eq!(second.status.code(), Some(3), "{stderr}");
    let pid = child.id().to_string();
    assert!(
        stderr.contains("another granflow process") && stderr.contains(&pid),
        "{stderr}"
    );
    assert_eq!(after, before, "no new recording segment");
    // the journal of the first alone: rows in step order, none twice
    let steps: Vec<u64> = std::fs::read_to_string(out.join("energy.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(!steps.is_empty() && steps.windows(2).all(|w| w[0] < w[1]));
}

/// A second `granflow study` in a study directory another one is running is refused, and so is
/// a `granflow run --resume` of its running stage.
#[test]
fn a_second_study_in_the_same_directory_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("study");
    let o = out.to_str().unwrap();
    let study = |extra: &[&str]| {
        let mut c = exe();
        c.args([
            "study",
            "SS4",
            "--scale",
            "0.3",
            "--time-scale",
            "1",
            "--out",
            o,
            "--threads",
            "1",
            "--quiet",
        ])
        .args(extra)
        .current_dir(dir.path());
        c
    };
    let mut first = study(&[])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !out.join(".granflow.lock").exists() || !out.join("study.toml").exists() {
        assert!(t0.elapsed().as_secs() < 60, "the study did not start");
        std::thread::sleep(Duration::from_millis(5));
    }
    let second = study(&[]).output().unwrap();
    let stderr = String::from_utf8_lossy(&second.stderr);
    // and a `run --resume` of its running stage, once that stage has a checkpoint
    let stage = out.join("homogeneous").join("01-homogeneous-mix");
    wait_for_checkpoint(&stage);
    let resumed = exe()
        .args(["run", "--resume", stage.to_str().unwrap(), "--quiet"])
        .output()
        .unwrap();
    let still_going = first.try_wait().unwrap().is_none();
    let _ = first.kill();
    let _ = first.wait();
    assert!(
        still_going,
        "the first study ended before the second started"
    );
    assert_eq!(second.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("another granflow process"), "{stderr}");
    let stderr = String::from_utf8_lossy(&resumed.stderr);
    assert_eq!(resumed.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("another granflow process"), "{stderr}");
}
