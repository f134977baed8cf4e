//! Bodies and their component spheres as structure-of-arrays.
//!
//! A body has a centre of mass `x`, velocity `v`, orientation quaternion `q` (body → space,
//! (w, x, y, z)), space-frame angular momentum `l` (the integrated rotational state) and angular
//! velocity `omega` (derived). Its component spheres are contiguous in the sphere arrays, starting at
//! `first_sphere[b]`. Ids are stable across sorting and restarts; indices are not.

use crate::geometry::body::Species;
use crate::support::vec3::{self, V3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The periodic box: periodic in x and z, open in y (the base at y ≈ 0, a free surface above).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct SimBox {
    /// Periodic length along x (flow) [d].
    pub lx: f64,
    /// Periodic length along z (vorticity) [d].
    pub lz: f64,
}

impl SimBox {
    /// The shift (multiple of the box lengths) that brings `d = x_i − x_j` to its minimum image.
    #[inline]
    pub fn min_image_shift(&self, d: V3) -> V3 {
        [
            self.lx * (d[0] / self.lx).round(),
            0.0,
            self.lz * (d[2] / self.lz).round(),
        ]
    }
}

/// Rigid bodies, one entry per body in every array.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Bodies {
    pub id: Vec<u32>,
    pub species: Vec<u16>,
    /// Centre of mass, wrapped into the box at each neighbour rebuild [d].
    pub x: Vec<V3>,
    pub v: Vec<V3>,
    /// Orientation, unit quaternion (w, x, y, z), body → space.
    pub q: Vec<[f64; 4]>,
    /// Space-frame angular momentum [m d √(gd)].
    pub l: Vec<V3>,
    /// Space-frame angular velocity [√(g/d)].
    pub omega: Vec<V3>,
    /// Total force (contacts + gravity) [mg].
    pub f: Vec<V3>,
    /// Total torque about the centre of mass [mg d].
    pub t: Vec<V3>,
    /// Periodic image counts: unwrapped x = x + image · (lx, 0, lz).
    pub image: Vec<[i32; 3]>,
    pub first_sphere: Vec<u32>,
}

/// Sphere centre and radius, packed for the pair-distance test of the contact loop.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pos {
    /// Centre [d].
    pub x: V3,
    /// Radius [d].
    pub r: f64,
}

/// The rest of what the contact loop reads, for touching pairs only.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Kin {
    /// Velocity of the centre [√(gd)].
    pub v: V3,
    /// Angular velocity (the body's) [√(g/d)].
    pub w: V3,
    /// The body's species (for the damping table and masses).
    pub sp: u32,
    /// Non-zero for spheres of frozen bodies.
    pub frozen: u32,
}

/// Component spheres, one entry per sphere.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Spheres {
    pub id: Vec<u32>,
    pub body: Vec<u32>,
    /// Index of the component within the species template.
    pub comp: Vec<u16>,
    pub pos: Vec<Pos>,
    pub kin: Vec<Kin>,
    /// Contact force on the sphere [mg].
    pub f: Vec<V3>,
    /// Contact torque about the sphere centre [mg d].
    pub t: Vec<V3>,
    /// Tangential spring of the sphere–plate contact (history, keyed by the sphere) [d].
    pub wall_shear: Vec<V3>,
}

impl Spheres {
    /// Whether sphere k belongs to a frozen body.
    #[inline]
    pub fn frozen(&self, k: usize) -> bool {
        self.kin[k].frozen != 0
    }
}

/// Whether `v` is finite and positive (masses, volumes, inertias, radii, box lengths).
fn positive_finite(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

/// Every sphere id occurs once and lies in 0..ids.len().
fn check_ids_unique(ids: &[u32]) -> Result<(), String> {
    let ns = ids.len();
    let mut seen = vec![false; ns];
    for &id in ids {
        match seen.get_mut(id as usize) {
            Some(s) if !*s => *s = true,
            _ => return Err(format!("sphere id {id} repeated or out of range 0..{ns}")),
        }
    }
    Ok(())
}

/// All particle data of a simulation.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct System {
    pub species: Vec<Species>,
    pub bodies: Bodies,
    pub spheres: Spheres,
    pub sim_box: SimBox,
}

impl System {
    pub fn new(species: Vec<Species>, sim_box: SimBox) -> System {
        System {
            species,
            bodies: Bodies::default(),
            spheres: Spheres::default(),
            sim_box,
        }
    }

    /// Whether the arrays describe one consistent system (a state read from a checkpoint is
    /// checked with it before any solver uses it): equal lengths, species and body indices in
    /// range, each body's spheres contiguous and of its species' template, and finite, positive
    /// masses, inertias, radii and box. Returns the first inconsistency found.
    pub fn check(&self) -> Result<(), String> {
        if !(positive_finite(self.sim_box.lx) && positive_finite(self.sim_box.lz)) {
            return Err(format!("box {:?}", self.sim_box));
        }
        self.check_species()?;
        let (nb, ns) = self.check_array_lengths()?;
        let mut next = 0usize;
        for k in 0..nb {
            next = self.check_body(k, next, ns)?;
        }
        if next != ns {
            return Err(format!("{ns} spheres, the bodies have {next}"));
        }
        check_ids_unique(&self.spheres.id)
    }

    /// The species table is non-empty, indexable by `u16`, and every species has finite,
    /// positive mass, volume, inertia and radii and a valid symmetry axis.
    fn check_species(&self) -> Result<(), String> {
        if self.species.is_empty() || self.species.len() > u16::MAX as usize {
            return Err(format!("{} species", self.species.len()));
        }
        for (s, sp) in self.species.iter().enumerate() {
            let good = positive_finite(sp.mass)
                && positive_finite(sp.volume)
                && sp
                    .inertia
                    .iter()
                    .chain(&sp.inv_inertia)
                    .all(|&v| positive_finite(v))
                && !sp.radii.is_empty()
                && sp.radii.len() == sp.offsets.len()
                && sp.radii.iter().all(|&r| positive_finite(r))
                && sp.offsets.iter().flatten().all(|v| v.is_finite())
                && sp.symmetry_axis.is_none_or(|k| k < 3);
            if !good {
                return Err(format!(
                    "species {s} ({:?}) has bad mass properties",
                    sp.name
                ));
            }
        }
        Ok(())
    }

    /// Every body array has the length of `bodies.id` and every sphere array that of
    /// `spheres.id` (at most `u32::MAX`); returns (bodies, spheres).
    fn check_array_lengths(&self) -> Result<(usize, usize), String> {
        let b = &self.bodies;
        let nb = b.id.len();
        let lens = [
            b.species.len(),
            b.x.len(),
            b.v.len(),
            b.q.len(),
            b.l.len(),
            b.omega.len(),
            b.f.len(),
            b.t.len(),
            b.image.len(),
            b.first_sphere.len(),
        ];
        if lens.iter().any(|&n| n != nb) {
            return Err(format!("body arrays of lengths {nb} and {lens:?}"));
        }
        let sp = &self.spheres;
        let ns = sp.id.len();
        let lens = [
            sp.body.len(),
            sp.comp.len(),
            sp.pos.len(),
            sp.kin.len(),
            sp.f.len(),
            sp.t.len(),
            sp.wall_shear.len(),
        ];
        if lens.iter().any(|&n| n != ns) || ns > u32::MAX as usize {
            return Err(format!("sphere arrays of lengths {ns} and {lens:?}"));
        }
        Ok((nb, ns))
    }

    /// Body `k` (whose spheres should start at sphere `next` of `ns`): species in range, first
    /// sphere at `next`, finite state, and its spheres those of its species' template. Returns
    /// the first sphere after the body's.
    fn check_body(&self, k: usize, next: usize, ns: usize) -> Result<usize, String> {
        let b = &self.bodies;
        let s = b.species[k] as usize;
        let Some(species) = self.species.get(s) else {
            return Err(format!(
                "body {k} has species {s} of {}",
                self.species.len()
            ));
        };
        if b.first_sphere[k] as usize != next {
            return Err(format!(
                "body {k} starts at sphere {}, not {next}",
                b.first_sphere[k]
            ));
        }
        let finite = [b.x[k], b.v[k], b.l[k], b.omega[k]]
            .iter()
            .flatten()
            .chain(&b.q[k])
            .all(|v| v.is_finite());
        if !finite {
            return Err(format!(
                "body {k} has a non-finite position, velocity or rotation"
            ));
        }
        let sp = &self.spheres;
        for c in 0..species.radii.len() {
            let i = next + c;
            if i >= ns
                || sp.body[i] as usize != k
                || sp.comp[i] as usize != c
                || sp.kin[i].sp as usize != s
                || (sp.kin[i].frozen != 0) != species.frozen
                || sp.pos[i].r != species.radii[c]
                || !sp.pos[i].x.iter().all(|v| v.is_finite())
            {
                return Err(format!(
                    "sphere {i} does not match component {c} of body {k}"
                ));
            }
        }
        Ok(next + species.radii.len())
    }

    pub fn n_bodies(&self) -> usize {
        self.bodies.id.len()
    }

    pub fn n_spheres(&self) -> usize {
        self.spheres.id.len()
    }

    /// Number of bodies that move (not frozen).
    pub fn n_mobile(&self) -> usize {
        self.bodies
            .species
            .iter()
            .filter(|&&s| !self.species[s as usize].frozen)
            .count()
    }

    /// Append a body of species `sp` at centre `x` with orientation `q`, velocity `v`, angular
    /// velocity `omega` (space frame). Ids are assigned in order of addition.
    pub fn add_body(&mut self, sp: u16, x: V3, q: [f64; 4], v: V3, omega: V3) {
        let s = &self.species[sp as usize];
        let b = self.bodies.id.len() as u32;
        let first = self.spheres.id.len() as u32;
        self.bodies.id.push(b);
        self.bodies.species.push(sp);
        self.bodies.x.push(x);
        self.bodies.v.push(if s.frozen { [0.0; 3] } else { v });
        let q = vec3::qnormalize(q);
        self.bodies.q.push(q);
        let om = if s.frozen { [0.0; 3] } else { omega };
        self.bodies.l.push(angular_momentum(s, q, om));
        self.bodies.omega.push(om);
        self.bodies.f.push([0.0; 3]);
        self.bodies.t.push([0.0; 3]);
        self.bodies.image.push([0; 3]);
        self.bodies.first_sphere.push(first);
        for (c, &r) in s.radii.iter().enumerate() {
            self.spheres.id.push(self.spheres.id.len() as u32);
            self.spheres.body.push(b);
            self.spheres.comp.push(c as u16);
            self.spheres.pos.push(Pos { x, r });
            self.spheres.kin.push(Kin {
                v: [0.0; 3],
                w: [0.0; 3],
                sp: sp as u32,
                frozen: s.frozen as u32,
            });
            self.spheres.f.push([0.0; 3]);
            self.spheres.t.push([0.0; 3]);
            self.spheres.wall_shear.push([0.0; 3]);
        }
        self.update_spheres_of(b as usize);
    }

    /// Number of spheres of body b.
    #[inline]
    pub fn sphere_range(&self, b: usize) -> std::ops::Range<usize> {
        let first = self.bodies.first_sphere[b] as usize;
        let n = self.species[self.bodies.species[b] as usize].radii.len();
        first..first + n
    }

    fn update_spheres_of(&mut self, b: usize) {
        let s = &self.species[self.bodies.species[b] as usize];
        let r = vec3::qmat(self.bodies.q[b]);
        for (k, si) in self.sphere_range(b).enumerate() {
            let arm = vec3::mat_vec(&r, s.offsets[k]);
            self.spheres.pos[si].x = vec3::add(self.bodies.x[b], arm);
            let k = &mut self.spheres.kin[si];
            k.v = vec3::add(self.bodies.v[b], vec3::cross(self.bodies.omega[b], arm));
            k.w = self.bodies.omega[b];
        }
    }

    /// Positions, velocities and angular velocities of every sphere from its body:
    /// x_s = x_b + R b_s, v_s = v_b + ω × (R b_s), ω_s = ω_b (frozen spheres are left alone), and
    /// the sphere force and torque accumulators cleared. Returns the largest squared displacement
    /// from the build reference (when given: [`BuildRef::moved2`]) and the first sphere with a
    /// non-finite position.
    pub fn update_spheres(&mut self, build: Option<BuildRef<'_>>) -> (f64, Option<usize>) {
        let species = &self.species;
        let bodies = &self.bodies;
        let sp = &mut self.spheres;
        (
            &mut sp.pos,
            &mut sp.kin,
            &mut sp.f,
            &mut sp.t,
            &sp.body,
            &sp.comp,
        )
            .into_par_iter()
            .enumerate()
            .with_min_len(2048)
            .map(|(i, (p, k, f, t, &b, &c))| {
                *f = [0.0; 3];
                *t = [0.0; 3];
                if k.frozen == 0 {
                    let b = b as usize;
                    let s = &species[k.sp as usize];
                    if s.spherical {
                        p.x = bodies.x[b];
                        k.v = bodies.v[b];
                    } else {
                        let arm = vec3::mat_vec(&vec3::qmat(bodies.q[b]), s.offsets[c as usize]);
                        p.x = vec3::add(bodies.x[b], arm);
                        k.v = vec3::add(bodies.v[b], vec3::cross(bodies.omega[b], arm));
                    }
                    k.w = bodies.omega[b];
                }
                match build {
                    Some(b) => displacement(b.moved2(i, p.x), i),
                    None => (0.0, None),
                }
            })
            .reduce(|| (0.0, None), merge_displacements)
    }

    /// Unwrapped centre of body b [d].
    pub fn unwrapped(&self, b: usize) -> V3 {
        let im = self.bodies.image[b];
        let x = self.bodies.x[b];
        [
            x[0] + im[0] as f64 * self.sim_box.lx,
            x[1],
            x[2] + im[2] as f64 * self.sim_box.lz,
        ]
    }

    /// The kinetic energy of the mobile bodies split into translation, Σ m v²/2, and rotation,
    /// Σ L·ω/2 [mgd] (their sum is [`Self::kinetic_energy`] up to rounding).
    pub fn kinetic_energy_parts(&self) -> (f64, f64) {
        let (mut t, mut r) = (0.0, 0.0);
        for b in 0..self.n_bodies() {
            let s = &self.species[self.bodies.species[b] as usize];
            if s.frozen {
                continue;
            }
            t += 0.5 * s.mass * vec3::norm2(self.bodies.v[b]);
            r += 0.5 * vec3::dot(self.bodies.l[b], self.bodies.omega[b]);
        }
        (t, r)
    }

    /// Translational + rotational kinetic energy of the mobile bodies [mgd]; summed in index order.
    pub fn kinetic_energy(&self) -> f64 {
        let mut ke = 0.0;
        for b in 0..self.n_bodies() {
            let s = &self.species[self.bodies.species[b] as usize];
            if s.frozen {
                continue;
            }
            ke += 0.5 * s.mass * vec3::norm2(self.bodies.v[b])
                + 0.5 * vec3::dot(self.bodies.l[b], self.bodies.omega[b]);
        }
        ke
    }

    /// Wrap every body centre into [0, lx) × R × [0, lz), updating image counts.
    pub fn wrap(&mut self) {
        let (lx, lz) = (self.sim_box.lx, self.sim_box.lz);
        for (x, im) in self.bodies.x.iter_mut().zip(self.bodies.image.iter_mut()) {
            let kx = (x[0] / lx).floor();
            let kz = (x[2] / lz).floor();
            if kx != 0.0 {
                x[0] -= kx * lx;
                im[0] += kx as i32;
                if x[0] >= lx {
                    x[0] -= lx;
                    im[0] += 1;
                }
            }
            if kz != 0.0 {
                x[2] -= kz * lz;
                im[2] += kz as i32;
                if x[2] >= lz {
                    x[2] -= lz;
                    im[2] += 1;
                }
            }
        }
    }

    /// Reorder bodies (and their spheres) by `order` (new position → old body index).
    pub fn permute_bodies(&mut self, order: &[usize]) {
        fn take<T: Clone>(v: &[T], idx: &[usize]) -> Vec<T> {
            idx.iter().map(|&i| v[i].clone()).collect()
        }
        let b = &self.bodies;
        let mut sphere_order = Vec::with_capacity(self.n_spheres());
        let mut first = Vec::with_capacity(order.len());
        for &ob in order {
            first.push(sphere_order.len() as u32);
            let r = self.sphere_range(ob);
            sphere_order.extend(r);
        }
        let nb = Bodies {
            id: take(&b.id, order),
            species: take(&b.species, order),
            x: take(&b.x, order),
            v: take(&b.v, order),
            q: take(&b.q, order),
            l: take(&b.l, order),
            omega: take(&b.omega, order),
            f: take(&b.f, order),
            t: take(&b.t, order),
            image: take(&b.image, order),
            first_sphere: first,
        };
        let s = &self.spheres;
        let so = &sphere_order;
        let mut body_of_new = vec![0u32; order.len()];
        // new body index of each old body index
        for (new, &old) in order.iter().enumerate() {
            body_of_new[old] = new as u32;
        }
        let ns = Spheres {
            id: take(&s.id, so),
            body: so
                .iter()
                .map(|&i| body_of_new[s.body[i] as usize])
                .collect(),
            comp: take(&s.comp, so),
            pos: take(&s.pos, so),
            kin: take(&s.kin, so),
            f: take(&s.f, so),
            t: take(&s.t, so),
            wall_shear: take(&s.wall_shear, so),
        };
        self.bodies = nb;
        self.spheres = ns;
    }
}

/// Where the list's build puts sphere k now: its build position advanced by the flow,
/// x_build + u τ x̂ [d] (`engine::rebuild`). Every pass that measures displacements uses this
/// one expression, so that they agree to the bit; with u = τ = 0 it is x_build itself.
#[inline(always)]
pub fn drifted(xb: V3, u: f64, tau: f64) -> V3 {
    [xb[0] + u * tau, xb[1], xb[2]]
}

/// The list's build reference as the displacement passes read it: build positions, each
/// sphere's reference velocity and the time since the build.
#[derive(Clone, Copy)]
pub struct BuildRef<'a> {
    pub x: &'a [V3],
    pub u: &'a [f64],
    pub tau: f64,
}

impl BuildRef<'_> {
    /// |x − drifted(x_build_k, u_k, τ)|² [d²].
    #[inline(always)]
    pub fn moved2(&self, k: usize, x: V3) -> f64 {
        vec3::norm2(vec3::sub(x, drifted(self.x[k], self.u[k], self.tau)))
    }
}

/// The (squared displacement, non-finite sphere) result of sphere k moved by d2 [d²]: (d2, None),
/// or (0, Some(k)) when d2 is not finite.
#[inline(always)]
pub fn displacement(d2: f64, k: usize) -> (f64, Option<usize>) {
    if d2.is_finite() {
        (d2, None)
    } else {
        (0.0, Some(k))
    }
}

/// Combine two (largest squared displacement, first non-finite sphere) results; exact and
/// order-independent, so parallel reductions give the same answer for any thread count.
#[inline]
pub fn merge_displacements(
    a: (f64, Option<usize>),
    b: (f64, Option<usize>),
) -> (f64, Option<usize>) {
    let bad = match (a.1, b.1) {
        (Some(x), Some(y)) => Some(x.min(y)),
        (x, None) => x,
        (None, y) => y,
    };
    (a.0.max(b.0), bad)
}

/// L = R I_b Rᵀ ω for a body of species s and orientation q.
pub fn angular_momentum(s: &Species, q: [f64; 4], omega: V3) -> V3 {
    let r = vec3::qmat(q);
    let wb = vec3::mat_t_vec(&r, omega);
    vec3::mat_vec(
        &r,
        [
            s.inertia[0] * wb[0],
            s.inertia[1] * wb[1],
            s.inertia[2] * wb[2],
        ],
    )
}

/// ω = R I_b⁻¹ Rᵀ L.
#[inline]
pub fn angular_velocity(s: &Species, q: [f64; 4], l: V3) -> V3 {
    if s.spherical {
        return vec3::scale(l, s.inv_inertia[0]);
    }
    angular_velocity_r(s, &vec3::qmat(q), l)
}

/// ω = R I_b⁻¹ Rᵀ L for a non-spherical body with rotation matrix `r` = R(q). For an
/// axisymmetric body (axis a = R e_k, moments I_ax and I⊥) this is
/// ω = L/I⊥ + (1/I_ax − 1/I⊥)(L·a) a.
#[inline(always)]
pub fn angular_velocity_r(s: &Species, r: &[[f64; 3]; 3], l: V3) -> V3 {
    let ii = &s.inv_inertia;
    if let Some(k) = s.symmetry_axis {
        let a = [r[0][k], r[1][k], r[2][k]];
        let ip = ii[(k + 1) % 3];
        let c = (ii[k] - ip) * vec3::dot(l, a);
        return vec3::add(vec3::scale(l, ip), vec3::scale(a, c));
    }
    let lb = vec3::mat_t_vec(r, l);
    vec3::mat_vec(r, [lb[0] * ii[0], lb[1] * ii[1], lb[2] * ii[2]])
}
