//! Clump templates (rigid unions of spheres) and their exact mass properties.
//!
//! # Units
//! Lengths are in d (the diameter of the unit sphere), densities in m/d³, volumes in d³, masses
//! in m and moments of inertia in m d². granflow uses ρ_p = 6/π, so a unit sphere has unit mass.
//!
//! # The solid
//! A template is the **union** of its component spheres: material where spheres overlap counts
//! once. For two equal spheres this is the paper's dumbbell, "two spheres fused, each losing half
//! of the overlap lens" (docs/physics.md §4).
//!
//! # Mass properties ([`ClumpTemplate::mass_properties`])
//! * One sphere of diameter d: V = π d³/6 and I = m d²/10 about every axis through its centre.
//! * Two equal spheres (any axis orientation): the closed form of docs/physics.md §4, see
//!   [`dumbbell_exact`].
//! * Anything else (n spheres, unequal sizes, any placement): a converged, deterministic
//!   numerical integration of the union, see [`ClumpTemplate::numerical_mass_properties`].
//!   It agrees with the closed forms to rounding (about 1e-15 relative).
//!
//! Principal moments are returned in **ascending** order. `axes` is a proper rotation
//! (det = +1) whose columns are the principal axes in the template frame, in the same order.
//!
//! The paper's dumbbell table and its comparison with this geometry (`granflow shapes`) are in
//! `study::tables`.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use std::f64::consts::{PI, TAU};
use std::sync::OnceLock;

/// One component sphere of a clump template, in the template's own frame.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Component {
    /// Centre of the sphere in the template frame (d).
    pub offset: [f64; 3],
    /// Diameter of the sphere (d).
    pub diameter: f64,
}

/// A rigid particle shape: the union of its component spheres.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ClumpTemplate {
    /// The component spheres, in the template frame.
    pub components: Vec<Component>,
}

/// Mass properties of a clump template, for a given density.
#[derive(Clone, Debug, PartialEq)]
pub struct MassProperties {
    /// Exact volume of the UNION of the spheres (d³).
    pub volume: f64,
    /// `density * volume` (m).
    pub mass: f64,
    /// Centre of mass in the template frame (d).
    pub com: [f64; 3],
    /// Principal moments of inertia about the centre of mass (m d²), in ascending order.
    pub principal_moments: [f64; 3],
    /// Rotation matrix R, row-major (`axes[i][j]` = R_ij), whose COLUMNS are the principal axes
    /// in the template frame, in the order of `principal_moments`. R is proper (det R = +1), so
    /// a vector with body-frame components b has template-frame components R b.
    pub axes: [[f64; 3]; 3],
    /// Each component centre relative to the centre of mass, in the principal (body) frame:
    /// Rᵀ (offset − com) (d). Same order as `ClumpTemplate::components`.
    pub body_offsets: Vec<[f64; 3]>,
}

/// Why a clump template (or a request on it) is invalid.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ShapeError {
    /// The template has no component spheres.
    #[error("clump template has no component spheres")]
    Empty,
    /// A coordinate or the diameter of a component is NaN or infinite.
    #[error("component {index}: {field} is not finite ({value})")]
    NonFinite {
        /// Index of the component in `ClumpTemplate::components`.
        index: usize,
        /// Which field: `offset[0]`, `offset[1]`, `offset[2]` or `diameter`.
        field: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A component has a zero or negative diameter.
    #[error("component {index}: diameter must be > 0, got {value}")]
    NonPositiveDiameter {
        /// Index of the component in `ClumpTemplate::components`.
        index: usize,
        /// The offending diameter.
        value: f64,
    },
    /// The union of the spheres is not one connected solid.
    #[error(
        "clump template is disconnected: its spheres form {groups} separate groups; component \
         {component} neither overlaps nor touches any sphere connected to component 0"
    )]
    Disconnected {
        /// Number of connected groups of spheres (> 1).
        groups: usize,
        /// The first component that is not connected to component 0.
        component: usize,
    },
    /// The density passed to a mass-property computation is not finite and positive.
    #[error("density must be finite and > 0, got {value}")]
    InvalidDensity {
        /// The offending density.
        value: f64,
    },
}

/// Relative slack allowed when deciding whether two spheres touch (|c_i − c_j| ≤ r_i + r_j).
const TOUCH_REL_TOL: f64 = 1e-12;
/// Principal moments closer than this (relative to the largest) are treated as degenerate, and the
/// axes in that subspace are chosen canonically (see [`canonical_axes`]).
const DEGENERACY_REL_TOL: f64 = 1e-10;

impl ClumpTemplate {
    /// A single sphere of the given diameter (d), centred on the origin.
    pub fn sphere(diameter: f64) -> Self {
        Self {
            components: vec![Component {
                offset: [0.0; 3],
                diameter,
            }],
        }
    }

    /// Two spheres of diameter d with centres l = (λ − 1) d apart along the template x axis,
    /// centred on the origin: component 0 at x = −l/2, component 1 at x = +l/2. The overall
    /// length is λ d; λ = 1 gives two coincident spheres (a sphere), λ = 2 two touching spheres.
    pub fn dumbbell(diameter: f64, lambda: f64) -> Self {
        let half = 0.5 * (lambda - 1.0) * diameter;
        Self {
            components: vec![
                Component {
                    offset: [-half, 0.0, 0.0],
                    diameter,
                },
                Component {
                    offset: [half, 0.0, 0.0],
                    diameter,
                },
            ],
        }
    }

    /// Checks that the template describes one solid: at least one component, finite offsets and
    /// diameters, diameters > 0, and (for n > 1) a connected union, where spheres i and j are
    /// neighbours when |c_i − c_j| ≤ (r_i + r_j)(1 + 1e-12) (overlapping or touching).
    pub fn validate(&self) -> Result<(), ShapeError> {
        if self.components.is_empty() {
            return Err(ShapeError::Empty);
        }
        const OFFSET_FIELDS: [&str; 3] = ["offset[0]", "offset[1]", "offset[2]"];
        for (index, c) in self.components.iter().enumerate() {
            for (field, &value) in OFFSET_FIELDS.iter().zip(c.offset.iter()) {
                if !value.is_finite() {
                    return Err(ShapeError::NonFinite {
                        index,
                        field,
                        value,
                    });
                }
            }
            if !c.diameter.is_finite() {
                return Err(ShapeError::NonFinite {
                    index,
                    field: "diameter",
                    value: c.diameter,
                });
            }
            if c.diameter <= 0.0 {
                return Err(ShapeError::NonPositiveDiameter {
                    index,
                    value: c.diameter,
                });
            }
        }
        // Connected groups by depth-first search over the "overlaps or touches" graph.
        let n = self.components.len();
        let mut group = vec![usize::MAX; n];
        let mut groups = 0;
        let mut stack = Vec::new();
        for start in 0..n {
            if group[start] != usize::MAX {
                continue;
            }
            group[start] = groups;
            stack.push(start);
            while let Some(i) = stack.pop() {
                for (j, g) in group.iter_mut().enumerate() {
                    if *g == usize::MAX && touching(&self.components[i], &self.components[j]) {
                        *g = groups;
                        stack.push(j);
                    }
                }
            }
            groups += 1;
        }
        match group.iter().position(|&g| g != 0) {
            Some(component) => Err(ShapeError::Disconnected { groups, component }),
            None => Ok(()),
        }
    }

    /// Bounding radius about the centre of mass: max over components of |offset − com| + r (d).
    ///
    /// This runs [`ClumpTemplate::mass_properties`] (a numerical integration for general clumps),
    /// so call it once per template, not per particle. For an invalid template the centre of mass
    /// is replaced by the volume-weighted mean of the sphere centres (∑ d_i³ c_i / ∑ d_i³); an
    /// empty template gives 0.
    pub fn max_extent(&self) -> f64 {
        let com = match self.mass_properties(1.0) {
            Ok(p) => Vector3::from(p.com),
            Err(_) => self.weighted_centre(),
        };
        self.components
            .iter()
            .map(|c| (Vector3::from(c.offset) - com).norm() + 0.5 * c.diameter)
            .fold(0.0, f64::max)
    }

    /// Volume, mass, centre of mass and principal inertia of the union of the spheres, for a
    /// uniform density (m/d³).
    ///
    /// Exact closed forms are used for one sphere and for two spheres of equal diameter (any
    /// orientation); everything else goes through [`ClumpTemplate::numerical_mass_properties`].
    /// Principal moments are in ascending order; see [`MassProperties`] for the conventions.
    pub fn mass_properties(&self, density: f64) -> Result<MassProperties, ShapeError> {
        self.validate()?;
        check_density(density)?;
        match self.components.as_slice() {
            [c] => Ok(sphere_properties(c, density)),
            [c0, c1] if c0.diameter == c1.diameter => Ok(dumbbell_properties(c0, c1, density)),
            _ => self.numerical_mass_properties(density),
        }
    }

    /// Mass properties by numerical integration of the union volume, for any template (this is
    /// what [`ClumpTemplate::mass_properties`] uses for general clumps; it is public so that the
    /// closed forms can be checked against it).
    ///
    /// # Method
    /// The ten integrals ∫_U {1, x, y, z, x², y², z², xy, xz, yz} dV over the union U are written
    /// as ∫ F(z) dz over horizontal slices. The slice at height z is a union of discs D_i with
    /// centres (x_i, y_i) and radii ρ_i(z) = √(r_i² − (z − z_i)²). For a homogeneous polynomial
    /// f(x, y) of degree k, ∇·(f r) = (k + 2) f, so by the divergence theorem
    ///
    /// ∫_slice f dA = 1/(k+2) ∮_∂slice f (r·n) ds,
    ///
    /// where the boundary of the union of discs consists of the arcs of each circle not inside any
    /// other disc. On an arc of circle i, r = (x_i + ρ cos θ, y_i + ρ sin θ), n = (cos θ, sin θ),
    /// ds = ρ dθ and r·n = ρ + x_i cos θ + y_i sin θ, so every slice moment (area, first and
    /// second moments) is an exact sum of integrals of cos^p θ sin^q θ (p + q ≤ 3).
    ///
    /// F(z) is analytic except at breakpoints: sphere tops and bottoms, the top and bottom of each
    /// sphere–sphere intersection circle (where two slice circles become tangent) and the points
    /// common to three spheres (where a vertex of the slice boundary enters another disc). Near a
    /// breakpoint z* the slice quantities behave like powers of √|z − z*|, so each interval
    /// [z₀, z₁] between breakpoints is mapped by z = z̄ + h sin(πu/2), u ∈ [−1, 1], which turns
    /// √(z − z₀) and √(z₁ − z) into analytic functions of u. The u integral uses 20-point
    /// Gauss–Legendre panels, graded geometrically towards an end that has another breakpoint
    /// just beyond it (a nearby singularity), with deterministic adaptive bisection until each
    /// panel and its two halves agree to 1e-14 in total (relative to ∑ V_i L^k, L the bounding
    /// radius). Intersection angles come from a half chord shared by both circles (Heron's
    /// formula), so the boundary stays closed to rounding even for nearly tangent circles.
    ///
    /// Accuracy: agrees with the closed forms to ~1e-15 relative (λ = 1 + 1e-7 … 2, any axis);
    /// cost ~0.1–1 ms for 2–3 spheres and a few ms for 7, in release builds.
    ///
    /// The inertia tensor about the centre of mass, I = ρ (tr C 𝟙 − C) with
    /// C = ∫ (x − x_c)(x − x_c)ᵀ dV, is diagonalised with nalgebra's `SymmetricEigen`; the axes are
    /// then made canonical (see [`MassProperties`]). The work is done in a frame centred on the
    /// volume-weighted mean of the sphere centres, to keep cancellation small.
    pub fn numerical_mass_properties(&self, density: f64) -> Result<MassProperties, ShapeError> {
        self.validate()?;
        check_density(density)?;
        let shift = self.weighted_centre();
        let balls: Vec<Ball> = self
            .components
            .iter()
            .map(|c| Ball {
                c: Vector3::from(c.offset) - shift,
                r: 0.5 * c.diameter,
            })
            .collect();
        let (m, _) = union_integrals(&balls);
        let volume = m[0];
        let com_rel = Vector3::new(m[1], m[2], m[3]) / volume;
        let raw = Matrix3::new(m[4], m[7], m[8], m[7], m[5], m[9], m[8], m[9], m[6]);
        let central = raw - com_rel * com_rel.transpose() * volume;
        let inertia = (Matrix3::identity() * central.trace() - central) * density;
        let (moments, axes) = principal_frame(&inertia);
        Ok(assemble(
            volume,
            density,
            shift + com_rel,
            moments,
            &axes,
            &self.components,
        ))
    }

    /// ∑ d_i³ c_i / ∑ d_i³: the centre of mass the spheres would have without overlaps.
    fn weighted_centre(&self) -> Vector3<f64> {
        let (sum, weight) = self
            .components
            .iter()
            .fold((Vector3::zeros(), 0.0), |(s, w), c| {
                let v = c.diameter.powi(3);
                (s + Vector3::from(c.offset) * v, w + v)
            });
        if weight > 0.0 {
            sum / weight
        } else {
            Vector3::zeros()
        }
    }
}

/// Closed form for the union of two equal spheres of diameter d with centres l = (λ − 1) d apart
/// (docs/physics.md §4). Returns (V, I_axial/m, I_perp/m): the union volume (d³) and the principal
/// moments per unit mass about the centroid (d²), axial (about the line of centres) and
/// perpendicular. Independent of density.
///
/// With R = d/2 and a = l/2, the half body is the sphere centred at z = a cut at the mid plane
/// z = 0, u = z − a ∈ [−a, R]:
///
/// m_h = π(2R³/3 + R²a − a³/3), M1 = π(R² − a²)²/4, S2 = π(2R⁵/15 + R²a³/3 − a⁵/5),
/// Q4 = 8R⁵/15 + R⁴a − 2R²a³/3 + a⁵/5,
///
/// V = 2 m_h, I_ax = π Q4, I_perp = 2[(π/4) Q4 + S2 + 2a M1 + a² m_h] (unit density).
///
/// λ = 1 gives the sphere (V = π d³/6, I/m = d²/10). For a ≥ R (λ ≥ 2) the spheres no longer
/// overlap and the union is two whole spheres: V = π d³/3, I_ax/m = d²/10, I_perp/m = d²/10 + a².
/// λ < 1 is treated as 2 − λ (the separation is |λ − 1| d).
pub fn dumbbell_exact(diameter: f64, lambda: f64) -> (f64, f64, f64) {
    let r = 0.5 * diameter;
    let a = 0.5 * (lambda - 1.0).abs() * diameter;
    if a >= r {
        let d2 = diameter * diameter;
        return (PI * diameter.powi(3) / 3.0, d2 / 10.0, d2 / 10.0 + a * a);
    }
    let (r2, r3, r4, r5) = (r * r, r.powi(3), r.powi(4), r.powi(5));
    let (a2, a3, a5) = (a * a, a.powi(3), a.powi(5));
    let m_h = PI * (2.0 * r3 / 3.0 + r2 * a - a3 / 3.0);
    let m1 = PI * (r2 - a2).powi(2) / 4.0;
    let s2 = PI * (2.0 * r5 / 15.0 + r2 * a3 / 3.0 - a5 / 5.0);
    let q4 = 8.0 * r5 / 15.0 + r4 * a - 2.0 * r2 * a3 / 3.0 + a5 / 5.0;
    let volume = 2.0 * m_h;
    let i_axial = PI * q4;
    let i_perp = 2.0 * (PI / 4.0 * q4 + s2 + 2.0 * a * m1 + a2 * m_h);
    (volume, i_axial / volume, i_perp / volume)
}

/// Geometric mean diameter d_g = λ^(1/3) d (paper, section II).
pub fn geometric_diameter(diameter: f64, lambda: f64) -> f64 {
    lambda.cbrt() * diameter
}

/// The component diameter d that gives a dumbbell of aspect ratio λ exactly the unit-sphere
/// volume π/6 (the paper's "equal volume" dumbbells): 0.9172, 0.8608, 0.8311, 0.8105 for
/// λ = 1.2, 1.4, 1.55, 1.7.
///
/// At fixed λ the union volume scales as d³, V(d, λ) = d³ V(1, λ), so the start value is
/// d = (π/6 / V(1, λ))^(1/3); two Newton steps on V(d, λ) − π/6 with [`dumbbell_exact`] then
/// remove the last rounding error. Returns NaN for a non-finite λ.
pub fn equal_volume_diameter(lambda: f64) -> f64 {
    if !lambda.is_finite() {
        return f64::NAN;
    }
    let target = PI / 6.0;
    let mut d = (target / dumbbell_exact(1.0, lambda).0).cbrt();
    for _ in 0..2 {
        let v = dumbbell_exact(d, lambda).0;
        // dV/dd = 3 V / d (homogeneity of degree 3).
        d -= (v - target) * d / (3.0 * v);
    }
    d
}

// ---------------------------------------------------------------------------------------------
// Closed forms and assembly
// ---------------------------------------------------------------------------------------------

fn check_density(density: f64) -> Result<(), ShapeError> {
    if density.is_finite() && density > 0.0 {
        Ok(())
    } else {
        Err(ShapeError::InvalidDensity { value: density })
    }
}

fn touching(a: &Component, b: &Component) -> bool {
    let dist = (Vector3::from(a.offset) - Vector3::from(b.offset)).norm();
    dist <= 0.5 * (a.diameter + b.diameter) * (1.0 + TOUCH_REL_TOL)
}

/// One sphere: V = π d³/6, I = m d²/10 about every centroidal axis, axes = identity.
fn sphere_properties(c: &Component, density: f64) -> MassProperties {
    let volume = PI * c.diameter.powi(3) / 6.0;
    let moment = density * volume * c.diameter * c.diameter / 10.0;
    assemble(
        volume,
        density,
        Vector3::from(c.offset),
        [moment; 3],
        &Matrix3::identity(),
        std::slice::from_ref(c),
    )
}

/// Two equal spheres, axis n = (c₁ − c₀)/|c₁ − c₀|: [`dumbbell_exact`] with λ = 1 + |c₁ − c₀|/d,
/// centre of mass at the midpoint, I = m [I_ax/m n nᵀ + I_perp/m (𝟙 − n nᵀ)].
fn dumbbell_properties(c0: &Component, c1: &Component, density: f64) -> MassProperties {
    let d = c0.diameter;
    let (p0, p1) = (Vector3::from(c0.offset), Vector3::from(c1.offset));
    let sep = p1 - p0;
    let l = sep.norm();
    let (volume, i_axial, i_perp) = dumbbell_exact(d, 1.0 + l / d);
    let mass = density * volume;
    let axis = if l > 0.0 { sep / l } else { Vector3::x() };
    let q1 = plane_pick(&axis);
    let q2 = axis.cross(&q1);
    let (moments, vectors) = if i_axial <= i_perp {
        ([i_axial, i_perp, i_perp].map(|i| i * mass), [axis, q1, q2])
    } else {
        ([i_perp, i_perp, i_axial].map(|i| i * mass), [q1, q2, axis])
    };
    // Exact degeneracy of the perpendicular pair: tolerance 0.
    let axes = canonical_axes(moments, vectors, 0.0);
    assemble(
        volume,
        density,
        (p0 + p1) * 0.5,
        moments,
        &axes,
        &[c0.clone(), c1.clone()],
    )
}

fn assemble(
    volume: f64,
    density: f64,
    com: Vector3<f64>,
    principal_moments: [f64; 3],
    axes: &Matrix3<f64>,
    components: &[Component],
) -> MassProperties {
    let rt = axes.transpose();
    MassProperties {
        volume,
        mass: density * volume,
        com: com.into(),
        principal_moments,
        axes: std::array::from_fn(|i| std::array::from_fn(|j| axes[(i, j)])),
        body_offsets: components
            .iter()
            .map(|c| (rt * (Vector3::from(c.offset) - com)).into())
            .collect(),
    }
}

/// Eigen-decomposition of a symmetric inertia tensor: moments in ascending order and a canonical
/// proper rotation whose columns are the matching axes.
fn principal_frame(inertia: &Matrix3<f64>) -> ([f64; 3], Matrix3<f64>) {
    let eig = SymmetricEigen::new(*inertia);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
    let moments = order.map(|k| eig.eigenvalues[k]);
    let vectors = order.map(|k| eig.eigenvectors.column(k).into_owned());
    let scale = moments.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    (
        moments,
        canonical_axes(moments, vectors, DEGENERACY_REL_TOL * scale),
    )
}

/// Makes principal axes deterministic and right-handed. `moments` ascending, `vectors` the
/// matching unit eigenvectors. Moments within `tol` of each other form a degenerate cluster.
/// * No degeneracy: each of the first two axes gets its largest-magnitude component positive
///   (first such component on ties), and the third is their cross product.
/// * A degenerate pair: the single axis gets the sign rule; the first axis of the pair is the
///   template axis (x, then y, then z on ties) with the largest projection onto the pair's
///   plane, projected and normalised; the second completes a right-handed frame.
/// * All three degenerate: the identity.
fn canonical_axes(moments: [f64; 3], vectors: [Vector3<f64>; 3], tol: f64) -> Matrix3<f64> {
    let low_pair = moments[1] - moments[0] <= tol;
    let high_pair = moments[2] - moments[1] <= tol;
    let (a0, a1, a2) = match (low_pair, high_pair) {
        (true, true) => return Matrix3::identity(),
        (false, false) => {
            let a0 = sign_fixed(&vectors[0]);
            let a1 = sign_fixed(&(vectors[1] - a0 * a0.dot(&vectors[1])));
            (a0, a1, a0.cross(&a1))
        }
        (true, false) => {
            let a2 = sign_fixed(&vectors[2]);
            let a0 = plane_pick(&a2);
            (a0, a2.cross(&a0), a2)
        }
        (false, true) => {
            let a0 = sign_fixed(&vectors[0]);
            let a1 = plane_pick(&a0);
            (a0, a1, a0.cross(&a1))
        }
    };
    Matrix3::from_columns(&[a0, a1, a2])
}

/// Normalises v and flips it so that its largest-magnitude component (the first one, on ties
/// within 1e-12) is positive.
fn sign_fixed(v: &Vector3<f64>) -> Vector3<f64> {
    let v = v.normalize();
    let max = v.amax();
    let k = (0..3).find(|&k| v[k].abs() >= max - 1e-12).unwrap_or(0);
    if v[k] < 0.0 {
        -v
    } else {
        v
    }
}

/// The unit vector in the plane normal to the unit vector n obtained by projecting the template
/// axis e_k with the largest projection (x, then y, then z on ties within 1e-12).
fn plane_pick(n: &Vector3<f64>) -> Vector3<f64> {
    let projections: [Vector3<f64>; 3] = std::array::from_fn(|k| {
        let mut e = Vector3::zeros();
        e[k] = 1.0;
        e - n * n[k]
    });
    let max = projections.iter().map(|p| p.norm()).fold(0.0, f64::max);
    let best = projections
        .iter()
        .find(|p| p.norm() >= max - 1e-12)
        .unwrap_or(&projections[0]);
    best.normalize()
}

// ---------------------------------------------------------------------------------------------
// Numerical integration of the union of spheres
// ---------------------------------------------------------------------------------------------

/// A component sphere in the integration frame.
#[derive(Clone, Copy, Debug)]
struct Ball {
    c: Vector3<f64>,
    r: f64,
}

/// A slice disc: centre (x, y) and radius rho = √(r² − dz²), cut at height dz = z − z_c from
/// the centre of a sphere of radius r centred at height z_c. The sphere data are kept so that
/// ρ_i² − ρ_j² can be formed without cancellation.
#[derive(Clone, Copy, Debug)]
struct Disc {
    x: f64,
    y: f64,
    rho: f64,
    r: f64,
    zc: f64,
    dz: f64,
}

impl Disc {
    /// ρ_i² − ρ_j² = (r_i − r_j)(r_i + r_j) − (z_j − z_i)(dz_i + dz_j), accurate to rounding
    /// relative to itself (exactly 0 for equal spheres at equal heights); differencing the
    /// rounded ρ_i² and ρ_j² would leave an absolute error ~ε ρ², large relative to a small
    /// difference of nearly equal circles.
    fn rho2_minus(&self, other: &Disc) -> f64 {
        (self.r - other.r) * (self.r + other.r) - (other.zc - self.zc) * (self.dz + other.dz)
    }
}

/// Number of Gauss–Legendre nodes per panel.
const GL_ORDER: usize = 20;
/// Target for |panel − (left half + right half)| in units of ∑V_i L^k, summed over the z range.
const QUAD_TOL: f64 = 1e-14;
/// Maximum bisection depth of a panel (u width 2^-24).
const MAX_DEPTH: u32 = 24;
/// A panel is also accepted when its error estimate is below this many ulps of its volume (the
/// rounding floor of the slice integrand, which bisection cannot improve on); the accepted error
/// from it is at most 64 ε V ≈ 1.4e-14 V.
const ROUNDING_ULPS: f64 = 64.0;
/// Hard cap on the number of panels per integration (not reached in the tests; it only bounds
/// the cost for pathological input).
const MAX_PANELS: usize = 50_000;

/// Gauss–Legendre nodes and weights on [−1, 1] (Newton iteration on P_n, computed once).
fn gauss_legendre() -> &'static [(f64, f64)] {
    static NODES: OnceLock<Vec<(f64, f64)>> = OnceLock::new();
    NODES.get_or_init(|| {
        let n = GL_ORDER;
        // (P_n(x), P_n'(x)) by the three-term recurrence.
        let legendre = |x: f64| {
            let (mut p0, mut p1) = (1.0, x);
            for k in 2..=n {
                let kf = k as f64;
                let p2 = ((2.0 * kf - 1.0) * x * p1 - (kf - 1.0) * p0) / kf;
                p0 = p1;
                p1 = p2;
            }
            (p1, n as f64 * (x * p1 - p0) / (x * x - 1.0))
        };
        (0..n)
            .map(|i| {
                let mut x = libm::cos(PI * (i as f64 + 0.75) / (n as f64 + 0.5));
                for _ in 0..10 {
                    let (p, dp) = legendre(x);
                    x -= p / dp;
                }
                let (_, dp) = legendre(x);
                (x, 2.0 / ((1.0 - x * x) * dp * dp))
            })
            .collect()
    })
}

/// The ten union integrals [V, ∫x, ∫y, ∫z, ∫x², ∫y², ∫z², ∫xy, ∫xz, ∫yz] (dV) in the frame of
/// `balls`, and the number of Gauss–Legendre panels used.
fn union_integrals(balls: &[Ball]) -> ([f64; 10], usize) {
    let breaks = breakpoints(balls);
    let (zmin, zmax) = (breaks[0], breaks[breaks.len() - 1]);
    let span = zmax - zmin;
    let sum_volume: f64 = balls.iter().map(|b| 4.0 / 3.0 * PI * b.r.powi(3)).sum();
    let extent = balls.iter().map(|b| b.c.norm() + b.r).fold(0.0, f64::max);
    let degree = [0, 1, 1, 1, 2, 2, 2, 2, 2, 2];
    let mut integrator = Integrator {
        balls,
        weights: degree.map(|k| 1.0 / (sum_volume * extent.powi(k))),
        discs: Vec::with_capacity(balls.len()),
        cover: Vec::with_capacity(2 * balls.len()),
        panels: 0,
    };
    let mut total = [0.0; 10];
    for (k, w) in breaks.windows(2).enumerate() {
        let (z0, z1) = (w[0], w[1]);
        if z1 > z0 {
            // Distance from each end to the next breakpoint beyond it.
            let gap_lo = if k > 0 {
                z0 - breaks[k - 1]
            } else {
                f64::INFINITY
            };
            let gap_hi = breaks.get(k + 2).map_or(f64::INFINITY, |&z| z - z1);
            let tol = QUAD_TOL * (z1 - z0) / span;
            let part = integrator.interval(z0, z1, [gap_lo, gap_hi], tol);
            add_into(&mut total, &part, 1.0);
        }
    }
    (total, integrator.panels)
}

/// Sorted, de-duplicated z values where the slice integrand may be non-analytic: sphere
/// tops/bottoms, the z extent of every pairwise intersection circle and the z of every point
/// common to three spheres. The first entry is the bottom and the last the top of the union.
fn breakpoints(balls: &[Ball]) -> Vec<f64> {
    let zmin = balls
        .iter()
        .map(|b| b.c.z - b.r)
        .fold(f64::INFINITY, f64::min);
    let zmax = balls
        .iter()
        .map(|b| b.c.z + b.r)
        .fold(f64::NEG_INFINITY, f64::max);
    let mut z: Vec<f64> = Vec::new();
    for b in balls {
        z.push(b.c.z - b.r);
        z.push(b.c.z + b.r);
    }
    for (i, a) in balls.iter().enumerate() {
        for (j, b) in balls.iter().enumerate().skip(i + 1) {
            if let Some((centre, normal, radius)) = intersection_circle(a, b) {
                let reach = radius * (1.0 - normal.z * normal.z).max(0.0).sqrt();
                z.push(centre.z - reach);
                z.push(centre.z + reach);
            }
            for c in &balls[j + 1..] {
                if let Some(points) = triple_points(a, b, c) {
                    z.extend(points.iter().map(|p| p.z));
                }
            }
        }
    }
    z.retain(|v| v.is_finite() && *v >= zmin && *v <= zmax);
    z.sort_by(f64::total_cmp);
    let eps = 1e-15 * (zmax - zmin);
    let mut out: Vec<f64> = Vec::with_capacity(z.len());
    for v in z {
        match out.last() {
            Some(&last) if v - last <= eps => {}
            _ => out.push(v),
        }
    }
    out[0] = zmin;
    if out.len() == 1 {
        out.push(zmax);
    } else if let Some(last) = out.last_mut() {
        *last = zmax;
    }
    out
}

/// Intersection circle of two spheres that properly intersect: (centre, unit normal, radius).
fn intersection_circle(a: &Ball, b: &Ball) -> Option<(Vector3<f64>, Vector3<f64>, f64)> {
    let e = b.c - a.c;
    let dist = e.norm();
    if dist >= a.r + b.r || dist <= (a.r - b.r).abs() {
        return None;
    }
    let n = e / dist;
    let t = (dist * dist + a.r * a.r - b.r * b.r) / (2.0 * dist);
    Some((a.c + n * t, n, (a.r * a.r - t * t).max(0.0).sqrt()))
}

/// The (up to two) points common to three sphere surfaces; None if the centres are collinear or
/// the spheres have no common point.
fn triple_points(a: &Ball, b: &Ball, c: &Ball) -> Option<[Vector3<f64>; 2]> {
    let (e1, e2) = (b.c - a.c, c.c - a.c);
    let normal = e1.cross(&e2);
    let n2 = normal.norm_squared();
    let (g11, g12, g22) = (e1.dot(&e1), e1.dot(&e2), e2.dot(&e2));
    if n2 <= 1e-24 * g11 * g22 {
        return None;
    }
    // y = x − c_a satisfies y·e1 = b1, y·e2 = b2, |y| = r_a.
    let b1 = 0.5 * (a.r * a.r - b.r * b.r + g11);
    let b2 = 0.5 * (a.r * a.r - c.r * c.r + g22);
    let alpha = (b1 * g22 - b2 * g12) / n2;
    let beta = (b2 * g11 - b1 * g12) / n2;
    let y0 = e1 * alpha + e2 * beta;
    let h2 = a.r * a.r - y0.norm_squared();
    if h2 < 0.0 {
        return None;
    }
    let offset = normal * (h2 / n2).sqrt();
    Some([a.c + y0 + offset, a.c + y0 - offset])
}

/// Adaptive Gauss–Legendre integration of the slice integrand, with reusable scratch buffers.
struct Integrator<'a> {
    balls: &'a [Ball],
    /// Normalisation of each of the ten integrals for the error test.
    weights: [f64; 10],
    discs: Vec<Disc>,
    cover: Vec<(f64, f64)>,
    /// Panels evaluated so far.
    panels: usize,
}

impl Integrator<'_> {
    /// ∫_{z0}^{z1} F(z) dz with z = z̄ + h sin(πu/2), u ∈ [−1, 1].
    ///
    /// A breakpoint at distance g beyond an end of the interval is a singularity at a distance
    /// |Δu| ≈ (2/π)√(2g/h) from that end in the u plane. The u range is therefore first cut into
    /// panels that halve in width towards such an end, down to about that distance (`gaps` holds
    /// g for the lower and the upper end), and each panel is then refined adaptively.
    fn interval(&mut self, z0: f64, z1: f64, gaps: [f64; 2], tol: f64) -> [f64; 10] {
        let (mid, half) = (0.5 * (z0 + z1), 0.5 * (z1 - z0));
        let reach = gaps.map(|g| 2.0 / PI * (2.0 * g / half).sqrt());
        let mut cuts = vec![-1.0, 1.0];
        cuts.extend(graded_widths(reach[0]).map(|w| -1.0 + w));
        cuts.extend(graded_widths(reach[1]).map(|w| 1.0 - w));
        cuts.sort_by(f64::total_cmp);
        let mut total = [0.0; 10];
        for c in cuts.windows(2) {
            let (u0, u1) = (c[0], c[1]);
            let whole = self.panel(mid, half, u0, u1);
            let part = self.refine(mid, half, u0, u1, whole, 0.5 * tol * (u1 - u0), 0);
            add_into(&mut total, &part, 1.0);
        }
        total
    }

    /// Bisects [u0, u1] until the panel and its halves agree to `tol` (weighted max norm; the
    /// tolerance is halved with each bisection, so the accepted errors sum to at most `tol`).
    #[allow(clippy::too_many_arguments)]
    fn refine(
        &mut self,
        mid: f64,
        half: f64,
        u0: f64,
        u1: f64,
        whole: [f64; 10],
        tol: f64,
        depth: u32,
    ) -> [f64; 10] {
        let um = 0.5 * (u0 + u1);
        let left = self.panel(mid, half, u0, um);
        let right = self.panel(mid, half, um, u1);
        let mut sum = left;
        add_into(&mut sum, &right, 1.0);
        let err = (0..10)
            .map(|k| (sum[k] - whole[k]).abs() * self.weights[k])
            .fold(0.0, f64::max);
        let floor = ROUNDING_ULPS * f64::EPSILON * sum[0].abs() * self.weights[0];
        if err <= tol.max(floor) || depth >= MAX_DEPTH || self.panels >= MAX_PANELS {
            return sum;
        }
        let mut out = self.refine(mid, half, u0, um, left, 0.5 * tol, depth + 1);
        let r = self.refine(mid, half, um, u1, right, 0.5 * tol, depth + 1);
        add_into(&mut out, &r, 1.0);
        out
    }

    /// One Gauss–Legendre panel over u ∈ [u0, u1]; dz = h (π/2) cos(πu/2) du.
    fn panel(&mut self, mid: f64, half: f64, u0: f64, u1: f64) -> [f64; 10] {
        self.panels += 1;
        let (uc, uh) = (0.5 * (u0 + u1), 0.5 * (u1 - u0));
        let mut acc = [0.0; 10];
        for &(x, w) in gauss_legendre() {
            let phase = 0.5 * PI * (uc + uh * x);
            let z = mid + half * libm::sin(phase);
            let jacobian = half * 0.5 * PI * libm::cos(phase) * uh * w;
            let f = self.slice(z);
            add_into(&mut acc, &f, jacobian);
        }
        acc
    }

    /// F(z) = [A, ∫x, ∫y, zA, ∫x², ∫y², z²A, ∫xy, z∫x, z∫y] over the slice (dA).
    fn slice(&mut self, z: f64) -> [f64; 10] {
        self.discs.clear();
        for b in self.balls {
            let dz = z - b.c.z;
            let rho2 = (b.r - dz) * (b.r + dz);
            if rho2 > 0.0 {
                self.discs.push(Disc {
                    x: b.c.x,
                    y: b.c.y,
                    rho: rho2.sqrt(),
                    r: b.r,
                    zc: b.c.z,
                    dz,
                });
            }
        }
        let [a, sx, sy, sxx, sxy, syy] = disc_union_moments(&self.discs, &mut self.cover);
        [a, sx, sy, z * a, sxx, syy, z * z * a, sxy, z * sx, z * sy]
    }
}

/// Panel widths 1/2, 1/4, … down to about half of `reach` (and no lower than 1e-9).
fn graded_widths(reach: f64) -> impl Iterator<Item = f64> {
    std::iter::successors(Some(0.5), |w| Some(0.5 * w))
        .take_while(move |&w| w > 0.5 * reach && w > 1e-9)
}

fn add_into(acc: &mut [f64; 10], x: &[f64; 10], scale: f64) {
    for (a, v) in acc.iter_mut().zip(x) {
        *a += scale * v;
    }
}

/// [A, ∫x, ∫y, ∫x², ∫xy, ∫y²] (dA) of the union of discs, exactly, by the divergence theorem
/// over the boundary arcs (see [`ClumpTemplate::numerical_mass_properties`]). `cover` is scratch.
fn disc_union_moments(discs: &[Disc], cover: &mut Vec<(f64, f64)>) -> [f64; 6] {
    let mut acc = [0.0; 6];
    for (i, disc) in discs.iter().enumerate() {
        if !covered_arcs(discs, i, cover) {
            continue;
        }
        cover.sort_by(|p, q| p.0.total_cmp(&q.0));
        let mut cursor = 0.0;
        for &(start, end) in cover.iter() {
            if start > cursor {
                add_arc(disc, cursor, start, &mut acc);
            }
            cursor = f64::max(cursor, end);
        }
        if cursor < TAU {
            add_arc(disc, cursor, TAU, &mut acc);
        }
    }
    acc
}

/// Fills `cover` with the angular intervals (within [0, 2π]) of circle i that lie inside other
/// discs. Returns false if circle i lies wholly inside another disc (coincident circles: the
/// one with the lower index is kept).
///
/// For an intersecting pair at centre distance D, the half-angle of circle i inside disc j is
/// atan2(h, t_i), with t_i = (D² + ρ_i² − ρ_j²)/(2D) the distance from centre i to the common
/// chord and h the half chord from Heron's formula,
/// h = √((ρ_i+ρ_j+D)(ρ_i+ρ_j−D)(D+|ρ_i−ρ_j|)(D−|ρ_i−ρ_j|)) / (2D),
/// which is bitwise the same for i and j. Both circles' arcs therefore end at the same point
/// (to rounding), which keeps the boundary closed and the slice moments accurate to rounding
/// even where the circles are nearly tangent and the intersection point itself is
/// ill-conditioned.
fn covered_arcs(discs: &[Disc], i: usize, cover: &mut Vec<(f64, f64)>) -> bool {
    cover.clear();
    let di = discs[i];
    for (j, dj) in discs.iter().enumerate() {
        if j == i {
            continue;
        }
        let (dx, dy) = (dj.x - di.x, dj.y - di.y);
        let dist = dx.hypot(dy);
        let sum = di.rho + dj.rho;
        if dist >= sum {
            continue; // disjoint or externally tangent
        }
        let rho2_diff = di.rho2_minus(dj);
        // ρ_i − ρ_j without cancellation.
        let diff = rho2_diff / sum;
        if dist == 0.0 {
            if diff < 0.0 || (diff == 0.0 && j < i) {
                return false;
            }
            continue;
        }
        if dist <= -diff {
            return false; // i inside j
        }
        if dist <= diff {
            continue; // j inside i
        }
        let spread = diff.abs();
        let heron = (sum + dist) * (sum - dist) * ((dist + spread) * (dist - spread));
        let h = heron.max(0.0).sqrt() / (2.0 * dist);
        let t = (dist * dist + rho2_diff) / (2.0 * dist);
        let half = libm::atan2(h, t);
        let mut start = (libm::atan2(dy, dx) - half).rem_euclid(TAU);
        if start >= TAU {
            start -= TAU;
        }
        let end = start + 2.0 * half;
        if end > TAU {
            cover.push((start, TAU));
            cover.push((0.0, end - TAU));
        } else {
            cover.push((start, end));
        }
    }
    true
}

/// Adds the contribution of the arc θ ∈ [t0, t1] of `disc` (counter-clockwise, outward normal)
/// to [A, ∫x, ∫y, ∫x², ∫xy, ∫y²]: ρ/(k+2) ∫ X^i Y^j G dθ with X = a + ρc, Y = b + ρs,
/// G = r·n = ρ + a c + b s, c = cos θ, s = sin θ.
fn add_arc(disc: &Disc, t0: f64, t1: f64, acc: &mut [f64; 6]) {
    let t = TrigIntegrals::new(t0, t1);
    let (a, b, r) = (disc.x, disc.y, disc.rho);
    let (r2, r3) = (r * r, r * r * r);
    // ∫G, ∫XG, ∫YG, ∫X²G, ∫XYG, ∫Y²G (expanded by hand; see the unit tests for checks).
    let g = r * t.c00 + a * t.c10 + b * t.c01;
    let xg = a * r * t.c00 + (a * a + r2) * t.c10 + a * b * t.c01 + a * r * t.c20 + b * r * t.c11;
    let yg = b * r * t.c00 + a * b * t.c10 + (b * b + r2) * t.c01 + a * r * t.c11 + b * r * t.c02;
    let xxg = a * a * r * t.c00
        + (a * a * a + 2.0 * a * r2) * t.c10
        + a * a * b * t.c01
        + (2.0 * a * a * r + r3) * t.c20
        + 2.0 * a * b * r * t.c11
        + a * r2 * t.c30
        + b * r2 * t.c21;
    let xyg = a * b * r * t.c00
        + (a * a * b + b * r2) * t.c10
        + (a * b * b + a * r2) * t.c01
        + (a * a * r + b * b * r + r3) * t.c11
        + a * b * r * (t.c20 + t.c02)
        + a * r2 * t.c21
        + b * r2 * t.c12;
    let yyg = b * b * r * t.c00
        + a * b * b * t.c10
        + (b * b * b + 2.0 * b * r2) * t.c01
        + 2.0 * a * b * r * t.c11
        + (2.0 * b * b * r + r3) * t.c02
        + a * r2 * t.c12
        + b * r2 * t.c03;
    acc[0] += r * g / 2.0;
    acc[1] += r * xg / 3.0;
    acc[2] += r * yg / 3.0;
    acc[3] += r * xxg / 4.0;
    acc[4] += r * xyg / 4.0;
    acc[5] += r * yyg / 4.0;
}

/// c_pq = ∫_{t0}^{t1} cos^p θ sin^q θ dθ for p + q ≤ 3, from closed-form antiderivatives.
struct TrigIntegrals {
    c00: f64,
    c10: f64,
    c01: f64,
    c20: f64,
    c11: f64,
    c02: f64,
    c30: f64,
    c21: f64,
    c12: f64,
    c03: f64,
}

impl TrigIntegrals {
    fn new(t0: f64, t1: f64) -> Self {
        let anti = |t: f64| {
            let (s, c) = libm::sincos(t);
            [
                t,
                s,
                -c,
                0.5 * (t + s * c),
                0.5 * s * s,
                0.5 * (t - s * c),
                s - s * s * s / 3.0,
                -c * c * c / 3.0,
                s * s * s / 3.0,
                -c + c * c * c / 3.0,
            ]
        };
        let (f0, f1) = (anti(t0), anti(t1));
        let d: [f64; 10] = std::array::from_fn(|k| f1[k] - f0[k]);
        Self {
            c00: d[0],
            c10: d[1],
            c01: d[2],
            c20: d[3],
            c11: d[4],
            c02: d[5],
            c30: d[6],
            c21: d[7],
            c12: d[8],
            c03: d[9],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs().max(1e-300)
    }

    fn mat(p: &MassProperties) -> Matrix3<f64> {
        Matrix3::from_fn(|i, j| p.axes[i][j])
    }

    /// Template-frame inertia tensor R diag(I) Rᵀ.
    fn tensor(p: &MassProperties) -> Matrix3<f64> {
        let r = mat(p);
        r * Matrix3::from_diagonal(&Vector3::from(p.principal_moments)) * r.transpose()
    }

    fn rotation(axis: [f64; 3], angle: f64) -> Matrix3<f64> {
        *nalgebra::Rotation3::from_axis_angle(
            &nalgebra::Unit::new_normalize(Vector3::from(axis)),
            angle,
        )
        .matrix()
    }

    fn transformed(t: &ClumpTemplate, rot: &Matrix3<f64>, shift: [f64; 3]) -> ClumpTemplate {
        ClumpTemplate {
            components: t
                .components
                .iter()
                .map(|c| Component {
                    offset: (rot * Vector3::from(c.offset) + Vector3::from(shift)).into(),
                    diameter: c.diameter,
                })
                .collect(),
        }
    }

    fn bent_trimer() -> ClumpTemplate {
        let comp = |offset, diameter| Component { offset, diameter };
        ClumpTemplate {
            components: vec![
                comp([0.0, 0.0, 0.0], 1.0),
                comp([0.7, 0.1, 0.0], 0.8),
                comp([0.3, 0.55, 0.25], 0.9),
            ],
        }
    }

    fn assert_proper_rotation(p: &MassProperties) {
        let r = mat(p);
        assert!((r.transpose() * r - Matrix3::identity()).amax() < 1e-12);
        assert!((r.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn gauss_legendre_is_exact_for_degree_39() {
        let nodes = gauss_legendre();
        let sum_w: f64 = nodes.iter().map(|&(_, w)| w).sum();
        assert!((sum_w - 2.0).abs() < 1e-14);
        let q: f64 = nodes.iter().map(|&(x, w)| w * x.powi(38)).sum();
        assert!(rel(q, 2.0 / 39.0) < 1e-13, "{q}");
    }

    #[test]
    #[allow(clippy::approx_constant)] // 0.5236 is the printed table value, not π/6
    fn dumbbell_exact_reproduces_physics_table() {
        // (d, λ, V, I_ax/m, I_perp/m) as printed in docs/physics.md §4.
        let rows = [
            (1.0, 1.0, 0.5236, 0.10000, 0.10000),
            (0.92, 1.2, 0.5284, 0.08915, 0.10890),
            (0.86, 1.4, 0.5222, 0.07895, 0.12102),
            (0.831, 1.55, 0.5234, 0.07303, 0.13520),
            (0.81, 1.7, 0.5227, 0.06799, 0.15433),
            (1.0, 1.1, 0.6019, 0.10320, 0.11369),
            (1.0, 1.2, 0.6786, 0.10533, 0.12867),
            (1.0, 1.3, 0.7521, 0.10649, 0.14520),
            (1.0, 1.4, 0.8210, 0.10675, 0.16362),
        ];
        for (d, lam, v, iax, iperp) in rows {
            let (cv, ciax, ciperp) = dumbbell_exact(d, lam);
            assert!((cv - v).abs() <= 0.5e-4 + 1e-12, "V {d} {lam}: {cv}");
            assert!(
                (ciax - iax).abs() <= 0.5e-5 + 1e-12,
                "Iax {d} {lam}: {ciax}"
            );
            assert!(
                (ciperp - iperp).abs() <= 0.5e-5 + 1e-12,
                "Iperp {d} {lam}: {ciperp}"
            );
        }
        // Shape factors are functions of λ only: I/m scales as d².
        let (_, a1, p1) = dumbbell_exact(1.0, 1.2);
        let (_, a2, p2) = dumbbell_exact(0.92, 1.2);
        assert!(rel(a2, a1 * 0.92 * 0.92) < 1e-14 && rel(p2, p1 * 0.92 * 0.92) < 1e-14);
    }

    #[test]
    fn dumbbell_exact_limits() {
        let (v, iax, iperp) = dumbbell_exact(1.0, 1.0);
        assert!(rel(v, PI / 6.0) < 1e-15);
        assert!(rel(iax, 0.1) < 1e-15 && rel(iperp, 0.1) < 1e-15);
        let (v, iax, iperp) = dumbbell_exact(2.0, 1.0 + 1e-9);
        assert!(rel(v, PI * 8.0 / 6.0) < 1e-8);
        assert!(rel(iax, 0.4) < 1e-8 && rel(iperp, 0.4) < 1e-8);
        // Touching (λ = 2) and beyond: two whole spheres.
        let (v, iax, iperp) = dumbbell_exact(1.0, 2.0);
        assert!(rel(v, PI / 3.0) < 1e-14);
        assert!(rel(iax, 0.1) < 1e-14 && rel(iperp, 0.35) < 1e-14);
        let (v2, _, _) = dumbbell_exact(1.0, 2.0 - 1e-9);
        assert!(rel(v2, v) < 1e-8);
        let (_, _, iperp3) = dumbbell_exact(1.0, 3.0);
        assert!(rel(iperp3, 0.1 + 1.0) < 1e-14);
    }

    #[test]
    fn sphere_and_dumbbell_closed_form_properties() {
        let rho = 6.0 / PI;
        let p = ClumpTemplate::sphere(1.0).mass_properties(rho).unwrap();
        assert!(rel(p.mass, 1.0) < 1e-15);
        assert!(p.principal_moments.iter().all(|&i| rel(i, 0.1) < 1e-15));
        assert_eq!(mat(&p), Matrix3::identity());

        let p = ClumpTemplate::dumbbell(1.0, 1.4)
            .mass_properties(rho)
            .unwrap();
        let (v, iax, iperp) = dumbbell_exact(1.0, 1.4);
        assert!(rel(p.volume, v) < 1e-15 && rel(p.mass, v * rho) < 1e-15);
        assert!(rel(p.principal_moments[0], iax * p.mass) < 1e-15);
        assert!(rel(p.principal_moments[1], iperp * p.mass) < 1e-15);
        assert!(rel(p.principal_moments[2], iperp * p.mass) < 1e-15);
        // Along x: the principal frame is the template frame.
        assert!((mat(&p) - Matrix3::identity()).amax() < 1e-15);
        assert_eq!(p.com, [0.0; 3]);
        assert!((p.body_offsets[0][0] + 0.2).abs() < 1e-15);
        assert!((p.body_offsets[1][0] - 0.2).abs() < 1e-15);
    }

    #[test]
    fn numerical_integration_matches_dumbbell_closed_form() {
        let mut worst: f64 = 0.0;
        for (d, lam) in [
            (1.0, 1.000_000_1),
            (1.0, 1.0005),
            (1.0, 1.1),
            (0.86, 1.4),
            (1.0, 1.7),
            (0.81, 1.7),
            (1.0, 1.999),
        ] {
            let t = ClumpTemplate::dumbbell(d, lam);
            let exact = t.mass_properties(1.5).unwrap();
            let num = t.numerical_mass_properties(1.5).unwrap();
            worst = worst.max(rel(num.volume, exact.volume));
            for k in 0..3 {
                worst = worst.max(rel(num.principal_moments[k], exact.principal_moments[k]));
                assert!((num.com[k] - exact.com[k]).abs() < 1e-12 * d);
            }
            assert!((mat(&num) - mat(&exact)).amax() < 1e-8, "axes {d} {lam}");
            assert_proper_rotation(&num);
        }
        // Measured ~1e-15. Without the graded panels at interval ends (near-coincident
        // breakpoints at λ = 1.0005) it is 5e-14; with the law-of-cosines angle evaluated as
        // acos((D² + ρ_i² − ρ_j²)/(2Dρ_i)) it was 6e-11 at λ = 1 + 1e-7.
        assert!(worst < 1e-14, "worst relative error {worst:e}");
    }

    #[test]
    fn numerical_integration_matches_rotated_dumbbell() {
        let rot = rotation([0.3, -0.5, 0.8], 1.1);
        let shift = [0.4, -1.3, 2.2];
        for lam in [1.0005, 1.3, 1.7] {
            let base = ClumpTemplate::dumbbell(0.9, lam);
            let t = transformed(&base, &rot, shift);
            let exact = t.mass_properties(2.0).unwrap();
            let num = t.numerical_mass_properties(2.0).unwrap();
            let (v, iax, iperp) = dumbbell_exact(0.9, lam);
            assert!(rel(exact.volume, v) < 1e-14);
            assert!(rel(num.volume, v) < 1e-12, "{lam}: {}", rel(num.volume, v));
            for (k, s) in shift.iter().enumerate() {
                assert!((exact.com[k] - s).abs() < 1e-14);
                assert!((num.com[k] - s).abs() < 1e-12);
            }
            let m = 2.0 * v;
            for (k, want) in [iax, iperp, iperp].into_iter().enumerate() {
                assert!(rel(exact.principal_moments[k], want * m) < 1e-14);
                assert!(rel(num.principal_moments[k], want * m) < 1e-12);
            }
            // The axial principal axis is the rotated x axis (sign-canonical).
            let axis = rot * Vector3::x();
            let axis = if axis.amax() == axis.max() {
                axis
            } else {
                -axis
            };
            assert!((mat(&exact).column(0) - axis).amax() < 1e-12);
            assert!((mat(&num).column(0) - axis).amax() < 1e-9);
            // Full tensors agree (the perpendicular pair is degenerate).
            assert!((tensor(&num) - tensor(&exact)).amax() < 1e-12 * m);
            assert_proper_rotation(&exact);
            assert_proper_rotation(&num);
            // Body offsets are ±l/2 along the first body axis.
            let half = 0.5 * (lam - 1.0) * 0.9;
            assert!((exact.body_offsets[1][0].abs() - half).abs() < 1e-14);
            assert!(exact.body_offsets[1][1].abs() < 1e-14);
        }
    }

    #[test]
    fn numerical_integration_matches_two_unequal_spheres() {
        // Union of two spheres: V = V1 + V2 − lens, lens = π(r1+r2−D)²(D²+2D(r1+r2)−3(r1−r2)²)/(12D).
        let (r1, r2, dist) = (0.5, 0.3, 0.6);
        let t = ClumpTemplate {
            components: vec![
                Component {
                    offset: [0.1, 0.2, 0.3],
                    diameter: 2.0 * r1,
                },
                Component {
                    offset: [0.1, 0.2 + 0.48, 0.3 + 0.36],
                    diameter: 2.0 * r2,
                },
            ],
        };
        let lens = PI
            * (r1 + r2 - dist).powi(2)
            * (dist * dist + 2.0 * dist * (r1 + r2) - 3.0 * (r1 - r2).powi(2))
            / (12.0 * dist);
        let v = 4.0 / 3.0 * PI * (r1.powi(3) + r2.powi(3)) - lens;
        let p = t.mass_properties(1.0).unwrap();
        assert!(rel(p.volume, v) < 1e-12, "{}", rel(p.volume, v));
        // Axisymmetric: the centre of mass is on the line of centres, x = 0.1, y = 0.2 + 0.8 s,
        // z = 0.3 + 0.6 s.
        assert!((p.com[0] - 0.1).abs() < 1e-12);
        assert!(((p.com[1] - 0.2) / 0.8 - (p.com[2] - 0.3) / 0.6).abs() < 1e-12);
        // Two equal perpendicular moments.
        let m = p.principal_moments;
        assert!((m[1] - m[2]).abs() < 1e-12 * m[2] || (m[0] - m[1]).abs() < 1e-12 * m[2]);
    }

    #[test]
    fn numerical_integration_of_nested_and_coincident_spheres() {
        let comp = |offset, diameter| Component { offset, diameter };
        let t = ClumpTemplate {
            components: vec![
                comp([0.0, 0.0, 0.0], 1.0),
                comp([0.1, 0.1, 0.05], 0.4),
                comp([0.0, 0.0, 0.0], 1.0),
            ],
        };
        let p = t.mass_properties(1.0).unwrap();
        assert!(rel(p.volume, PI / 6.0) < 1e-12);
        assert!(p.com.iter().all(|c| c.abs() < 1e-12));
        assert!(p
            .principal_moments
            .iter()
            .all(|&i| rel(i, PI / 60.0) < 1e-11));
        assert_eq!(mat(&p), Matrix3::identity());
    }

    /// Midpoint-grid estimate of (V, com, inertia tensor) for unit density.
    fn grid_estimate(t: &ClumpTemplate, n: usize) -> (f64, Vector3<f64>, Matrix3<f64>) {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for c in &t.components {
            let o = Vector3::from(c.offset);
            lo = lo.inf(&(o - Vector3::repeat(0.5 * c.diameter)));
            hi = hi.sup(&(o + Vector3::repeat(0.5 * c.diameter)));
        }
        let h = (hi - lo) / n as f64;
        let cell = h.x * h.y * h.z;
        // Plain f64 arithmetic in the loop keeps the test fast in debug builds too.
        let spheres: Vec<([f64; 3], f64)> = t
            .components
            .iter()
            .map(|c| (c.offset, 0.25 * c.diameter * c.diameter))
            .collect();
        let (mut count, mut s1, mut s2) = (0.0, [0.0; 3], [[0.0; 3]; 3]);
        for i in 0..n {
            let x = lo.x + h.x * (i as f64 + 0.5);
            for j in 0..n {
                let y = lo.y + h.y * (j as f64 + 0.5);
                for k in 0..n {
                    let z = lo.z + h.z * (k as f64 + 0.5);
                    let inside = spheres.iter().any(|(c, r2)| {
                        (x - c[0]).powi(2) + (y - c[1]).powi(2) + (z - c[2]).powi(2) <= *r2
                    });
                    if inside {
                        let p = [x, y, z];
                        count += 1.0;
                        for (a, row) in s2.iter_mut().enumerate() {
                            s1[a] += p[a];
                            for (b, v) in row.iter_mut().enumerate() {
                                *v += p[a] * p[b];
                            }
                        }
                    }
                }
            }
        }
        let s1 = Vector3::from(s1);
        let s2 = Matrix3::from_fn(|a, b| s2[a][b]);
        let v = count * cell;
        let com = s1 / count;
        let c = (s2 / count - com * com.transpose()) * v;
        (v, com, Matrix3::identity() * c.trace() - c)
    }

    /// Three spheres in a bent chain, each overlapping the next by 1e-9 of the contact distance:
    /// tiny intersection circles between nearly tangent slice circles.
    fn near_touching_chain() -> ClumpTemplate {
        let (d0, d1, d2) = (1.0, 0.6, 1.04);
        let u = Vector3::new(0.58, 0.5, -0.26).normalize();
        let w = Vector3::new(-0.2, 0.57, -0.56).normalize();
        let c1 = u * 0.5 * (d0 + d1) * (1.0 - 1e-9);
        let c2 = c1 + w * 0.5 * (d1 + d2) * (1.0 - 1e-9);
        ClumpTemplate {
            components: vec![
                Component {
                    offset: [0.0; 3],
                    diameter: d0,
                },
                Component {
                    offset: c1.into(),
                    diameter: d1,
                },
                Component {
                    offset: c2.into(),
                    diameter: d2,
                },
            ],
        }
    }

    /// Panels used by the numerical integration of a template (in its own frame).
    fn panels(t: &ClumpTemplate) -> usize {
        let balls: Vec<Ball> = t
            .components
            .iter()
            .map(|c| Ball {
                c: Vector3::from(c.offset),
                r: 0.5 * c.diameter,
            })
            .collect();
        union_integrals(&balls).1
    }

    #[test]
    fn quadrature_converges_with_few_panels() {
        // The endpoint substitution and the breakpoints make every interval integrand analytic,
        // so a handful of 20-point panels per interval suffices; without them the adaptive
        // bisection would need hundreds.
        let counts = [
            panels(&ClumpTemplate::dumbbell(1.0, 1.4)),
            panels(&transformed(
                &ClumpTemplate::dumbbell(1.0, 1.0005),
                &rotation([1.0, 2.0, 3.0], 0.7),
                [0.0; 3],
            )),
            panels(&bent_trimer()),
            panels(&near_touching_chain()),
        ];
        // Measured: [21, 57, 75]. Without the sin substitution: [125, 105, 303]; without the
        // triple-point breakpoints the trimer needs 134.
        // The near-touching chain needs 105; with each circle's half-angle computed on its own
        // (acos of the law of cosines) instead of from the shared Heron half chord, the
        // boundary no longer closes, the integrand is noisy at the 1e-10 level and the
        // bisection runs into MAX_PANELS.
        assert!(
            counts[0] <= 32 && counts[1] <= 85 && counts[2] <= 110 && counts[3] <= 160,
            "{counts:?}"
        );
        // And the near-touching chain is still integrated to rounding: frame independence.
        let t = near_touching_chain();
        let p = t.mass_properties(1.0).unwrap();
        let rot = rotation([0.2, -0.7, 0.4], 0.9);
        let q = transformed(&t, &rot, [0.1, 0.2, 0.3])
            .mass_properties(1.0)
            .unwrap();
        assert!(rel(q.volume, p.volume) < 1e-13);
        for k in 0..3 {
            assert!(rel(q.principal_moments[k], p.principal_moments[k]) < 1e-12);
        }
    }

    #[test]
    fn bent_trimer_matches_grid_estimate() {
        let t = bent_trimer();
        let p = t.mass_properties(1.0).unwrap();
        let (v, com, inertia) = grid_estimate(&t, 160);
        assert!(rel(p.volume, v) < 2e-4, "V {} vs {v}", p.volume);
        assert!(
            (Vector3::from(p.com) - com).amax() < 1.5e-4,
            "com {:?} vs {com}",
            p.com
        );
        let scale = p.principal_moments[2];
        assert!(
            (tensor(&p) - inertia).amax() < 5e-4 * scale,
            "{} vs {inertia}",
            tensor(&p)
        );
        // Union volume lies between the largest sphere and the sum of the spheres.
        let sum: f64 = t
            .components
            .iter()
            .map(|c| PI * c.diameter.powi(3) / 6.0)
            .sum();
        assert!(p.volume < sum && p.volume > PI / 6.0);
        assert_proper_rotation(&p);
        assert!(p.principal_moments[0] < p.principal_moments[1]);
        assert!(p.principal_moments[1] < p.principal_moments[2]);
        // Body offsets are the offsets seen from the COM in the principal frame.
        for (c, b) in t.components.iter().zip(&p.body_offsets) {
            let back = mat(&p) * Vector3::from(*b) + Vector3::from(p.com);
            assert!((back - Vector3::from(c.offset)).amax() < 1e-14);
        }
        // Deterministic to the bit.
        assert_eq!(p, t.mass_properties(1.0).unwrap());
    }

    #[test]
    fn trimer_properties_are_frame_independent() {
        let t = bent_trimer();
        let p = t.mass_properties(6.0 / PI).unwrap();
        let rot = rotation([-0.2, 0.9, 0.4], 2.3);
        let shift = [3.0, -1.0, 0.5];
        let q = transformed(&t, &rot, shift)
            .mass_properties(6.0 / PI)
            .unwrap();
        assert!(rel(q.volume, p.volume) < 1e-11);
        let moved = rot * Vector3::from(p.com) + Vector3::from(shift);
        assert!((Vector3::from(q.com) - moved).amax() < 1e-11);
        for k in 0..3 {
            assert!(rel(q.principal_moments[k], p.principal_moments[k]) < 1e-10);
            // The body frame is the same up to the sign of each axis.
            for (bp, bq) in p.body_offsets.iter().zip(&q.body_offsets) {
                assert!((bp[k].abs() - bq[k].abs()).abs() < 1e-9);
            }
        }
        // Transformed tensor agrees: I' = Q I Qᵀ.
        let scale = p.principal_moments[2];
        assert!((tensor(&q) - rot * tensor(&p) * rot.transpose()).amax() < 1e-10 * scale);
    }

    #[test]
    fn equilateral_trimer_symmetry() {
        // Three equal spheres on an equilateral triangle in the xy plane, centroid at (1, 2, 3).
        let s = 0.8;
        let t = ClumpTemplate {
            components: (0..3)
                .map(|k| {
                    let a = TAU * k as f64 / 3.0 + 0.3;
                    Component {
                        offset: [
                            1.0 + s / 3f64.sqrt() * a.cos(),
                            2.0 + s / 3f64.sqrt() * a.sin(),
                            3.0,
                        ],
                        diameter: 1.0,
                    }
                })
                .collect(),
        };
        let p = t.mass_properties(1.0).unwrap();
        for (k, want) in [1.0, 2.0, 3.0].into_iter().enumerate() {
            assert!((p.com[k] - want).abs() < 1e-12);
        }
        let mean = p
            .body_offsets
            .iter()
            .fold(Vector3::zeros(), |acc, b| acc + Vector3::from(*b))
            / 3.0;
        assert!(mean.amax() < 1e-12);
        // In-plane moments equal (degenerate pair), the normal moment is their sum minus
        // nothing less: by the perpendicular-axis bound I_z > I_x = I_y.
        let m = p.principal_moments;
        assert!(rel(m[0], m[1]) < 1e-11 && m[2] > m[1]);
        assert_proper_rotation(&p);
        // Degenerate pair → canonical axes: the normal is z, the first axis is x.
        let r = mat(&p);
        assert!((r.column(2) - Vector3::z()).amax() < 1e-9);
        assert!((r.column(0) - Vector3::x()).amax() < 1e-9);
    }

    #[test]
    fn validation_errors() {
        let empty = ClumpTemplate { components: vec![] };
        assert_eq!(empty.validate(), Err(ShapeError::Empty));
        assert!(matches!(empty.mass_properties(1.0), Err(ShapeError::Empty)));

        let mut t = ClumpTemplate::dumbbell(1.0, 1.4);
        t.components[1].diameter = -0.5;
        assert_eq!(
            t.validate(),
            Err(ShapeError::NonPositiveDiameter {
                index: 1,
                value: -0.5
            })
        );
        let msg = t.validate().unwrap_err().to_string();
        assert!(msg.contains("component 1") && msg.contains("-0.5"), "{msg}");
        t.components[1].diameter = 0.0;
        assert!(matches!(
            t.validate(),
            Err(ShapeError::NonPositiveDiameter { index: 1, .. })
        ));

        let mut t = ClumpTemplate::dumbbell(1.0, 1.4);
        t.components[0].offset[2] = f64::NAN;
        assert!(matches!(
            t.validate(),
            Err(ShapeError::NonFinite {
                index: 0,
                field: "offset[2]",
                ..
            })
        ));
        let mut t = ClumpTemplate::sphere(1.0);
        t.components[0].diameter = f64::INFINITY;
        assert!(matches!(
            t.validate(),
            Err(ShapeError::NonFinite {
                index: 0,
                field: "diameter",
                ..
            })
        ));

        // λ slightly above 2: the spheres do not touch.
        let apart = ClumpTemplate::dumbbell(1.0, 2.001);
        assert_eq!(
            apart.validate(),
            Err(ShapeError::Disconnected {
                groups: 2,
                component: 1
            })
        );
        assert!(apart.numerical_mass_properties(1.0).is_err());
        assert!(ClumpTemplate::dumbbell(1.0, 2.0).validate().is_ok());
        // A chain 0–2 and a detached sphere 1.
        let comp = |x: f64| Component {
            offset: [x, 0.0, 0.0],
            diameter: 1.0,
        };
        let t = ClumpTemplate {
            components: vec![comp(0.0), comp(5.0), comp(0.9)],
        };
        let err = t.validate().unwrap_err();
        assert_eq!(
            err,
            ShapeError::Disconnected {
                groups: 2,
                component: 1
            }
        );
        assert!(err.to_string().contains("component 1"));

        assert!(matches!(
            ClumpTemplate::sphere(1.0).mass_properties(-1.0),
            Err(ShapeError::InvalidDensity { .. })
        ));
    }

    #[test]
    fn max_extent_is_bounding_radius_about_com() {
        assert!(rel(ClumpTemplate::sphere(1.2).max_extent(), 0.6) < 1e-15);
        assert!(rel(ClumpTemplate::dumbbell(1.0, 1.4).max_extent(), 0.7) < 1e-15);
        let t = bent_trimer();
        let p = t.mass_properties(1.0).unwrap();
        let want = t
            .components
            .iter()
            .zip(&p.body_offsets)
            .map(|(c, b)| Vector3::from(*b).norm() + 0.5 * c.diameter)
            .fold(0.0, f64::max);
        assert!(rel(t.max_extent(), want) < 1e-14);
        assert_eq!(ClumpTemplate { components: vec![] }.max_extent(), 0.0);
    }

    #[test]
    fn equal_volume_diameters() {
        for (lam, want) in [(1.2, 0.9172), (1.4, 0.8608), (1.55, 0.8311), (1.7, 0.8105)] {
            let d = equal_volume_diameter(lam);
            assert!((d - want).abs() < 1e-4, "{lam}: {d}");
            assert!(rel(dumbbell_exact(d, lam).0, PI / 6.0) < 1e-15);
        }
        assert!(rel(equal_volume_diameter(1.0), 1.0) < 1e-15);
    }
}
