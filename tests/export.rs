//! `granflow export` and `tools/granflow_mcap.py` on a real recording (the default bumpy base,
//! a sphere–dumbbell mixture, 0.3 time units, poured anew by each test), read back by the programs they are for: the
//! extended XYZ by `ase.io.read`, the VTK files by `meshio`, the recording by the Python module,
//! each compared with what the Rust reader gives. The Python checks skip with a note where the
//! packages are missing, and fail then under `GRANFLOW_REQUIRE_READERS=1` (`.ci/run`).

use crate::common;

use granflow::stream::proto;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn granflow(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_granflow"))
        .args(args)
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap()
}

/// `granflow export REC --format FORMAT --out OUT EXTRA...`, which must succeed; its stdout.
fn export(rec: &Path, format: &str, out: &Path, extra: &[&str]) -> String {
    let mut args: Vec<&std::ffi::OsStr> = vec!["export".as_ref(), rec.as_os_str()];
    args.extend([
        "--format".as_ref(),
        format.as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    args.extend(extra.iter().map(std::ffi::OsStr::new));
    let o = granflow(&args);
    assert!(
        o.status.success(),
        "export failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

/// Records 0.3 time units (31 frames) of 150 unit spheres and 100 dumbbells (λ = 1.4,
/// d = 0.86) on the default bumpy base in a 6 × 6 box (the pour of the base, about 8 s of one
/// core, is most of the time), through `granflow run`, into `dir`.
fn recording(dir: &Path) -> PathBuf {
    let toml = common::write_config(dir, &common::small_mixture(dir, 0.3));
    let out = dir.join("run");
    let o = granflow(&[
        "run".as_ref(),
        "--quiet".as_ref(),
        "--config".as_ref(),
        toml.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out.join("trajectory.mcap")
}

/// The header and frames of a recording, by the Rust reader.
fn read(path: &Path) -> (proto::RunHeader, Vec<proto::Frame>) {
    let mut rec = granflow::record::open(path).unwrap();
    let frames: Vec<proto::Frame> = rec.frames().map(Result::unwrap).collect();
    (rec.header().clone(), frames)
}

/// A sphere as the export should write it: species name, centre [d], radius [d], body id.
#[derive(Debug)]
struct Expected {
    name: String,
    position: [f64; 3],
    radius: f64,
    body: u32,
}

/// The spheres of `frame` (and of the base, last, if `base`), computed here independently of
/// granflow's placement: the centre wrapped into [0, l) along x and z, plus the offset rotated
/// by nalgebra's quaternion.
fn expected(h: &proto::RunHeader, frame: &proto::Frame, base: bool) -> Vec<Expected> {
    let b = h.r#box.unwrap();
    let wrap = |x: f64, l: f64| x - l * (x / l).floor();
    let mut out = Vec::new();
    let mut body = |id: u32, sp: u32, x: &[f64], q: &[f64], name: Option<&str>| {
        let s = h.species_by_id(sp).unwrap();
        let rot = UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2]));
        let c = Vector3::new(wrap(x[0], b.lx), x[1], wrap(x[2], b.lz));
        for comp in &s.components {
            let p = c + rot * Vector3::new(comp.offset[0], comp.offset[1], comp.offset[2]);
            out.push(Expected {
                name: name.unwrap_or(&s.name).to_string(),
                position: [p.x, p.y, p.z],
                radius: comp.diameter / 2.0,
                body: id,
            });
        }
    };
    for k in 0..frame.len() {
        let (x, q) = (
            &frame.position[3 * k..3 * k + 3],
            &frame.orientation[4 * k..4 * k + 4],
        );
        body(frame.id[k], frame.species[k], x, q, None);
    }
    if base {
        let fb = h.base.as_ref().unwrap();
        for k in 0..fb.id.len() {
            let (x, q) = (
                &fb.position[3 * k..3 * k + 3],
                &fb.orientation[4 * k..4 * k + 4],
            );
            body(fb.id[k], fb.species[k], x, q, Some("base"));
        }
    }
    out
}

/// Runs `script` with python3 (`tools/` on its path) and parses its stdout as JSON.
fn python_json(script: &str, args: &[&Path]) -> Value {
    let tools = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools");
    let o = Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(args)
        .env("PYTHONPATH", &tools)
        .output()
        .expect("python3 runs");
    assert!(
        o.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

const ASE_SCRIPT: &str = r#"
import json, sys
import ase.io
out = []
for a in ase.io.read(sys.argv[1], index=":"):
    out.append({
        "symbols": a.get_chemical_symbols(),
        "positions": a.get_positions().ravel().tolist(),
        "names": [str(s) for s in a.arrays["species_name"]],
        "radius": a.arrays["radius"].tolist(),
        "body": [int(b) for b in a.arrays["body"]],
        "velo": a.arrays["velo"].ravel().tolist(),
        "orientation": a.arrays["orientation"].ravel().tolist(),
        "time": float(a.info["Time"]),
        "pbc": [bool(p) for p in a.pbc],
        "cell": a.cell.array.ravel().tolist(),
    })
print(json.dumps(out))
"#;

#[test]
fn extxyz_reads_back_in_ase_with_the_rust_positions_and_species() {
    let dir = tempfile::tempdir().unwrap();
    let rec = recording(dir.path());
    let out = dir.path().join("xyz");
    let summary = export(&rec, "extxyz", &out, &["--every", "3", "--base"]);
    assert!(
        summary.contains("exported 11 of 31 frames read"),
        "{summary}"
    );
    if !common::python_has(&["ase.io"]) {
        return;
    }
    let got = python_json(ASE_SCRIPT, &[&out.join("trajectory.extxyz")]);
    let got = got.as_array().unwrap();
    let (h, frames) = read(&rec);
    let picked: Vec<&proto::Frame> = frames.iter().step_by(3).collect();
    assert_eq!(got.len(), picked.len(), "frames");
    let b = h.r#box.unwrap();
    for (g, f) in got.iter().zip(&picked) {
        let want = expected(&h, f, true);
        let pos = f64s(&g["positions"]);
        assert_eq!(pos.len(), 3 * want.len(), "atoms = component spheres");
        let want_pos: Vec<f64> = want.iter().flat_map(|e| e.position).collect();
        assert!(close(&pos, &want_pos, 1e-9), "positions of step {}", f.step);
        let names: Vec<&str> = g["names"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n.as_str().unwrap())
            .collect();
        let want_names: Vec<&str> = want.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, want_names);
        // the species column: one element symbol per species, A -> H, B -> He, base -> Li
        for (sym, name) in g["symbols"].as_array().unwrap().iter().zip(&names) {
            let s = match *name {
                "A" => "H",
                "B" => "He",
                _ => "Li",
            };
            assert_eq!(sym.as_str().unwrap(), s);
        }
        assert!(close(
            &f64s(&g["radius"]),
            &want.iter().map(|e| e.radius).collect::<Vec<_>>(),
            0.0
        ));
        let bodies: Vec<u64> = g["body"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap())
            .collect();
        assert_eq!(
            bodies,
            want.iter().map(|e| e.body as u64).collect::<Vec<_>>()
        );
        assert_eq!(g["time"].as_f64().unwrap(), f.step as f64 * h.dt);
        assert_eq!(g["pbc"], serde_json::json!([true, false, true]));
        assert_eq!(
            f64s(&g["cell"]),
            [b.lx, 0.0, 0.0, 0.0, b.ly, 0.0, 0.0, 0.0, b.lz]
        );
        // a body's spheres carry its velocity and orientation
        let velo = f64s(&g["velo"]);
        assert_eq!(&velo[..3], &f.velocity[..3]);
        assert_eq!(&f64s(&g["orientation"])[..4], &f.orientation[..4]);
    }
}

const MESHIO_SCRIPT: &str = r#"
import json, os, sys
import xml.etree.ElementTree as ET
import meshio
d = sys.argv[1]
out = []
for ds in ET.parse(os.path.join(d, "trajectory.pvd")).getroot().iter("DataSet"):
    m = meshio.read(os.path.join(d, ds.get("file")))
    out.append({
        "time": float(ds.get("timestep")),
        "points": m.points.ravel().tolist(),
        "cells": sum(len(c.data) for c in m.cells),
        "cell_types": sorted({c.type for c in m.cells}),
        "point_data": {k: v.ravel().tolist() for k, v in m.point_data.items()},
    })
print(json.dumps(out))
"#;

#[test]
fn vtk_reads_back_in_meshio_with_point_counts_and_data() {
    let dir = tempfile::tempdir().unwrap();
    let rec = recording(dir.path());
    let out = dir.path().join("vtk");
    let summary = export(
        &rec,
        "vtk",
        &out,
        &["--from", "0.1", "--to", "0.2", "--every", "2"],
    );
    assert!(
        summary.contains("exported 6 of 21 frames read"),
        "{summary}"
    );
    if !common::python_has(&["meshio"]) {
        return;
    }
    let got = python_json(MESHIO_SCRIPT, &[&out]);
    let got = got.as_array().unwrap();
    let (h, frames) = read(&rec);
    let picked: Vec<&proto::Frame> = frames[10..=20].iter().step_by(2).collect();
    assert_eq!(got.len(), picked.len(), "files in the .pvd");
    for (g, f) in got.iter().zip(&picked) {
        let want = expected(&h, f, false);
        assert_eq!(g["time"].as_f64().unwrap(), f.step as f64 * h.dt);
        let pts = f64s(&g["points"]);
        assert_eq!(pts.len(), 3 * want.len(), "points = component spheres");
        assert_eq!(g["cells"].as_u64().unwrap() as usize, want.len());
        assert_eq!(g["cell_types"], serde_json::json!(["vertex"]));
        let want_pos: Vec<f64> = want.iter().flat_map(|e| e.position).collect();
        assert!(close(&pts, &want_pos, 1e-12), "points of step {}", f.step);
        let pd = &g["point_data"];
        for (name, k) in [
            ("radius", 1),
            ("species", 1),
            ("frozen", 1),
            ("body", 1),
            ("velocity", 3),
            ("angular_velocity", 3),
            ("orientation", 4),
        ] {
            assert_eq!(f64s(&pd[name]).len(), k * want.len(), "{name}");
        }
        assert!(close(
            &f64s(&pd["radius"]),
            &want.iter().map(|e| e.radius).collect::<Vec<_>>(),
            0.0
        ));
        let bodies: Vec<f64> = want.iter().map(|e| e.body as f64).collect();
        assert_eq!(f64s(&pd["body"]), bodies);
        assert!(f64s(&pd["frozen"]).iter().all(|&x| x == 0.0));
        // spheres of one body carry its velocity: the first body's
        assert_eq!(&f64s(&pd["velocity"])[..3], &f.velocity[..3]);
        assert_eq!(
            &f64s(&pd["angular_velocity"])[..3],
            &f.angular_velocity[..3]
        );
    }
}

const MODULE_SCRIPT: &str = r#"
import json, sys, warnings
warnings.simplefilter("ignore")
from granflow_mcap import load
r = load(sys.argv[1])
h = r.header
print(json.dumps({
    "shape": list(r.position.shape),
    "shapes": [list(a.shape) for a in (r.time, r.id, r.species, r.velocity, r.omega, r.orientation)],
    "time": r.time.tolist(), "step": r.step.tolist(), "id": r.id.ravel().tolist(),
    "species": r.species.ravel().tolist(),
    "position": r.position.ravel().tolist(), "velocity": r.velocity.ravel().tolist(),
    "omega": r.omega.ravel().tolist(), "orientation": r.orientation.ravel().tolist(),
    "dt": h["dt"], "sample_every": h["sample_every"], "inclination_deg": h["inclination_deg"],
    "gravity": h["gravity"], "box": h["box"], "species_names": [s["name"] for s in h["species"]],
    "base": len(h["base"]["id"]), "warnings": r.warnings,
}))
"#;

/// The Python module's arrays of `path` against the Rust reader's numbers (to 1e-12).
fn module_agrees(path: &Path) -> Value {
    let g = python_json(MODULE_SCRIPT, &[path]);
    let (h, frames) = read(path);
    let (nf, nb) = (frames.len() as u64, h.mobile_count as u64);
    assert_eq!(g["shape"], serde_json::json!([nf, nb, 3]));
    assert_eq!(
        g["shapes"],
        serde_json::json!([
            [nf],
            [nf, nb],
            [nf, nb],
            [nf, nb, 3],
            [nf, nb, 3],
            [nf, nb, 4]
        ])
    );
    let cat =
        |f: &dyn Fn(&proto::Frame) -> Vec<f64>| -> Vec<f64> { frames.iter().flat_map(f).collect() };
    let times: Vec<f64> = frames.iter().map(|f| f.step as f64 * h.dt).collect();
    assert!(close(&f64s(&g["time"]), &times, 1e-12), "times");
    assert_eq!(
        f64s(&g["id"]),
        cat(&|f| f.id.iter().map(|&i| i as f64).collect())
    );
    assert_eq!(
        f64s(&g["species"]),
        cat(&|f| f.species.iter().map(|&i| i as f64).collect())
    );
    assert!(
        close(&f64s(&g["position"]), &cat(&|f| f.position.clone()), 1e-12),
        "positions"
    );
    assert!(
        close(&f64s(&g["velocity"]), &cat(&|f| f.velocity.clone()), 1e-12),
        "velocities"
    );
    assert!(close(
        &f64s(&g["omega"]),
        &cat(&|f| f.angular_velocity.clone()),
        1e-12
    ));
    assert!(close(
        &f64s(&g["orientation"]),
        &cat(&|f| f.orientation.clone()),
        1e-12
    ));
    assert_eq!(g["dt"].as_f64().unwrap(), h.dt);
    assert_eq!(g["sample_every"].as_u64().unwrap(), h.sample_every);
    assert_eq!(g["inclination_deg"].as_f64().unwrap(), h.inclination_deg);
    assert_eq!(f64s(&g["gravity"]), h.gravity);
    assert_eq!(g["box"]["lx"].as_f64().unwrap(), h.r#box.unwrap().lx);
    assert_eq!(g["base"].as_u64().unwrap() as usize, h.base_count());
    let names: Vec<&str> = h.species.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(g["species_names"], serde_json::json!(names));
    g
}

#[test]
fn python_module_and_export_read_a_recording_as_rust_does_also_truncated() {
    let dir = tempfile::tempdir().unwrap();
    let rec = recording(dir.path());
    // a killed run: the recording cut inside its data; the export goes up to the last good frame
    let bytes = std::fs::read(&rec).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let (_, cut_frames) = read(&cut);
    assert!(
        !cut_frames.is_empty() && cut_frames.len() < 31,
        "{}",
        cut_frames.len()
    );
    let o = granflow(&[
        "export".as_ref(),
        cut.as_os_str(),
        "--format".as_ref(),
        "extxyz".as_ref(),
        "--out".as_ref(),
        dir.path().join("cut-xyz").as_os_str(),
    ]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(o.status.success(), "{stderr}");
    let n = cut_frames.len();
    assert!(
        stdout.contains(&format!("exported {n} of {n} frames read")),
        "{stdout}"
    );
    assert!(stdout.contains("warning: truncated recording"), "{stdout}");
    assert!(
        stderr.contains("granflow: export: truncated recording"),
        "{stderr}"
    );
    let text = std::fs::read_to_string(dir.path().join("cut-xyz/trajectory.extxyz")).unwrap();
    assert_eq!(text.matches("Lattice=").count(), n);

    if !common::python_has(&["mcap", "mcap_protobuf", "numpy"]) {
        return;
    }
    let g = module_agrees(&rec);
    assert_eq!(g["warnings"], serde_json::json!([]));
    let g = module_agrees(&cut);
    assert!(
        g["warnings"][0].as_str().unwrap().contains("truncated"),
        "{}",
        g["warnings"]
    );
}

#[test]
fn export_refuses_bad_flags_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let seed = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/seeds/mcap/tiny.mcap");
    let out = dir.path().join("out");
    let refused = |extra: &[&str], rec: &Path, flag: &str| {
        let mut args: Vec<&std::ffi::OsStr> = vec![
            "export".as_ref(),
            rec.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
        ];
        args.extend(extra.iter().map(std::ffi::OsStr::new));
        let o = granflow(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(3), "{extra:?}: {err}");
        assert!(
            err.contains("granflow: error: ") && err.contains(flag),
            "{extra:?}: {err}"
        );
        assert!(
            !err.contains("panicked") && !err.contains("backtrace"),
            "{err}"
        );
    };
    refused(&["--format", "xyz"], &seed, "--format xyz");
    refused(&["--format", "vtk", "--every", "0"], &seed, "--every 0");
    refused(
        &["--format", "vtk", "--from", "2", "--to", "1"],
        &seed,
        "--from 2 is after --to 1",
    );
    refused(&["--format", "vtk", "--from", "nan"], &seed, "--from NaN");
    refused(
        &["--format", "vtk"],
        &dir.path().join("missing.mcap"),
        "FILE.mcap",
    );
    assert!(!out.exists(), "nothing written for bad flags");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("x"), "").unwrap();
    refused(&["--format", "extxyz"], &seed, "--out");
    // and a good one on the schema-1 seed
    let s = export(&seed, "extxyz", &dir.path().join("ok"), &["--quiet"]);
    assert!(s.contains("exported 4 of 4 frames read"), "{s}");
}
