//! The centroid analysis's files: `centroids.csv` (per-frame centroid heights), `centroids.json`
//! (the report, fits and steady state) and `centroids.svg` (the scaled rise (y_G − y_b)/δ against
//! t/√(δ/g), with the fitted curves).

use std::path::Path;

use super::files;
use super::plot::{self, Series};
use crate::analysis::centroid::CentroidOutcome;
use crate::analysis::common::other;
use crate::analysis::fit;
use crate::stream::ConsumerError;

/// Writes `centroids.csv`, `centroids.json` and `centroids.svg` into `dir`.
pub fn write(o: &CentroidOutcome, dir: &Path) -> Result<(), ConsumerError> {
    let report = &o.report;
    files::write_csv(&dir.join("centroids.csv"), &o.columns)?;
    files::write_json(&dir.join("centroids.json"), &o.report)?;
    let mut series = Vec::new();
    if let (Some(d), Some(t0), Some(u)) = (report.delta, report.time_origin, report.time_unit) {
        let tmax = o.time.last().map_or(0.0, |t| (t - t0) / u);
        for (s, sc) in report.species.iter().enumerate() {
            // At most ~400 plotted points per species (every k-th frame; the CSV has all).
            let every = o.time.len().div_ceil(400).max(1);
            let pts: Vec<(f64, f64)> = o
                .time
                .iter()
                .zip(&o.yg[s])
                .step_by(every)
                .map(|(t, y)| ((t - t0) / u, (y - report.base_surface) / d))
                .collect();
            series.push(Series::points(format!("{} ({})", sc.letter, sc.name), pts));
            if let Some(f) = &sc.fit {
                let line: Vec<(f64, f64)> = (0..=200)
                    .map(|k| {
                        let t = tmax * k as f64 / 200.0;
                        (t, fit::centroid_model(t, f.y0, f.yf, f.tau_c))
                    })
                    .collect();
                series.push(Series::line(
                    format!("fit {}: tau_c = {:.3}", sc.letter, f.tau_c),
                    line,
                ));
            }
        }
    }
    plot::line_plot(
        &dir.join("centroids.svg"),
        "Centroid rise",
        "t / sqrt(delta/g) [-]",
        "(y_G - y_base) / delta [-]",
        &series,
    )
    .map_err(|e| other("centroids.svg", e))?;
    Ok(())
}
