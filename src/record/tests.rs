//! Integration tests of the recorder, the reader and the Python checker.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use prost::Message as _;

use super::*;
use crate::stream::proto;
use crate::stream::{Collector, Consumer, ConsumerError, Hub, Message};

/// Small deterministic generator (64-bit LCG).
struct Lcg(u64);
impl Lcg {
    fn next_f64(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next_f64()
    }
    fn quat(&mut self) -> [f64; 4] {
        loop {
            let q = [
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
            ];
            let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            if n > 0.1 && n <= 1.0 {
                return q.map(|x| x / n);
            }
        }
    }
}

const DT: f64 = 1e-4;
const SAMPLE_EVERY: u64 = 100;
const FIRST_STEP: u64 = 1000;

fn header(n_mobile: u32, n_base: u32, rng: &mut Lcg) -> proto::RunHeader {
    let sphere = proto::Species {
        id: 0,
        name: "sphere".into(),
        mass: 1.0,
        volume: std::f64::consts::PI / 6.0,
        inertia: vec![0.1; 3],
        components: vec![proto::Component {
            offset: vec![0.0; 3],
            diameter: 1.0,
        }],
        frozen: false,
        geometric_diameter: 1.0,
    };
    let dumbbell = proto::Species {
        id: 1,
        name: "dumbbell-1.4".into(),
        mass: 1.9,
        volume: 1.0,
        inertia: vec![0.15, 0.3, 0.3],
        components: vec![
            proto::Component {
                offset: vec![-0.2, 0.0, 0.0],
                diameter: 1.0,
            },
            proto::Component {
                offset: vec![0.2, 0.0, 0.0],
                diameter: 1.0,
            },
        ],
        frozen: false,
        geometric_diameter: 1.24,
    };
    let base_sp = proto::Species {
        id: 7,
        name: "base-sphere".into(),
        mass: 1.0,
        volume: std::f64::consts::PI / 6.0,
        inertia: vec![0.1; 3],
        components: vec![proto::Component {
            offset: vec![0.0; 3],
            diameter: 1.0,
        }],
        frozen: true,
        geometric_diameter: 1.0,
    };
    let mut base = proto::FrozenBase::default();
    for k in 0..n_base {
        base.id.push(k);
        base.species.push(7);
        base.position.extend([
            rng.range(0.0, 10.0),
            rng.range(0.0, 1.2),
            rng.range(0.0, 10.0),
        ]);
        base.orientation.extend([0.0, 0.0, 0.0, 1.0]);
    }
    proto::RunHeader {
        schema_version: proto::SCHEMA_VERSION,
        granflow_version: "0.1.0-test".into(),
        config_toml: "[run]\nname = \"synthetic\"\ndt = 1e-4\n".into(),
        dt: DT,
        sample_every: SAMPLE_EVERY,
        damping: "viscous normal, e = 0.88".into(),
        r#box: Some(proto::SimBox {
            lx: 10.0,
            ly: 30.0,
            lz: 10.0,
            periodic_x: true,
            periodic_z: true,
        }),
        gravity: vec![0.4067, -0.9135, 0.0],
        species: vec![sphere, dumbbell, base_sp],
        base: Some(base),
        mobile_count: n_mobile,
        // the direction of the gravity vector above
        inclination_deg: 0.4067f64.atan2(0.9135).to_degrees(),
        bins: Some(proto::SlabBins {
            bin_dy: 1.0,
            y_min: 0.0,
        }),
    }
}

fn frames(h: &proto::RunHeader, n_frames: usize, rng: &mut Lcg) -> Vec<proto::Frame> {
    let n = h.mobile_count as usize;
    let base_ids = h.base_count() as u32;
    (0..n_frames)
        .map(|i| {
            let step = FIRST_STEP + i as u64 * SAMPLE_EVERY;
            let mut f = proto::Frame {
                step,
                time: step as f64 * DT,
                kinetic_energy: rng.range(0.0, 100.0),
                base_force: vec![rng.range(-5.0, 5.0), rng.range(-50.0, 0.0), 0.0],
                ..Default::default()
            };
            for k in 0..n {
                f.id.push(base_ids + k as u32);
                f.species.push((k % 2) as u32);
                // Unwrapped positions: some bodies have crossed x = lx or z = 0.
                f.position.extend([
                    rng.range(-5.0, 25.0),
                    rng.range(1.0, 12.0),
                    rng.range(-3.0, 13.0),
                ]);
                f.orientation.extend(rng.quat());
                for _ in 0..3 {
                    f.velocity.push(rng.range(-3.0, 3.0));
                }
                for _ in 0..3 {
                    f.angular_velocity.push(rng.range(-2.0, 2.0));
                }
                for _ in 0..9 {
                    f.contact_stress.push(rng.range(-1.0, 1.0));
                }
            }
            f
        })
        .collect()
}

fn contacts(frame: &proto::Frame, rng: &mut Lcg) -> proto::ContactRecord {
    let mut c = proto::ContactRecord {
        step: frame.step,
        time: frame.time,
        ..Default::default()
    };
    for k in 1..frame.len() {
        c.body_i.push(frame.id[k - 1]);
        c.body_j.push(frame.id[k]);
        for _ in 0..3 {
            c.force.push(rng.range(-10.0, 10.0));
            c.branch.push(rng.range(-1.0, 1.0));
        }
    }
    c
}

struct Run {
    header: proto::RunHeader,
    messages: Vec<Message>,
}

/// A run of `n_frames` frames of `n_mobile` bodies, with a contact record every 5th frame.
fn synthetic(n_mobile: u32, n_base: u32, n_frames: usize, seed: u64) -> Run {
    let mut rng = Lcg(seed);
    let header = header(n_mobile, n_base, &mut rng);
    let fs = frames(&header, n_frames, &mut rng);
    let mut messages = Vec::new();
    for (i, f) in fs.into_iter().enumerate() {
        let c = (i % 5 == 0).then(|| contacts(&f, &mut rng));
        messages.push(Message::from(f));
        if let Some(c) = c {
            messages.push(Message::from(c));
        }
    }
    Run { header, messages }
}

fn options(path: &Path) -> RecorderOptions {
    RecorderOptions {
        path: path.to_path_buf(),
        flush_every: 5,
        viz_every: 5,
        contacts: true,
        zstd_level: 3,
    }
}

/// Records `run` through a Hub with the recorder and an online collector; returns what the
/// collector received.
fn record(run: &Run, opts: RecorderOptions) -> crate::stream::Collected {
    let (collector, data) = Collector::new("online");
    let mut hub = Hub::start(
        Arc::new(run.header.clone()),
        vec![Box::new(Recorder::new(opts)), Box::new(collector)],
        4,
    )
    .unwrap();
    for m in &run.messages {
        hub.publish(m.clone()).unwrap();
    }
    let report = hub.finish().into_result().unwrap();
    assert!(report.consumers.iter().all(|c| c.is_ok()), "{report}");
    let d = data.lock().unwrap().clone();
    d
}

fn encoded(m: &Message) -> Vec<u8> {
    match m {
        Message::Frame(f) => f.encode_to_vec(),
        Message::Contacts(c) => c.encode_to_vec(),
        Message::Thermo(t) => t.encode_to_vec(),
    }
}

/// Header, messages, warnings and recovery of a full read.
type ReadAll = (
    proto::RunHeader,
    Vec<Message>,
    Vec<String>,
    Option<Recovered>,
);

fn read_all(path: &Path) -> Result<ReadAll, RecordError> {
    let mut rec = open(path)?;
    let msgs: Vec<Message> = rec.messages().collect::<Result<_, _>>()?;
    Ok((
        rec.header().clone(),
        msgs,
        rec.warnings().to_vec(),
        rec.recovered(),
    ))
}

fn n_frames(msgs: &[Message]) -> usize {
    msgs.iter()
        .filter(|m| matches!(m, Message::Frame(_)))
        .count()
}

#[test]
fn roundtrip_is_byte_identical() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let run = synthetic(50, 30, 20, 1);
    record(&run, options(&path));

    let (h, msgs, warnings, recovered) = read_all(&path).unwrap();
    assert_eq!(h.encode_to_vec(), run.header.encode_to_vec());
    assert_eq!(msgs.len(), run.messages.len());
    for (a, b) in msgs.iter().zip(&run.messages) {
        assert_eq!(encoded(a), encoded(b));
    }
    assert!(warnings.is_empty(), "{warnings:?}");
    assert!(recovered.is_none());

    let mut rec = open(&path).unwrap();
    assert_eq!(
        rec.run_config().get("dt").map(String::as_str),
        Some("0.0001")
    );
    assert_eq!(
        rec.run_config().get("species").map(String::as_str),
        Some("0:sphere,1:dumbbell-1.4,7:base-sphere")
    );
    assert_eq!(
        rec.config_attachment(),
        Some(run.header.config_toml.as_bytes())
    );
    let frames: Vec<proto::Frame> = rec.frames().collect::<Result<_, _>>().unwrap();
    assert_eq!(frames.len(), 20);
    assert!(rec.is_complete());

    let info = info(&path).unwrap();
    let text = info.to_string();
    assert!(info.complete && info.indexed, "{text}");
    assert_eq!(info.frames, 20);
    assert_eq!(
        info.steps,
        Some((FIRST_STEP, FIRST_STEP + 19 * SAMPLE_EVERY))
    );
    assert!(
        (info.duration - 19.0 * SAMPLE_EVERY as f64 * DT).abs() < 1e-12,
        "{text}"
    );
    assert_eq!(info.first_frame_bodies, Some(50));
    assert_eq!(info.base_bodies, 30);
    assert_eq!(info.compression, vec!["zstd".to_string()]);
    assert!(info.chunks >= 4, "{text}");
    let counts: BTreeMap<&str, u64> = info
        .topics
        .iter()
        .map(|t| (t.topic.as_str(), t.messages))
        .collect();
    assert_eq!(counts[TOPIC_HEADER], 1);
    assert_eq!(counts[TOPIC_FRAME], 20);
    assert_eq!(counts[TOPIC_CONTACTS], 4);
    assert_eq!(counts[TOPIC_VIZ], 4);
    let sp: Vec<(u32, u64, u64)> = info
        .species
        .iter()
        .map(|s| (s.id, s.mobile, s.frozen))
        .collect();
    assert_eq!(sp, vec![(0, 25, 0), (1, 25, 0), (7, 0, 30)]);
    assert!(
        text.contains("dumbbell-1.4") && text.contains("/viz/particles"),
        "{text}"
    );
    println!("{text}");
}

#[test]
fn output_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let run = synthetic(20, 5, 6, 3);
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    record(&run, options(&a));
    record(&run, options(&b));
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
}

#[test]
fn replay_equals_online_delivery() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let run = synthetic(50, 30, 20, 2);
    let online = record(&run, options(&path));

    let (collector, data) = Collector::new("replayed");
    let report = replay(&path, vec![Box::new(collector)]).unwrap();
    let replayed = data.lock().unwrap().clone();
    assert_eq!(replayed.header, online.header);
    assert_eq!(replayed.messages, online.messages);
    assert!(replayed.finished);
    assert_eq!(report.frames, 20);
    assert_eq!(report.contacts, 4);
    assert_eq!(report.hub.frames_delivered("replayed"), Some(20));
    assert!(report.warnings.is_empty());
}

#[test]
fn scene_updates_draw_every_component() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let run = synthetic(10, 4, 3, 5);
    let mut opts = options(&path);
    opts.viz_every = 2;
    record(&run, opts);
    // Decode the scene topic with the raw mcap reader.
    let bytes = std::fs::read(&path).unwrap();
    let mut scenes = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == TOPIC_VIZ {
            assert_eq!(m.channel.schema.as_ref().unwrap().name, SCENE_UPDATE_NAME);
            scenes.push((
                m.log_time,
                foxglove::messages::SceneUpdate::decode(&m.data[..]).unwrap(),
            ));
        }
    }
    assert_eq!(scenes.len(), 2); // frames 0 and 2
    let frame0 = run.messages[0].as_frame().unwrap();
    let (t, s) = &scenes[0];
    assert_eq!(*t, sim_time_ns(frame0.step, DT).unwrap());
    let ids: Vec<&str> = s.entities.iter().map(|e| e.id.as_str()).collect();
    assert_eq!(ids, ["species-0", "species-1", "base"]);
    let e1 = &s.entities[1];
    assert_eq!(e1.frame_id, "world");
    assert_eq!(e1.spheres.len(), 5 * 2); // 5 dumbbells of 2 spheres
    assert_eq!(s.entities[0].spheres.len(), 5);
    assert_eq!(s.entities[2].spheres.len(), 4);
    let ts = e1.timestamp.unwrap();
    assert_eq!(ts.total_nanos(), *t);
    // Body 1 (the first dumbbell): its two spheres are 0.4 apart, around the wrapped centre.
    let p = frame0.position_of(1);
    let a = e1.spheres[0].pose.unwrap().position.unwrap();
    let b = e1.spheres[1].pose.unwrap().position.unwrap();
    let d = ((a.x - b.x).powi(2) + (a.y - b.y).powi(2) + (a.z - b.z).powi(2)).sqrt();
    assert!((d - 0.4).abs() < 1e-12, "{d}");
    let cx = 0.5 * (a.x + b.x);
    assert!(
        (0.0..10.0).contains(&cx),
        "centre x {cx} not wrapped into the box"
    );
    assert!(((cx - p[0]) / 10.0 - ((cx - p[0]) / 10.0).round()).abs() < 1e-9);
    assert!((0.5 * (a.y + b.y) - p[1]).abs() < 1e-12);
    let size = e1.spheres[0].size.unwrap();
    assert_eq!((size.x, size.y, size.z), (1.0, 1.0, 1.0));
    assert_eq!(e1.spheres[0].color.unwrap().a, 1.0);
    assert_ne!(s.entities[0].spheres[0].color, e1.spheres[0].color);
}

#[test]
fn truncated_file_is_recovered_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let run = synthetic(50, 30, 20, 4);
    record(&run, options(&path));
    let bytes = std::fs::read(&path).unwrap();
    let written: Vec<Vec<u8>> = run.messages.iter().map(encoded).collect();

    for cut in [
        bytes.len() / 2,
        bytes.len() * 3 / 4,
        bytes.len() - 30,
        bytes.len() - 1,
    ] {
        let cut_path = dir.path().join(format!("cut{cut}.mcap"));
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let (_, msgs, warnings, recovered) =
            read_all(&cut_path).unwrap_or_else(|e| panic!("cut at {cut} of {}: {e}", bytes.len()));
        let r = recovered.expect("a truncated file must report what was recovered");
        assert_eq!(r.bytes_total, cut as u64);
        assert!(r.bytes_read <= cut as u64);
        assert!(
            warnings
                .iter()
                .any(|w| w.contains("truncated") && w.contains("recovered")),
            "{warnings:?}"
        );
        // What was read is a prefix of what was written, whole flushes (5 frames) at a time.
        assert!(msgs.len() <= written.len());
        for (a, b) in msgs.iter().zip(&written) {
            assert_eq!(&encoded(a), b);
        }
        let nf = n_frames(&msgs);
        assert!(nf > 0 && nf.is_multiple_of(5), "cut {cut}: {nf} frames");
        assert_eq!(r.frames, nf as u64);
        if cut == bytes.len() / 2 {
            assert!(nf < 20);
        }
        if cut >= bytes.len() - 30 {
            assert_eq!(nf, 20, "only the footer was cut");
        }
        let i = info(&cut_path).unwrap();
        assert!(!i.complete && !i.indexed && i.recovered.is_some());
    }

    // Cut inside the first chunk: nothing usable.
    let tiny = dir.path().join("tiny.mcap");
    std::fs::write(&tiny, &bytes[..40]).unwrap();
    let e = open(&tiny).err().expect("no header");
    assert!(matches!(e, RecordError::Truncated { .. }), "{e}");
}

#[test]
fn killed_run_is_readable_up_to_the_last_flush() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let run = synthetic(50, 30, 20, 6);
    let mut opts = options(&path);
    opts.contacts = false;
    opts.flush_every = 4;
    let mut rec = Recorder::new(opts);
    rec.start(&run.header).unwrap();
    let frames: Vec<&Message> = run
        .messages
        .iter()
        .filter(|m| m.as_frame().is_some())
        .collect();
    for m in &frames[..11] {
        rec.message(m).unwrap();
    }
    // A killed process runs no destructor and no finish().
    std::mem::forget(rec);
    let (_, msgs, warnings, recovered) = read_all(&path).unwrap();
    assert_eq!(
        n_frames(&msgs),
        8,
        "frames up to the last flush (every 4 frames)"
    );
    for (a, b) in msgs.iter().zip(&frames) {
        assert_eq!(encoded(a), encoded(b));
    }
    assert!(recovered.is_some());
    assert!(
        warnings.iter().any(|w| w.contains("not finished")),
        "{warnings:?}"
    );
}

/// Flips `mask` at byte `at` of the file `file` (a copy of `bytes`, patched in place: rewriting
/// the whole file each time is slow on filesystems that flush on truncation), reads it fully,
/// restores the byte.
fn flip_fails(
    file: &mut std::fs::File,
    path: &Path,
    bytes: &[u8],
    at: usize,
    mask: u8,
) -> Result<(), String> {
    use std::io::{Seek, SeekFrom, Write};
    let mut patch = |v: u8| {
        file.seek(SeekFrom::Start(at as u64)).unwrap();
        file.write_all(&[v]).unwrap();
        file.flush().unwrap();
    };
    patch(bytes[at] ^ mask);
    let p = path.to_path_buf();
    let outcome = std::panic::catch_unwind(move || {
        let read = read_all(&p).map(|_| ());
        let inf = info(&p).map(|_| ());
        (read, inf)
    });
    patch(bytes[at]);
    match outcome {
        Err(_) => Err(format!("PANIC with byte {at} ^ {mask:#04x}")),
        Ok((Ok(()), _)) | Ok((_, Ok(()))) => {
            Err(format!("byte {at} ^ {mask:#04x} went undetected"))
        }
        Ok((Err(e), Err(_))) => {
            let s = e.to_string();
            if s.is_empty() {
                Err(format!("empty error message at {at}"))
            } else {
                Ok(())
            }
        }
    }
}

#[test]
fn bit_flips_give_errors_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("small.mcap");
    let run = synthetic(6, 3, 4, 7);
    let mut opts = options(&path);
    opts.flush_every = 2;
    opts.viz_every = 2;
    record(&run, opts);
    let bytes = std::fs::read(&path).unwrap();
    let flipped = dir.path().join("flipped.mcap");
    std::fs::write(&flipped, &bytes).unwrap();
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .open(&flipped)
        .unwrap();
    let mut failures = Vec::new();
    let mut tried = 0;
    // Single bit flips at every offset (every 3rd in unoptimised builds), plus whole-byte flips
    // at every 3rd offset.
    let stride = if cfg!(debug_assertions) { 3 } else { 1 };
    for at in (0..bytes.len()).step_by(stride) {
        let mut masks = vec![1u8 << (at % 8)];
        if at % 3 == 0 {
            masks.push(0xFF);
        }
        for mask in masks {
            tried += 1;
            if let Err(e) = flip_fails(&mut file, &flipped, &bytes, at, mask) {
                failures.push(e);
            }
        }
    }
    // Every byte was restored: the copy reads cleanly again.
    read_all(&flipped).unwrap();
    assert!(
        failures.is_empty(),
        "{} of {tried} flips in a {}-byte file misbehaved: {:?}",
        failures.len(),
        bytes.len(),
        &failures[..failures.len().min(20)]
    );
    println!("{tried} flips over {} bytes: all gave errors", bytes.len());

    // A truncated copy (no summary, so fewer CRCs cover it): flips must never panic.
    let cut = &bytes[..bytes.len() * 2 / 3];
    std::fs::write(&flipped, cut).unwrap();
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .open(&flipped)
        .unwrap();
    let mut panics = Vec::new();
    for at in (0..cut.len()).step_by(3) {
        if let Err(e) = flip_fails(&mut file, &flipped, cut, at, 1u8 << (at % 8)) {
            if e.starts_with("PANIC") {
                panics.push(e);
            }
        }
    }
    assert!(panics.is_empty(), "{panics:?}");
}

/// Writes a minimal recording by hand with the given header schema name and header.
fn write_custom(path: &Path, header_schema: &str, header: &proto::RunHeader) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::Writer::new(file).unwrap();
    let s = w
        .add_schema(header_schema, ENCODING, proto::FILE_DESCRIPTOR_SET)
        .unwrap();
    let c = w
        .add_channel(s, TOPIC_HEADER, ENCODING, &BTreeMap::new())
        .unwrap();
    w.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: c,
            sequence: 0,
            log_time: 0,
            publish_time: 0,
        },
        &header.encode_to_vec(),
    )
    .unwrap();
    w.finish().unwrap();
}

#[test]
fn wrong_schema_version_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Lcg(9);
    let mut h = header(4, 2, &mut rng);

    // The recorder refuses to write another version.
    let path = dir.path().join("v3.mcap");
    h.schema_version = 3;
    let mut rec = Recorder::new(options(&path));
    let e = rec.start(&h).unwrap_err();
    assert!(e.to_string().contains("schema_version 3"), "{e}");

    // The reader refuses a file with another schema version ...
    write_custom(&path, proto::RUN_HEADER_NAME, &h);
    let e = open(&path).err().expect("must refuse");
    match &e {
        RecordError::WrongSchema { found, expected } => {
            assert!(found.contains("version 3"), "{found}");
            assert!(expected.contains("version 1 to 2"), "{expected}");
        }
        other => panic!("expected WrongSchema, got {other}"),
    }
    assert!(e.to_string().contains("schema version 3"), "{e}");

    // ... or another schema package.
    h.schema_version = proto::SCHEMA_VERSION;
    write_custom(&path, "granflow.v2.RunHeader", &h);
    let e = open(&path).err().expect("must refuse");
    assert!(
        matches!(&e, RecordError::WrongSchema { found, .. } if found.contains("granflow.v2.RunHeader")),
        "{e}"
    );

    // The same file with the right schema opens.
    write_custom(&path, proto::RUN_HEADER_NAME, &h);
    let mut rec = open(&path).unwrap();
    assert_eq!(rec.header(), &h);
    assert_eq!(rec.messages().count(), 0);
}

/// A schema-1 file (no inclination or bins fields) is still read: its header is completed with
/// the inclination of its configuration, or of its gravity vector where the configuration does
/// not say, and the analyses then read that typed field.
#[test]
fn schema_version_1_files_still_read_with_the_inclination_filled_in() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Lcg(9);
    let mut h = header(4, 2, &mut rng);
    h.schema_version = 1;
    h.inclination_deg = 0.0;
    h.bins = None;
    h.config_toml = "[chute]\nangle_deg = 24.5\n".into();
    let path = dir.path().join("v1.mcap");
    write_custom(&path, proto::RUN_HEADER_NAME, &h);
    let rec = open(&path).unwrap();
    assert_eq!(rec.header().schema_version, 1);
    assert_eq!(rec.header().inclination_deg, 24.5);
    assert_eq!(rec.header().bins, None);
    let info = crate::analysis::common::RunInfo::from_header(
        rec.header(),
        crate::config::analysis::DMixChoice::Geometric,
    )
    .unwrap();
    assert_eq!(info.angle_deg, Some(24.5));
    assert!(
        info.angle_source.contains("schema 1"),
        "{}",
        info.angle_source
    );
    // no angle in the configuration: from gravity (0.4067, -0.9135), beta = atan2(gx, -gy)
    h.config_toml = "[run]\ndt = 1e-4\n".into();
    write_custom(&path, proto::RUN_HEADER_NAME, &h);
    let rec = open(&path).unwrap();
    let want = 0.4067f64.atan2(0.9135).to_degrees();
    assert_eq!(rec.header().inclination_deg, want);
    // a schema-2 header is taken as written, whatever its configuration text says
    let mut h2 = header(4, 2, &mut rng);
    h2.config_toml = "[chute]\nangle_deg = 45.0\n".into();
    write_custom(&path, proto::RUN_HEADER_NAME, &h2);
    assert_eq!(
        open(&path).unwrap().header().inclination_deg,
        h2.inclination_deg
    );
    assert_ne!(h2.inclination_deg, 45.0);
}

#[test]
fn failing_consumer_stops_the_run_and_the_recording_is_complete() {
    struct Fails;
    impl Consumer for Fails {
        fn name(&self) -> &str {
            "fails"
        }
        fn start(&mut self, _: &proto::RunHeader) -> Result<(), ConsumerError> {
            Ok(())
        }
        fn message(&mut self, m: &Message) -> Result<(), ConsumerError> {
            if m.step() >= FIRST_STEP + 7 * SAMPLE_EVERY {
                return Err(ConsumerError::Other("disk full (simulated)".into()));
            }
            Ok(())
        }
        fn finish(&mut self) -> Result<String, ConsumerError> {
            Ok("fails finished".into())
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let run = synthetic(20, 5, 20, 8);
    let mut hub = Hub::start(
        Arc::new(run.header.clone()),
        vec![Box::new(Recorder::new(options(&path))), Box::new(Fails)],
        1,
    )
    .unwrap();
    let mut stopped = false;
    for m in &run.messages {
        if let Err(e) = hub.publish(m.clone()) {
            assert!(e.to_string().contains("disk full"), "{e}");
            stopped = true;
            break;
        }
    }
    assert!(stopped);
    let report = hub.finish();
    let published = report.published_frames;
    assert!(report.into_result().is_err());
    // The recorder was finished: the file is complete and holds every published frame.
    let i = info(&path).unwrap();
    assert!(i.complete, "{i}");
    assert_eq!(i.frames, published);
}

fn python_has_packages() -> bool {
    std::process::Command::new("python3")
        .args([
            "-c",
            "import mcap, mcap_protobuf, foxglove_schemas_protobuf",
        ])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/check_mcap.py")
}

#[test]
fn python_checker_passes_and_agrees() {
    if !python_has_packages() {
        assert!(
            std::env::var("GRANFLOW_REQUIRE_READERS").map_or(true, |v| v != "1"),
            "GRANFLOW_REQUIRE_READERS=1 but python3 lacks the mcap packages"
        );
        println!(
            "NOTE: skipping the Python check: python3 lacks mcap / mcap-protobuf-support / foxglove-schemas-protobuf \
             (pip install mcap==1.6.0 mcap-protobuf-support==0.6.0 foxglove-schemas-protobuf==0.4.0)"
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let json = dir.path().join("summary.json");
    let run = synthetic(50, 30, 20, 11);
    record(&run, options(&path));
    let out = std::process::Command::new("python3")
        .arg(script())
        .arg(&path)
        .args(["--expect-frames", "20", "--expect-bodies", "50", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "check_mcap.py failed:\n{stdout}\n{stderr}"
    );
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(v["ok"], true);
    assert_eq!(v["topics"][TOPIC_FRAME]["messages"], 20);
    assert_eq!(v["topics"][TOPIC_HEADER]["messages"], 1);
    assert_eq!(v["topics"][TOPIC_CONTACTS]["messages"], 4);
    assert_eq!(v["topics"][TOPIC_VIZ]["messages"], 4);
    assert_eq!(v["topics"][TOPIC_VIZ]["schema"], SCENE_UPDATE_NAME);
    let first = run.messages[0].as_frame().unwrap();
    let last = run
        .messages
        .iter()
        .rev()
        .find_map(|m| m.as_frame())
        .unwrap();
    assert_eq!(v["frames"]["first_step"], first.step);
    assert_eq!(v["frames"]["last_step"], last.step);
    assert_eq!(v["frames"]["bodies"], 50);
    let pos: Vec<f64> = serde_json::from_value(v["frames"]["first_body_position"].clone()).unwrap();
    assert_eq!(pos, first.position_of(0).to_vec());
    assert_eq!(v["frames"]["first_kinetic_energy"], first.kinetic_energy);
    assert_eq!(v["header"]["mobile_count"], 50);
    assert_eq!(v["header"]["schema_version"], 2);
    assert_eq!(v["scenes"]["spheres_first"], 25 + 2 * 25 + 30);

    // ... and fails on a damaged file.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out = std::process::Command::new("python3")
        .arg(script())
        .arg(&cut)
        .output()
        .unwrap();
    assert!(
        !out.status.success(),
        "check_mcap.py must fail on a truncated file"
    );
    let out = std::process::Command::new("python3")
        .arg(script())
        .arg(&path)
        .args(["--expect-frames", "21"])
        .output()
        .unwrap();
    assert!(
        !out.status.success(),
        "check_mcap.py must fail on a wrong frame count"
    );
}

#[test]
fn foxglove_layout_matches_the_topics() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/foxglove_layout.json");
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    let panels = v["configById"].as_object().unwrap();
    let three_d = panels
        .iter()
        .find(|(k, _)| k.starts_with("3D!"))
        .map(|(_, p)| p)
        .expect("a 3D panel");
    assert_eq!(three_d["followTf"], viz::FRAME_ID);
    assert_eq!(three_d["topics"][TOPIC_VIZ]["visible"], true);
    // Every plotted path is a field of granflow.v1.Thermo, as the recording's schema has it.
    let fds =
        <prost_types::FileDescriptorSet as prost::Message>::decode(proto::FILE_DESCRIPTOR_SET)
            .unwrap();
    let thermo = fds
        .file
        .iter()
        .flat_map(|f| &f.message_type)
        .find(|m| m.name() == "Thermo")
        .expect("granflow.v1.Thermo");
    let fields: Vec<&str> = thermo.field.iter().map(|f| f.name()).collect();
    let mut plotted = 0;
    for (_, p) in panels.iter().filter(|(k, _)| k.starts_with("Plot!")) {
        for path in p["paths"].as_array().unwrap() {
            let value = path["value"].as_str().unwrap();
            let field = value
                .strip_prefix(&format!("{TOPIC_THERMO}."))
                .unwrap_or_else(|| panic!("{value} is not on {TOPIC_THERMO}"));
            let name = field.split('[').next().unwrap();
            assert!(fields.contains(&name), "{value}: Thermo has {fields:?}");
            plotted += 1;
        }
    }
    assert!(plotted >= 8, "{plotted} plotted paths");
}
