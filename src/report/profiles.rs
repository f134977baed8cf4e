//! The profiles analysis's files: `profiles.csv` (slab profiles, mean ± error over sets),
//! `profiles.json` (the dense-region summary) and `profiles.svg` (six panels: v_x, φ_B/φ with the
//! theory's curve, φ, τ_xy, P, γ̇ against y).

use std::path::Path;

use super::files;
use super::plot::{self, Panel, Series, Style};
use crate::analysis::common::other;
use crate::analysis::profiles::ProfilesResult;
use crate::stream::ConsumerError;

/// Writes `profiles.csv`, `profiles.json` and `profiles.svg` into `dir`.
pub fn write(res: &ProfilesResult, dir: &Path) -> Result<(), ConsumerError> {
    files::write_csv(&dir.join("profiles.csv"), &res.table.csv_columns())?;
    files::write_json(&dir.join("profiles.json"), &res.summary)?;
    let t = &res.table;
    let y = &t.y_mid;
    let series = |name: &str, label: &str, style: Style| -> Series {
        match t.get(name) {
            Some(c) => {
                let pts: Vec<(f64, f64)> = y.iter().copied().zip(c.mean.iter().copied()).collect();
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
    };
    let mut conc = vec![series("conc_B", "phi_B/phi", Style::Points)];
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
    let mut vx = vec![series("vx_A", "A", Style::Points)];
    if t.get("vx_B").is_some() {
        vx.push(series("vx_B", "B", Style::Line));
    }
    let panel = |title: &str, ylab: &str, s: Vec<Series>| Panel {
        title: title.to_string(),
        x_label: "y [d]".to_string(),
        y_label: ylab.to_string(),
        series: s,
    };
    let figure = vec![
        panel("(a) mean velocity", "v_x [sqrt(gd)]", vx),
        panel("(b) concentration of B", "phi_B/phi [-]", conc),
        panel(
            "(c) volume fraction",
            "phi [-]",
            vec![series("phi", "phi", Style::LinePoints)],
        ),
        panel(
            "(d) shear stress",
            "tau_xy [mg/d^2]",
            vec![series("tau_xy", "tau_xy", Style::LinePoints)],
        ),
        panel(
            "(e) pressure",
            "P [mg/d^2]",
            vec![series("P", "P", Style::LinePoints)],
        ),
        panel(
            "(f) shear rate",
            "dv_x/dy [sqrt(g/d)]",
            vec![series("gamma_dot", "gamma_dot", Style::LinePoints)],
        ),
    ];
    plot::panels(
        &dir.join("profiles.svg"),
        &format!(
            "Steady profiles{}",
            if res.summary.label.is_empty() {
                String::new()
            } else {
                format!(" - {}", res.summary.label)
            }
        ),
        &figure,
        3,
    )
    .map_err(|e| other("profiles.svg", e))?;
    Ok(())
}
