//! A real run through the stream: the recording replays to exactly what the consumers saw online,
//! decodes with an independent (Python) reader, and an interrupted run leaves a complete file.

use crate::common;

use granflow::config::{BaseKind, Config, ShapeKind, SpeciesConfig};
use granflow::runner::publish::{run_consumers, FramePublisher};
use granflow::runner::run::{make_solver, prepare_out, run_solver, RunOptions};
use granflow::stream::{Collector, Consumer, Message};

fn small_run_config() -> Config {
    let mut cfg = Config::default();
    cfg.chute.base = BaseKind::Flat;
    cfg.chute.lx = 6.0;
    cfg.chute.lz = 6.0;
    cfg.species = vec![
        SpeciesConfig {
            name: "A".into(),
            shape: ShapeKind::Sphere,
            diameter: 1.0,
            lambda: 1.0,
            components: vec![],
            count: 60,
            density: 6.0 / std::f64::consts::PI,
        },
        SpeciesConfig {
            name: "B".into(),
            shape: ShapeKind::Dumbbell,
            diameter: 0.86,
            lambda: 1.4,
            components: vec![],
            count: 40,
            density: 6.0 / std::f64::consts::PI,
        },
    ];
    cfg.run.duration = 0.5;
    cfg.run.sample_every = 250;
    cfg.record.flush_every = 3;
    cfg.record.viz_every = 4;
    cfg
}

fn frames_of(msgs: &[Message]) -> Vec<Vec<u8>> {
    msgs.iter()
        .filter_map(|m| m.as_frame())
        .map(prost::Message::encode_to_vec)
        .collect()
}

#[test]
fn recording_replays_identically_and_decodes_in_python() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let mut cfg = small_run_config();
    cfg.run.duration = 4.0; // long enough for the pile to form lasting contacts
    cfg.run.sample_every = 2000;
    let opts = RunOptions {
        out: out.clone(),
        ..Default::default()
    };
    prepare_out(&out, false).unwrap();
    let mut solver = make_solver(Some(cfg.clone()), &opts).unwrap();
    let (online, online_data) = Collector::new("online");
    let mut consumers = run_consumers(&cfg, &out, 0);
    consumers.push(Box::new(online) as Box<dyn Consumer>);
    let mut publisher = FramePublisher::new(consumers, cfg.run.sample_every);
    run_solver(&mut solver, &opts, &mut publisher).unwrap();
    let online_frames = frames_of(&online_data.lock().unwrap().messages);
    assert_eq!(online_frames.len(), 21); // t = 0 and every 250 steps to 5000
                                         // frames carry the contact virial
    {
        let data = online_data.lock().unwrap();
        let frames: Vec<_> = data.messages.iter().filter_map(|m| m.as_frame()).collect();
        assert!(frames.iter().all(|f| f.contact_stress.len() == 9 * 100));
        let with_contacts = frames
            .iter()
            .filter(|f| f.contact_stress.iter().any(|v| *v != 0.0))
            .count();
        assert!(
            with_contacts >= 10,
            "only {with_contacts} frames with contacts"
        );
    }

    let path = out.join("trajectory.mcap");
    let (replayed, replay_data) = Collector::new("replay");
    granflow::record::replay(&path, vec![Box::new(replayed)]).unwrap();
    let replay_frames = frames_of(&replay_data.lock().unwrap().messages);
    assert!(
        online_frames == replay_frames,
        "replayed frames differ from the online ones"
    );

    let info = granflow::record::info(&path).unwrap();
    assert!(info.complete && info.indexed);
    assert_eq!(info.frames, 21);

    if !common::python_has(&["mcap", "mcap_protobuf", "foxglove_schemas_protobuf"]) {
        return;
    }
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/check_mcap.py");
    let o = std::process::Command::new("python3")
        .arg(&script)
        .arg(&path)
        .args(["--expect-frames", "21", "--expect-bodies", "100"])
        .output()
        .expect("python3 runs");
    assert!(
        o.status.success(),
        "check_mcap.py failed: {}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn interrupted_run_leaves_a_complete_recording_and_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let cfg = small_run_config();
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let opts = RunOptions {
        out: out.clone(),
        interrupt: Some(flag.clone()),
        ..Default::default()
    };
    prepare_out(&out, false).unwrap();
    let mut solver = make_solver(Some(cfg.clone()), &opts).unwrap();
    struct Trip(
        FramePublisher,
        std::sync::Arc<std::sync::atomic::AtomicBool>,
    );
    impl granflow::runner::run::StepObserver for Trip {
        fn start(
            &mut self,
            s: &granflow::engine::solver::Solver,
        ) -> Result<(), granflow::runner::run::RunError> {
            self.0.start(s)
        }
        fn before_step(&mut self, s: &mut granflow::engine::solver::Solver) {
            self.0.before_step(s)
        }
        fn after_step(
            &mut self,
            s: &granflow::engine::solver::Solver,
        ) -> Result<(), granflow::runner::run::RunError> {
            if s.step_count() == 1300 {
                self.1.store(true, std::sync::atomic::Ordering::SeqCst); // "Ctrl-C"
            }
            self.0.after_step(s)
        }
        fn finish(
            &mut self,
            s: &granflow::engine::solver::Solver,
        ) -> Result<Vec<String>, granflow::runner::run::RunError> {
            self.0.finish(s)
        }
    }
    let publisher = FramePublisher::new(run_consumers(&cfg, &out, 0), cfg.run.sample_every);
    let sum = run_solver(&mut solver, &opts, &mut Trip(publisher, flag)).unwrap();
    assert!(sum.interrupted && sum.final_step == 1300);
    let info = granflow::record::info(out.join("trajectory.mcap")).unwrap();
    assert!(info.complete, "the recording must be finished on interrupt");
    assert_eq!(info.frames, 6); // steps 0, 250, ..., 1250
    let (c, st) = granflow::setup::checkpoint::load(&out.join("checkpoint")).unwrap();
    assert_eq!(st.step, 1300);
    assert_eq!(c, cfg);
}

/// The size printed before a run ("about N MB") is within 40 % of the file that the default run
/// (bumpy base, 800 spheres, 5 time units) writes. (zstd's ratio depends on the flow: 0.26 for
/// the first time unit of a collapsing lattice, 0.38 for the whole default run, 0.59 for a
/// full-depth SS4 flow sampled every 0.5; the estimate assumes 0.5.)
#[test]
fn recording_size_estimate_matches_a_real_run() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let mut cfg = Config::default();
    cfg.chute.base_cache = common::test_cache(dir.path());
    let opts = RunOptions {
        out: out.clone(),
        ..Default::default()
    };
    prepare_out(&out, false).unwrap();
    let mut solver = make_solver(Some(cfg.clone()), &opts).unwrap();
    let est = granflow::runner::publish::recording_estimate(&solver) as f64;
    let mut publisher = FramePublisher::new(run_consumers(&cfg, &out, 0), cfg.run.sample_every);
    run_solver(&mut solver, &opts, &mut publisher).unwrap();
    let actual = std::fs::metadata(out.join("trajectory.mcap"))
        .unwrap()
        .len() as f64;
    let ratio = est / actual;
    assert!(
        (0.7..1.4).contains(&ratio),
        "estimate {est} bytes, actual {actual}"
    );
}
