//! Foxglove 3D scene of a frame: `foxglove.SceneUpdate` with one `SceneEntity` per species.
//!
//! - Each body is drawn as its component spheres at true size (`size` = diameter on all three
//!   axes), centred at `x + R(q) offset`, where `x` is the body's centre of mass and `R(q)` its
//!   orientation (body to space).
//! - Display positions are WRAPPED into the periodic box: the centre of mass is mapped into
//!   `[0, lx)` along x (and `[0, lz)` along z) when that direction is periodic, and the
//!   components keep their rigid offsets from it, so a body is never split across the boundary
//!   (its spheres may stick out of the box by up to one body size). Frames keep unwrapped
//!   positions; only the scene is wrapped. Both rules are [`super::placement`]'s, which the
//!   file exports ([`super::export`]) share.
//! - Entity ids are stable: `species-<id>` for the mobile species (colours from a fixed
//!   palette, in species id order, alpha 1) and `base` for the frozen base (grey, redrawn in
//!   every update). All entities use frame id `world`, timestamp = simulation time
//!   (1 tau = 1 s), no lifetime (each update replaces the previous entities of the same id).

use foxglove::messages::{
    Color, KeyValuePair, Pose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp,
    Vector3,
};

use super::placement::{self, Component, Placement};
use crate::stream::proto;
use crate::stream::ConsumerError;

/// Frame id of every entity.
pub const FRAME_ID: &str = "world";
/// Entity id of the frozen base.
pub const BASE_ENTITY: &str = "base";
/// Colour of the frozen base.
pub const BASE_COLOR: [f64; 4] = [0.6, 0.6, 0.6, 1.0];
/// Palette of the mobile species, in species id order (cycled if there are more species).
pub const PALETTE: [[f64; 3]; 9] = [
    [0.122, 0.467, 0.706], // blue
    [1.000, 0.498, 0.055], // orange
    [0.173, 0.627, 0.173], // green
    [0.839, 0.153, 0.157], // red
    [0.580, 0.404, 0.741], // purple
    [0.549, 0.337, 0.294], // brown
    [0.890, 0.467, 0.761], // pink
    [0.737, 0.741, 0.133], // olive
    [0.090, 0.745, 0.812], // cyan
];

/// Entity id of species `id`.
pub fn species_entity_id(id: u32) -> String {
    format!("species-{id}")
}

pub use super::placement::rotate;

/// Converts nanoseconds to a foxglove timestamp (`None` beyond year 2106 of the sim clock).
pub fn timestamp(ns: u64) -> Option<Timestamp> {
    let sec = u32::try_from(ns / 1_000_000_000).ok()?;
    Timestamp::new_checked(sec, (ns % 1_000_000_000) as u32)
}

#[derive(Debug, Clone)]
struct Shape {
    id: u32,
    name: String,
    /// (offset in the body frame, diameter), units d.
    components: Vec<Component>,
    color: Color,
    frozen: bool,
}

/// Builds scene updates for the frames of one run (built once from the run header).
#[derive(Debug, Clone)]
pub struct SceneBuilder {
    placement: Placement,
    /// Sorted by species id.
    shapes: Vec<Shape>,
    /// Spheres of the frozen base (already placed and wrapped).
    base: Vec<SpherePrimitive>,
}

fn sphere(centre: [f64; 3], diameter: f64, color: Color) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(Pose {
            position: Some(Vector3 {
                x: centre[0],
                y: centre[1],
                z: centre[2],
            }),
            orientation: Some(Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        }),
        size: Some(Vector3 {
            x: diameter,
            y: diameter,
            z: diameter,
        }),
        color: Some(color),
    }
}

/// The drawn shape of every species, sorted by species id: frozen species grey
/// ([`BASE_COLOR`]), the mobile ones coloured from [`PALETTE`] in id order. An id given twice is
/// an error.
fn species_shapes(species: &[proto::Species]) -> Result<Vec<Shape>, ConsumerError> {
    let mut species: Vec<&proto::Species> = species.iter().collect();
    species.sort_by_key(|s| s.id);
    let mut shapes = Vec::with_capacity(species.len());
    let mut rank = 0;
    for s in species {
        if shapes.iter().any(|sh: &Shape| sh.id == s.id) {
            return Err(ConsumerError::Invalid(format!(
                "species id {} appears twice in the header",
                s.id
            )));
        }
        let color = if s.frozen {
            let [r, g, b, a] = BASE_COLOR;
            Color { r, g, b, a }
        } else {
            let [r, g, b] = PALETTE[rank % PALETTE.len()];
            rank += 1;
            Color { r, g, b, a: 1.0 }
        };
        shapes.push(Shape {
            id: s.id,
            name: s.name.clone(),
            components: placement::components(s),
            color,
            frozen: s.frozen,
        });
    }
    Ok(shapes)
}

impl SceneBuilder {
    /// Prepares the species shapes and the base spheres. Fails if the header's arrays are
    /// inconsistent or a base body has a species missing from the species table.
    pub fn new(header: &proto::RunHeader) -> Result<SceneBuilder, ConsumerError> {
        header.validate()?;
        let mut builder = SceneBuilder {
            placement: Placement::of_header(header),
            shapes: species_shapes(&header.species)?,
            base: Vec::new(),
        };
        if let Some(base) = &header.base {
            builder.place_base(base)?;
        }
        Ok(builder)
    }

    /// Places every body of the frozen base (grey, [`BASE_COLOR`]) once: its component spheres
    /// at `x + R(q) offset`, wrapped into the box.
    fn place_base(&mut self, base: &proto::FrozenBase) -> Result<(), ConsumerError> {
        let [r, g, b, a] = BASE_COLOR;
        let grey = Color { r, g, b, a };
        for k in 0..base.id.len() {
            let sp = base.species[k];
            let shape = self.shape(sp).ok_or_else(|| {
                ConsumerError::Invalid(format!(
                    "base body {} has species {sp}, which is not in the species table",
                    base.id[k]
                ))
            })?;
            let x = [
                base.position[3 * k],
                base.position[3 * k + 1],
                base.position[3 * k + 2],
            ];
            let q = [
                base.orientation[4 * k],
                base.orientation[4 * k + 1],
                base.orientation[4 * k + 2],
                base.orientation[4 * k + 3],
            ];
            let mut spheres = Vec::new();
            self.place(shape, x, q, grey, &mut spheres);
            self.base.extend(spheres);
        }
        Ok(())
    }

    fn shape(&self, species: u32) -> Option<&Shape> {
        self.shapes
            .binary_search_by_key(&species, |s| s.id)
            .ok()
            .map(|i| &self.shapes[i])
    }

    fn place(
        &self,
        shape: &Shape,
        x: [f64; 3],
        q: [f64; 4],
        color: Color,
        out: &mut Vec<SpherePrimitive>,
    ) {
        self.placement.place(&shape.components, x, q, |c, d| {
            out.push(sphere(c, d, color))
        });
    }

    /// Number of spheres drawn for the base.
    pub fn base_spheres(&self) -> usize {
        self.base.len()
    }

    /// The scene of `frame` at log time `time_ns`.
    pub fn scene(&self, frame: &proto::Frame, time_ns: u64) -> Result<SceneUpdate, ConsumerError> {
        frame.validate()?;
        let ts = timestamp(time_ns)
            .ok_or_else(|| ConsumerError::Invalid(format!("time {time_ns} ns is out of range")))?;
        let mut per_species: Vec<Vec<SpherePrimitive>> = vec![Vec::new(); self.shapes.len()];
        for k in 0..frame.len() {
            let sp = frame.species[k];
            let i = self
                .shapes
                .binary_search_by_key(&sp, |s| s.id)
                .map_err(|_| {
                    ConsumerError::Invalid(format!(
                        "body {} has species {sp}, which is not in the header's species table",
                        frame.id[k]
                    ))
                })?;
            let shape = &self.shapes[i];
            self.place(
                shape,
                frame.position_of(k),
                frame.orientation_of(k),
                shape.color,
                &mut per_species[i],
            );
        }
        let entity = |id: String, name: &str, spheres: Vec<SpherePrimitive>| SceneEntity {
            timestamp: Some(ts),
            frame_id: FRAME_ID.to_string(),
            id,
            lifetime: None,
            frame_locked: false,
            metadata: vec![KeyValuePair {
                key: "species".to_string(),
                value: name.to_string(),
            }],
            spheres,
            ..Default::default()
        };
        let mut entities = Vec::with_capacity(self.shapes.len() + 1);
        for (shape, spheres) in self.shapes.iter().zip(per_species) {
            // Frozen species are drawn in the base entity; give them their own entity only if
            // mobile bodies use them.
            if shape.frozen && spheres.is_empty() {
                continue;
            }
            entities.push(entity(species_entity_id(shape.id), &shape.name, spheres));
        }
        if !self.base.is_empty() {
            entities.push(entity(
                BASE_ENTITY.to_string(),
                "frozen base",
                self.base.clone(),
            ));
        }
        Ok(SceneUpdate {
            deletions: Vec::new(),
            entities,
        })
    }
}
