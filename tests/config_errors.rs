//! Bad input is refused before anything runs, with the field's name and allowed range.

use std::process::Command;

/// `granflow run` on a config file (with RUST_BACKTRACE=1, which must not show backtraces for
/// user errors).
fn run_with(toml: &str) -> (bool, String, tempfile::TempDir) {
    let (code, err, dir) = run_code(toml);
    (code == Some(0), err, dir)
}

/// [`run_with`], with the exit code.
fn run_code(toml: &str) -> (Option<i32>, String, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, toml).unwrap();
    let out = dir.path().join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_granflow"))
        .args(["run", "--quiet", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out)
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).to_string(),
        dir,
    )
}

fn refused(toml: &str, expect: &[&str]) {
    let (code, err, dir) = run_code(toml);
    assert_eq!(code, Some(3), "bad input exits with 3: {toml}\n{err}");
    assert!(
        !err.contains("stack backtrace"),
        "a backtrace for a user error: {err}"
    );
    assert!(err.contains("granflow: error: "), "{err}");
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
        &["species[0].lambda", "[1, 2]"],
    );
    refused("[chute]\nlx = 2.0\n", &["chute.lx", "3 x the largest body"]);
    refused(
        "[init]\nmax_height = 5.0\n[[species]]\nname = \"s\"\ncount = 100000\n",
        &["more bodies than fit", "init.max_height"],
    );
}

/// The cases that got through `check` before: each is refused before anything runs, naming the
/// field and its range.
#[test]
fn values_that_used_to_pass_are_refused() {
    refused("[run]\nduration = 1e300\n", &["run.duration", "steps"]);
    refused("[run]\ndt = 1e-300\n", &["run.d"]);
    refused(
        "[analysis.slabs]\nbin_dy = 1e-9\n",
        &["analysis.slabs.bin_dy", "[0.01, 100]"],
    );
    refused(
        "[run]\nduration = 5.0\n[analysis.averaging]\nt_start = 10.0\n",
        &["analysis.averaging.t_start", "below run.duration"],
    );
    let two = |a: &str, b: &str| {
        format!(
            "[[species]]\nname = \"{a}\"\ncount = 10\n[[species]]\nname = \"{b}\"\ncount = 10\n"
        )
    };
    refused(&two("A", "A"), &["species[1].name", "also species[0].name"]);
    refused(&two("", "B"), &["species[0].name"]);
    refused(&two("base", "B"), &["species[0].name", "base"]);
    refused(
        "[init]\nmode = \"lammps\"\ndata_file = \"missing.data\"\n",
        &["init.data_file", "no such file"],
    );
    refused(
        "[chute]\nescape_height = 3.0\n",
        &["chute.escape_height", "lattice"],
    );
    refused(
        "[[species]]\nname = \"d\"\nshape = \"dumbbell\"\nlambda = 2.5\ncount = 10\n",
        &["species[0].lambda", "[1, 2]"],
    );
    refused(
        "[chute]\nbase_lambda = 2.5\n",
        &["chute.base_lambda", "[1, 2]"],
    );
    refused(
        "[[species]]\nname = \"s\"\ncount = -1\n",
        &["species[0].count"],
    );
    // a TOML syntax error names the file
    let (ok, err, _dir) = run_with("[run\n");
    assert!(!ok && err.contains("bad.toml"), "{err}");
}

#[test]
fn analysis_messages_name_the_field_once() {
    let (ok, err, _dir) = run_with("[analysis.averaging]\nn_sets = 0\n");
    assert!(!ok);
    assert!(
        err.contains("analysis.averaging.n_sets") && !err.contains("analysis.analysis"),
        "{err}"
    );
}

#[test]
fn a_relative_data_file_is_read_beside_the_config() {
    let dir = tempfile::tempdir().unwrap();
    let sub = dir.path().join("deck");
    std::fs::create_dir_all(&sub).unwrap();
    std::fs::write(sub.join("x.data"), "").unwrap();
    std::fs::write(
        sub.join("c.toml"),
        "[init]\nmode = \"lammps\"\ndata_file = \"x.data\"\n",
    )
    .unwrap();
    let cfg = granflow::config::Config::from_file(&sub.join("c.toml")).unwrap();
    assert_eq!(
        std::path::Path::new(&cfg.init.data_file),
        sub.join("x.data")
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
