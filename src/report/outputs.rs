//! Analyses with their files: [`Reported`] wraps an [`Analysis`] so that, when the stream ends,
//! its outcome is written into a directory ([`WriteOutcome`]); [`build_consumers`] makes the
//! analyses a configuration asks for.

use std::path::{Path, PathBuf};

use crate::analysis::centroid::CentroidConsumer;
use crate::analysis::diffusivity::DiffusivityConsumer;
use crate::analysis::flow_series::FlowSeriesConsumer;
use crate::analysis::profiles::ProfilesConsumer;
use crate::analysis::rotation::RotationConsumer;
use crate::analysis::settings::AnalysisConfig;
use crate::analysis::Analysis;
use crate::stream::{proto, Consumer, ConsumerError, Message};

/// How an analysis's outcome becomes files.
pub trait WriteOutcome: Analysis {
    /// Writes `outcome` into `dir` (created if missing).
    fn write_outcome(outcome: &Self::Outcome, dir: &Path) -> Result<(), ConsumerError>;
}

impl WriteOutcome for ProfilesConsumer {
    fn write_outcome(o: &Self::Outcome, dir: &Path) -> Result<(), ConsumerError> {
        super::profiles::write(o, dir)
    }
}

impl WriteOutcome for CentroidConsumer {
    fn write_outcome(o: &Self::Outcome, dir: &Path) -> Result<(), ConsumerError> {
        super::centroid::write(o, dir)
    }
}

impl WriteOutcome for DiffusivityConsumer {
    fn write_outcome(o: &Self::Outcome, dir: &Path) -> Result<(), ConsumerError> {
        super::diffusivity::write(o, dir)
    }
}

impl WriteOutcome for RotationConsumer {
    fn write_outcome(o: &Self::Outcome, dir: &Path) -> Result<(), ConsumerError> {
        super::rotation::write(&o.0, &o.1, dir)
    }
}

impl WriteOutcome for FlowSeriesConsumer {
    fn write_outcome(o: &Self::Outcome, dir: &Path) -> Result<(), ConsumerError> {
        super::flow_state::write(o, dir)
    }
}

/// An analysis whose outcome is written into `out_dir` when the stream ends.
pub struct Reported<A> {
    analysis: A,
    out_dir: PathBuf,
}

impl<A: WriteOutcome> Reported<A> {
    /// `analysis`, writing into `out_dir`.
    pub fn new(analysis: A, out_dir: &Path) -> Self {
        Reported {
            analysis,
            out_dir: out_dir.to_path_buf(),
        }
    }

    /// The analysis inside.
    pub fn analysis(&self) -> &A {
        &self.analysis
    }
}

impl<A: WriteOutcome> Consumer for Reported<A> {
    fn name(&self) -> &str {
        self.analysis.name()
    }

    fn start(&mut self, header: &proto::RunHeader) -> Result<(), ConsumerError> {
        self.analysis.start(header)
    }

    fn message(&mut self, msg: &Message) -> Result<(), ConsumerError> {
        self.analysis.message(msg)
    }

    /// Writes the outcome (none before `start`) and returns its summary with the directory.
    fn finish(&mut self) -> Result<String, ConsumerError> {
        let Some(outcome) = self.analysis.outcome() else {
            return self.analysis.finish();
        };
        A::write_outcome(&outcome, &self.out_dir)?;
        Ok(format!(
            "{} -> {}",
            self.analysis.summary(&outcome),
            self.out_dir.display()
        ))
    }
}

/// The enabled analyses, each writing its files into `out_dir` (created in `finish` if
/// missing), in the order profiles, centroids, diffusivity, rotation, flow_state.
pub fn build_consumers(cfg: &AnalysisConfig, out_dir: &Path) -> Vec<Box<dyn Consumer>> {
    let mut v: Vec<Box<dyn Consumer>> = Vec::new();
    let c = &cfg.consumers;
    let a = || cfg.clone();
    if c.profiles {
        v.push(Box::new(Reported::new(ProfilesConsumer::new(a()), out_dir)));
    }
    if c.centroids {
        v.push(Box::new(Reported::new(CentroidConsumer::new(a()), out_dir)));
    }
    if c.diffusivity {
        v.push(Box::new(Reported::new(
            DiffusivityConsumer::new(a()),
            out_dir,
        )));
    }
    if c.rotation {
        v.push(Box::new(Reported::new(RotationConsumer::new(a()), out_dir)));
    }
    if c.flow_state {
        v.push(Box::new(Reported::new(
            FlowSeriesConsumer::new(a()),
            out_dir,
        )));
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn build_consumers_follows_switches() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = AnalysisConfig::default();
        let names: Vec<String> = build_consumers(&c, dir.path())
            .iter()
            .map(|x| x.name().to_string())
            .collect();
        assert_eq!(
            names,
            [
                "profiles",
                "centroids",
                "diffusivity",
                "rotation",
                "flow_state"
            ]
        );
        c.consumers.centroids = false;
        c.consumers.rotation = false;
        c.consumers.flow_state = false;
        let names: Vec<String> = build_consumers(&c, dir.path())
            .iter()
            .map(|x| x.name().to_string())
            .collect();
        assert_eq!(names, ["profiles", "diffusivity"]);
    }

    /// Before `start` nothing is written and the summary says so.
    #[test]
    fn an_analysis_that_never_started_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = Reported::new(RotationConsumer::new(AnalysisConfig::default()), dir.path());
        assert_eq!(r.finish().unwrap(), "never started, nothing written");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
