//! The profiles analysis's files: `profiles.csv` (slab profiles, mean ± error over sets),
//! `profiles.json` (the dense-region summary) and `profiles.svg` (six panels: v_x, φ_B/φ with the
//! theory's curve, φ, τ_xy, P, γ̇ against y).

use std::path::Path;

use super::files;
use super::plot::{self, Panel, Series, Style};
use crate::analysis::common::other;
use crate::analysis::profiles::{ProfileTable, ProfilesResult};
use crate::stream::ConsumerError;

/// Writes `profiles.csv`, `profiles.json` and `profiles.svg` into `dir`.
pub fn write(res: &ProfilesResult, dir: &Path) -> Result<(), ConsumerError> {
    files::write_csv(&dir.join("profiles.csv"), &res.table.csv_columns())?;
    files::write_json(&dir.join("profiles.json"), &res.summary)?;
    plot::panels(
        &dir.join("profiles.svg"),
        &svg_title(&res.summary.label),
        &figure(res),
        3,
    )
    .map_err(|e| other("profiles.svg", e))?;
    Ok(())
}

/// The title of `profiles.svg`: "Steady profiles", with " - label" for a labelled run.
fn svg_title(label: &str) -> String {
    format!(
        "Steady profiles{}",
        if label.is_empty() {
            String::new()
        } else {
            format!(" - {}", label)
        }
    )
}

/// The column `name` of the table as a series against y [d], with its errors (mean ± error over
/// sets); an empty series if the table lacks it.
fn column_series(t: &ProfileTable, name: &str, label: &str, style: Style) -> Series {
    match t.get(name) {
        Some(c) => {
            let pts: Vec<(f64, f64)> = t
                .y_mid
                .iter()
                .copied()
                .zip(c.mean.iter().copied())
                .collect();
            Series {
                name: label.to_string(),
                points: pts,
                y_err: Some(c.err.clone()),
                style,
                labels: None,
            }
        }
        None => Series::points(label, Vec::new()),
    }
}

/// Panel (b): the measured φ_B/φ [-] and, where the segregation fit has a finite Pe and δ, the
/// theory's curve at 101 points of its y* range, plotted at y = y_min + y*·δ [d].
fn concentration_series(res: &ProfilesResult) -> Vec<Series> {
    let mut conc = vec![column_series(
        &res.table,
        "conc_B",
        "phi_B/phi",
        Style::Points,
    )];
    if let Some(seg) = &res.summary.segregation {
        let d = res.summary.delta.mean;
        if seg.pe.is_finite() && d.is_finite() {
            let ym = res.summary.y_min;
            let pts: Vec<(f64, f64)> = (0..=100)
                .map(|k| {
                    let ys = seg.y_star_range[0]
                        + (seg.y_star_range[1] - seg.y_star_range[0]) * k as f64 / 100.0;
                    (ym + ys * d, seg.conc_b_model(ys))
                })
                .collect();
            conc.push(Series::line(format!("theory, Pe = {:.3}", seg.pe), pts));
        }
    }
    conc
}

/// A panel of `series` against y [d].
fn panel(title: &str, ylab: &str, series: Vec<Series>) -> Panel {
    Panel {
        title: title.to_string(),
        x_label: "y [d]".to_string(),
        y_label: ylab.to_string(),
        series,
    }
}

/// The six panels of `profiles.svg`: v_x, φ_B/φ with the theory's curve, φ, τ_xy, P and the
/// shear rate γ̇ = dv_x/dy against y.
fn figure(res: &ProfilesResult) -> Vec<Panel> {
    let t = &res.table;
    let line_points = |name: &str| vec![column_series(t, name, name, Style::LinePoints)];
    let mut vx = vec![column_series(t, "vx_A", "A", Style::Points)];
    if t.get("vx_B").is_some() {
        vx.push(column_series(t, "vx_B", "B", Style::Line));
    }
    vec![
        panel("(a) mean velocity", "v_x [sqrt(gd)]", vx),
        panel(
            "(b) concentration of B",
            "phi_B/phi [-]",
            concentration_series(res),
        ),
        panel("(c) volume fraction", "phi [-]", line_points("phi")),
        panel("(d) shear stress", "tau_xy [mg/d^2]", line_points("tau_xy")),
        panel("(e) pressure", "P [mg/d^2]", line_points("P")),
        panel(
            "(f) shear rate",
            "dv_x/dy [sqrt(g/d)]",
            line_points("gamma_dot"),
        ),
    ]
}
