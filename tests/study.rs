//! The study: preparation protocols produce their stated states, the KE stop, and a whole
//! (tiny) study case end to end, interrupted and resumed to the same report.

use crate::common;

use granflow::config::{Arrangement, BaseKind, Config, SpeciesConfig};
use granflow::runner::run::{self, NoObserver, RunOptions, RunStatus};
use granflow::stream::proto;
use granflow::stream::Message;
use granflow::study::case::{run_study, StudyOptions};
use granflow::study::protocol::{self, ProtocolTimes, StageControl, StageStart};
use granflow::support::rng::Rng;
use std::path::Path;

/// `tools/species_profiles.py` (which examples/README.md's findings 5 and 8 quote) reads a
/// study's report as the study writes it: the dense v_x of each species it prints is the one of
/// `steady_profiles.json`, and its rotation ratios are those of `steady_rotation.json`.
fn species_profiles_reads_the_report(rep: &Path, prof: &serde_json::Value) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/species_profiles.py");
    let o = std::process::Command::new("python3")
        .arg(&script)
        .arg(rep)
        .args(["--prefix", "steady_"])
        .output()
        .expect("python3 runs");
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    for s in prof["species"].as_array().unwrap() {
        let letter = s["species"]["letter"].as_str().unwrap();
        let v = &s["vx_dense"];
        let line = format!(
            "v_x {letter} (dense): {:.3} ± {:.3}",
            v["mean"].as_f64().unwrap(),
            v["err"].as_f64().unwrap()
        );
        assert!(text.contains(&line), "{line} not in\n{text}");
    }
    let rot: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rep.join("steady_rotation.json")).unwrap())
            .unwrap();
    for s in rot["species"].as_array().unwrap() {
        let r = s["ratio_to_half_shear"]["mean"].as_f64().unwrap();
        let line = format!("ω_z,{}| / (½|γ̇|): {r:.3}", s["letter"].as_str().unwrap());
        assert!(text.contains(&line), "{line} not in\n{text}");
    }
    // the slab comparison covers the dense slabs the profiles consumer counted
    let dense = prof["dense_slabs"].as_u64().unwrap();
    assert!(
        dense > 0 && text.contains(&format!("over {dense} dense slabs")),
        "{text}"
    );
    // the largest per-slab difference relative to v_x, recomputed from the profile table
    let csv = std::fs::read_to_string(rep.join("steady_profiles.csv")).unwrap();
    let mut lines = csv.lines();
    let head: Vec<&str> = lines
        .next()
        .unwrap()
        .split(',')
        .map(|h| h.split(" [").next().unwrap())
        .collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let (cy, ca, cb, cv) = (col("y_mid"), col("vx_A"), col("vx_B"), col("vx"));
    let lo_hi: Vec<f64> = prof["dense_region"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let largest = lines
        .map(|l| {
            l.split(',')
                .map(|x| x.parse::<f64>().unwrap_or(f64::NAN))
                .collect::<Vec<_>>()
        })
        .filter(|r| r[cy] >= lo_hi[0] && r[cy] <= lo_hi[1] && r[cv] != 0.0)
        .map(|r| (r[ca] - r[cb]).abs() / r[cv].abs())
        .filter(|x| x.is_finite())
        .fold(0.0, f64::max);
    let line = format!("|v_x,A - v_x,B| / v_x: largest {:.2} %", 100.0 * largest);
    assert!(text.contains(&line), "{line} not in\n{text}");
    // the paired difference, from the column the profiles write
    let d = &prof["species"][1]["vx_dense_minus_first"];
    let line = format!(
        "v_x B - v_x A (dense, the difference set by set): {:+.4} ± {:.4}",
        d["mean"].as_f64().unwrap(),
        d["err"].as_f64().unwrap()
    );
    assert!(text.contains(&line), "{line} not in\n{text}");
    assert!(text.contains("/ SE of the difference over"), "{text}");
}

/// The first frame of a stage's recording.
fn first_frame(stage: &Path) -> proto::Frame {
    let mut rec = granflow::record::open(stage.join("trajectory.mcap")).unwrap();
    while let Some(m) = rec.next_message() {
        if let Message::Frame(f) = m.unwrap() {
            return (*f).clone();
        }
    }
    panic!("no frame in {}", stage.display());
}

#[test]
fn arrangements_alternate_and_grade() {
    let mut rng = Rng::new(1);
    // 10 A and 6 B on layers of 4: A A A A | B B B B | A A A A | B B A A
    let alt =
        granflow::setup::chute::arrange(&[10, 6], 4, Arrangement::AlternatingLayers, &mut rng);
    assert_eq!(alt, [0, 0, 0, 0, 1, 1, 1, 1, 0, 0, 0, 0, 1, 1, 0, 0]);
    // unequal numbers: the B layers spread over the height (12 A, 4 B on layers of 2)
    let alt =
        granflow::setup::chute::arrange(&[12, 4], 2, Arrangement::AlternatingLayers, &mut rng);
    let layers: Vec<usize> = alt.chunks(2).map(|l| l[0]).collect();
    assert_eq!(layers, [0, 1, 0, 0, 0, 1, 0, 0]);
    let g = granflow::setup::chute::arrange(&[3, 2], 4, Arrangement::Graded, &mut rng);
    assert_eq!(g, [0, 0, 0, 1, 1]);
    let r = granflow::setup::chute::arrange(&[3, 2], 4, Arrangement::GradedReversed, &mut rng);
    assert_eq!(r, [1, 1, 0, 0, 0]);
}

#[test]
fn protocols_are_the_papers() {
    let t = ProtocolTimes::default();
    let h = protocol::homogeneous(25.7, &t);
    let angles: Vec<f64> = h.iter().map(|s| s.angle_deg).collect();
    assert_eq!(angles, [32.0, 0.0, 32.0, 25.7]);
    assert_eq!(
        h[0].start,
        StageStart::Lattice(Arrangement::AlternatingLayers)
    );
    assert_eq!(h[0].duration, 100.0);
    assert_eq!(h[1].until_ke_below, Some(1e-5));
    assert_eq!(h[2].new_velocities, Some(0.5));
    assert!(h[..3].iter().all(|s| s.analyse_from.is_none()));
    assert_eq!(h[3].analyse_from, Some(t.steady_run_in));
    assert_eq!(h[3].duration, t.steady_run_in + 1000.0);
    let ev = protocol::graded(25.7, false, &t);
    assert_eq!(ev[0].start, StageStart::Lattice(Arrangement::Graded));
    let ss = protocol::graded(24.5, true, &t);
    assert_eq!(
        ss[0].start,
        StageStart::Lattice(Arrangement::GradedReversed)
    );
    assert_eq!(ss[0].angle_deg, 24.5);
    let half = t.scaled(0.5);
    assert_eq!(half.mix, 50.0);
    assert_eq!(half.settle_ke, 1e-5);
}

/// A small pile at 0° stops at the first thermo step with KE below the threshold.
#[test]
fn kinetic_energy_stop() {
    let mut cfg = Config::default();
    cfg.chute.lx = 6.0;
    cfg.chute.lz = 6.0;
    cfg.chute.base = BaseKind::Flat;
    cfg.chute.angle_deg = 0.0;
    cfg.species = vec![SpeciesConfig::sphere("A", 1.0, 100)];
    cfg.run.duration = 30.0;
    cfg.run.thermo_every = 500;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("settle");
    let opts = RunOptions {
        out: out.clone(),
        stop_below_ke: Some(1e-3),
        ..Default::default()
    };
    run::prepare_out(&out, false).unwrap();
    let mut solver = run::make_solver(Some(cfg), &opts).unwrap();
    let sum = run::run_solver(&mut solver, &opts, &mut NoObserver).unwrap();
    assert!(sum.settled && !sum.interrupted);
    let st = RunStatus::read(&out).unwrap();
    assert!(st.complete && st.settled);
    assert!(st.kinetic_energy < 1e-3);
    assert!(st.final_step < st.total_steps, "stopped early");
    let csv = std::fs::read_to_string(out.join("energy.csv")).unwrap();
    let ke: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(2).unwrap().parse().unwrap())
        .collect();
    assert!(ke[ke.len() - 1] < 1e-3);
    assert!(
        ke[..ke.len() - 1].iter().all(|&k| k >= 1e-3),
        "no earlier stop"
    );
}

/// Finding 7 in the report: where the graded run became steady, its end's steady profiles are
/// compared with the steady run's (`both_starts.csv`, the summary's section), from the two
/// runs' own averaging starts; where it did not, the notes say why there is no comparison.
fn both_starts_in_the_report(sa: &granflow::study::summary::StudySummary, rep: &Path, from: f64) {
    match sa.graded_steady_from {
        Some(t) => {
            let b = sa.both_starts.as_ref().expect("both starts compared");
            assert_eq!((b.homogeneous_from, b.graded_from), (from, t));
            assert!(!b.slabs.is_empty() && b.same.is_some(), "{b:?}");
            let csv = std::fs::read_to_string(rep.join("both_starts.csv")).unwrap();
            assert_eq!(csv.lines().count(), b.slabs.len() + 1);
            assert!(std::fs::read_to_string(rep.join("summary.md"))
                .unwrap()
                .contains("## Both starts"));
            assert!(rep.join("graded_end_profiles.csv").exists());
        }
        None => {
            assert!(sa.both_starts.is_none() && !rep.join("both_starts.csv").exists());
            assert!(
                sa.notes
                    .iter()
                    .any(|n| n.contains("not compared (finding 7)")),
                "{:?}",
                sa.notes
            );
        }
    }
}

/// A graded run this long (time units) in the tiny study becomes steady by the flow-state test.
const DYNAMICS_UNTIL_STEADY: f64 = 20.0;

/// A tiny SS4 study into `out`, with its base cache beside it (`out`/../base-cache).
pub(crate) fn tiny(out: &Path) -> StudyOptions {
    let mut o = StudyOptions::new("SS4", out);
    o.scale = 0.3;
    o.time_scale = Some(1.0);
    o.base_cache = Some(common::test_cache(out.parent().unwrap()));
    o.times = ProtocolTimes {
        mix: 1.0,
        settle_max: 1.0,
        settle_ke: 1e-5,
        initial: 0.5,
        steady_run_in: 2.0,
        steady_run_in_min: 1.0,
        steady_window: 0.5,
        steady_average: 4.0,
        dynamics: 6.0,
    };
    o.sample_every = 200;
    o
}

#[test]
fn study_end_to_end_states_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    let ctl = StageControl::default();
    let sa = run_study(&tiny(&a), &ctl).unwrap();

    // homogeneous start: alternating layers of A and B on the lattice (B = the large spheres)
    let f = first_frame(&a.join("homogeneous/01-homogeneous-mix"));
    let mut layers: Vec<(i64, u32)> = f
        .species
        .iter()
        .enumerate()
        .map(|(k, &s)| ((f.position[3 * k + 1] * 100.0).round() as i64, s))
        .collect();
    layers.sort();
    layers.dedup();
    // species of each lattice height: one species per layer, alternating, except the one layer
    // where the fewer B run out (A fills it up)
    let mut heights: Vec<(i64, Vec<u32>)> = Vec::new();
    for (h, s) in layers {
        match heights.last_mut() {
            Some((lh, v)) if *lh == h => v.push(s),
            _ => heights.push((h, vec![s])),
        }
    }
    assert_eq!(heights.iter().filter(|h| h.1.len() > 1).count(), 1);
    let firsts: Vec<u32> = heights.iter().take(4).map(|h| h.1[0]).collect();
    assert_eq!(firsts, [0, 1, 0, 1]);
    // and the fewer B are spread over the whole height: mean heights of A and B within a layer
    let mean_y = |sp: u32| {
        let ys: Vec<f64> = f
            .species
            .iter()
            .enumerate()
            .filter(|(_, &s)| s == sp)
            .map(|(k, _)| f.position[3 * k + 1])
            .collect();
        ys.iter().sum::<f64>() / ys.len() as f64
    };
    let spacing = (heights[1].0 - heights[0].0) as f64 / 100.0;
    assert!(
        (mean_y(0) - mean_y(1)).abs() < spacing,
        "{} vs {}",
        mean_y(0),
        mean_y(1)
    );

    // settling at 0° (too short here to reach 1e-5 per paper body), then new velocities
    let settle = RunStatus::read(&a.join("homogeneous/02-homogeneous-settle")).unwrap();
    let f3 = first_frame(&a.join("homogeneous/03-homogeneous-initial"));
    assert_eq!(f3.step, 0);
    assert!(f3.velocity.iter().all(|v| v.abs() <= 0.5));
    let n = f3.id.len() as f64;
    let mean_v2 = f3.velocity.iter().map(|v| v * v).sum::<f64>() / (3.0 * n);
    assert!(
        (mean_v2 - 1.0 / 12.0).abs() < 0.01,
        "uniform in [-0.5, 0.5]: {mean_v2}"
    );
    assert!(f3.kinetic_energy > 10.0 * settle.kinetic_energy.min(1.0));

    // graded start for SS: B in the lower half
    let g = first_frame(&a.join("graded/01-graded-dynamics"));
    let (mut top_b, mut low_a) = (f64::MIN, f64::MAX);
    for (k, &s) in g.species.iter().enumerate() {
        let y = g.position[3 * k + 1];
        if s == 1 {
            top_b = top_b.max(y);
        } else {
            low_a = low_a.min(y);
        }
    }
    // (the layer where B ends is filled up with A)
    assert!(top_b <= low_a, "B below A: {top_b} vs {low_a}");

    // the report
    let rep = a.join("report");
    for f in [
        "summary.json",
        "summary.md",
        "steady_profiles.csv",
        "steady_profiles.svg",
        "dynamics_centroids.csv",
        "dynamics_centroids.svg",
    ] {
        assert!(rep.join(f).exists(), "{f}");
    }
    assert_eq!(sa.case, "SS4");
    assert_eq!(sa.species[0].count, 159);
    assert_eq!(sa.species[1].count, 101);
    assert!(sa.delta.value.is_some() && sa.mu.value.is_some());
    assert!((sa.dg_ratio - 1.162).abs() < 1e-12);
    assert!(sa.changes.iter().any(|c| c.contains("6 x 6")));
    // the flow guards ran in both analysed stages and the steady run was averaged from where
    // the guard said (steadiness reached, or the last averaging span with a warning)
    for f in [
        "steady_flow_state.csv",
        "steady_flow_state.json",
        "dynamics_flow_state.csv",
    ] {
        assert!(rep.join(f).exists(), "{f}");
    }
    let flow = granflow::study::guard::FlowStateReport::read(&a.join("homogeneous/04-steady"))
        .expect("flow_state.json");
    let from = flow.average_from.expect("averaging start");
    let prof: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rep.join("steady_profiles.json")).unwrap())
            .unwrap();
    assert_eq!(prof["t_start"].as_f64(), Some(from));
    // the study records contact records (every 10th frame): the contact stress is spread along
    // branch vectors, base contacts in full
    assert_eq!(
        prof["contact_stress_method"].as_str(),
        Some("contact_records")
    );
    // one contact record with exactly every 10th frame (by step: frames every 200 steps)
    let mut rec =
        granflow::record::open(a.join("graded/01-graded-dynamics/trajectory.mcap")).unwrap();
    let (mut tenth_frames, mut records) = (0, 0);
    while let Some(m) = rec.next_message() {
        match m.unwrap() {
            Message::Frame(f) if f.step % 2000 == 0 => tenth_frames += 1,
            Message::Contacts(c) => {
                assert_eq!(c.step % 2000, 0, "a record off the 10th frames");
                records += 1;
            }
            _ => {}
        }
    }
    assert!(
        tenth_frames > 10 && records == tenth_frames,
        "{records} vs {tenth_frames}"
    );
    match sa.steady_reached_at {
        Some(t) => assert_eq!(t, from),
        None => assert!(
            sa.notes.iter().any(|n| n.contains("not shown steady")),
            "{:?}",
            sa.notes
        ),
    }
    assert!(sa.arrested.is_empty(), "{:?}", sa.arrested);
    species_profiles_reads_the_report(&rep, &prof);
    both_starts_in_the_report(&sa, &rep, from);

    // interrupted every 25 000 steps of a stage (the analysed stages have 60 000), resumed by
    // running the same study again until it completes
    let b = dir.path().join("b");
    let stop = StageControl {
        stop_after: Some(25_000),
        ..Default::default()
    };
    let mut tries = 0;
    let sb = loop {
        tries += 1;
        match run_study(&tiny(&b), &stop) {
            Ok(s) => break s,
            Err(e) => assert!(e.to_string().contains("interrupted"), "{e}"),
        }
        assert!(tries < 10);
    };
    assert_eq!(tries, 5);
    for stage in ["homogeneous/04-steady", "graded/01-graded-dynamics"] {
        for seg in ["trajectory-from-25000.mcap", "trajectory-from-50000.mcap"] {
            assert!(b.join(stage).join(seg).exists(), "{stage}/{seg}");
        }
    }
    let strip = |mut s: granflow::study::summary::StudySummary| {
        s.stages.clear();
        s
    };
    assert_eq!(strip(sa), strip(sb));
    for f in [
        "steady_profiles.csv",
        "dynamics_centroids.csv",
        "steady_diffusivity.csv",
    ] {
        assert_eq!(
            std::fs::read(a.join("report").join(f)).unwrap(),
            std::fs::read(b.join("report").join(f)).unwrap(),
            "{f}"
        );
    }
    // the same command on another case's directory is refused
    let mut other = tiny(&b);
    other.case = "EV2".into();
    assert!(run_study(&other, &ctl)
        .unwrap_err()
        .to_string()
        .contains("another study"));

    // a directory started with another steadiness window (an older default) is the same
    // study: it goes on with today's window and tests its complete stages again. Two windows
    // of 3 need the whole 6-time-unit stage, and the tiny flow still speeds up: not steady.
    let steady = a.join("homogeneous/04-steady");
    let mut wider = tiny(&a);
    wider.times.steady_window = 3.0;
    let sw = run_study(&wider, &ctl).unwrap();
    let id = std::fs::read_to_string(a.join("study.toml")).unwrap();
    assert!(id.contains("steady_window = 3.0"), "{id}");
    assert!(
        sw.notes
            .iter()
            .any(|n| n.contains("steadiness window, 0.5 time units")),
        "{:?}",
        sw.notes
    );
    let flow = granflow::study::guard::FlowStateReport::read(&steady).unwrap();
    assert!(
        flow.criterion.contains("windows of 3 time units"),
        "{}",
        flow.criterion
    );
    assert!(flow.steady.is_none());
    let after = RunStatus::read(&steady).unwrap();
    assert_eq!(flow.average_from, Some(after.time - 4.0));
    assert_eq!(sw.steady_reached_at, None);
    let graded =
        granflow::study::guard::FlowStateReport::read(&a.join("graded/01-graded-dynamics"))
            .unwrap();
    assert!(graded.steady.is_none() && graded.criterion.contains("windows of 3"));
    // the next run of the same command finds nothing to change
    run_study(&wider, &ctl).unwrap();
    assert_eq!(
        granflow::study::guard::FlowStateReport::read(&steady),
        Some(flow)
    );
    assert_eq!(RunStatus::read(&steady), Some(after));
}

/// Finding 7 end to end: a tiny study whose graded run runs long enough to become steady by
/// the flow-state test compares the steady profiles of its two starts in its report.
#[test]
fn a_steady_graded_end_is_compared_with_the_steady_run() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    let mut o = tiny(&a);
    o.times.dynamics = DYNAMICS_UNTIL_STEADY;
    let s = run_study(&o, &StageControl::default()).unwrap();
    let flow = granflow::study::guard::FlowStateReport::read(&a.join("homogeneous/04-steady"))
        .expect("flow_state.json");
    assert!(s.graded_steady_from.is_some(), "{:?}", s.notes);
    both_starts_in_the_report(&s, &a.join("report"), flow.average_from.unwrap());
}

/// A longer averaging asked of a complete study (`--average`): its steady run goes on from
/// where it ended (a new recording segment) and averages that long, from where it became steady
/// or, when it was not steady by its longest run-in, over its end, to the bits of a study that
/// averaged that long from the start; a shorter one is refused. Both paths: the tiny study is
/// not steady by its run-in of 2, and steady by one of 20.
#[test]
fn a_longer_averaging_continues_the_steady_run_from_its_end() {
    use granflow::study::guard::FlowStateReport;
    let dir = tempfile::tempdir().unwrap();
    let steady_only = |out: &Path, run_in: f64, average: Option<f64>| {
        let mut o = tiny(out);
        o.parts.dynamics = false;
        o.times.steady_run_in = run_in;
        o.steady_average = average;
        o
    };
    let mut verdicts = Vec::new();
    for run_in in [2.0, 20.0] {
        let (a, b) = (
            dir.path().join(format!("a{run_in}")),
            dir.path().join(format!("b{run_in}")),
        );
        run_study(&steady_only(&a, run_in, None), &StageControl::default()).unwrap();
        let steady = a.join("homogeneous/04-steady");
        let before = RunStatus::read(&steady).unwrap();
        let first = FlowStateReport::read(&steady).unwrap();
        let near = |a: Option<f64>, b: f64| a.is_some_and(|a| (a - b).abs() < 1e-9);
        assert!(near(first.average_from, before.time - 4.0), "{first:?}");

        let s = run_study(
            &steady_only(&a, run_in, Some(6.0)),
            &StageControl::default(),
        )
        .unwrap();
        assert!(
            s.notes
                .iter()
                .any(|n| n.contains("averaging was lengthened from 4 to 6")),
            "{:?}",
            s.notes
        );
        let segment = format!("trajectory-from-{}.mcap", before.final_step);
        assert!(steady.join(&segment).exists(), "{segment}");
        let after = RunStatus::read(&steady).unwrap();
        let flow = FlowStateReport::read(&steady).unwrap();
        assert!(after.complete, "{after:?}");
        assert_eq!(after.final_step, before.final_step + 20_000, "{flow:?}");
        assert!(near(flow.average_from, after.time - 6.0), "{flow:?}");
        verdicts.push(first.steady.map(|v| v.reached_at));
        assert_eq!(flow.steady.map(|v| v.reached_at), *verdicts.last().unwrap());

        run_study(
            &steady_only(&b, run_in, Some(6.0)),
            &StageControl::default(),
        )
        .unwrap();
        let rb = RunStatus::read(&b.join("homogeneous/04-steady")).unwrap();
        assert_eq!(rb.final_step, after.final_step);
        for f in ["steady_profiles.csv", "steady_diffusivity.csv"] {
            assert_eq!(
                std::fs::read(a.join("report").join(f)).unwrap(),
                std::fs::read(b.join("report").join(f)).unwrap(),
                "{f}"
            );
        }
        let e = run_study(
            &steady_only(&a, run_in, Some(5.0)),
            &StageControl::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("--average of 5 is shorter than the 6"), "{e}");
        // the recording before the lengthening not carried: the report averages the frames
        // recorded since and says so
        std::fs::remove_file(steady.join("trajectory.mcap")).unwrap();
        let mut ro = steady_only(&a, run_in, Some(6.0));
        ro.report_only = true;
        let s = run_study(&ro, &StageControl::default()).unwrap();
        let note = format!(
            "the steady run's recording starts at t = {:.1}",
            before.time
        );
        assert!(s.notes.iter().any(|n| n.contains(&note)), "{:?}", s.notes);
    }
    assert!(
        verdicts[0].is_none() && verdicts[1].is_some(),
        "{verdicts:?}"
    );
}

/// A steady stage that an older criterion ended early (steady by it, averaged, complete) is
/// re-opened by today's criterion when its journal does not meet it: the run-in goes on from
/// the stage's checkpoint, and the study ends with the report of the run that never stopped.
#[test]
fn a_steady_stage_ended_by_an_older_criterion_is_reopened_and_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let (a, c) = (dir.path().join("a"), dir.path().join("c"));
    run_study(&tiny(&a), &StageControl::default()).unwrap();
    // c: stopped at step 45 000 of its steady stage (t = 4.5), then made to look as an older
    // granflow left it when its test called the flow steady at t = 0.5 and averaged 4
    let stop = StageControl {
        stop_after: Some(45_000),
        ..Default::default()
    };
    let e = run_study(&tiny(&c), &stop).unwrap_err();
    assert!(e.to_string().contains("interrupted at t = 4.5"), "{e}");
    let steady = c.join("homogeneous/04-steady");
    let mut st = RunStatus::read(&steady).unwrap();
    assert_eq!(st.final_step, 45_000);
    st.complete = true;
    st.ended_early = Some("steady, averaged to t = 4.50".into());
    st.write(&steady).unwrap();
    let mut flow = granflow::study::guard::FlowStateReport::read(&steady).unwrap();
    flow.criterion = "an older criterion".into();
    flow.average_from = Some(0.5);
    flow.end_at = Some(4.5);
    flow.write(&steady).unwrap();

    let sc = run_study(&tiny(&c), &StageControl::default()).unwrap();
    let flow = granflow::study::guard::FlowStateReport::read(&steady).unwrap();
    assert!(
        flow.notes
            .iter()
            .any(|n| n.contains("re-opened at t = 4.5")),
        "{:?}",
        flow.notes
    );
    assert!(steady.join("trajectory-from-45000.mcap").exists());
    let (ra, rc) = (
        RunStatus::read(&a.join("homogeneous/04-steady")).unwrap(),
        RunStatus::read(&steady).unwrap(),
    );
    assert_eq!((rc.final_step, rc.complete), (ra.final_step, true));
    assert_eq!(
        granflow::study::guard::FlowStateReport::read(&a.join("homogeneous/04-steady"))
            .unwrap()
            .average_from,
        flow.average_from
    );
    assert!(
        sc.notes.iter().any(|n| n.contains("re-opened")),
        "{:?}",
        sc.notes
    );
    for f in [
        "steady_profiles.csv",
        "steady_diffusivity.csv",
        "dynamics_centroids.csv",
    ] {
        assert_eq!(
            std::fs::read(a.join("report").join(f)).unwrap(),
            std::fs::read(c.join("report").join(f)).unwrap(),
            "{f}"
        );
    }

    // a longer graded run asked of a complete study: the graded run goes on from its end, to
    // the bits of a study that ran that long from the start
    let longer = |out: &Path| {
        let mut o = tiny(out);
        o.dynamics = Some(8.0); // `--dynamics 8`
        o
    };
    let sl = run_study(&longer(&c), &StageControl::default()).unwrap();
    assert!(
        sl.notes
            .iter()
            .any(|n| n.contains("lengthened from 6 to 8")),
        "{:?}",
        sl.notes
    );
    let graded = c.join("graded/01-graded-dynamics");
    assert!(graded.join("trajectory-from-60000.mcap").exists());
    let st = RunStatus::read(&graded).unwrap();
    assert_eq!(
        (st.final_step, st.total_steps, st.complete),
        (80_000, 80_000, true)
    );
    let d = dir.path().join("d");
    run_study(&longer(&d), &StageControl::default()).unwrap();
    for f in ["dynamics_centroids.csv", "steady_profiles.csv"] {
        assert_eq!(
            std::fs::read(d.join("report").join(f)).unwrap(),
            std::fs::read(c.join("report").join(f)).unwrap(),
            "{f}"
        );
    }
    // a shorter one is refused: a study is lengthened, never cut
    let mut shorter = tiny(&c);
    shorter.dynamics = Some(4.0);
    let e = run_study(&shorter, &StageControl::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("--dynamics of 4 is shorter than the 8 this study recorded"),
        "{e}"
    );
}

/// `--report-only` on a study whose preparation stages kept their status and journals but not
/// their recordings (a study carried between machines, `tools/longrun.sh`) reports its steady
/// run as the study did: the same profiles, and the steadiness time.
#[test]
fn a_report_only_of_a_carried_study_without_early_recordings_is_the_studys_report() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    let mut o = tiny(&a);
    o.parts.dynamics = false;
    let full = run_study(&o, &StageControl::default()).unwrap();
    let profiles = std::fs::read(a.join("report/steady_profiles.csv")).unwrap();
    for stage in [
        "homogeneous/01-homogeneous-mix",
        "homogeneous/02-homogeneous-settle",
        "homogeneous/03-homogeneous-initial",
    ] {
        std::fs::remove_file(a.join(stage).join("trajectory.mcap")).unwrap();
    }
    std::fs::remove_dir_all(a.join("report")).unwrap();
    o.report_only = true;
    let s = run_study(&o, &StageControl::default()).unwrap();
    assert!(
        !s.notes.iter().any(|n| n.contains("not recorded yet")),
        "{:?}",
        s.notes
    );
    assert_eq!(
        std::fs::read(a.join("report/steady_profiles.csv")).unwrap(),
        profiles
    );
    assert_eq!(s.steady_reached_at, full.steady_reached_at);
    assert_eq!(s.pe, full.pe);
    // the analysed stage without its recording (a carry as `tools/longrun.sh` keeps it): a
    // report that says so, not an error
    let steady = a.join("homogeneous/04-steady");
    for e in std::fs::read_dir(&steady).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "mcap") {
            std::fs::remove_file(p).unwrap();
        }
    }
    let s = run_study(&o, &StageControl::default()).unwrap();
    assert!(
        s.notes.iter().any(|n| n.contains("not recorded yet")),
        "{:?}",
        s.notes
    );
}

/// A long run carried to another machine without its early recording (`tools/longrun.sh`
/// keeps the checkpoint and the journals, not the GBs of frames): resumed there, its report's
/// centroid series still starts at t = 0, from the flow guard's journal, with the same centroids
/// as the uninterrupted run, and says where the recording starts.
#[test]
fn a_run_resumed_without_its_early_recording_keeps_its_centroid_series() {
    let dir = tempfile::tempdir().unwrap();
    let only_dynamics = |out: &Path| {
        let mut o = tiny(out);
        o.parts.steady = false;
        o
    };
    let a = dir.path().join("a");
    run_study(&only_dynamics(&a), &StageControl::default()).unwrap();
    let c = dir.path().join("c");
    let stop = StageControl {
        stop_after: Some(25_000),
        ..Default::default()
    };
    assert!(run_study(&only_dynamics(&c), &stop).is_err(), "interrupted");
    let stage = c.join("graded/01-graded-dynamics");
    std::fs::remove_file(stage.join("trajectory.mcap")).unwrap();
    run_study(&only_dynamics(&c), &StageControl::default()).unwrap();
    let table = |d: &Path| {
        granflow::analysis::common::CsvTable::read(&d.join("report/dynamics_centroids.csv"))
            .unwrap()
    };
    let (ta, tc) = (table(&a), table(&c));
    assert_eq!(ta.rows.len(), tc.rows.len(), "the same points");
    for name in ["t", "kinetic_energy", "yG_A", "yG_B"] {
        let (ia, ic) = (ta.column(name).unwrap(), tc.column(name).unwrap());
        for r in 0..ta.rows.len() {
            assert_eq!(ta.number(r, ia), tc.number(r, ic), "{name} row {r}");
        }
    }
    let json = std::fs::read_to_string(c.join("report/dynamics_centroids.json")).unwrap();
    assert!(json.contains("come from the flow-state journal"), "{json}");
}
