//! The flow-state series of a run, from its frames: [`frame_sample`] (one frame's signals) and
//! [`FlowSeriesConsumer`] (consumer name "flow_state"), whose outcome is the series and the
//! [`super::flow_state`] verdicts (arrest, steadiness), written by `crate::report::flow_state`
//! into `flow_state.csv` and `flow_state.json`. The study's online guard samples with the same [`frame_sample`], so a
//! replay of a recording finds the same arrest and steadiness as the run did.
//!
//! Signals per frame:
//! - `kinetic_energy` [mgd]: the frame's total kinetic energy;
//! - `vx` [√(gd)]: the mass-weighted mean streamwise velocity of the mobile bodies;
//! - `delta` [d]: the flow height above the base surface y_b, where the frame's φ profile (whole
//!   body volume in the 1 d slab of its centre, from y = 0) falls to half its bulk value
//!   ([`super::common::layer_thickness`], dense region 0.2–0.8 δ);
//! - `yG_X` [d]: the number-mean centre height of each mobile species X.

use serde::Serialize;

use super::common::{self, layer_thickness, Column, RunInfo};
use super::flow_state::{self, ArrestSettings, Series, SteadinessSettings, SteadyVerdict};
use super::settings::AnalysisConfig;
use crate::stream::proto;
use crate::stream::{Consumer, ConsumerError, Message};

/// The signal names for the mobile species of `info`.
pub fn signal_names(info: &RunInfo) -> Vec<String> {
    let mut v: Vec<String> = ["kinetic_energy", "vx", "delta"].map(String::from).to_vec();
    v.extend(info.species.iter().map(|s| format!("yG_{}", s.letter)));
    v
}

/// One frame's signals, in the order of [`signal_names`].
pub fn frame_sample(info: &RunInfo, f: &proto::Frame) -> Vec<f64> {
    let ns = info.n_species();
    let (mut m_sum, mut mv_sum) = (0.0, 0.0);
    let mut yg = vec![(0.0, 0usize); ns];
    let mut vol: Vec<f64> = Vec::new();
    for k in 0..f.len() {
        let Ok(s) = info.species_index(f.species[k]) else {
            continue;
        };
        let sp = &info.species[s];
        let y = f.position[3 * k + 1];
        m_sum += sp.mass;
        mv_sum += sp.mass * f.velocity.get(3 * k).copied().unwrap_or(0.0);
        yg[s].0 += y;
        yg[s].1 += 1;
        if (0.0..1e6).contains(&y) {
            let slab = y as usize;
            if vol.len() <= slab {
                vol.resize(slab + 1, 0.0);
            }
            vol[slab] += sp.volume;
        }
    }
    let area = info.lx * info.lz;
    let phi: Vec<f64> = vol.iter().map(|v| v / area).collect();
    let y_mid: Vec<f64> = (0..phi.len()).map(|k| k as f64 + 0.5).collect();
    let delta =
        layer_thickness(&y_mid, &phi, 1.0, info.base_surface, 0.2, 0.8).map_or(f64::NAN, |x| x.0);
    let mut out = vec![
        f.kinetic_energy,
        if m_sum > 0.0 { mv_sum / m_sum } else { 0.0 },
        delta,
    ];
    out.extend(
        yg.iter()
            .map(|(s, n)| if *n > 0 { s / *n as f64 } else { f64::NAN }),
    );
    out
}

/// `flow_state.json` of a replay: the verdicts on the whole series.
#[derive(Debug, Clone, Serialize)]
pub struct FlowSeriesReport {
    /// Run label.
    pub label: String,
    /// The signals.
    pub signals: Vec<String>,
    /// Frames.
    pub frames: usize,
    /// Time from which the flow is arrested (to the end), if it is [√(d/g)].
    pub arrested_at: Option<f64>,
    /// The first steadiness verdict on the series (windows of `flow_state.window` time units,
    /// 5 blocks, 3 standard errors), if steady.
    pub steady: Option<SteadyVerdict>,
    /// The tests, in words.
    pub criterion: String,
}

/// The flow-state consumer; see the [module documentation](self).
pub struct FlowSeriesConsumer {
    cfg: AnalysisConfig,
    state: Option<(RunInfo, Series, Vec<u64>)>,
    /// Mobile bodies per frame (the largest frame), for the arrest test's per-body energy.
    bodies: usize,
}

impl FlowSeriesConsumer {
    /// A consumer with the settings `cfg`.
    pub fn new(cfg: AnalysisConfig) -> Self {
        Self {
            cfg,
            state: None,
            bodies: 0,
        }
    }

    /// The report so far (None before `start`).
    pub fn result(&self) -> Option<FlowSeriesReport> {
        let (_, series, _) = self.state.as_ref()?;
        let ke = series.signal("kinetic_energy").unwrap_or(&[]);
        let a = ArrestSettings::default();
        let s = SteadinessSettings {
            window: self.cfg.flow_state.window,
            ..Default::default()
        };
        let bodies = self.bodies.max(1);
        Some(FlowSeriesReport {
            label: self.cfg.label.clone(),
            signals: series.names.clone(),
            frames: series.t.len(),
            arrested_at: flow_state::arrest_time(&series.t, ke, series.signal("vx"), bodies, &a),
            steady: flow_state::steady_time(series, &s),
            criterion: flow_state::describe(&a, &s),
        })
    }
}

impl Consumer for FlowSeriesConsumer {
    fn name(&self) -> &str {
        "flow_state"
    }

    fn start(&mut self, header: &proto::RunHeader) -> Result<(), ConsumerError> {
        let info = RunInfo::from_header(header, self.cfg.slabs.d_mix)?;
        let names = signal_names(&info);
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let series = Series::new(&refs);
        self.state = Some((info, series, Vec::new()));
        Ok(())
    }

    fn message(&mut self, msg: &Message) -> Result<(), ConsumerError> {
        let Some((info, series, steps)) = self.state.as_mut() else {
            return Ok(());
        };
        if let Message::Frame(f) = msg {
            series.push(info.time(f.step), &frame_sample(info, f));
            steps.push(f.step);
            self.bodies = self.bodies.max(f.len());
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<String, ConsumerError> {
        Ok(super::finish_summary(self))
    }
}

/// The flow state's outcome: the report and the journal's columns.
pub struct FlowSeriesOutcome {
    /// `flow_state.json`.
    pub report: FlowSeriesReport,
    /// `flow_state.csv` columns: step, time, then one per signal.
    pub columns: Vec<Column>,
}

impl FlowSeriesConsumer {
    /// The journal as columns (None before `start`).
    fn columns(&self) -> Option<Vec<Column>> {
        let (_, series, steps) = self.state.as_ref()?;
        let mut cols = vec![
            Column::new("step", "-", steps.iter().map(|&s| s as f64).collect()),
            Column::new("time", "sqrt(d/g)", series.t.clone()),
        ];
        for (name, v) in series.names.iter().zip(&series.values) {
            let unit = match name.as_str() {
                "kinetic_energy" => "mgd",
                "vx" => "sqrt(gd)",
                _ => "d",
            };
            cols.push(Column::new(name, unit, v.clone()));
        }
        Some(cols)
    }
}

impl super::Analysis for FlowSeriesConsumer {
    type Outcome = FlowSeriesOutcome;

    fn outcome(&self) -> Option<FlowSeriesOutcome> {
        Some(FlowSeriesOutcome {
            report: self.result()?,
            columns: self.columns()?,
        })
    }

    fn summary(&self, o: &FlowSeriesOutcome) -> String {
        let rep = &o.report;
        format!(
            "{} frames, arrested: {}, steady from: {}",
            rep.frames,
            common::fmt_opt(rep.arrested_at, 1),
            common::fmt_opt(rep.steady.as_ref().map(|v| v.steady_from), 1),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::testutil::{self as tu, Body};
    use crate::report::outputs::Reported;

    /// A uniform packing from y = 1 to 21 above the test base (surface y_b = 1) moving at
    /// v_x = 2: δ = 20, mean v_x = 2, y_G = 11; then the flow stops and is found arrested.
    #[test]
    fn signals_of_a_uniform_layer_and_its_arrest() {
        let mut bodies: Vec<Body> = Vec::new();
        let mut rng = tu::Rng(2);
        for i in 0..4000u32 {
            let mut b = Body::at(
                i,
                i % 2,
                [
                    rng.range(0.0, tu::LX),
                    rng.range(1.0, 21.0),
                    rng.range(0.0, tu::LZ),
                ],
            );
            b.v = [2.0, 0.0, 0.0];
            bodies.push(b);
        }
        let mut frames = Vec::new();
        for s in 0..200u64 {
            let moving = s < 100;
            for b in bodies.iter_mut() {
                b.v = if moving { [2.0, 0.0, 0.0] } else { [0.0; 3] };
            }
            frames.push(tu::frame(s, &bodies, if moving { 8000.0 } else { 0.0 }));
        }
        let dir = tempfile::tempdir().unwrap();
        let mut c = Reported::new(
            FlowSeriesConsumer::new(AnalysisConfig::default()),
            dir.path(),
        );
        tu::feed(&mut c, &tu::header(24.0), &tu::messages(frames.clone()));
        let (info, series, _) = c.analysis().state.as_ref().unwrap();
        let v = frame_sample(info, &frames[0]);
        assert!((v[1] - 2.0).abs() < 1e-12, "{v:?}");
        // φ from 4000 bodies: a random packing; δ within half a slab of 20
        assert!((v[2] - 20.0).abs() < 0.6, "{v:?}");
        assert!(
            (v[3] - 11.0).abs() < 0.3 && (v[4] - 11.0).abs() < 0.3,
            "{v:?}"
        );
        assert_eq!(
            series.names,
            ["kinetic_energy", "vx", "delta", "yG_A", "yG_B"]
        );
        let rep = c.analysis().result().unwrap();
        assert_eq!(rep.arrested_at, Some(frames[100].time));
        assert!(dir.path().join("flow_state.csv").exists());
        assert!(dir.path().join("flow_state.json").exists());
    }
}
