//! `granflow collect DIR... [--out OUT]`: one table and the cross-run figures of many study cases
//! and plain runs.
//!
//! Inputs: each DIR, in the order given, is taken itself if it is a study case (it has
//! `report/summary.json`, a [`StudySummary`]) or a plain run (`analysis/profiles.json`, a
//! [`ProfileSummary`]); otherwise its immediate subdirectories are taken, in sorted order (a
//! sweep directory). A subdirectory that looks like a run (it has `status.json`, `config.toml`,
//! `checkpoint/` or `report/`) without either file, an unreadable file, and a DIR without any
//! input are warnings; zero usable inputs is an error naming the DIRs.
//!
//! For a plain run, τ_c and ξ_s come from `analysis/centroids.json`, S from
//! `analysis/diffusivity.json` (where present), the rest from `profiles.json`. The rheology of
//! a study case is its steady state (the depth-averaged μ, φ, I and species concentrations of its
//! summary).
//!
//! Outputs in OUT (which must be absent or empty): `collect.csv` and `collect.json` (one row per
//! input, [`CollectRow`]); `rheology.json`, `rheology.csv`, `mu_I.svg`, `phi_I.svg`
//! ([`crate::study::rheology`] over every input); `tau_c.svg`, `xi_s.svg`, `S.svg`, `Pe.svg`
//! (each two panels: against d_g^B/d_g^A and against r_g^B/r_g^A, points labelled by case;
//! inputs with a missing value are left out).

// Units are written in brackets ("[d]"), which rustdoc would read as links.
#![allow(rustdoc::broken_intra_doc_links)]

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::summary::{StudySummary, Value};
use crate::analysis::common::{ContactStressSource, CsvTable, SpeciesInfo, Stat};
use crate::analysis::profiles::{ProfileSummary, SpeciesSummary};
use crate::analysis::settings::{DMixChoice, PhiMode};
use crate::report::files::fmt_num;
use crate::report::plot::{self, Panel, Series};
use crate::study::rheology::{collect_rheology, write_rheology};

/// A collection error.
#[derive(Debug, thiserror::Error)]
pub enum CollectError {
    /// No study report or run analysis in any of the directories.
    #[error("no study report (report/summary.json) or run analysis (analysis/profiles.json) found in {dirs}")]
    NoInputs { dirs: String },
    /// The output directory exists and is not empty.
    #[error("output directory {0} exists and is not empty; choose another --out (nothing was overwritten)")]
    OutExists(String),
    /// Writing an output failed.
    #[error("{path}: {msg}")]
    Output { path: String, msg: String },
}

/// One input's row of `collect.csv` / `collect.json`. Missing values are `null` (empty cells).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct CollectRow {
    /// Label: the input directory's name (its path if two have the same name).
    pub label: String,
    /// "study" or "run".
    pub kind: String,
    /// Study case name (studies only).
    pub case: Option<String>,
    /// The input directory.
    pub dir: String,
    /// Inclination β [deg].
    pub angle_deg: Option<f64>,
    /// Species names, A first, joined by " + ".
    pub species: String,
    /// d_g^B / d_g^A (two species).
    pub dg_ratio: Option<f64>,
    /// r_g^B / r_g^A from the paper's table (two species in the table).
    pub rg_ratio: Option<f64>,
    /// Flowing-layer thickness δ [d].
    pub delta: Value,
    /// τ_c of A, in t′ = t/√(δ/g) [-].
    pub tau_c_a: Option<f64>,
    /// τ_c of B [-].
    pub tau_c_b: Option<f64>,
    /// ξ_s of A [-].
    pub xi_s_a: Option<f64>,
    /// ξ_s of B [-].
    pub xi_s_b: Option<f64>,
    /// Segregation flux S [√(gd)].
    pub segregation_flux: Value,
    /// Péclet number [-].
    pub pe: Value,
    /// Mid-layer slope d(φ_B/φ)/dy [1/d].
    pub mid_slope: Value,
    /// Depth-averaged μ [-].
    pub mu: Value,
    /// Depth-averaged φ [-].
    pub phi: Value,
    /// Depth-averaged inertial number I [-].
    pub inertial_number: Value,
    /// The flow arrested (a study's stage, or a run whose kinetic energy collapsed by the
    /// guard's test, [`crate::analysis::flow_state::arrest_time`]): where, and when. Such a
    /// row is kept out of the μ(I) and φ(I) fits.
    pub arrested: Option<String>,
}

/// `collect.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct CollectReport {
    /// One row per input, in input order.
    pub rows: Vec<CollectRow>,
    /// Skipped directories and unreadable files.
    pub warnings: Vec<String>,
    /// The files written into OUT, sorted.
    pub files: Vec<String>,
}

enum Input {
    Study(PathBuf, StudySummary),
    Run(PathBuf, ProfileSummary),
}

impl Input {
    /// The input directory.
    fn dir(&self) -> &Path {
        match self {
            Input::Study(d, _) | Input::Run(d, _) => d,
        }
    }
}

fn read_json<T: serde::de::DeserializeOwned>(p: &Path) -> Result<T, String> {
    let text = std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?;
    serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))
}

fn study_file(dir: &Path) -> PathBuf {
    dir.join("report").join("summary.json")
}

fn run_file(dir: &Path) -> PathBuf {
    dir.join("analysis").join("profiles.json")
}

/// The input in `dir`, if any: Ok(None) when it holds neither file.
fn classify(dir: &Path) -> Result<Option<Input>, String> {
    let s = study_file(dir);
    if s.is_file() {
        return read_json(&s).map(|v| Some(Input::Study(dir.to_path_buf(), v)));
    }
    let r = run_file(dir);
    if r.is_file() {
        return read_json(&r).map(|v| Some(Input::Run(dir.to_path_buf(), v)));
    }
    Ok(None)
}

fn looks_like_run(dir: &Path) -> bool {
    ["status.json", "config.toml", "checkpoint", "report"]
        .iter()
        .any(|f| dir.join(f).exists())
}

fn find_inputs(dirs: &[PathBuf], warnings: &mut Vec<String>) -> Vec<Input> {
    let mut out = Vec::new();
    for d in dirs {
        if !d.is_dir() {
            warnings.push(format!("{}: not a directory, skipped", d.display()));
            continue;
        }
        match classify(d) {
            Ok(Some(i)) => {
                out.push(i);
                continue;
            }
            Ok(None) => {}
            Err(e) => {
                warnings.push(format!("{e}; skipped"));
                continue;
            }
        }
        let mut subs: Vec<PathBuf> = match std::fs::read_dir(d) {
            Ok(rd) => rd
                .filter_map(|e| e.ok())
                .map(|e| e.path())
                .filter(|p| p.is_dir())
                .collect(),
            Err(e) => {
                warnings.push(format!("{}: {e}; skipped", d.display()));
                continue;
            }
        };
        subs.sort();
        let before = out.len();
        for s in subs {
            match classify(&s) {
                Ok(Some(i)) => out.push(i),
                Ok(None) if looks_like_run(&s) => warnings.push(format!(
                    "{}: neither report/summary.json nor analysis/profiles.json (incomplete run?); skipped",
                    s.display()
                )),
                Ok(None) => {}
                Err(e) => warnings.push(format!("{e}; skipped")),
            }
        }
        if out.len() == before {
            warnings.push(format!(
                "{}: no study report (report/summary.json) or run analysis (analysis/profiles.json) in it or its subdirectories",
                d.display()
            ));
        }
    }
    out
}

fn opt(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

fn stat(s: &Stat) -> Value {
    Value::with_err(s.mean, s.err)
}

/// Reads `field` of species `k` of a `centroids.json`, from its fit.
fn centroid_value(c: &serde_json::Value, k: usize, field: &str) -> Option<f64> {
    c.get("species")?.get(k)?.get("fit")?.get(field)?.as_f64()
}

fn run_row(
    dir: &Path,
    label: String,
    p: &ProfileSummary,
    warnings: &mut Vec<String>,
) -> CollectRow {
    let sp = &p.species;
    let two = sp.len() == 2;
    let dg_ratio = two
        .then(|| sp[1].species.d_geometric / sp[0].species.d_geometric)
        .and_then(opt);
    let rg_ratio = if two {
        let rg = |s: &SpeciesSummary| {
            crate::study::tables::table_rg(s.species.d_component, s.species.aspect_ratio)
        };
        rg(&sp[0]).zip(rg(&sp[1])).map(|(a, b)| b / a)
    } else {
        None
    };
    let an = dir.join("analysis");
    let read_opt = |name: &str, warnings: &mut Vec<String>| -> Option<serde_json::Value> {
        let f = an.join(name);
        if !f.is_file() {
            return None;
        }
        match read_json(&f) {
            Ok(v) => Some(v),
            Err(e) => {
                warnings.push(format!("{e}; its values are left empty"));
                None
            }
        }
    };
    let cen = read_opt("centroids.json", warnings);
    let dif = read_opt("diffusivity.json", warnings);
    let c = |k: usize, f: &str| cen.as_ref().and_then(|c| centroid_value(c, k, f));
    let mid = p.mid_slope.clone().unwrap_or_default();
    let jd = |f: &str| {
        dif.as_ref()
            .and_then(|d| d.get("mixture_dense")?.get(f)?.as_f64())
    };
    let (sv, se) = crate::analysis::mid_slope::segregation_flux(jd("value"), jd("err"), &mid);
    let s_flux = Value { value: sv, err: se };
    let seg = p.segregation.as_ref();
    CollectRow {
        label,
        kind: "run".into(),
        case: None,
        dir: dir.display().to_string(),
        angle_deg: p.angle_deg,
        species: sp
            .iter()
            .map(|s| s.species.name.as_str())
            .collect::<Vec<_>>()
            .join(" + "),
        dg_ratio,
        rg_ratio,
        delta: stat(&p.delta),
        tau_c_a: c(0, "tau_c"),
        tau_c_b: c(1, "tau_c"),
        xi_s_a: c(0, "xi_s"),
        xi_s_b: c(1, "xi_s"),
        segregation_flux: s_flux,
        pe: seg
            .map(|s| Value::with_err(s.pe, s.pe_err))
            .unwrap_or_default(),
        mid_slope: Value::with_err(mid.value, mid.err),
        mu: stat(&p.mu),
        phi: stat(&p.phi),
        inertial_number: stat(&p.inertial_number),
        arrested: run_arrested(dir).map(|t| format!("the flow arrested at t = {t:.1}")),
    }
}

/// When the run in `dir` arrested, by the flow guard's test on its `energy.csv` (kinetic
/// energy per body, no v_x there) with the body count of its `config.toml`; None if it kept
/// flowing or the files are missing.
fn run_arrested(dir: &Path) -> Option<f64> {
    let cfg = crate::config::Config::from_file(&dir.join("config.toml")).ok()?;
    let n: usize = cfg.species.iter().map(|s| s.count).sum();
    let table = CsvTable::read_rows(&dir.join("energy.csv")).ok()?;
    let (mut t, mut ke) = (Vec::new(), Vec::new());
    for r in 0..table.rows.len() {
        let (a, b) = (table.number(r, 1), table.number(r, 2));
        if a.is_finite() && b.is_finite() {
            t.push(a);
            ke.push(b);
        }
    }
    crate::analysis::flow_state::arrest_time(&t, &ke, None, n, &Default::default())
}

fn study_row(dir: &Path, label: String, s: &StudySummary) -> CollectRow {
    let sp = |k: usize| s.species.get(k);
    CollectRow {
        label,
        kind: "study".into(),
        case: Some(s.case.clone()),
        dir: dir.display().to_string(),
        angle_deg: opt(s.angle_deg),
        species: s
            .species
            .iter()
            .map(|x| x.name.as_str())
            .collect::<Vec<_>>()
            .join(" + "),
        dg_ratio: opt(s.dg_ratio),
        rg_ratio: s.rg_ratio.and_then(opt),
        delta: s.delta,
        tau_c_a: sp(0).and_then(|x| x.tau_c),
        tau_c_b: sp(1).and_then(|x| x.tau_c),
        xi_s_a: sp(0).and_then(|x| x.xi_s),
        xi_s_b: sp(1).and_then(|x| x.xi_s),
        segregation_flux: s.segregation_flux,
        pe: s.pe,
        mid_slope: s.mid_slope,
        mu: s.mu,
        phi: s.phi,
        inertial_number: s.inertial_number,
        arrested: (!s.arrested.is_empty()).then(|| {
            s.arrested
                .iter()
                .map(|(stage, t)| format!("{stage} arrested at t = {t:.1}"))
                .collect::<Vec<_>>()
                .join("; ")
        }),
    }
}

fn nan_stat(v: &Value) -> Stat {
    Stat {
        mean: v.value.unwrap_or(f64::NAN),
        err: v.err.unwrap_or(f64::NAN),
    }
}

/// A study's steady state as a [`ProfileSummary`] for [`collect_rheology`]: its μ, φ, I, δ and
/// per-species φ_X = (φ_X/φ)·φ; every other field is empty (NaN).
pub fn study_as_profile(label: &str, s: &StudySummary) -> ProfileSummary {
    let phi = s.phi.value.unwrap_or(f64::NAN);
    let nan = Stat {
        mean: f64::NAN,
        err: f64::NAN,
    };
    ProfileSummary {
        label: label.to_string(),
        angle_deg: opt(s.angle_deg),
        angle_source: "study summary".into(),
        tan_beta: opt(s.angle_deg.to_radians().tan()),
        y_min: 0.0,
        base_surface: f64::NAN,
        bin_dy: 0.0,
        volume_fraction_mode: PhiMode::Centre,
        d_mix_choice: DMixChoice::Geometric,
        contact_stress_method: ContactStressSource::PerBody,
        t_start: f64::NAN,
        t_first: f64::NAN,
        t_last: f64::NAN,
        n_sets: 0,
        frames_per_set: vec![],
        delta: nan_stat(&s.delta),
        bulk_phi: nan,
        dense_region: None,
        dense_slabs: 0,
        mu: nan_stat(&s.mu),
        phi: nan_stat(&s.phi),
        inertial_number: nan_stat(&s.inertial_number),
        pressure: nan,
        tau_xy: nan,
        gamma_dot: nan,
        d_mix: nan,
        rho_p: nan,
        species: s
            .species
            .iter()
            .enumerate()
            .map(|(k, x)| {
                let conc = x.concentration.value.unwrap_or(f64::NAN);
                SpeciesSummary {
                    species: SpeciesInfo {
                        letter: x.letter.clone(),
                        id: k as u32,
                        name: x.name.clone(),
                        mass: f64::NAN,
                        volume: f64::NAN,
                        density: f64::NAN,
                        d_component: x.diameter,
                        d_geometric: x.d_g,
                        d_volume: f64::NAN,
                        d_mix: x.d_g,
                        aspect_ratio: Some(x.lambda),
                        n_components: if x.lambda == 1.0 { 1 } else { 2 },
                    },
                    phi_dense: Stat {
                        mean: conc * phi,
                        err: f64::NAN,
                    },
                    conc_dense: nan_stat(&x.concentration),
                    vx_dense: nan,
                    vx_dense_minus_first: nan,
                }
            })
            .collect(),
        mid_slope: None,
        segregation: None,
        notes: vec![],
    }
}

fn cell(v: Option<f64>) -> String {
    v.filter(|x| x.is_finite()).map(fmt_num).unwrap_or_default()
}

/// A text cell as is: the CSV writer quotes it where it needs to.
fn text_cell(s: &str) -> String {
    s.to_string()
}

/// The header of `collect.csv` (units in brackets).
pub const CSV_HEADER: &str = "label,kind,case,dir,angle_deg [deg],species,dg_ratio [-],rg_ratio [-],\
delta [d],delta_err [d],tau_c_A [-],tau_c_B [-],xi_s_A [-],xi_s_B [-],S [sqrt(gd)],S_err [sqrt(gd)],\
Pe [-],Pe_err [-],mid_slope [1/d],mid_slope_err [1/d],mu [-],mu_err [-],phi [-],phi_err [-],I [-],I_err [-],arrested";

/// `collect.csv`: [`CSV_HEADER`] then one line per row; missing values are empty cells.
pub fn csv_text(rows: &[CollectRow]) -> String {
    let mut records: Vec<Vec<String>> = vec![CSV_HEADER.split(',').map(String::from).collect()];
    for r in rows {
        let mut c = vec![
            text_cell(&r.label),
            text_cell(&r.kind),
            text_cell(r.case.as_deref().unwrap_or("")),
            text_cell(&r.dir),
            cell(r.angle_deg),
            text_cell(&r.species),
            cell(r.dg_ratio),
            cell(r.rg_ratio),
        ];
        let ve = |c: &mut Vec<String>, v: &Value| {
            c.push(cell(v.value));
            c.push(cell(v.err));
        };
        ve(&mut c, &r.delta);
        for v in [r.tau_c_a, r.tau_c_b, r.xi_s_a, r.xi_s_b] {
            c.push(cell(v));
        }
        for v in [
            &r.segregation_flux,
            &r.pe,
            &r.mid_slope,
            &r.mu,
            &r.phi,
            &r.inertial_number,
        ] {
            ve(&mut c, v);
        }
        c.push(text_cell(r.arrested.as_deref().unwrap_or("")));
        records.push(c);
    }
    crate::report::files::csv_text(&records)
}

fn out_err(p: &Path, e: impl std::fmt::Display) -> CollectError {
    CollectError::Output {
        path: p.display().to_string(),
        msg: e.to_string(),
    }
}

/// The name a row is labelled with in figures: the case, else the label.
fn fig_label(r: &CollectRow) -> String {
    r.case.clone().unwrap_or_else(|| r.label.clone())
}

fn write_figures(rows: &[CollectRow], out: &Path) -> Result<Vec<String>, CollectError> {
    let val = |v: Option<f64>| v.unwrap_or(f64::NAN);
    type Get = fn(&CollectRow) -> (Option<f64>, Option<f64>);
    /// (file, title, y label, series: (name, value and error)).
    type Fig = (
        &'static str,
        &'static str,
        &'static str,
        Vec<(&'static str, Get)>,
    );
    let figs: [Fig; 4] = [
        (
            "tau_c.svg",
            "Segregation time tau_c",
            "tau_c [t' = t/sqrt(delta/g)]",
            vec![("A", |r| (r.tau_c_a, None)), ("B", |r| (r.tau_c_b, None))],
        ),
        (
            "xi_s.svg",
            "Segregation index xi_s",
            "xi_s [-]",
            vec![("A", |r| (r.xi_s_a, None)), ("B", |r| (r.xi_s_b, None))],
        ),
        (
            "S.svg",
            "Segregation flux S",
            "S [sqrt(gd)]",
            vec![("S", |r| (r.segregation_flux.value, r.segregation_flux.err))],
        ),
        (
            "Pe.svg",
            "Peclet number",
            "Pe [-]",
            vec![("Pe", |r| (r.pe.value, r.pe.err))],
        ),
    ];
    let mut files = Vec::new();
    for (file, title, ylab, series) in figs {
        let mut panels = Vec::new();
        for (xlab, xget) in [
            (
                "d_g ratio d_g^B/d_g^A [-]",
                (|r: &CollectRow| r.dg_ratio) as fn(&CollectRow) -> Option<f64>,
            ),
            ("r_g ratio r_g^B/r_g^A [-]", |r: &CollectRow| r.rg_ratio),
        ] {
            let ss = series
                .iter()
                .map(|(name, get)| {
                    let pts = rows.iter().map(|r| (val(xget(r)), val(get(r).0))).collect();
                    let err = rows.iter().map(|r| val(get(r).1)).collect();
                    Series::points(*name, pts)
                        .with_errors(err)
                        .with_labels(rows.iter().map(fig_label).collect())
                })
                .collect();
            panels.push(Panel {
                title: format!("against the {}", &xlab[..9]),
                x_label: xlab.to_string(),
                y_label: ylab.to_string(),
                series: ss,
            });
        }
        let p = out.join(file);
        plot::panels(&p, title, &panels, 2).map_err(|e| out_err(&p, e))?;
        files.push(file.to_string());
    }
    Ok(files)
}

/// The error for zero usable inputs, naming the directories searched.
fn no_inputs(dirs: &[PathBuf]) -> CollectError {
    CollectError::NoInputs {
        dirs: dirs
            .iter()
            .map(|d| d.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
    }
}

/// The inputs' labels: their directory names, the full path where two inputs share a name.
fn input_labels(inputs: &[Input]) -> Vec<String> {
    let short: Vec<String> = inputs
        .iter()
        .map(|i| {
            let d = i.dir();
            d.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| d.display().to_string())
        })
        .collect();
    inputs
        .iter()
        .enumerate()
        .map(|(k, i)| {
            if short.iter().filter(|s| **s == short[k]).count() > 1 {
                i.dir().display().to_string()
            } else {
                short[k].clone()
            }
        })
        .collect()
}

/// One table row per input, and the rheology points (as [`ProfileSummary`]s, relabelled) of
/// the inputs whose flow did not arrest: a study whose steady run arrested has no point; an
/// arrested plain run is kept out with a warning.
fn rows_and_profiles(
    inputs: &[Input],
    labels: Vec<String>,
    warnings: &mut Vec<String>,
) -> (Vec<CollectRow>, Vec<ProfileSummary>) {
    let mut rows = Vec::new();
    let mut profiles = Vec::new();
    for (i, label) in inputs.iter().zip(labels) {
        match i {
            Input::Study(d, s) => {
                let row = study_row(d, label.clone(), s);
                // an arrested steady run has no rheology point
                if !s.arrested.iter().any(|(stage, _)| stage == "steady") {
                    profiles.push(study_as_profile(&label, s));
                }
                rows.push(row);
            }
            Input::Run(d, p) => {
                let row = run_row(d, label.clone(), p, warnings);
                if row.arrested.is_none() {
                    let mut p = p.clone();
                    p.label = label;
                    profiles.push(p);
                } else {
                    warnings.push(format!(
                        "{}: {}; kept out of the mu(I) and phi(I) fits",
                        d.display(),
                        row.arrested.as_deref().unwrap_or("")
                    ));
                }
                rows.push(row);
            }
        }
    }
    (rows, profiles)
}

/// Collects `dirs` into `out` (see the [module documentation](self)). `out` must be absent or
/// empty; it is created.
pub fn collect(dirs: &[PathBuf], out: &Path) -> Result<CollectReport, CollectError> {
    if crate::support::dirlock::has_content(out).map_err(|e| out_err(out, e))? {
        return Err(CollectError::OutExists(out.display().to_string()));
    }
    let mut warnings = Vec::new();
    let inputs = find_inputs(dirs, &mut warnings);
    if inputs.is_empty() {
        return Err(no_inputs(dirs));
    }
    let labels = input_labels(&inputs);
    let (rows, profiles) = rows_and_profiles(&inputs, labels, &mut warnings);
    std::fs::create_dir_all(out).map_err(|e| out_err(out, e))?;
    let csv = out.join("collect.csv");
    std::fs::write(&csv, csv_text(&rows)).map_err(|e| out_err(&csv, e))?;
    let rheo = collect_rheology(&profiles);
    write_rheology(&rheo, out).map_err(|e| out_err(out, e))?;
    let mut files: Vec<String> = [
        "collect.csv",
        "collect.json",
        "mu_I.svg",
        "phi_I.svg",
        "rheology.csv",
        "rheology.json",
    ]
    .map(String::from)
    .to_vec();
    files.extend(write_figures(&rows, out)?);
    files.sort();
    let report = CollectReport {
        rows,
        warnings,
        files,
    };
    let json = out.join("collect.json");
    let text = serde_json::to_string_pretty(&report).expect("plain struct") + "\n";
    std::fs::write(&json, text).map_err(|e| out_err(&json, e))?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::fit::{self, MuIParams, PhiIParams};
    use crate::study::summary::StudySpecies;

    fn info(name: &str, d: f64, lambda: f64) -> SpeciesInfo {
        SpeciesInfo {
            letter: "A".into(),
            id: 0,
            name: name.into(),
            mass: 1.0,
            volume: 0.52,
            density: 1.9,
            d_component: d,
            d_geometric: lambda.cbrt() * d,
            d_volume: 1.0,
            d_mix: lambda.cbrt() * d,
            aspect_ratio: Some(lambda),
            n_components: if lambda == 1.0 { 1 } else { 2 },
        }
    }

    const MU: MuIParams = MuIParams {
        mu_s: 0.38,
        mu_m: 0.64,
        i0: 0.28,
    };
    const PHI: PhiIParams = PhiIParams {
        phi_max: 0.6,
        b: 0.3,
        n: 1.0,
    };

    fn profile(label: &str, i: f64) -> ProfileSummary {
        let st = |m: f64| Stat {
            mean: m,
            err: 0.001,
        };
        let phi = fit::phi_of_i(&PHI, i);
        let mut p = study_as_profile(label, &StudySummary::default());
        p.angle_deg = Some(20.0 + 40.0 * i);
        p.delta = st(20.0);
        p.mu = st(fit::mu_of_i(&MU, i));
        p.phi = st(phi);
        p.inertial_number = st(i);
        p.species = vec![SpeciesSummary {
            species: info("sphere", 1.0, 1.0),
            phi_dense: st(phi),
            conc_dense: st(1.0),
            vx_dense: st(1.0),
            vx_dense_minus_first: st(0.0),
        }];
        p
    }

    fn study(case: &str, dg: f64, lambda_b: f64, tau_b: Option<f64>) -> StudySummary {
        let sp = |l: &str, lambda: f64, d: f64| StudySpecies {
            letter: l.into(),
            name: l.into(),
            lambda,
            diameter: d,
            count: 10,
            d_g: lambda.cbrt() * d,
            r_g_table: crate::study::tables::table_rg(d, Some(lambda)),
            tau_c: Some(1.5),
            xi_s: Some(-0.1),
            concentration: Value::of(0.5),
            ..Default::default()
        };
        let mut a = sp("A", 1.0, 1.0);
        a.tau_c = Some(2.0);
        let mut b = sp("B", lambda_b, 1.0);
        b.tau_c = tau_b;
        StudySummary {
            case: case.into(),
            scale: 0.4,
            angle_deg: 25.0,
            dg_ratio: dg,
            rg_ratio: Some(0.3 / 0.316),
            species: vec![a, b],
            delta: Value::with_err(18.0, 0.5),
            pe: Value::with_err(2.0, 0.2),
            segregation_flux: Value::of(0.004),
            mid_slope: Value::with_err(0.02, 0.001),
            mu: Value::with_err(fit::mu_of_i(&MU, 0.3), 0.002),
            phi: Value::with_err(fit::phi_of_i(&PHI, 0.3), 0.001),
            inertial_number: Value::with_err(0.3, 0.01),
            ..Default::default()
        }
    }

    fn write(p: &Path, text: String) {
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, text).unwrap();
    }

    #[test]
    fn collects_runs_and_studies_into_table_figures_and_rheology() {
        let tmp = tempfile::tempdir().unwrap();
        let sw = tmp.path().join("sweep");
        let is = [0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6];
        for (k, &i) in is.iter().enumerate() {
            let d = sw.join(format!("sphere-{k}"));
            write(
                &run_file(&d),
                serde_json::to_string(&profile("x", i)).unwrap(),
            );
        }
        // a run dir without analysis, and a configs dir: one warning, no crash
        write(&sw.join("broken").join("status.json"), "{}".into());
        write(&sw.join("configs").join("a.toml"), "".into());
        let st = tmp.path().join("studies");
        write(
            &study_file(&st.join("study-EV2")),
            serde_json::to_string(&study("EV2", 0.962, 1.4, Some(3.0))).unwrap(),
        );
        write(
            &study_file(&st.join("study-SS4")),
            serde_json::to_string(&study("SS4", 1.162, 1.0, None)).unwrap(),
        );
        let empty = tmp.path().join("empty");
        std::fs::create_dir_all(&empty).unwrap();
        let out = tmp.path().join("out");
        let r = collect(&[sw.clone(), st.clone(), empty.clone()], &out).unwrap();
        assert_eq!(r.rows.len(), 10);
        assert_eq!(r.rows[0].label, "sphere-0");
        assert_eq!(r.rows[8].case.as_deref(), Some("EV2"));
        assert_eq!(r.rows[9].label, "study-SS4");
        assert_eq!(r.warnings.len(), 2, "{:?}", r.warnings);
        assert!(r.warnings[0].contains("broken"));
        assert!(r.warnings[1].contains("empty"));
        let csv = std::fs::read_to_string(out.join("collect.csv")).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 11);
        assert_eq!(lines[0], CSV_HEADER);
        let ncol = CSV_HEADER.split(',').count();
        assert!(lines.iter().all(|l| l.split(',').count() == ncol));
        let col = |name: &str| {
            CSV_HEADER
                .split(',')
                .position(|h| h.starts_with(name))
                .unwrap()
        };
        let cells: Vec<&str> = lines[9].split(',').collect();
        assert_eq!(cells[col("case")], "EV2");
        assert_eq!(cells[col("dg_ratio")], "0.962");
        assert_eq!(cells[col("tau_c_B")], "3");
        assert_eq!(cells[col("Pe [-]")], "2");
        assert_eq!(cells[col("S_err")], "", "missing error: empty cell");
        let ss4: Vec<&str> = lines[10].split(',').collect();
        assert_eq!(ss4[col("tau_c_B")], "");
        let run0: Vec<&str> = lines[1].split(',').collect();
        assert_eq!(run0[col("kind")], "run");
        assert_eq!(run0[col("dg_ratio")], "");
        assert_eq!(run0[col("I [-]")], "0.05");
        for f in [
            "tau_c.svg",
            "xi_s.svg",
            "S.svg",
            "Pe.svg",
            "mu_I.svg",
            "phi_I.svg",
        ] {
            let t = std::fs::read_to_string(out.join(f)).unwrap();
            assert!(t.contains("<svg") && t.contains("<text"), "{f}");
        }
        let tau = std::fs::read_to_string(out.join("tau_c.svg")).unwrap();
        assert!(
            tau.contains("EV2") && tau.contains("SS4"),
            "points labelled by case"
        );
        // the rheology fit over the synthetic points recovers the μ(I) curve
        let rh: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("rheology.json")).unwrap())
                .unwrap();
        let sp = &rh["species"][0];
        assert_eq!(sp["runs"].as_array().unwrap().len(), 8);
        let mu = &sp["fit"]["mu"]["params"];
        assert!(
            (mu["mu_s"].as_f64().unwrap() - MU.mu_s).abs() < 1e-3,
            "{mu}"
        );
        assert!(
            (mu["mu_m"].as_f64().unwrap() - MU.mu_m).abs() < 1e-3,
            "{mu}"
        );
        assert!((mu["i0"].as_f64().unwrap() - MU.i0).abs() < 1e-3, "{mu}");
        assert_eq!(rh["points"].as_array().unwrap().len(), 10);
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("collect.json")).unwrap())
                .unwrap();
        assert_eq!(json["rows"].as_array().unwrap().len(), 10);
        assert!(json["rows"][9]["tau_c_b"].is_null());
        // deterministic: the same inputs give the same bytes
        let out2 = tmp.path().join("out2");
        collect(&[sw.clone(), st.clone(), empty.clone()], &out2).unwrap();
        for f in &r.files {
            assert_eq!(
                std::fs::read(out.join(f)).unwrap(),
                std::fs::read(out2.join(f)).unwrap(),
                "{f}"
            );
        }
        // a non-empty OUT is refused, zero inputs is an error naming the dirs
        let e = collect(std::slice::from_ref(&sw), &out)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not empty"), "{e}");
        let e = collect(std::slice::from_ref(&empty), &tmp.path().join("o3"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no study report") && e.contains("empty"), "{e}");
        assert!(!tmp.path().join("o3").exists());
    }

    #[test]
    fn table_rg_matches_the_papers_rows() {
        assert_eq!(crate::study::tables::table_rg(1.0, Some(1.0)), Some(0.316));
        assert_eq!(
            crate::study::tables::table_rg(0.8608, Some(1.4)),
            Some(0.284)
        );
        assert_eq!(crate::study::tables::table_rg(1.0, Some(1.3)), Some(0.316));
        assert_eq!(crate::study::tables::table_rg(1.0, Some(2.5)), None);
        assert_eq!(crate::study::tables::table_rg(1.0, None), None);
    }
}
