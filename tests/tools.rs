//! The pure-Python tools whose numbers README and `examples/` quote for runs in progress:
//! `tools/longrun_progress.py` on a journal with known centroids.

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

fn progress(dir: &Path, extra: &[&str]) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/longrun_progress.py");
    let o = Command::new("python3")
        .arg(&script)
        .arg(dir)
        .args(extra)
        .output()
        .expect("python3 runs");
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    text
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
