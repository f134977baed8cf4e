//! The live view with a real client: `granflow run --live 127.0.0.1:0` on the default bumpy base
//! is watched by `tools/foxglove_live_client.py` (the Python `websockets` package speaking the
//! Foxglove WebSocket protocol), which subscribes, decodes scenes, thermo samples and the header
//! with the schemas the server advertised, and disconnects; the run goes on, and its recording
//! has the same frames as a run of the same configuration without `--live`.

use crate::common;

use granflow::stream::proto;
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// 150 unit spheres and 100 dumbbells on the default bumpy base in a 6 × 6 box, 12 time units
/// (the pour of the base comes first, once), a thermo sample every 500 steps.
fn config(dir: &Path) -> PathBuf {
    let mut cfg = common::small_mixture(dir, 12.0);
    cfg.run.thermo_every = 500;
    common::write_config(dir, &cfg)
}

fn run_args<'a>(toml: &'a Path, out: &'a Path) -> Vec<&'a std::ffi::OsStr> {
    vec![
        "run".as_ref(),
        "--quiet".as_ref(),
        "--threads".as_ref(),
        "1".as_ref(),
        "--config".as_ref(),
        toml.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]
}

fn frames(path: &Path) -> Vec<proto::Frame> {
    let mut rec = granflow::record::open(path).unwrap();
    rec.frames().map(Result::unwrap).collect()
}

/// Whether the client's Python packages are there (checked before the run starts, so that the
/// client connects as soon as the server is up).
fn client_ready() -> bool {
    common::python_has(&["websockets", "google.protobuf", "foxglove_schemas_protobuf"])
}

/// The client's summary of watching `url` (2 scenes, 3 thermo samples and the header).
fn watch(url: &str) -> Value {
    let client = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/foxglove_live_client.py");
    let o = Command::new("python3")
        .arg(client)
        .args([url, "--scenes", "2", "--thermo", "3", "--timeout", "120"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "client failed: {text}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(&text).unwrap()
}

#[test]
fn a_live_run_is_watched_by_a_foxglove_client_and_records_the_same_frames() {
    let dir = tempfile::tempdir().unwrap();
    let toml = config(dir.path());
    let with_client = client_ready();
    let (live, plain) = (dir.path().join("live"), dir.path().join("plain"));
    let mut args = run_args(&toml, &live);
    args.extend([
        std::ffi::OsStr::new("--live"),
        std::ffi::OsStr::new("127.0.0.1:0"),
    ]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_granflow"))
        .args(&args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // the server's address, from its log line; the rest of stderr is kept for failures
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let mut log = String::new();
    let url = loop {
        let Some(Ok(line)) = lines.next() else {
            panic!("the run ended without a live view:\n{log}");
        };
        log += &line;
        log.push('\n');
        if let Some(rest) = line.split("live view on ").nth(1) {
            break rest.split_whitespace().next().unwrap().to_string();
        }
    };
    assert!(url.starts_with("ws://127.0.0.1:"), "{url}");
    let seen = with_client.then(|| watch(&url));
    let rest: String = lines.map_while(Result::ok).collect::<Vec<_>>().join("\n");
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{log}{rest}\n{stdout}");
    assert!(
        stdout.contains("live: served on ws://127.0.0.1:"),
        "{stdout}"
    );
    if let Some(s) = seen {
        let ch = &s["channels"];
        assert_eq!(ch["/viz/particles"], "foxglove.SceneUpdate", "{s}");
        assert_eq!(ch["/granflow/thermo"], "granflow.v1.Thermo", "{s}");
        assert_eq!(ch["/granflow/frame"], "granflow.v1.Frame", "{s}");
        assert_eq!(ch["/granflow/header"], "granflow.v1.RunHeader", "{s}");
        assert_eq!(s["mobile_count"], 250, "{s}");
        // the base and 150 + 2 × 100 component spheres at least
        assert!(s["spheres"].as_u64().unwrap() > 350, "{s}");
        let th = s["thermo"].as_array().unwrap();
        assert!(th.len() >= 3, "{s}");
        for t in th {
            assert_eq!(t["step"].as_u64().unwrap() % 500, 0, "{t}");
            assert!(t["kinetic_energy"].as_f64().unwrap() > 0.0, "{t}");
            assert_eq!(t["species"], 2, "{t}");
            // simulation time on the message clock: 1 tau = 1 s
            let ns = t["log_time_ns"].as_f64().unwrap();
            assert!(
                (ns * 1e-9 - t["time"].as_f64().unwrap()).abs() < 1e-9,
                "{t}"
            );
        }
    }
    // the same configuration without --live: the same frames
    let o = Command::new(env!("CARGO_BIN_EXE_granflow"))
        .args(run_args(&toml, &plain))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (a, b) = (
        frames(&live.join("trajectory.mcap")),
        frames(&plain.join("trajectory.mcap")),
    );
    assert_eq!(a.len(), 1201);
    assert!(a == b, "the live run recorded other frames");
}

/// An address that is not host:port is refused, naming the flag.
#[test]
fn a_bad_live_address_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let toml = config(dir.path());
    let out = dir.path().join("run");
    let mut args = run_args(&toml, &out);
    args.extend([
        std::ffi::OsStr::new("--live"),
        std::ffi::OsStr::new("localhost"),
    ]);
    let o = Command::new(env!("CARGO_BIN_EXE_granflow"))
        .args(&args)
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("--live") && err.contains("host:port"), "{err}");
    assert!(!err.contains("stack backtrace"), "{err}");
}
