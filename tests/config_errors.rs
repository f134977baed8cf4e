//! Bad input is refused before anything runs, with the field's name and allowed range.

use std::process::Command;

fn run_with(toml: &str) -> (bool, String, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, toml).unwrap();
    let out = dir.path().join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_granflow"))
        .args(["run", "--quiet", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stderr).to_string(),
        dir,
    )
}

fn refused(toml: &str, expect: &[&str]) {
    let (ok, err, dir) = run_with(toml);
    assert!(!ok, "accepted: {toml}");
    for e in expect {
        assert!(err.contains(e), "message for {toml:?} lacks {e:?}: {err}");
    }
    assert!(
        !dir.path().join("out").exists(),
        "something was written for {toml:?}"
    );
}

#[test]
fn out_of_range_fields_name_the_field_and_range() {
    refused("[run]\ndt = 0.0\n", &["run.dt", "(0, inf)"]);
    refused("[run]\ndt = -1e-4\n", &["run.dt"]);
    refused(
        "[contact]\nrestitution = 1.5\n",
        &["contact.restitution", "(0, 1]"],
    );
    refused("[contact]\nrestitution = 0.0\n", &["contact.restitution"]);
    refused(
        "[contact]\nfriction = -0.1\n",
        &["contact.friction", "[0, inf)"],
    );
    refused(
        "[[species]]\nname = \"d\"\nshape = \"dumbbell\"\nlambda = 0.9\ncount = 10\n",
        &["species[0].lambda", "[1, 3]"],
    );
    refused("[chute]\nlx = 2.0\n", &["chute.lx", "3 x the largest body"]);
    refused(
        "[init]\nmax_height = 5.0\n[[species]]\nname = \"s\"\ncount = 100000\n",
        &["more bodies than fit", "init.max_height"],
    );
}

#[test]
fn unknown_fields_are_refused_by_name() {
    refused("[run]\ndtt = 1e-4\n", &["unknown field", "dtt"]);
    refused("[chute]\nangle = 24\n", &["unknown field", "angle"]);
}

#[test]
fn too_large_time_step_is_refused() {
    refused("[run]\ndt = 1e-3\n", &["run.dt", "t_c"]);
}

#[test]
fn existing_output_is_never_overwritten() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("precious.txt"), "keep me").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_granflow"))
        .args(["run", "--quiet", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not empty"));
    assert_eq!(
        std::fs::read_to_string(out.join("precious.txt")).unwrap(),
        "keep me"
    );
}

#[test]
fn blow_up_stops_naming_step_and_bodies_and_leaves_valid_outputs() {
    // springs far too soft for the weight: overlaps beyond 10 % of d within a short time
    let toml = "[run]\nduration = 5.0\n[contact]\nkn = 20.0\n[chute]\nbase = \"flat\"\nlx = 6.0\nlz = 6.0\n[[species]]\nname = \"s\"\ncount = 300\n";
    let (ok, err, dir) = run_with(toml);
    assert!(!ok);
    assert!(
        err.contains("blow-up at step") && err.contains("between bodies"),
        "{err}"
    );
    let out = dir.path().join("out");
    assert!(out.join("checkpoint").join("state.bin").exists());
    let info = granflow::record::info(out.join("trajectory.mcap")).unwrap();
    assert!(
        info.complete,
        "the recording must be finished after a blow-up"
    );
}
