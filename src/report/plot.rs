//! Small SVG plotting helpers over plotters' `SVGBackend` (no system fonts needed: text is
//! written as SVG `<text>` elements and laid out by the viewer).
//!
//! - [`line_plot`]: one set of axes with several [`Series`];
//! - [`panels`]: a multi-panel figure, `cols` panels per row, each a [`Panel`].
//!
//! Series are drawn as lines, points or both, with optional symmetric y error bars. Non-finite
//! points are skipped; a panel without any finite point is drawn with unit axes and a "no data"
//! note, so an SVG is always written. Axis labels should carry units, e.g. `"y [d]"`.

use std::path::Path;

use plotters::prelude::*;

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// A polyline through the points (in the given order).
    Line,
    /// A filled circle at each point.
    Points,
    /// Both.
    LinePoints,
}

/// One data series.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend text (empty: no legend entry).
    pub name: String,
    /// `(x, y)` points.
    pub points: Vec<(f64, f64)>,
    /// Optional symmetric y errors, one per point (NaN: no bar).
    pub y_err: Option<Vec<f64>>,
    /// Drawing style.
    pub style: Style,
    /// Optional text beside each point (points styles only; empty: none).
    pub labels: Option<Vec<String>>,
}

impl Series {
    /// A line series.
    pub fn line(name: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series {
            name: name.into(),
            points,
            y_err: None,
            style: Style::Line,
            labels: None,
        }
    }

    /// A point series.
    pub fn points(name: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series {
            name: name.into(),
            points,
            y_err: None,
            style: Style::Points,
            labels: None,
        }
    }

    /// The same series with y error bars.
    pub fn with_errors(mut self, err: Vec<f64>) -> Series {
        self.y_err = Some(err);
        self
    }

    /// The same series with a text label beside each point (e.g. the case name).
    pub fn with_labels(mut self, labels: Vec<String>) -> Series {
        self.labels = Some(labels);
        self
    }

    /// The same series with another style.
    pub fn with_style(mut self, style: Style) -> Series {
        self.style = style;
        self
    }
}

/// One panel of a multi-panel figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Panel caption.
    pub title: String,
    /// x-axis label, with unit.
    pub x_label: String,
    /// y-axis label, with unit.
    pub y_label: String,
    /// The series.
    pub series: Vec<Series>,
}

/// A plotting failure.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Creating the output directory failed.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// The drawing backend failed.
    #[error("plotting failed: {0}")]
    Draw(String),
}

fn draw_err(e: impl std::fmt::Debug) -> PlotError {
    PlotError::Draw(format!("{e:?}"))
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// One plot: writes an SVG of 640 × 480 pixels to `path`.
pub fn line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<(), PlotError> {
    let panel = Panel {
        title: String::new(),
        x_label: x_label.to_string(),
        y_label: y_label.to_string(),
        series: series.to_vec(),
    };
    render(path, title, std::slice::from_ref(&panel), 1, (640, 480))
}

/// A multi-panel figure, `cols` panels per row (420 × 320 pixels per panel), with an overall
/// title.
pub fn panels(path: &Path, title: &str, panels: &[Panel], cols: usize) -> Result<(), PlotError> {
    let cols = cols.max(1);
    let rows = panels.len().div_ceil(cols).max(1);
    let size = (420 * cols as u32, 320 * rows as u32 + 40);
    render(path, title, panels, cols, size)
}

fn finite_range(vals: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for v in vals {
        if v.is_finite() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if lo <= hi {
        Some((lo, hi))
    } else {
        None
    }
}

fn padded(r: Option<(f64, f64)>) -> (f64, f64) {
    match r {
        None => (0.0, 1.0),
        Some((lo, hi)) if hi - lo <= 1e-12 * (lo.abs() + hi.abs()) || hi == lo => {
            let w = if lo == 0.0 { 0.5 } else { 0.1 * lo.abs() };
            (lo - w, hi + w)
        }
        Some((lo, hi)) => {
            let p = 0.05 * (hi - lo);
            (lo - p, hi + p)
        }
    }
}

fn render(
    path: &Path,
    title: &str,
    panels: &[Panel],
    cols: usize,
    size: (u32, u32),
) -> Result<(), PlotError> {
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir)?;
        }
    }
    let root = SVGBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let root = if title.is_empty() {
        root
    } else {
        root.titled(title, ("sans-serif", 20)).map_err(draw_err)?
    };
    let rows = panels.len().div_ceil(cols).max(1);
    let areas = root.split_evenly((rows, cols));
    for (area, panel) in areas.iter().zip(panels) {
        draw_panel(area, panel)?;
    }
    root.present().map_err(draw_err)?;
    Ok(())
}

/// A panel's chart: f64 data coordinates on both axes.
type Chart<'a, DB> = ChartContext<
    'a,
    DB,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// Whether point k of a series has finite coordinates (the others are skipped).
fn finite(s: &Series, k: usize) -> bool {
    let (x, y) = s.points[k];
    x.is_finite() && y.is_finite()
}

/// The y error of point k (0 where there is none or it is not finite).
fn err_of(s: &Series, k: usize) -> f64 {
    s.y_err
        .as_ref()
        .and_then(|e| e.get(k).copied())
        .filter(|e| e.is_finite())
        .unwrap_or(0.0)
}

/// The ranges of a panel's finite points: x, and y including the error bars (None: no data).
#[allow(clippy::type_complexity)]
fn data_ranges(p: &Panel) -> (Option<(f64, f64)>, Option<(f64, f64)>) {
    let xr = finite_range(p.series.iter().flat_map(|s| {
        (0..s.points.len())
            .filter(|&k| finite(s, k))
            .map(|k| s.points[k].0)
    }));
    let yr = finite_range(p.series.iter().flat_map(|s| {
        (0..s.points.len())
            .filter(|&k| finite(s, k))
            .flat_map(move |k| {
                let e = err_of(s, k);
                let y = s.points[k].1;
                [y - e, y + e]
            })
    }));
    (xr, yr)
}

/// One panel: axes over the padded ranges of its finite data (unit axes and a "no data" note
/// without any), its series, and a legend when a series has a name.
fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    p: &Panel,
) -> Result<(), PlotError> {
    let (xr, yr) = data_ranges(p);
    let no_data = xr.is_none();
    let (x0, x1) = padded(xr);
    let (y0, y1) = padded(yr);
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 15))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc(p.x_label.as_str())
        .y_desc(p.y_label.as_str())
        .x_labels(6)
        .y_labels(6)
        .light_line_style(WHITE)
        .draw()
        .map_err(draw_err)?;
    if no_data {
        chart
            .draw_series(std::iter::once(Text::new(
                "no data",
                (0.4, 0.5),
                ("sans-serif", 14).into_font(),
            )))
            .map_err(draw_err)?;
        return Ok(());
    }
    let mut any_legend = false;
    for (i, s) in p.series.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        any_legend |= draw_one_series(&mut chart, s, color)?;
    }
    if any_legend {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .draw()
            .map_err(draw_err)?;
    }
    Ok(())
}

/// Draw one series' finite points in its style (line, points with their text labels) and its
/// error bars; returns whether it got a legend entry.
fn draw_one_series<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    s: &Series,
    color: RGBColor,
) -> Result<bool, PlotError> {
    let pts: Vec<(f64, f64)> = (0..s.points.len())
        .filter(|&k| finite(s, k))
        .map(|k| s.points[k])
        .collect();
    let legend_line = matches!(s.style, Style::Line | Style::LinePoints);
    let mut labelled = false;
    if legend_line {
        let ann = chart
            .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
            .map_err(draw_err)?;
        if !s.name.is_empty() {
            ann.label(s.name.as_str()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
            labelled = true;
        }
    }
    if matches!(s.style, Style::Points | Style::LinePoints) {
        let ann = chart
            .draw_series(pts.iter().map(|&q| Circle::new(q, 3, color.filled())))
            .map_err(draw_err)?;
        if !s.name.is_empty() && !labelled {
            ann.label(s.name.as_str())
                .legend(move |(x, y)| Circle::new((x + 9, y), 3, color.filled()));
            labelled = true;
        }
        if let Some(labels) = &s.labels {
            draw_point_labels(chart, s, labels, color)?;
        }
    }
    if s.y_err.is_some() {
        draw_error_bars(chart, s, color)?;
    }
    Ok(labelled)
}

/// The non-empty text labels beside the finite points of a series, in its colour.
fn draw_point_labels<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    s: &Series,
    labels: &[String],
    color: RGBColor,
) -> Result<(), PlotError> {
    let texts: Vec<((f64, f64), String)> = (0..s.points.len())
        .filter(|&k| finite(s, k))
        .filter_map(|k| {
            labels
                .get(k)
                .filter(|t| !t.is_empty())
                .map(|t| (s.points[k], t.clone()))
        })
        .collect();
    chart
        .draw_series(texts.into_iter().map(|(q, t)| {
            EmptyElement::at(q)
                + Text::new(t, (5, -12), ("sans-serif", 11).into_font().color(&color))
        }))
        .map_err(draw_err)?;
    Ok(())
}

/// Vertical bars y ± e at the finite points of a series with a positive error.
fn draw_error_bars<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    s: &Series,
    color: RGBColor,
) -> Result<(), PlotError> {
    let bars: Vec<((f64, f64), f64)> = (0..s.points.len())
        .filter(|&k| finite(s, k) && err_of(s, k) > 0.0)
        .map(|k| (s.points[k], err_of(s, k)))
        .collect();
    chart
        .draw_series(bars.into_iter().map(|((x, y), e)| {
            PathElement::new(vec![(x, y - e), (x, y + e)], color.stroke_width(1))
        }))
        .map_err(draw_err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_svg_with_text_and_handles_empty_data() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sub/a.svg");
        let s = vec![
            Series::line("line", vec![(0.0, 0.0), (1.0, 2.0), (f64::NAN, 1.0)]),
            Series::points("pts", vec![(0.5, 1.0), (0.7, 1.5)]).with_errors(vec![0.1, f64::NAN]),
        ];
        line_plot(&p, "Title", "y [d]", "v_x [sqrt(gd)]", &s).unwrap();
        let t = std::fs::read_to_string(&p).unwrap();
        assert!(t.contains("<svg") && t.contains("<text"), "{t}");
        assert!(t.contains("v_x [sqrt(gd)]") && t.contains("Title"));
        // Empty and constant data still give a valid figure.
        let q = dir.path().join("b.svg");
        let pan = vec![
            Panel {
                title: "empty".into(),
                x_label: "x [d]".into(),
                y_label: "y [d]".into(),
                series: vec![],
            },
            Panel {
                title: "constant".into(),
                x_label: "x [d]".into(),
                y_label: "y [d]".into(),
                series: vec![Series::points("c", vec![(1.0, 3.0), (1.0, 3.0)])],
            },
            Panel {
                title: "nan".into(),
                x_label: "x [d]".into(),
                y_label: "y [d]".into(),
                series: vec![Series::line("n", vec![(f64::NAN, f64::NAN)])],
            },
        ];
        panels(&q, "Figure", &pan, 2).unwrap();
        let t = std::fs::read_to_string(&q).unwrap();
        assert!(t.contains("<svg") && t.contains("no data") && t.contains("constant"));
    }
}
