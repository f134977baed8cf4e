//! End to end (release): a sweep of two tiny runs through the built binary (pouring their base
//! at the same time), rerun (both skipped), an incomplete run resumed, `--print`, `--dry-run`,
//! then `granflow collect` on the sweep directory.

use granflow::config::Config;
use granflow::runner::run::RunStatus;
use std::path::Path;
use std::process::Command;

fn granflow(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_granflow"))
        .args(args)
        .output()
        .unwrap();
    eprintln!(
        "granflow {}:\n{}{}",
        args.join(" "),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn sweep_of_two_tiny_runs_then_collect() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = Config::default();
    cfg.chute.lx = 6.0;
    cfg.chute.lz = 6.0;
    // A fresh cache: both jobs pour the same base at once.
    cfg.chute.base_cache = tmp.path().join("cache").display().to_string();
    cfg.species[0].count = 100;
    cfg.record.enabled = false;
    cfg.run.sample_every = 200;
    std::fs::write(tmp.path().join("tiny.toml"), cfg.to_toml()).unwrap();
    let file = tmp.path().join("tiny_sweep.toml");
    std::fs::write(
        &file,
        "[sweep]\nname = \"tiny\"\njobs = 2\nthreads_per_run = 1\n\
         [[run]]\nconfig = \"tiny.toml\"\nangle_deg = [22.0, 24.0]\nduration = 3.0\naverage_from = 1.0\n",
    )
    .unwrap();
    let sw = tmp.path().join("sw");
    let out = granflow(&["sweep", s(&file), "--out", s(&sw), "--print"]);
    assert!(out.status.success());
    let lines: Vec<String> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    assert_eq!(lines.len(), 2);
    assert!(lines[0].contains(" run --config ") && lines[0].contains("configs/tiny-b22.0.toml"));
    assert!(lines[1].contains(&format!("--out {}", s(&sw.join("tiny-b24.0")))));
    let t = std::time::Instant::now();
    let out = granflow(&["sweep", s(&file), "--out", s(&sw)]);
    eprintln!("sweep: {:.1} s", t.elapsed().as_secs_f64());
    assert!(out.status.success());
    for job in ["tiny-b22.0", "tiny-b24.0"] {
        let st = RunStatus::read(&sw.join(job)).unwrap();
        assert!(st.complete, "{job}");
        assert!(sw.join(job).join("analysis/profiles.json").exists());
        assert!(sw.join(format!("{job}.log")).exists());
        let c = Config::from_file(&sw.join(job).join("config.toml")).unwrap();
        assert_eq!(c.run.duration, 3.0);
        assert_eq!(c.analysis.averaging.t_start, 1.0);
    }
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sw.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(rec["jobs"][0]["outcome"], "done");
    // Rerun: both complete, skipped.
    let out = granflow(&["sweep", s(&file), "--out", s(&sw)]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("2 skipped"));
    // An incomplete run (status says not complete, checkpoint present) is resumed.
    let st_path = sw.join("tiny-b24.0").join("status.json");
    let mut st = RunStatus::read(&sw.join("tiny-b24.0")).unwrap();
    st.complete = false;
    std::fs::write(&st_path, serde_json::to_string(&st).unwrap()).unwrap();
    let out = granflow(&["sweep", s(&file), "--out", s(&sw)]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("1 done, 1 skipped"));
    let rec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sw.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(rec["jobs"][1]["state_before"], "resume");
    assert!(rec["jobs"][1]["command"]
        .as_str()
        .unwrap()
        .contains(" run --resume "));
    assert!(RunStatus::read(&sw.join("tiny-b24.0")).unwrap().complete);
    let out = granflow(&["sweep", s(&file), "--out", s(&sw), "--dry-run"]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("complete"));
    // Collect.
    let col = tmp.path().join("col");
    let out = granflow(&["collect", s(&sw), "--out", s(&col)]);
    assert!(out.status.success());
    let csv = std::fs::read_to_string(col.join("collect.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 3, "{csv}");
    assert!(rows[1].starts_with("tiny-b22.0,run,") && rows[2].starts_with("tiny-b24.0,run,"));
    for f in [
        "collect.json",
        "rheology.json",
        "rheology.csv",
        "mu_I.svg",
        "phi_I.svg",
        "tau_c.svg",
        "xi_s.svg",
        "S.svg",
        "Pe.svg",
    ] {
        assert!(col.join(f).exists(), "{f}");
    }
    // A second collect into the same OUT is refused; a directory without inputs is an error.
    assert!(!granflow(&["collect", s(&sw), "--out", s(&col)])
        .status
        .success());
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = granflow(&["collect", s(&empty), "--out", s(&tmp.path().join("c2"))]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("empty"));
}
