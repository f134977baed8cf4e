//! Species: rigid bodies built from clump templates, with mass and principal inertia of the
//! exact union volume (see [`crate::geometry::shape`]).

use crate::config::{ShapeKind, SpeciesConfig};
use crate::geometry::shape::{ClumpTemplate, Component, ShapeError};
use crate::support::vec3::V3;
use serde::{Deserialize, Serialize};

/// One kind of rigid body, ready for the solver.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Species {
    /// Name used in outputs.
    pub name: String,
    /// Frozen bodies never move and count as infinitely heavy in contacts.
    pub frozen: bool,
    /// Body mass [m].
    pub mass: f64,
    /// Union volume [d³].
    pub volume: f64,
    /// Principal moments of inertia about the centre of mass [m d²].
    pub inertia: V3,
    /// 1/inertia, per principal axis [1/(m d²)].
    pub inv_inertia: V3,
    /// The principal axis of symmetry when the other two moments are equal (dumbbells).
    pub symmetry_axis: Option<usize>,
    /// Component sphere centres in the body (principal) frame relative to the centre of mass [d].
    pub offsets: Vec<V3>,
    /// Component sphere radii [d].
    pub radii: Vec<f64>,
    /// One sphere at the centre of mass with isotropic inertia: no orientation is integrated.
    pub spherical: bool,
    /// Geometric mean diameter d_g = λ^{1/3} d (the volume-equivalent diameter for clumps) [d].
    pub d_g: f64,
    /// The template the species was made from.
    pub template: ClumpTemplate,
}

/// The symmetry axis of a body whose other two principal moments are equal, if any (the
/// integrator then rotates it as a free symmetric top).
pub fn symmetry_axis(inertia: &V3) -> Option<usize> {
    let eq = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs());
    (0..3).find(|&k| eq(inertia[(k + 1) % 3], inertia[(k + 2) % 3]))
}

/// The clump template of a configured species.
pub fn template_of(s: &SpeciesConfig) -> ClumpTemplate {
    match s.shape {
        ShapeKind::Sphere => ClumpTemplate::sphere(s.diameter),
        ShapeKind::Dumbbell => ClumpTemplate::dumbbell(s.diameter, s.lambda),
        ShapeKind::Clump => ClumpTemplate {
            components: s
                .components
                .iter()
                .map(|c| Component {
                    offset: [c[0], c[1], c[2]],
                    diameter: c[3],
                })
                .collect(),
        },
    }
}

impl Species {
    /// Build a species from a template and a material density [m/d³].
    pub fn from_template(
        name: &str,
        template: ClumpTemplate,
        density: f64,
        frozen: bool,
        d_g: f64,
    ) -> Result<Species, ShapeError> {
        let mp = template.mass_properties(density)?;
        let radii: Vec<f64> = template
            .components
            .iter()
            .map(|c| 0.5 * c.diameter)
            .collect();
        let spherical = radii.len() == 1;
        let offsets = if spherical {
            vec![[0.0; 3]]
        } else {
            mp.body_offsets.clone()
        };
        let inertia = if spherical {
            let i = 0.4 * mp.mass * radii[0] * radii[0];
            [i, i, i]
        } else {
            mp.principal_moments
        };
        Ok(Species {
            name: name.to_string(),
            frozen,
            mass: mp.mass,
            volume: mp.volume,
            inertia,
            inv_inertia: [1.0 / inertia[0], 1.0 / inertia[1], 1.0 / inertia[2]],
            symmetry_axis: if spherical {
                None
            } else {
                symmetry_axis(&inertia)
            },
            offsets,
            radii,
            spherical,
            d_g,
            template,
        })
    }

    /// Build a species from its configuration.
    pub fn from_config(s: &SpeciesConfig) -> Result<Species, ShapeError> {
        let t = template_of(s);
        let d_g = match s.shape {
            ShapeKind::Sphere => s.diameter,
            ShapeKind::Dumbbell => crate::geometry::shape::geometric_diameter(s.diameter, s.lambda),
            ShapeKind::Clump => {
                let v = t.mass_properties(1.0)?.volume;
                (6.0 * v / std::f64::consts::PI).cbrt()
            }
        };
        Species::from_template(&s.name, t, s.density, false, d_g)
    }

    /// Largest component radius [d].
    pub fn max_radius(&self) -> f64 {
        self.radii.iter().cloned().fold(0.0, f64::max)
    }

    /// Bounding radius about the centre of mass [d].
    pub fn bounding_radius(&self) -> f64 {
        self.offsets
            .iter()
            .zip(&self.radii)
            .map(|(o, r)| crate::support::vec3::norm(*o) + r)
            .fold(0.0, f64::max)
    }
}
