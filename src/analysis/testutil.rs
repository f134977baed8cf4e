//! Synthetic run headers and frames with known answers, for the consumers' tests.

use std::f64::consts::PI;
use std::path::Path;
use std::sync::Arc;

use crate::stream::proto;
use crate::stream::{Consumer, Message};

/// splitmix64 with Box–Muller normals: deterministic test noise.
pub struct Rng(pub u64);

impl Rng {
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [a, b).
    pub fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.uniform()
    }
    /// Standard normal.
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
    }
    /// A uniformly random unit quaternion [x, y, z, w].
    pub fn quaternion(&mut self) -> [f64; 4] {
        let q = [self.normal(), self.normal(), self.normal(), self.normal()];
        let n = (q.iter().map(|v| v * v).sum::<f64>()).sqrt();
        [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
    }
}

/// Volume of the union of two spheres of diameter `d` with centres `(λ − 1)d` apart.
pub fn dumbbell_volume(d: f64, lambda: f64) -> f64 {
    let r = d / 2.0;
    let l = (lambda - 1.0) * d;
    let sphere = 4.0 / 3.0 * PI * r * r * r;
    if l >= d {
        return 2.0 * sphere;
    }
    // Lens of two equal spheres at distance l: π(4r + l)(2r − l)²/12.
    let lens = PI * (4.0 * r + l) * (2.0 * r - l).powi(2) / 12.0;
    2.0 * sphere - lens
}

/// Box lengths of the synthetic header.
pub const LX: f64 = 10.0;
/// Box length along z of the synthetic header.
pub const LZ: f64 = 10.0;
/// Frame interval of the synthetic header (dt × sample_every).
pub const FRAME_DT: f64 = 0.1;
/// Density of both mobile species.
pub const RHO: f64 = 6.0 / PI;
/// Component diameter and aspect ratio of species B (an EV2-like dumbbell).
pub const DB: f64 = 0.86;
/// Aspect ratio of species B.
pub const LAMBDA_B: f64 = 1.4;

/// A header with species A (id 0, unit sphere), B (id 1, dumbbell d = 0.86, λ = 1.4, offsets
/// along body x) and a frozen base species (id 7), box 10 × 10, frame interval 0.1, inclination
/// `angle_deg` (in config_toml and gravity), and four frozen base bodies (ids 100000..).
pub fn header(angle_deg: f64) -> proto::RunHeader {
    let b = angle_deg.to_radians();
    let vb = dumbbell_volume(DB, LAMBDA_B);
    let half = 0.5 * (LAMBDA_B - 1.0) * DB;
    let comp = |x: f64, d: f64| proto::Component {
        offset: vec![x, 0.0, 0.0],
        diameter: d,
    };
    let species = vec![
        proto::Species {
            id: 7,
            name: "base".into(),
            mass: 1.0,
            volume: PI / 6.0,
            inertia: vec![0.1; 3],
            components: vec![comp(0.0, 1.0)],
            frozen: true,
            geometric_diameter: 1.0,
        },
        proto::Species {
            id: 1,
            name: "dumbbell-1.4".into(),
            mass: RHO * vb,
            volume: vb,
            inertia: vec![0.1; 3],
            components: vec![comp(-half, DB), comp(half, DB)],
            frozen: false,
            geometric_diameter: LAMBDA_B.cbrt() * DB,
        },
        proto::Species {
            id: 0,
            name: "sphere".into(),
            mass: 1.0,
            volume: PI / 6.0,
            inertia: vec![0.1; 3],
            components: vec![comp(0.0, 1.0)],
            frozen: false,
            geometric_diameter: 1.0,
        },
    ];
    let n = 4;
    proto::RunHeader {
        schema_version: proto::SCHEMA_VERSION,
        granflow_version: "test".into(),
        // the analyses read the typed field; this text says another angle to prove it
        config_toml: "[chute]\nangle_deg = 45.0\nlx = 10.0\n".into(),
        inclination_deg: angle_deg,
        bins: Some(proto::SlabBins {
            bin_dy: 1.0,
            y_min: 0.0,
        }),
        // a frame every step, so that a frame's step is its index and its time step × dt
        dt: FRAME_DT,
        sample_every: 1,
        damping: "test".into(),
        r#box: Some(proto::SimBox {
            lx: LX,
            ly: 40.0,
            lz: LZ,
            periodic_x: true,
            periodic_z: true,
        }),
        gravity: vec![b.sin(), -b.cos(), 0.0],
        species,
        base: Some(proto::FrozenBase {
            id: (0..n).map(|k| 100_000 + k).collect(),
            species: vec![7; n as usize],
            position: (0..n)
                .flat_map(|k| [k as f64 * 2.0 + 0.5, 0.5, 0.5])
                .collect(),
            orientation: (0..n).flat_map(|_| [0.0, 0.0, 0.0, 1.0]).collect(),
        }),
        mobile_count: 0,
    }
}

/// One synthetic body.
#[derive(Debug, Clone)]
pub struct Body {
    /// Body id.
    pub id: u32,
    /// Species id (0 = A, 1 = B).
    pub species: u32,
    /// Position [d].
    pub pos: [f64; 3],
    /// Orientation [x, y, z, w].
    pub q: [f64; 4],
    /// Velocity.
    pub v: [f64; 3],
    /// Angular velocity.
    pub w: [f64; 3],
    /// Contact-virial share (row-major), if any.
    pub stress: Option<[f64; 9]>,
}

impl Body {
    /// A body at rest at `pos`, identity orientation.
    pub fn at(id: u32, species: u32, pos: [f64; 3]) -> Body {
        Body {
            id,
            species,
            pos,
            q: [0.0, 0.0, 0.0, 1.0],
            v: [0.0; 3],
            w: [0.0; 3],
            stress: None,
        }
    }
}

/// A frame of `bodies` at step `step` (time `step × FRAME_DT`). Contact stresses are included
/// if the first body has one (zero for the others without).
pub fn frame(step: u64, bodies: &[Body], ke: f64) -> proto::Frame {
    let with_stress = bodies.first().is_some_and(|b| b.stress.is_some());
    let mut f = proto::Frame {
        step,
        time: step as f64 * FRAME_DT,
        kinetic_energy: ke,
        ..Default::default()
    };
    for b in bodies {
        f.id.push(b.id);
        f.species.push(b.species);
        f.position.extend_from_slice(&b.pos);
        f.orientation.extend_from_slice(&b.q);
        f.velocity.extend_from_slice(&b.v);
        f.angular_velocity.extend_from_slice(&b.w);
        if with_stress {
            f.contact_stress
                .extend_from_slice(&b.stress.unwrap_or([0.0; 9]));
        }
    }
    f
}

/// Runs a consumer over a header and messages; returns `finish`'s summary.
pub fn feed(c: &mut dyn Consumer, h: &proto::RunHeader, msgs: &[Message]) -> String {
    c.start(h).expect("start");
    for m in msgs {
        c.message(m).expect("message");
    }
    c.finish().expect("finish")
}

/// Frames as messages.
pub fn messages(frames: Vec<proto::Frame>) -> Vec<Message> {
    frames
        .into_iter()
        .map(|f| Message::Frame(Arc::new(f)))
        .collect()
}

/// Asserts that `path` is an SVG with text.
pub fn assert_svg(path: &Path) {
    let t = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(t.contains("<svg"), "{} is not an SVG", path.display());
    assert!(t.contains("<text"), "{} has no text", path.display());
}

/// Every file of a directory (sorted by name) with its bytes.
pub fn dir_bytes(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}
