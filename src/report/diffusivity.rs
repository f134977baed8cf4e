//! The diffusivity analysis's files: `msd.csv` (mean squared displacements against lag),
//! `diffusivity.csv` (D per slab and species), `diffusivity.json` (the report) and
//! `diffusivity.svg` (D_y per species and the mixture against y).

use std::path::Path;

use super::files;
use super::plot::{self, Series, Style};
use crate::analysis::common::other;
use crate::analysis::diffusivity::DiffusivityResult;
use crate::stream::ConsumerError;

/// Writes `msd.csv`, `diffusivity.csv`, `diffusivity.json` and `diffusivity.svg` into `dir`.
pub fn write(res: &DiffusivityResult, dir: &Path) -> Result<(), ConsumerError> {
    files::write_csv(&dir.join("msd.csv"), &res.msd)?;
    files::write_csv(&dir.join("diffusivity.csv"), &res.profile)?;
    files::write_json(&dir.join("diffusivity.json"), &res.report)?;
    let col = |name: &str| {
        res.profile
            .iter()
            .find(|c| c.header.starts_with(&format!("{name} [")))
    };
    let mut series = Vec::new();
    if let Some(y) = col("y_mid") {
        for sp in &res.report.species {
            if let (Some(d), Some(e)) = (
                col(&format!("D_{}", sp.letter)),
                col(&format!("D_{}_err", sp.letter)),
            ) {
                series.push(
                    Series::points(
                        format!("{} ({})", sp.letter, sp.name),
                        y.values
                            .iter()
                            .copied()
                            .zip(d.values.iter().copied())
                            .collect(),
                    )
                    .with_errors(e.values.clone()),
                );
            }
        }
        if let Some(m) = col("D_mix") {
            series.push(
                Series::line(
                    "mixture (volume average)",
                    y.values
                        .iter()
                        .copied()
                        .zip(m.values.iter().copied())
                        .collect(),
                )
                .with_style(Style::Line),
            );
        }
    }
    plot::line_plot(
        &dir.join("diffusivity.svg"),
        "Self-diffusivity in y",
        "y [d]",
        "D [d sqrt(gd)]",
        &series,
    )
    .map_err(|e| other("diffusivity.svg", e))?;
    Ok(())
}
