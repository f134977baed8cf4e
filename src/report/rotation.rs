//! The rotation analysis's files: `rotation.csv` (slab columns), `rotation.json` (the report) and
//! `rotation.svg` (|mean ω_z| per species and ½|γ̇| against y).

use std::path::Path;

use super::files;
use super::plot::{self, Series, Style};
use crate::analysis::common::{other, Column};
use crate::analysis::rotation::RotationReport;
use crate::stream::ConsumerError;

/// Writes `rotation.csv`, `rotation.json` and `rotation.svg` into `dir`.
pub fn write(report: &RotationReport, cols: &[Column], dir: &Path) -> Result<(), ConsumerError> {
    files::write_csv(&dir.join("rotation.csv"), cols)?;
    files::write_json(&dir.join("rotation.json"), report)?;
    let col = |name: &str| {
        cols.iter()
            .find(|c| c.header.starts_with(&format!("{name} [")))
    };
    let mut series = Vec::new();
    if let Some(y) = col("y_mid") {
        let pts = |c: &Column| -> Vec<(f64, f64)> {
            y.values
                .iter()
                .copied()
                .zip(c.values.iter().copied())
                .collect()
        };
        for sp in &report.species {
            let l = &sp.letter;
            if let (Some(w), Some(e)) = (
                col(&format!("abs_mean_omega_z_{l}")),
                col(&format!("abs_mean_omega_z_{l}_err")),
            ) {
                series.push(
                    Series::points(format!("|mean omega_z| {l} ({})", sp.name), pts(w))
                        .with_errors(e.values.clone()),
                );
            }
        }
        if let Some(h) = col("half_abs_gamma_dot") {
            series.push(Series::line("|gamma_dot|/2", pts(h)).with_style(Style::Line));
        }
    }
    plot::line_plot(
        &dir.join("rotation.svg"),
        "Rotation against the continuum value",
        "y [d]",
        "angular velocity [sqrt(g/d)]",
        &series,
    )
    .map_err(|e| other("rotation.svg", e))?;
    Ok(())
}
