//! A study revised (`super::identity`): a changed steadiness criterion applied again to the
//! stages that were complete under the old one (a directory started with an older default
//! window), and stages lengthened (a longer graded run or longest run-in) that ran to their old
//! end, re-opened to go on from their checkpoints to the new one.
//!
//! Every guarded stage keeps its journal (`flow_state.csv`: KE, mean v_x, δ and the species'
//! y_G at every frame) and names its criterion in `flow_state.json`. When that name is not
//! today's, the test is run again over the journal:
//!
//! - a graded run (arrest guard only) gets a new end verdict (steady from when, if at all);
//! - a steady run that the new test finds steady within its journal, early enough that the
//!   averaging fits before the stage's end, keeps its end and is averaged from the new time;
//! - a steady run that the new test does not find steady there is **re-opened**: its run-in goes
//!   on from the stage's checkpoint until the new test holds (or the longest run-in is reached),
//!   then it averages, as if it had never stopped. A run already past its longest run-in is
//!   averaged over the `average` time units after it and marked not shown steady.
//!
//! - a stage lengthened that ran to its old end (a graded run; a steady run not steady by its
//!   old longest run-in) is re-opened in the same way and goes on to its new end (a steady run:
//!   until the test holds, then it averages);
//! - a steady run asked to average longer (`--average`) keeps its verdict and is re-opened to
//!   average that long from it (or, not steady by its longest run-in, from there).
//!
//! An arrested stage stays as it is (neither the window nor the length changes the arrest).

use super::guard::{self, FlowStateReport, GuardMode};
use super::protocol::Stage;
use crate::analysis::flow_state;
use crate::runner::run::RunStatus;
use std::path::Path;

/// What the new test makes of a complete stage.
#[derive(Debug, PartialEq)]
pub enum Recheck {
    /// Same criterion, no guard, no journal, or arrested: nothing changes.
    Unchanged,
    /// The stage stays complete with this report.
    Updated(FlowStateReport),
    /// The stage's run-in must go on (from its checkpoint), with this report.
    Reopen(FlowStateReport),
}

/// Today's test and length on the complete stage `stage` in `sdir` (status `status`), which
/// is now `total_steps` long.
pub fn recheck(stage: &Stage, sdir: &Path, status: &RunStatus, total_steps: u64) -> Recheck {
    let arrested = status
        .ended_early
        .as_deref()
        .is_some_and(|r| r.starts_with("arrested"));
    let lengthened = total_steps > status.total_steps && status.final_step >= status.total_steps;
    let found = FlowStateReport::read(sdir);
    if arrested || found.as_ref().is_some_and(|r| r.arrested_at.is_some()) {
        return Recheck::Unchanged;
    }
    let (Some(g), Some(old)) = (&stage.guard, found) else {
        // no guard or no record of one (an older granflow): only the length can change
        return if lengthened {
            reopen(FlowStateReport::default(), lengthened_note(status))
        } else {
            Recheck::Unchanged
        };
    };
    let now = guard::criterion(g);
    if old.criterion == now && !lengthened {
        return Recheck::Unchanged;
    }
    let mut rep = FlowStateReport {
        criterion: now,
        ..old
    };
    // the verdicts and warnings of the old test go with it
    rep.notes.retain(|n| !n.contains("not shown steady"));
    let series = guard::read_journal(&sdir.join("flow_state.csv"), &rep.signals);
    if let Ok(series) = &series {
        rep.last_check = guard::LastCheck::of(series, &g.steady);
    }
    match (g.mode.clone(), series) {
        (GuardMode::ArrestOnly, _) if lengthened => reopen(rep, lengthened_note(status)),
        (GuardMode::ArrestOnly, Ok(series)) => {
            rep.steady = flow_state::steady_time(&series, &g.steady);
            rep.notes.push(format!(
                "the steadiness test was applied again to the journal with a window of {} time units: {}",
                g.steady.window,
                rep.steady.as_ref().map_or("not steady by the end".into(), |v| format!(
                    "steady from t = {:.1}",
                    v.steady_from
                ))
            ));
            Recheck::Updated(rep)
        }
        (
            GuardMode::RunInUntilSteady {
                run_in_min,
                run_in_max,
                average,
            },
            Ok(series),
        ) => {
            let verdict = guard::steady_in_run_in(&series, &g.steady, (run_in_min, run_in_max));
            let times = SteadyTimes {
                window: g.steady.window,
                run_in_max,
                average,
            };
            steady_stage(rep, verdict, status, total_steps, times)
        }
        // a journal that cannot be read: the old findings stand, with a note
        (_, Err(e)) if lengthened => reopen(
            rep,
            lengthened_note(status) + &format!(" (its journal could not be read: {e})"),
        ),
        (_, Err(_)) => Recheck::Unchanged,
    }
}

fn lengthened_note(status: &RunStatus) -> String {
    format!(
        "lengthened: the run went on from its old end at t = {:.1}",
        status.time
    )
}

/// The times of a steady stage's test [√(d/g)]: its window, longest run-in and averaging.
struct SteadyTimes {
    window: f64,
    run_in_max: f64,
    average: f64,
}

/// A steady stage's new state from the verdict of today's test over its journal: averaged from
/// the verdict (within the stage, or, when the averaging does not fit, re-opened to finish it);
/// without one, re-opened while its run-in may go on, else averaged over the `average` after
/// its longest run-in (re-opened to get there when the stage has been lengthened) and marked.
fn steady_stage(
    mut rep: FlowStateReport,
    verdict: Option<flow_state::SteadyVerdict>,
    status: &RunStatus,
    total_steps: u64,
    times: SteadyTimes,
) -> Recheck {
    let SteadyTimes {
        window,
        run_in_max,
        average,
    } = times;
    let can_run_on = status.final_step < total_steps;
    match verdict {
        Some(v) => {
            let (t_s, fits) = (v.reached_at, v.reached_at + average <= status.time + 1e-9);
            rep.notes.push(format!(
                "the steadiness test was applied again to the journal with a window of {window} time units: steady at t = {t_s:.1}, averaged from there{}",
                if fits || !can_run_on {
                    format!(" to the stage's end at t = {:.1}", status.time)
                } else {
                    format!(" to t = {:.1} (re-opened at t = {:.1} to get there)", t_s + average, status.time)
                }
            ));
            rep.average_from = Some(t_s);
            rep.end_at = Some(t_s + average);
            rep.steady = Some(v);
            if fits || !can_run_on {
                Recheck::Updated(rep)
            } else {
                Recheck::Reopen(rep)
            }
        }
        None if can_run_on && status.time < run_in_max - 1e-9 => reopen(
            rep,
            format!(
                "re-opened at t = {:.1}: with a window of {window} time units its journal is not steady, so the run-in goes on from the checkpoint",
                status.time
            ),
        ),
        None => {
            // as the guard averages a run not steady by its longest run-in: the `average`
            // after it (the stage's last `average`, or more of it once lengthened)
            let from = run_in_max.min(status.time).max(0.0);
            rep.steady = None;
            rep.end_at = None;
            rep.average_from = Some(from);
            rep.notes.push(format!(
                "warning: with a window of {window} time units the steadiness criterion is not met by the longest run-in; {average} time units from t = {from:.2} were averaged, not shown steady{}",
                if can_run_on { format!(" (re-opened at t = {:.1} to get there)", status.time) } else { String::new() }
            ));
            if can_run_on {
                Recheck::Reopen(rep)
            } else {
                Recheck::Updated(rep)
            }
        }
    }
}

/// A re-opened stage's report: no verdict, no averaging yet, and why.
fn reopen(mut rep: FlowStateReport, why: String) -> Recheck {
    rep.steady = None;
    rep.average_from = None;
    rep.end_at = None;
    rep.notes.push(why);
    Recheck::Reopen(rep)
}

/// Applies [`recheck`] on disk: writes the new report, and for a re-opened stage marks its
/// status not complete (the stage runner then resumes it). Returns whether it was re-opened.
pub fn apply(
    stage: &Stage,
    sdir: &Path,
    status: &RunStatus,
    total_steps: u64,
) -> std::io::Result<bool> {
    match recheck(stage, sdir, status, total_steps) {
        Recheck::Unchanged => Ok(false),
        Recheck::Updated(rep) => rep.write(sdir).map(|_| false),
        Recheck::Reopen(rep) => {
            if !sdir.join("checkpoint").join("state.bin").exists() {
                return Err(std::io::Error::other(format!(
                    "{}: cannot go on, no checkpoint/state.bin (restore a carried run first)",
                    sdir.display()
                )));
            }
            // the status first: a crash between the two leaves a stage that resumes, and its
            // guard tests the journal again with today's criterion
            RunStatus {
                complete: false,
                ended_early: None,
                ..status.clone()
            }
            .write(sdir)?;
            rep.write(sdir)?;
            Ok(true)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::flow_state::SteadinessSettings;
    use crate::study::protocol::{homogeneous, ProtocolTimes};

    /// The full-depth SS4 steady run from the homogeneous start, its report's journal as it
    /// was at t = 4 800.5 (session 14; `testdata/`): with windows of 250 time units (the
    /// default before) it passes the test at t ≈ 3 800, although B − A rose by another 0.7 d
    /// over the next 1 000; with today's default window it is not steady by then. The run,
    /// re-opened, met today's test at t = 7 774.5 (its report in
    /// `examples/study-SS4-full/steady-homogeneous/`); the report's copy of its journal
    /// (thinned to 1 000 rows) gives a time near it.
    #[test]
    fn the_full_depth_ss4_journal_is_steady_only_with_the_old_window() {
        let names: Vec<String> = ["kinetic_energy", "vx", "delta", "yG_A", "yG_B"]
            .map(String::from)
            .into();
        let read = |path: &str| guard::read_journal(Path::new(path), &names).unwrap();
        let series = read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/src/study/testdata/ss4-full-steady-to-4800.flow_state.csv"
        ));
        assert!(series.t.len() > 900 && *series.t.last().unwrap() > 4800.0);
        let t = ProtocolTimes::default();
        let with = |window| SteadinessSettings {
            window,
            ..Default::default()
        };
        let old = flow_state::steady_time_after(&series, &with(250.0), t.steady_run_in_min)
            .expect("steady with the old window");
        assert!(
            (3700.0..3900.0).contains(&old.reached_at),
            "{}",
            old.reached_at
        );
        assert_eq!(
            flow_state::steady_time_after(&series, &with(t.steady_window), t.steady_run_in_min),
            None
        );
        let whole = read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/examples/study-SS4-full/steady-homogeneous/steady_flow_state.csv"
        ));
        assert!(*whole.t.last().unwrap() > 8700.0);
        let v = flow_state::steady_time_after(&whole, &with(t.steady_window), t.steady_run_in_min)
            .expect("steady by the end");
        assert!((7000.0..8000.0).contains(&v.reached_at), "{}", v.reached_at);
    }

    /// A steady stage of window `w` in a temporary directory with a journal of `f(t)` (plus
    /// noise) to `t_end`, recorded under another criterion; returns the dir and the stage.
    fn stage_dir(f: impl Fn(f64) -> f64, t_end: f64, w: f64) -> (tempfile::TempDir, Stage) {
        let times = ProtocolTimes {
            steady_run_in: 60.0,
            steady_run_in_min: 10.0,
            steady_window: w,
            steady_average: 20.0,
            ..ProtocolTimes::default()
        };
        let stage = homogeneous(25.0, &times).pop().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let mut csv = String::from("# step, time, kinetic_energy, vx, delta, yG_A, yG_B\n");
        let mut rng = crate::support::rng::Rng::new(5);
        let mut t = 0.0;
        while t <= t_end + 1e-9 {
            let n = 0.01 * rng.range(-1.0, 1.0);
            csv += &format!("{},{t},1000,5,27,{},20\n", (t * 1e4) as u64, f(t) + n);
            t += 0.5;
        }
        std::fs::write(dir.path().join("flow_state.csv"), csv).unwrap();
        let rep = FlowStateReport {
            signals: ["kinetic_energy", "vx", "delta", "yG_A", "yG_B"]
                .map(String::from)
                .into(),
            criterion: "an older criterion".into(),
            ..Default::default()
        };
        rep.write(dir.path()).unwrap();
        std::fs::create_dir(dir.path().join("checkpoint")).unwrap();
        std::fs::write(dir.path().join("checkpoint/state.bin"), b"a state").unwrap();
        (dir, stage)
    }

    fn status(time: f64, total_time: f64) -> RunStatus {
        RunStatus {
            final_step: (time * 1e4) as u64,
            total_steps: (total_time * 1e4) as u64,
            time,
            complete: true,
            settled: false,
            ended_early: Some("steady".into()),
            kinetic_energy: 1000.0,
            wall_s: 1.0,
        }
    }

    #[test]
    fn a_journal_steady_by_the_new_window_is_averaged_from_the_new_time() {
        let (dir, stage) = stage_dir(|_| 10.0, 50.0, 5.0);
        let Recheck::Updated(rep) = recheck(&stage, dir.path(), &status(50.0, 80.0), 800_000)
        else {
            panic!("updated")
        };
        let v = rep.steady.as_ref().expect("steady");
        // from the shortest run-in on (10), two windows of 5 agree at once
        assert!((10.0..=11.0).contains(&v.reached_at), "{}", v.reached_at);
        assert_eq!(rep.average_from, Some(v.reached_at));
        assert_eq!(
            rep.criterion,
            guard::criterion(stage.guard.as_ref().unwrap())
        );
        // applied once: the same criterion is left alone
        assert!(apply(&stage, dir.path(), &status(50.0, 80.0), 800_000).is_ok());
        assert_eq!(
            recheck(&stage, dir.path(), &status(50.0, 80.0), 800_000),
            Recheck::Unchanged
        );
    }

    #[test]
    fn a_journal_that_drifts_reopens_the_stage_until_its_longest_run_in() {
        let (dir, stage) = stage_dir(|t| 10.0 + 0.1 * t, 50.0, 5.0);
        let st = status(50.0, 80.0);
        let Recheck::Reopen(rep) = recheck(&stage, dir.path(), &st, 800_000) else {
            panic!("re-opened")
        };
        assert!(rep.steady.is_none() && rep.average_from.is_none() && rep.end_at.is_none());
        assert!(
            rep.notes.iter().any(|n| n.contains("re-opened")),
            "{:?}",
            rep.notes
        );
        // no checkpoint to go on from: refused, nothing written
        std::fs::rename(dir.path().join("checkpoint"), dir.path().join("away")).unwrap();
        assert!(apply(&stage, dir.path(), &st, 800_000).is_err());
        assert!(RunStatus::read(dir.path()).is_none());
        std::fs::rename(dir.path().join("away"), dir.path().join("checkpoint")).unwrap();
        assert!(apply(&stage, dir.path(), &st, 800_000).unwrap());
        let now = RunStatus::read(dir.path()).unwrap();
        assert!(!now.complete && now.ended_early.is_none() && now.final_step == st.final_step);
        // at its longest run-in already: averaged over its end, not shown steady
        let (dir, stage) = stage_dir(|t| 10.0 + 0.1 * t, 80.0, 5.0);
        let Recheck::Updated(rep) = recheck(&stage, dir.path(), &status(80.0, 80.0), 800_000)
        else {
            panic!("updated")
        };
        assert_eq!(rep.average_from, Some(60.0));
        assert!(rep.notes.iter().any(|n| n.contains("not shown steady")));
        // lengthened: the same journal goes on
        assert!(matches!(
            recheck(&stage, dir.path(), &status(80.0, 80.0), 1_000_000),
            Recheck::Reopen(_)
        ));
    }

    /// A journal steady by the new test too late for its averaging to fit before the stage's
    /// end keeps that verdict and is re-opened to finish the averaging (as a run that never
    /// stopped would have averaged from it); at its longest run-in it is averaged to its end.
    #[test]
    fn a_late_verdict_is_kept_and_the_stage_reopened_to_finish_its_averaging() {
        // drifts until t = 30, then constant: steady by windows of 5 at about t = 40
        let (dir, stage) = stage_dir(|t| 10.0 + 0.1 * t.min(30.0), 50.0, 5.0);
        let Recheck::Reopen(rep) = recheck(&stage, dir.path(), &status(50.0, 80.0), 800_000) else {
            panic!("re-opened")
        };
        let v = rep.steady.as_ref().expect("the verdict is kept");
        assert!((38.0..=42.0).contains(&v.reached_at), "{}", v.reached_at);
        assert_eq!(rep.average_from, Some(v.reached_at));
        assert_eq!(rep.end_at, Some(v.reached_at + 20.0));
        let Recheck::Updated(rep) = recheck(&stage, dir.path(), &status(50.0, 50.0), 500_000)
        else {
            panic!("updated")
        };
        assert!(rep.steady.is_some() && !rep.notes.iter().any(|n| n.contains("not shown")));
    }

    /// A graded run that ran to its end is re-opened when the study lengthens it, whatever its
    /// criterion; a stage that stopped early or arrested is not.
    #[test]
    fn a_lengthened_graded_run_goes_on_from_its_end() {
        let (dir, _) = stage_dir(|_| 10.0, 50.0, 5.0);
        let times = ProtocolTimes {
            steady_window: 5.0,
            ..ProtocolTimes::default()
        };
        let stage = crate::study::protocol::graded(25.0, false, &times)
            .pop()
            .unwrap();
        let mut rep = FlowStateReport::read(dir.path()).unwrap();
        rep.criterion = guard::criterion(stage.guard.as_ref().unwrap());
        rep.write(dir.path()).unwrap();
        let end = status(50.0, 50.0);
        assert_eq!(
            recheck(&stage, dir.path(), &end, 500_000),
            Recheck::Unchanged
        );
        let Recheck::Reopen(r) = recheck(&stage, dir.path(), &end, 800_000) else {
            panic!("re-opened")
        };
        assert!(
            r.notes.iter().any(|n| n.contains("lengthened")),
            "{:?}",
            r.notes
        );
        // stopped before its old end (an arrest ends a stage early): not lengthened
        assert_eq!(
            recheck(&stage, dir.path(), &status(40.0, 50.0), 800_000),
            Recheck::Unchanged
        );
        rep.arrested_at = Some(40.0);
        rep.write(dir.path()).unwrap();
        assert_eq!(
            recheck(&stage, dir.path(), &end, 800_000),
            Recheck::Unchanged
        );
    }
}
