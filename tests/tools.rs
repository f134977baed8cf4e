//! The pure-Python tools whose numbers README and `examples/` quote for runs in progress:
//! `tools/longrun_progress.py` on a journal with known centroids, and `tools/longrun.sh`, which
//! carries long studies between machines; `tools/compare_profiles.py` on profiles of known
//! averages.

use std::path::Path;
use std::process::Command;

/// A stage directory with a flow journal of `n` samples every 0.5 time units, y_G of A and B
/// given by `y(t)`, and a configuration with `na` A and `nb` B.
fn stage(dir: &Path, n: usize, na: u32, nb: u32, y: impl Fn(f64) -> (f64, f64)) {
    let mut csv = String::from(
        "# step, time [sqrt(d/g)], kinetic_energy [mgd], vx [sqrt(gd)], delta [d], yG_A [d], yG_B [d]\n",
    );
    for k in 0..n {
        let t = 0.5 * k as f64;
        let (a, b) = y(t);
        csv.push_str(&format!("{},{t:e},1e3,2.5e0,2.6e1,{a:e},{b:e}\n", 5000 * k));
    }
    std::fs::write(dir.join("flow_state.csv"), csv).unwrap();
    let cfg = format!(
        "[run]\ndt = 0.0001\n\n[[species]]\nname = \"A\"\ncount = {na}\n\n[[species]]\nname = \"B\"\ncount = {nb}\n"
    );
    std::fs::write(dir.join("config.toml"), cfg).unwrap();
}

/// Run `c`; it must succeed. Its standard output.
fn succeed(c: &mut Command) -> String {
    let o = c.output().unwrap_or_else(|e| panic!("{c:?}: {e}"));
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{c:?}: {text}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    text
}

fn progress(dir: &Path, extra: &[&str]) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/longrun_progress.py");
    succeed(Command::new("python3").arg(&script).arg(dir).args(extra))
}

/// The windows against the mixed reference: with y_A and y_B constant over a window, A − mix is
/// N_B (y_A − y_B) / (N_A + N_B) with no error; with a block pattern of known spread the error
/// is its standard error over 5 blocks. The exponential fit finds a τ it can see saturate, and
/// refuses one far beyond the span.
#[test]
fn longrun_progress_measures_against_the_mixed_reference() {
    let dir = tempfile::tempdir().unwrap();
    // t = 0 .. 500; A at 12 and B at 18 (2 A per B): mix = 14, A − mix = −2, B − mix = +4
    stage(dir.path(), 1001, 200, 100, |_| (12.0, 18.0));
    let out = progress(dir.path(), &["--window", "250", "--last", "2"]);
    let row = out
        .lines()
        .find(|l| l.starts_with("250-500 |"))
        .unwrap_or_else(|| panic!("{out}"));
    assert!(
        row.contains("| 14.000 | -2.000 ± 0.000 | +4.000 ± 0.000 |"),
        "{row}"
    );

    // y_B − y_A alternates between 5 and 7 from one 50-unit block to the next within each
    // window (block means 5, 7, 5, 7, 5; variance 4.8 / 4 = 1.2): SE of y_B − y_A = sqrt(1.2 / 5)
    // = 0.490; for
    // A − mix scaled by N_B/(N_A + N_B) = 1/3
    let dir = tempfile::tempdir().unwrap();
    stage(dir.path(), 1001, 200, 100, |t| {
        let b = ((t % 250.0) / 50.0).floor() as i64;
        (10.0, if b % 2 == 0 { 15.0 } else { 17.0 })
    });
    let out = progress(dir.path(), &["--last", "2"]);
    let row = out.lines().find(|l| l.starts_with("0-250 |")).unwrap();
    let se = (1.2f64 / 5.0).sqrt();
    assert!(
        row.contains(&format!("± {:.3} |", se / 3.0))
            && row.contains(&format!("± {:.3} |", 2.0 * se / 3.0)),
        "{row} (SE {se})"
    );

    // y_A = 20 − 6 e^(−t/100): the fit sees it saturate; a straight line is refused
    let dir = tempfile::tempdir().unwrap();
    stage(dir.path(), 1001, 200, 100, |t| {
        (20.0 - 6.0 * (-t / 100.0f64).exp(), 5.0 + 1e-4 * t)
    });
    let out = progress(dir.path(), &["--fit-from", "0"]);
    let fit = out.lines().find(|l| l.starts_with("fit A")).unwrap();
    assert!(
        fit.contains("y_f = 20.000 d") && fit.contains("tau = 100,"),
        "{fit}"
    );
    let fit = out.lines().find(|l| l.starts_with("fit B")).unwrap();
    assert!(fit.contains("refused"), "{fit}");
}

/// `tools/longrun.sh`: a carry saved from a study directory restores into an empty one with the
/// same files; a study directory that has gone further than the carry (its journal ends later)
/// is not rolled back unless FORCE=1.
#[test]
fn a_carry_restores_but_never_over_a_study_that_went_further() {
    let dir = tempfile::tempdir().unwrap();
    let study = dir.path().join("study");
    let stage = study.join("graded/01-graded-dynamics");
    std::fs::create_dir_all(stage.join("checkpoint")).unwrap();
    std::fs::write(study.join("study.toml"), "case = \"EV2\"\n").unwrap();
    std::fs::write(stage.join("checkpoint/state.bin"), [7u8; 64]).unwrap();
    std::fs::write(stage.join("config.toml"), "[run]\n").unwrap();
    let energy = "# step, time\n0,0.0,1\n1000,0.1,1\n";
    std::fs::write(stage.join("energy.csv"), energy).unwrap();
    let tool = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/longrun.sh");
    let sh = |args: &[&Path], force: bool| {
        let mut c = Command::new("bash");
        c.arg(&tool).args(args).current_dir(dir.path());
        if force {
            c.env("FORCE", "1");
        }
        c
    };
    let carry = dir.path().join("carry");
    succeed(&mut sh(&[Path::new("save"), &study, &carry], false));
    let manifest = std::fs::read_to_string(carry.join("MANIFEST")).unwrap();
    assert!(
        manifest.contains("graded/01-graded-dynamics: t = 0.1"),
        "{manifest}"
    );

    let back = dir.path().join("back");
    let restore = |force: bool| sh(&[Path::new("restore"), &carry, &back], force);
    let b = back.join("graded/01-graded-dynamics");
    let journal = || std::fs::read_to_string(b.join("energy.csv")).unwrap();
    succeed(&mut restore(false));
    assert_eq!(
        std::fs::read(b.join("checkpoint/state.bin")).unwrap(),
        [7u8; 64]
    );
    assert_eq!(journal(), energy);
    // the same time again is not further: restored
    succeed(&mut restore(false));

    // the restored study ran on: refused (exit 3, naming the stage), unless FORCE=1
    let further = format!("{energy}2000,0.2,1\n");
    std::fs::write(b.join("energy.csv"), &further).unwrap();
    let o = restore(false).output().unwrap();
    assert_eq!(o.status.code(), Some(3));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("01-graded-dynamics") && err.contains("t = 0.2"),
        "{err}"
    );
    assert_eq!(journal(), further);
    succeed(&mut restore(true));
    assert_eq!(journal(), energy);
}

/// `tools/longrun_autosave.sh RUNS_FILE 0`: the running study (a stand-in that writes a
/// checkpoint and its journal when stopped, as granflow does) is stopped by SIGTERM, its carry
/// saved into the checkout and committed there, and the study started again with the same
/// arguments, in the directory above its binary, pinned to the cores its `cpu=` field names, at
/// nice 19 in an autogroup of its own (`tools/lowprio.sh`).
#[test]
fn autosave_stops_saves_commits_and_restarts_a_run() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let git = |args: &[&str]| {
        succeed(
            Command::new("git")
                .args(["-c", "user.name=t", "-c", "user.email=t@t"])
                .args(args)
                .current_dir(root.join("repo")),
        )
    };
    std::fs::create_dir_all(root.join("repo/tools")).unwrap();
    std::fs::create_dir_all(root.join("repo/examples/longruns")).unwrap();
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    std::fs::copy(
        here.join("tools/longrun.sh"),
        root.join("repo/tools/longrun.sh"),
    )
    .unwrap();
    std::fs::write(root.join("repo/examples/longruns/README.md"), "carries\n").unwrap();
    git(&["init", "-q"]);
    git(&["add", "."]);
    git(&["commit", "-q", "-m", "start"]);
    // the stand-in study: on SIGTERM it writes its stage and ends; it counts its starts
    let bin = root.join("runs/bin/fake");
    std::fs::create_dir_all(bin.parent().unwrap()).unwrap();
    let script = r#"#!/usr/bin/env bash
out=${@: -1}
echo "start $*" >> starts.log
stop() {
    mkdir -p "$out/graded/01-graded-dynamics/checkpoint"
    echo 'case = "EV2"' > "$out/study.toml"
    echo state > "$out/graded/01-graded-dynamics/checkpoint/state.bin"
    printf '# step, time\n0,0.0,1\n1000,0.1,1\n' > "$out/graded/01-graded-dynamics/energy.csv"
    exit 0
}
trap stop TERM
# wait without forking: a child between fork and exec carries this script's command line, and
# `pgrep -f` would count it as a second run (CI saw two pids once)
exec 9<> <(:)
while true; do read -t 0.1 -u 9 || true; done
"#;
    std::fs::write(&bin, script).unwrap();
    Command::new("chmod").arg("+x").arg(&bin).status().unwrap();
    let out = root.join("runs/study-X");
    let runs = root.join("runs.txt");
    // the first core this test may run on (a CI runner may not allow core 0)
    let own = std::fs::read_to_string("/proc/self/status").unwrap();
    let cpu: String = own
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .unwrap()
        .trim()
        .chars()
        .take_while(|c| c.is_ascii_digit())
        .collect();
    std::fs::write(
        &runs,
        format!(
            "# a comment\n\nX {} abc1234 cpu={cpu} study --out {}\n",
            bin.display(),
            out.display()
        ),
    )
    .unwrap();
    let pattern = format!("--out {}$", out.display());
    // the pids of the stand-in's command line (`-o`: the oldest only)
    let pgrep = |oldest: bool| -> Vec<String> {
        let mut c = Command::new("pgrep");
        if oldest {
            c.arg("-o");
        }
        let o = c.args(["-f", "--", &pattern]).output().unwrap();
        String::from_utf8_lossy(&o.stdout)
            .split_whitespace()
            .map(str::to_string)
            .collect()
    };
    let running = || pgrep(false).len();
    let first = Command::new(&bin)
        .args(["study", "--out"])
        .arg(&out)
        .current_dir(root.join("runs"))
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(300));
    assert_eq!(running(), 1);

    // (under `timeout`: a cycle that never ends fails the test instead of hanging the suite)
    succeed(
        Command::new("timeout")
            .args(["60", "bash"])
            .arg(here.join("tools/longrun_autosave.sh"))
            .arg(&runs)
            .arg("0")
            .env("GRANFLOW_REPO", root.join("repo")),
    );
    let mut first = first;
    assert!(
        first.wait().unwrap().success(),
        "stopped by SIGTERM, its stage written"
    );
    let manifest = std::fs::read_to_string(root.join("repo/examples/longruns/X/MANIFEST")).unwrap();
    assert!(
        manifest.contains("graded/01-graded-dynamics: t = 0.1")
            && manifest.contains("granflow abc1234"),
        "{manifest}"
    );
    assert!(git(&["log", "--oneline", "-1"]).contains("longruns: autosave"));
    assert!(
        git(&["status", "--porcelain"]).trim().is_empty(),
        "everything committed"
    );
    // started again, in the directory above its binary
    std::thread::sleep(std::time::Duration::from_millis(300));
    assert_eq!(running(), 1, "restarted");
    let starts = std::fs::read_to_string(root.join("runs/starts.log")).unwrap();
    assert_eq!(starts.lines().count(), 2, "{starts}");
    // with the same arguments (`cpu=` is the script's, not the study's), pinned to that core
    assert_eq!(
        starts.lines().nth(1).unwrap(),
        format!("start study --out {}", out.display())
    );
    let pid = pgrep(true).pop().expect("the restarted stand-in");
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    assert!(
        status.contains(&format!("Cpus_allowed_list:\t{cpu}\n")),
        "{pid}: {status}"
    );
    // at nice 19, in an autogroup of its own at nice 19 where the kernel has autogroups
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let after_name = &stat[stat.rfind(')').unwrap() + 2..];
    let nice = after_name.split_whitespace().nth(16).unwrap();
    assert_eq!(nice, "19", "{stat}");
    // (where this machine lets a new session set its autogroup's nice at all: a container may not)
    let settable = Command::new("setsid")
        .args(["-w", "bash", "-c", "echo 19 > /proc/self/autogroup"])
        .status()
        .is_ok_and(|s| s.success());
    if let (true, Ok(group)) = (
        settable,
        std::fs::read_to_string(format!("/proc/{pid}/autogroup")),
    ) {
        let own = std::fs::read_to_string("/proc/self/autogroup").unwrap();
        assert!(group.trim_end().ends_with("nice 19"), "{group}");
        assert_ne!(group, own, "a session of its own");
    }
    // the restarted stand-in ends before the directory goes
    Command::new("pkill")
        .args(["-TERM", "-f", "--", &pattern])
        .status()
        .unwrap();
    for _ in 0..50 {
        if running() == 0 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    assert_eq!(running(), 0);
}

/// An analysis directory whose profiles.json has the depth averages `compare_profiles.py`
/// reads: v_x of A and B (with φ 0.3 and 0.2), and every other quantity `base` ± 1 % of it.
fn profiles(dir: &Path, angle: f64, vx: (f64, f64), base: f64, arrested: bool) {
    std::fs::create_dir_all(dir).unwrap();
    let q = |m: f64| format!("{{\"mean\": {m}, \"err\": {}}}", 0.01 * m.abs());
    let sp = |vx: f64, phi: f64| {
        format!(
            "{{\"phi_dense\": {{\"mean\": {phi}, \"err\": 0.0}}, \"vx_dense\": {{\"mean\": {vx}, \"err\": 0.01}}}}"
        )
    };
    let json = format!(
        "{{\"angle_deg\": {angle}, \"t_first\": 500, \"t_last\": 1500, \"n_sets\": 4, \
         \"delta\": {d}, \"gamma_dot\": {d}, \"tau_xy\": {t}, \"pressure\": {d}, \"phi\": {d}, \
         \"mu\": {d}, \"inertial_number\": {d}, \
         \"mid_slope\": {{\"value\": {base}, \"err\": {e}}}, \"species\": [{a}, {b}]}}",
        d = q(base),
        t = q(-base),
        e = 0.01 * base,
        a = sp(vx.0, 0.3),
        b = sp(vx.1, 0.2),
    );
    std::fs::write(dir.join("profiles.json"), json).unwrap();
    let state = if arrested {
        "{\"arrested_at\": 700.5, \"steady\": null}"
    } else {
        "{\"arrested_at\": null, \"steady\": {\"steady_from\": 600, \"reached_at\": 1100}}"
    };
    std::fs::write(dir.join("flow_state.json"), state).unwrap();
}

/// The mixture's v_x is the φ-weighted mean of the species'; each change is in per cent and
/// in combined standard errors; |τ_xy| is compared, not the signed σ_xy; an arrest is named.
#[test]
fn compare_profiles_gives_each_change_in_combined_errors() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    profiles(&a, 24.0, (2.0, 3.0), 10.0, false);
    profiles(&b, 25.0, (4.0, 4.0), 10.5, true);
    let csv = dir.path().join("rows.csv");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/compare_profiles.py");
    let out = succeed(
        Command::new("python3")
            .arg(&script)
            .arg(&a)
            .arg(&b)
            .arg("--csv")
            .arg(&csv),
    );
    // v_x: (0.3·2 + 0.2·3)/0.5 = 2.4 ± (0.3 + 0.2)·0.01/0.5 = 0.01
    assert!(out.contains("| 2.4 ± 0.01 |"), "{out}");
    assert!(out.contains("steady from 600 (verdict at 1100)"), "{out}");
    assert!(out.contains("ARRESTED at 700.5"), "{out}");
    // 10 ± 0.1 → 10.5 ± 0.105: +5 %, z = 0.5 / 0.145 = +3.4, for |τ_xy| as for P
    assert_eq!(out.matches("+5.00 % (z +3.4)").count(), 8, "{out}");
    // v_x 2.4 → 4.0: +66.67 %, z = 1.6 / (0.01·√2)
    assert!(out.contains("+66.67 % (z +113.1)"), "{out}");
    let rows = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(rows.lines().count(), 3, "{rows}");
    assert!(rows.lines().nth(2).unwrap().contains("ARRESTED"), "{rows}");
}
