//! Angular velocities of the species against the local shear rate: [`RotationConsumer`].
//!
//! Sign convention: for flow in +x with v_x increasing with y, the vorticity
//! `∇×v = (0, 0, −dv_x/dy)` points along −z, so a body rolling with the shear has
//! `ω_z ≈ −½ γ̇` with `γ̇ = dv_x/dy`. The outputs give the slab mean `ω̄_z` as measured
//! (signed), `γ̇` and the continuum value `½ dv_x/dy`, and the paper's ratio
//! `|ω̄_z| / (½|γ̇|)`: the absolute value **of the slab mean** over the continuum rotation (1 for
//! bodies following it). The mean of the absolute values, `⟨|ω_z|⟩`, is larger wherever bodies
//! spin both ways (fluctuations); it is kept as its own labelled column (`mean_abs_omega_z`) with
//! its own ratio, and is not what the paper plots.
//!
//! Per slab and set (frames ≥ `t_start`, `n_sets` equal sets): number means over the bodies of
//! each species whose centres lie in the slab; `γ̇` from centred differences of the
//! mass-weighted v_x profile of all bodies. Mean over sets ± standard error.
//!
//! Outcome: the report and the CSV columns, written by `crate::report::rotation` as `rotation.csv`,
//! `rotation.json` and `rotation.svg` (|ω_z| per species and ½|γ̇| against y).

// Units are written in brackets ("[d]", "[mg/d²]"), which rustdoc would read as links.
#![allow(rustdoc::broken_intra_doc_links)]

use serde::Serialize;

use super::common::{
    dense_slabs, layer_thickness, mean_err_columns, mean_over, Column, RunInfo, SlabAccumulator,
    SlabProfile, Stat,
};
use super::settings::AnalysisConfig;
use crate::stream::proto;
use crate::stream::{Consumer, ConsumerError, Message};

/// The sign convention, as written into the outputs.
pub const SIGN_CONVENTION: &str = "flow along +x with v_x increasing with y: the vorticity is \
     -gamma_dot along z, so a body rolling with the shear has omega_z = -gamma_dot/2; omega_z is \
     reported as measured (slab mean); ratio = |slab mean of omega_z| / (|gamma_dot|/2), the \
     paper's ratio; mean_abs_omega_z is the mean of |omega_z| (larger where bodies spin both \
     ways), with its own ratio_mean_abs";

/// Per-species dense-region averages (JSON).
#[derive(Debug, Clone, Serialize)]
pub struct SpeciesRotation {
    /// Species letter.
    pub letter: String,
    /// Species name.
    pub name: String,
    /// Depth-averaged slab mean ω̄_z [√(g/d)].
    pub omega_z: Stat,
    /// Depth-averaged |ω̄_z|, the absolute value of each slab's mean [√(g/d)].
    pub abs_mean_omega_z: Stat,
    /// The paper's ratio: depth-averaged |ω̄_z| / depth-averaged ½|γ̇| (per set, then mean ± err).
    pub ratio_to_half_shear: Stat,
    /// Depth-averaged mean of |ω_z| over the bodies [√(g/d)] (not the paper's quantity).
    pub mean_abs_omega_z: Stat,
    /// Depth-averaged ⟨|ω_z|⟩ / depth-averaged ½|γ̇|.
    pub ratio_mean_abs_to_half_shear: Stat,
    /// Depth-averaged ω_z / depth-averaged (−½γ̇).
    pub ratio_signed_to_minus_half_shear: Stat,
}

/// `rotation.json`.
#[derive(Debug, Clone, Serialize)]
pub struct RotationReport {
    /// Run label.
    pub label: String,
    /// The sign convention.
    pub sign_convention: String,
    /// Layer thickness of this consumer's φ profile [d].
    pub delta: Option<f64>,
    /// Dense region [d].
    pub dense_region: Option<[f64; 2]>,
    /// Frames per set.
    pub frames_per_set: Vec<u64>,
    /// Depth-averaged γ̇ [√(g/d)].
    pub gamma_dot: Stat,
    /// Depth-averaged ½|γ̇| [√(g/d)].
    pub half_abs_gamma_dot: Stat,
    /// Per species.
    pub species: Vec<SpeciesRotation>,
    /// Notes.
    pub notes: Vec<String>,
}

struct State {
    info: RunInfo,
    acc: SlabAccumulator,
}

/// The rotation consumer (name "rotation"); see the [module documentation](self).
pub struct RotationConsumer {
    cfg: AnalysisConfig,
    state: Option<State>,
}

fn per_set_columns(p: &SlabProfile, info: &RunInfo) -> Vec<(String, &'static str, Vec<f64>)> {
    let mut v = Vec::new();
    let half_abs: Vec<f64> = p.gamma_dot.iter().map(|g| 0.5 * g.abs()).collect();
    for (s, sp) in info.species.iter().enumerate() {
        let l = &sp.letter;
        v.push((
            format!("omega_z_{l}"),
            "sqrt(g/d)",
            p.species[s].omega_z.clone(),
        ));
        let abs_mean: Vec<f64> = p.species[s].omega_z.iter().map(|w| w.abs()).collect();
        let ratio = |w: &[f64]| -> Vec<f64> {
            w.iter()
                .zip(&half_abs)
                .map(|(w, h)| if *h > 0.0 { w / h } else { f64::NAN })
                .collect()
        };
        v.push((format!("ratio_{l}"), "-", ratio(&abs_mean)));
        v.push((format!("abs_mean_omega_z_{l}"), "sqrt(g/d)", abs_mean));
        v.push((
            format!("mean_abs_omega_z_{l}"),
            "sqrt(g/d)",
            p.species[s].abs_omega_z.clone(),
        ));
        v.push((
            format!("ratio_mean_abs_{l}"),
            "-",
            ratio(&p.species[s].abs_omega_z),
        ));
    }
    v.push(("gamma_dot".into(), "sqrt(g/d)", p.gamma_dot.clone()));
    v.push((
        "half_gamma_dot".into(),
        "sqrt(g/d)",
        p.gamma_dot.iter().map(|g| 0.5 * g).collect(),
    ));
    v.push(("half_abs_gamma_dot".into(), "sqrt(g/d)", half_abs));
    v.push(("phi".into(), "-", p.phi.clone()));
    v
}

/// The CSV columns: y_mid [d], then each per-set column of [`per_set_columns`] as its mean and
/// standard error over the sets; and the mean φ profile [-] (kept out of the CSV), for δ.
fn mean_columns(st: &State, sets: &[SlabProfile], y_mid: &[f64]) -> (Vec<Column>, Vec<f64>) {
    let info = &st.info;
    let per: Vec<Vec<(String, &'static str, Vec<f64>)>> =
        sets.iter().map(|p| per_set_columns(p, info)).collect();
    let template = per
        .first()
        .cloned()
        .unwrap_or_else(|| per_set_columns(&st.acc.derive(&Default::default(), info, 0), info));
    let mut cols = vec![Column::new("y_mid", "d", y_mid.to_vec())];
    let mut phi_mean = vec![0.0; y_mid.len()];
    for (ci, (name, unit, _)) in template.iter().enumerate() {
        let vals: Vec<Vec<f64>> = per.iter().map(|c| c[ci].2.clone()).collect();
        let (m, e) = mean_err_columns(&vals);
        if name == "phi" {
            phi_mean = m.clone();
            continue;
        }
        cols.push(Column::new(name, unit, m));
        cols.push(Column::new(&format!("{name}_err"), unit, e));
    }
    (cols, phi_mean)
}

/// Mean ± standard error over the sets of the per-set value `f`.
fn over_sets(sets: &[SlabProfile], f: &dyn Fn(&SlabProfile) -> f64) -> Stat {
    Stat::of(&sets.iter().map(f).collect::<Vec<f64>>())
}

/// The continuum rotation ½|γ̇| (γ̇ = dv_x/dy) averaged over the dense slabs [√(g/d)].
fn half_abs_shear_rate(p: &SlabProfile, dense: &[usize]) -> f64 {
    let v: Vec<f64> = p.gamma_dot.iter().map(|g| 0.5 * g.abs()).collect();
    mean_over(&v, dense)
}

/// |ω̄_z| of species `s`, the absolute value of each slab mean, averaged over the dense slabs
/// [√(g/d)].
fn abs_mean_omega_z(p: &SlabProfile, s: usize, dense: &[usize]) -> f64 {
    let v: Vec<f64> = p.species[s].omega_z.iter().map(|w| w.abs()).collect();
    mean_over(&v, dense)
}

/// Per species, the dense-region averages of ω_z [√(g/d)] and their ratios to the shear rate
/// (½|γ̇| and −½γ̇), each mean ± standard error over the sets.
fn species_rotation(info: &RunInfo, sets: &[SlabProfile], dense: &[usize]) -> Vec<SpeciesRotation> {
    let half = |p: &SlabProfile| half_abs_shear_rate(p, dense);
    info.species
        .iter()
        .enumerate()
        .map(|(s, sp)| SpeciesRotation {
            letter: sp.letter.clone(),
            name: sp.name.clone(),
            omega_z: over_sets(sets, &|p| mean_over(&p.species[s].omega_z, dense)),
            abs_mean_omega_z: over_sets(sets, &|p| abs_mean_omega_z(p, s, dense)),
            ratio_to_half_shear: over_sets(sets, &|p| abs_mean_omega_z(p, s, dense) / half(p)),
            mean_abs_omega_z: over_sets(sets, &|p| mean_over(&p.species[s].abs_omega_z, dense)),
            ratio_mean_abs_to_half_shear: over_sets(sets, &|p| {
                mean_over(&p.species[s].abs_omega_z, dense) / half(p)
            }),
            ratio_signed_to_minus_half_shear: over_sets(sets, &|p| {
                mean_over(&p.species[s].omega_z, dense) / (-0.5 * mean_over(&p.gamma_dot, dense))
            }),
        })
        .collect()
}

/// The notes of `rotation.json`: definitions, errors, and whether the outputs are empty (no
/// frames at or after `t_start` [√(d/g)]).
fn rotation_notes(no_sets: bool, t_start: f64) -> Vec<String> {
    let mut notes = vec![
        "omega_z (the slab mean), mean_abs_omega_z: number means over the bodies of the species in the slab; ratio = |omega_z| / (|gamma_dot|/2) as in the paper's figure; \
         gamma_dot = dvx/dy of the mass-weighted slab velocity (centred differences)"
            .to_string(),
        "errors: standard error over sets".to_string(),
    ];
    if no_sets {
        notes.push(format!(
            "no frames at or after t_start = {}: outputs are empty",
            t_start
        ));
    }
    notes
}

impl RotationConsumer {
    /// A consumer with the settings `cfg`.
    pub fn new(cfg: AnalysisConfig) -> Self {
        Self { cfg, state: None }
    }

    /// The report and CSV columns from what was received so far (None before `start`).
    pub fn result(&self) -> Option<(RotationReport, Vec<Column>)> {
        let st = self.state.as_ref()?;
        let cfg = &self.cfg;
        let info = &st.info;
        let y_min = cfg.slabs.y_min;
        let y_base = info.base_surface;
        let (lo, hi) = (cfg.averaging.dense_lo, cfg.averaging.dense_hi);
        let blocks = st.acc.sets(cfg.averaging.n_sets);
        let n = st.acc.n_slabs(&blocks);
        let sets: Vec<SlabProfile> = blocks.iter().map(|b| st.acc.derive(b, info, n)).collect();
        let y_mid: Vec<f64> = (0..n)
            .map(|k| y_min + (k as f64 + 0.5) * cfg.slabs.bin_dy)
            .collect();
        let (cols, phi_mean) = mean_columns(st, &sets, &y_mid);
        let dy = cfg.slabs.bin_dy;
        let delta = layer_thickness(&y_mid, &phi_mean, dy, y_base, lo, hi).map(|x| x.0);
        let dense = delta.map_or(Vec::new(), |d| dense_slabs(&y_mid, y_base, d, lo, hi));
        let report = RotationReport {
            label: cfg.label.clone(),
            sign_convention: SIGN_CONVENTION.to_string(),
            delta,
            dense_region: delta.map(|d| [y_base + lo * d, y_base + hi * d]),
            frames_per_set: sets.iter().map(|p| p.frames).collect(),
            gamma_dot: over_sets(&sets, &|p| mean_over(&p.gamma_dot, &dense)),
            half_abs_gamma_dot: over_sets(&sets, &|p| half_abs_shear_rate(p, &dense)),
            species: species_rotation(info, &sets, &dense),
            notes: rotation_notes(sets.is_empty(), cfg.averaging.t_start),
        };
        Some((report, cols))
    }
}

impl Consumer for RotationConsumer {
    fn name(&self) -> &str {
        "rotation"
    }

    fn start(&mut self, header: &proto::RunHeader) -> Result<(), ConsumerError> {
        self.cfg
            .validate()
            .map_err(|e| ConsumerError::Invalid(e.to_string()))?;
        let info = RunInfo::from_header(header, self.cfg.slabs.d_mix)?;
        let acc = SlabAccumulator::from_config(&info, &self.cfg);
        self.state = Some(State { info, acc });
        Ok(())
    }

    fn message(&mut self, msg: &Message) -> Result<(), ConsumerError> {
        let st = self
            .state
            .as_mut()
            .ok_or_else(|| ConsumerError::Invalid("rotation: message before start".into()))?;
        match msg {
            Message::Frame(f) => st.acc.add_frame(f, &st.info),
            Message::Contacts(_) | Message::Thermo(_) => Ok(()),
        }
    }

    fn finish(&mut self) -> Result<String, ConsumerError> {
        Ok(super::finish_summary(self))
    }
}

impl super::Analysis for RotationConsumer {
    type Outcome = (RotationReport, Vec<Column>);

    fn outcome(&self) -> Option<Self::Outcome> {
        self.result()
    }

    fn summary(&self, (report, _): &Self::Outcome) -> String {
        let r: Vec<String> = report
            .species
            .iter()
            .map(|s| {
                format!(
                    "{}: |mean w_z|/(|gd|/2) = {:.4}",
                    s.letter, s.ratio_to_half_shear.mean
                )
            })
            .collect();
        r.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::testutil::{self as tu, Body};
    use crate::report::outputs::Reported;

    /// Bodies roll with the shear on average, ω̄_z = −½γ̇, but each spins by ±c about that mean
    /// with c > ½γ̇, so half of them spin backwards. The paper's ratio |ω̄_z|/(½γ̇) is 1; the
    /// mean of |ω_z| is c, and its ratio 2c/γ̇ (the old definition's value) is kept apart.
    #[test]
    fn bodies_rolling_with_the_shear() {
        let (a, c) = (0.4, 0.5);
        let mut rng = tu::Rng(2);
        let frames: Vec<proto::Frame> = (0..12)
            .map(|s| {
                let bodies: Vec<Body> = (0..3000u32)
                    .map(|i| {
                        let y = rng.range(0.0, 20.0);
                        let mut b =
                            Body::at(i, i % 2, [rng.range(0.0, 10.0), y, rng.range(0.0, 10.0)]);
                        b.v = [a * y, 0.0, 0.0];
                        let spin = if (i / 2) % 2 == 0 { c } else { -c };
                        b.w = [0.0, 0.0, -0.5 * a + spin];
                        b
                    })
                    .collect();
                tu::frame(s, &bodies, 1.0)
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let mut cons = Reported::new(RotationConsumer::new(AnalysisConfig::default()), dir.path());
        tu::feed(&mut cons, &tu::header(24.0), &tu::messages(frames.clone()));
        let (rep, cols) = cons.analysis().result().unwrap();
        for sp in &rep.species {
            // Slab means: the ±c spins cancel only on average over a slab's bodies.
            assert!((sp.omega_z.mean + 0.5 * a).abs() < 0.02, "{sp:?}");
            assert!((sp.abs_mean_omega_z.mean - 0.5 * a).abs() < 0.02, "{sp:?}");
            assert!((sp.mean_abs_omega_z.mean - c).abs() < 0.01, "{sp:?}");
            // γ̇ is a up to the noise of slab-mean heights.
            assert!((sp.ratio_to_half_shear.mean - 1.0).abs() < 0.06, "{sp:?}");
            assert!(
                (sp.ratio_mean_abs_to_half_shear.mean - 2.0 * c / a).abs() < 0.06,
                "{sp:?}"
            );
            assert!((sp.ratio_signed_to_minus_half_shear.mean - 1.0).abs() < 0.06);
        }
        assert!((rep.half_abs_gamma_dot.mean - 0.5 * a).abs() < 0.01);
        let w = cols
            .iter()
            .find(|c| c.header == "mean_abs_omega_z_B [sqrt(g/d)]")
            .unwrap();
        assert!(
            w.values.iter().all(|v| (v - c).abs() < 0.05),
            "{:?}",
            w.values
        );
        assert!(cols.iter().any(|c| c.header == "ratio_B [-]"));
        assert!(rep.sign_convention.contains("-gamma_dot/2"));
        tu::assert_svg(&dir.path().join("rotation.svg"));
        // Determinism.
        let dir2 = tempfile::tempdir().unwrap();
        let mut c2 = Reported::new(
            RotationConsumer::new(AnalysisConfig::default()),
            dir2.path(),
        );
        tu::feed(&mut c2, &tu::header(24.0), &tu::messages(frames));
        let a1 = tu::dir_bytes(dir.path());
        assert_eq!(a1.len(), 3);
        assert_eq!(a1, tu::dir_bytes(dir2.path()));
    }
}
