//! The export's writers on small synthetic recordings: wrapping keeps bodies whole (and agrees
//! with the Foxglove scene), frame selection, the files' contents, truncated and corrupt input,
//! and bad options named by their flag.

use std::path::{Path, PathBuf};

use super::extxyz::Num;
use super::*;
use crate::record::{Recorder, RecorderOptions};
use crate::stream::{Consumer, Message};

const DT: f64 = 1e-4;
const SAMPLE_EVERY: u64 = 100;

fn species(id: u32, name: &str, offsets: &[[f64; 3]], frozen: bool) -> proto::Species {
    proto::Species {
        id,
        name: name.into(),
        mass: 1.0,
        volume: 0.5,
        inertia: vec![0.1; 3],
        components: offsets
            .iter()
            .map(|o| proto::Component {
                offset: o.to_vec(),
                diameter: 0.9,
            })
            .collect(),
        frozen,
        geometric_diameter: 1.0,
    }
}

/// A 10 × 20 × 8 box, periodic in x and z: spheres (id 0), dumbbells "dumb bell" (id 1,
/// offsets ±0.2 along x) and a frozen base of `n_base` dumbbells (species 7).
fn header(n_mobile: u32, n_base: u32) -> proto::RunHeader {
    let dumbbell = [[-0.2, 0.0, 0.0], [0.2, 0.0, 0.0]];
    let mut base = proto::FrozenBase::default();
    for k in 0..n_base {
        base.id.push(k);
        base.species.push(7);
        base.position.extend([k as f64 * 1.1 - 0.5, 0.5, 3.0]);
        base.orientation.extend([0.0, 0.0, 0.0, 1.0]);
    }
    proto::RunHeader {
        schema_version: proto::SCHEMA_VERSION,
        granflow_version: "0.1.0-test".into(),
        config_toml: String::new(),
        dt: DT,
        sample_every: SAMPLE_EVERY,
        r#box: Some(proto::SimBox {
            lx: 10.0,
            ly: 20.0,
            lz: 8.0,
            periodic_x: true,
            periodic_z: true,
        }),
        gravity: vec![0.4, -0.9, 0.0],
        species: vec![
            species(0, "sphere", &[[0.0; 3]], false),
            species(1, "dumb bell", &dumbbell, false),
            species(7, "base-dumbbell", &dumbbell, true),
        ],
        base: Some(base),
        mobile_count: n_mobile,
        inclination_deg: 24.0,
        ..Default::default()
    }
}

/// Frame `i`: body k (id 100 + k, species k % 2) at unwrapped positions that cross x = lx and
/// z = 0 as i grows, rotated about z by an angle that grows with k and i.
fn frame(h: &proto::RunHeader, i: u64) -> proto::Frame {
    let step = i * SAMPLE_EVERY;
    let mut f = proto::Frame {
        step,
        time: step as f64 * DT,
        ..Default::default()
    };
    for k in 0..h.mobile_count {
        let a = 0.3 * k as f64 + 0.05 * i as f64;
        f.id.push(100 + k);
        f.species.push(k % 2);
        f.position.extend([
            9.5 + 0.7 * i as f64 + k as f64,
            2.0 + k as f64,
            0.3 - 0.2 * i as f64,
        ]);
        f.orientation
            .extend([0.0, 0.0, (0.5 * a).sin(), (0.5 * a).cos()]);
        f.velocity.extend([1.0 + k as f64, -0.5, 0.25 * i as f64]);
        f.angular_velocity.extend([0.0, 0.1 * k as f64, -2.0]);
    }
    f
}

/// Records `n_frames` frames of `n_mobile` bodies into `path` (a flush every 5 frames).
fn record(path: &Path, n_mobile: u32, n_base: u32, n_frames: u64) -> proto::RunHeader {
    let h = header(n_mobile, n_base);
    let mut rec = Recorder::new(RecorderOptions {
        path: path.to_path_buf(),
        flush_every: 5,
        viz_every: 0,
        contacts: false,
        zstd_level: 3,
    });
    rec.start(&h).unwrap();
    for i in 0..n_frames {
        rec.message(&Message::from(frame(&h, i))).unwrap();
    }
    rec.finish().unwrap();
    h
}

fn opts(format: ExportFormat, out: PathBuf) -> ExportOptions {
    ExportOptions::new(format, out)
}

#[test]
fn wrapping_keeps_bodies_whole_and_matches_the_foxglove_scene() {
    let h = header(6, 4);
    let spheres = Spheres::new(&h, true).unwrap();
    let f = frame(&h, 7);
    let ef = spheres
        .of_frame(&f, 7.0 * SAMPLE_EVERY as f64 * DT)
        .unwrap();
    // 3 spheres + 3 dumbbells + 4 base dumbbells
    assert_eq!(ef.spheres.len(), 3 + 2 * 3 + 2 * 4);
    assert_eq!(spheres.base_count(), 8);
    let mut k = 0;
    for b in 0..f.len() {
        let x = f.position_of(b);
        let centre = Placement::of_header(&h).centre(x);
        assert!((0.0..10.0).contains(&centre[0]) && (0.0..8.0).contains(&centre[2]));
        let n = if f.species[b] == 1 { 2 } else { 1 };
        let mine = &ef.spheres[k..k + n];
        k += n;
        assert!(mine.iter().all(|s| s.body == f.id[b] && !s.frozen));
        let mean: Vec<f64> = (0..3)
            .map(|c| mine.iter().map(|s| s.position[c]).sum::<f64>() / n as f64)
            .collect();
        for c in 0..3 {
            assert!(
                (mean[c] - centre[c]).abs() < 1e-12,
                "body {b}: {mean:?} vs {centre:?}"
            );
        }
        if n == 2 {
            let d: f64 = (0..3)
                .map(|c| (mine[1].position[c] - mine[0].position[c]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!((d - 0.4).abs() < 1e-12, "dumbbell split: {d}");
            assert_eq!(mine[0].radius, 0.45);
        }
    }
    assert!(ef.spheres[k..]
        .iter()
        .all(|s| s.frozen && s.velocity == [0.0; 3]));
    // the scene draws every sphere where the export puts it
    let scene = crate::record::viz::SceneBuilder::new(&h)
        .unwrap()
        .scene(&f, 0)
        .unwrap();
    let mut drawn: Vec<[f64; 3]> = Vec::new();
    for e in scene.entities.iter().filter(|e| e.id != "base") {
        for s in &e.spheres {
            let p = s.pose.as_ref().unwrap().position.as_ref().unwrap();
            drawn.push([p.x, p.y, p.z]);
        }
    }
    for s in ef.spheres.iter().filter(|s| !s.frozen) {
        assert!(drawn.contains(&s.position), "{:?} not drawn", s.position);
    }
}

#[test]
fn selection_takes_every_kth_frame_of_the_window() {
    let mut o = opts(ExportFormat::ExtXyz, "x".into());
    o.every = 3;
    o.from = Some(0.2);
    o.to = Some(0.3);
    let mut sel = Selection::new(&o, DT);
    let mut taken = Vec::new();
    for step in (0..10_000).step_by(100) {
        let t = step as f64 * DT; // 3000 * 1e-4 is 0.30000000000000004
        match sel.pick(t) {
            Pick::Take => taken.push(step),
            Pick::Skip => {}
            Pick::Done => break,
        }
    }
    assert_eq!(taken, [2000, 2300, 2600, 2900]);
    let mut all = Selection::new(&opts(ExportFormat::Vtk, "x".into()), DT);
    assert!((0..50).all(|i| all.pick(i as f64 * 0.01) == Pick::Take));
    // the window's end, within half a step
    o.every = 1;
    let mut sel = Selection::new(&o, DT);
    assert_eq!(sel.pick(0.3 + 0.4 * DT), Pick::Take);
    assert_eq!(sel.pick(0.3 + 0.6 * DT), Pick::Done);
}

#[test]
fn bad_options_are_errors_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run.mcap");
    record(&rec, 4, 2, 10);
    let out = dir.path().join("out");
    let flag_of = |e: ExportError| match e {
        ExportError::Flag { flag, .. } => flag,
        other => panic!("not a flag error: {other}"),
    };
    let e = "xyz".parse::<ExportFormat>().unwrap_err();
    assert!(
        e.to_string().contains("--format") && e.to_string().contains("extxyz, vtk"),
        "{e}"
    );
    let mut o = opts(ExportFormat::ExtXyz, out.clone());
    o.every = 0;
    assert_eq!(flag_of(export(&rec, &o).unwrap_err()), "--every");
    o.every = 1;
    o.from = Some(2.0);
    o.to = Some(1.0);
    let e = export(&rec, &o).unwrap_err();
    assert!(e.to_string().contains("--to 1"), "{e}");
    assert_eq!(flag_of(e), "--from");
    o.from = Some(f64::NAN);
    assert_eq!(flag_of(export(&rec, &o).unwrap_err()), "--from");
    o.from = None;
    o.to = Some(f64::INFINITY);
    assert_eq!(flag_of(export(&rec, &o).unwrap_err()), "--to");
    o.to = None;
    let e = export(&dir.path().join("missing.mcap"), &o).unwrap_err();
    assert!(e.to_string().contains("missing.mcap"), "{e}");
    assert_eq!(flag_of(e), "FILE.mcap");
    assert!(!out.exists(), "nothing is written for bad options");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("keep.txt"), "mine").unwrap();
    assert_eq!(flag_of(export(&rec, &o).unwrap_err()), "--out");
    assert_eq!(
        std::fs::read_to_string(out.join("keep.txt")).unwrap(),
        "mine"
    );
    // not a recording: the reader's error, as bad input
    let e = export(
        &out.join("keep.txt"),
        &opts(ExportFormat::Vtk, dir.path().join("o2")),
    )
    .unwrap_err();
    assert!(
        e.is_bad_input() && matches!(e, ExportError::Record(_)),
        "{e}"
    );
}

/// The frames of an extended XYZ file: (comment line, rows split into columns).
fn parse_extxyz(text: &str) -> Vec<(String, Vec<Vec<String>>)> {
    let mut lines = text.lines();
    let mut frames = Vec::new();
    while let Some(n) = lines.next() {
        let n: usize = n.trim().parse().unwrap();
        let comment = lines.next().unwrap().to_string();
        let rows = (0..n)
            .map(|_| {
                lines
                    .next()
                    .unwrap()
                    .split_whitespace()
                    .map(String::from)
                    .collect()
            })
            .collect();
        frames.push((comment, rows));
    }
    frames
}

#[test]
fn extxyz_holds_every_sphere_exactly_with_the_box_and_labels() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run.mcap");
    let h = record(&rec, 5, 3, 12);
    let mut o = opts(ExportFormat::ExtXyz, dir.path().join("out"));
    o.base = true;
    o.every = 2;
    let s = export(&rec, &o).unwrap();
    assert_eq!((s.frames_read, s.frames_exported, s.files), (12, 6, 1));
    assert_eq!((s.spheres, s.base_spheres), (3 + 2 * 2 + 2 * 3, 6));
    assert!(s.warnings.is_empty() && s.recovered.is_none(), "{s}");
    let text = std::fs::read_to_string(&s.main_file).unwrap();
    let frames = parse_extxyz(&text);
    assert_eq!(frames.len(), 6);
    let spheres = Spheres::new(&h, true).unwrap();
    for (j, (comment, rows)) in frames.iter().enumerate() {
        let i = 2 * j as u64;
        let t = (i * SAMPLE_EVERY) as f64 * DT;
        assert!(comment.starts_with("Lattice=\"10 0 0 0 20 0 0 0 8\" Properties=species:S:1:pos:R:3:species_name:S:1:radius:R:1:body:I:1:velo:R:3:omega:R:3:orientation:R:4"), "{comment}");
        assert!(comment.contains(&format!("Time={} Step={}", Num(t), i * SAMPLE_EVERY)));
        assert!(comment.ends_with("pbc=\"T F T\""), "{comment}");
        let want = spheres.of_frame(&frame(&h, i), t).unwrap();
        assert_eq!(rows.len(), want.spheres.len());
        for (row, sp) in rows.iter().zip(&want.spheres) {
            let num = |c: usize| row[c].parse::<f64>().unwrap();
            assert_eq!(
                [num(1), num(2), num(3)],
                sp.position,
                "positions read back exactly"
            );
            assert_eq!(num(5), sp.radius);
            assert_eq!(row[6], sp.body.to_string());
            assert_eq!([num(7), num(8), num(9)], sp.velocity);
            assert_eq!([num(10), num(11), num(12)], sp.omega);
            assert_eq!([num(13), num(14), num(15), num(16)], sp.orientation);
            let (sym, name) = match (sp.frozen, sp.species) {
                (true, _) => ("Li", "base"),
                (false, 0) => ("H", "sphere"),
                _ => ("He", "dumb_bell"),
            };
            assert_eq!((row[0].as_str(), row[4].as_str()), (sym, name));
        }
    }
}

#[test]
fn vtk_writes_a_vtu_per_frame_and_a_pvd_with_their_times() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run.mcap");
    let h = record(&rec, 4, 2, 10);
    let mut o = opts(ExportFormat::Vtk, dir.path().join("out"));
    o.from = Some(0.03);
    o.to = Some(0.07);
    let s = export(&rec, &o).unwrap();
    assert_eq!((s.frames_read, s.frames_exported, s.files), (8, 5, 6));
    assert_eq!(s.times, Some((300.0 * DT, 700.0 * DT)));
    let pvd = std::fs::read_to_string(&s.main_file).unwrap();
    assert_eq!(pvd.matches("<DataSet ").count(), 5);
    let first = format!(
        "timestep=\"{}\" group=\"\" part=\"0\" file=\"frame_000000.vtu\"",
        Num(300.0 * DT)
    );
    assert!(pvd.contains(&first), "{pvd}");
    assert!(pvd.contains("file=\"frame_000004.vtu\""));
    // read back by vtkio: the points and point data, exactly
    let spheres = Spheres::new(&h, false).unwrap();
    let want = spheres.of_frame(&frame(&h, 5), 0.05).unwrap();
    let vtu = vtkio::Vtk::import(o.out.join("frame_000002.vtu")).unwrap();
    let vtkio::model::DataSet::UnstructuredGrid { pieces, .. } = vtu.data else {
        panic!("not an unstructured grid")
    };
    let vtkio::model::Piece::Inline(piece) = &pieces[0] else {
        panic!("not inline")
    };
    let points: Vec<f64> = want.spheres.iter().flat_map(|s| s.position).collect();
    assert_eq!(piece.points.clone().into_vec::<f64>().unwrap(), points);
    let names: Vec<&str> = piece.data.point.iter().map(|a| a.name()).collect();
    assert_eq!(
        names,
        [
            "radius",
            "species",
            "frozen",
            "body",
            "velocity",
            "angular_velocity",
            "orientation"
        ]
    );
    assert_eq!(piece.cells.types.len(), want.spheres.len());
}

#[test]
fn truncated_recording_exports_up_to_its_last_good_frame_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("run.mcap");
    record(&full, 40, 2, 23);
    let bytes = std::fs::read(&full).unwrap();
    let cut = dir.path().join("cut.mcap");
    // the first cut (through the data, not the summary) that loses some frames
    let readable = [2, 3, 4]
        .iter()
        .find_map(|k| {
            std::fs::write(&cut, &bytes[..bytes.len() / k]).unwrap();
            let mut rec = crate::record::open(&cut).ok()?;
            let n = rec.frames().count() as u64;
            (n > 0 && n < 23).then_some(n)
        })
        .expect("a cut that keeps some frames");
    assert!(readable.is_multiple_of(5), "whole flushes: {readable}");
    for format in [ExportFormat::ExtXyz, ExportFormat::Vtk] {
        let out = dir.path().join(format!("out-{format}"));
        let s = export(&cut, &opts(format, out)).unwrap();
        assert_eq!(
            (s.frames_read, s.frames_exported),
            (readable, readable),
            "{format}"
        );
        assert!(s.recovered.is_some(), "{s}");
        assert!(
            s.warnings.iter().any(|w| w.contains("truncated recording")),
            "{:?}",
            s.warnings
        );
        assert!(
            s.to_string().contains("warning: truncated recording"),
            "{s}"
        );
    }
}

#[test]
fn corrupt_recording_is_an_error_after_the_frames_before_the_damage() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("run.mcap");
    record(&full, 5, 2, 30);
    let mut bytes = std::fs::read(&full).unwrap();
    let at = bytes.len() * 2 / 3;
    bytes[at] ^= 0x55;
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let out = dir.path().join("out");
    match export(&bad, &opts(ExportFormat::Vtk, out.clone())) {
        Err(e @ ExportError::Damaged { .. }) => {
            assert!(e.is_bad_input());
            assert!(e.to_string().contains("before the damage"), "{e}");
            let pvd = std::fs::read_to_string(out.join(vtk::PVD_NAME)).unwrap();
            assert!(pvd.ends_with("</VTKFile>\n"), "the files are finished");
        }
        Err(e) => assert!(e.is_bad_input(), "{e}"),
        Ok(s) => panic!("a damaged recording exported without an error: {s}"),
    }
}
