//! Time integration: velocity Verlet for translation; for non-spherical bodies the symplectic,
//! norm-preserving splitting of the free rotor of Dullweber, Leimkuhler & McLachlan (1997) — the
//! scheme LAMMPS calls NO_SQUISH (Miller et al. 2002) — with the space-frame angular momentum L as
//! the state.
//!
//! One step of length h:
//! ```text
//! v += h/2 F/m;   L += h/2 τ                       (half kick)
//! x += h v;       q ← free rotation of q by L over h (five body-axis sub-rotations
//!                    x(h/2) y(h/2) z(h) y(h/2) x(h/2); each is q ← q ⊗ (cos φ/2, sin φ/2 e_k)
//!                    with φ = (h_k) L_k/I_k in the body frame, and L_body rotated by −φ)
//! forces at the new positions
//! v += h/2 F/m;   L += h/2 τ;   ω = R I⁻¹ Rᵀ L
//! ```
//! Axisymmetric bodies (dumbbells) rotate by the exact solution of the free symmetric top instead
//! (two rotations, no splitting error). Spheres (one centred component, isotropic I) carry no
//! orientation: ω = L/I.

use crate::engine::state::{
    angular_velocity, angular_velocity_r, displacement, merge_displacements, BuildRef, Kin, Pos,
    System,
};
use crate::geometry::body::Species;
use crate::support::vec3::{self, V3};
use rayon::prelude::*;

/// Rotate the body-frame angular momentum `lb` and orientation `q` about body axis `k` for a
/// time `h`.
#[inline(always)]
fn sub_rotation(q: &mut [f64; 4], lb: &mut V3, inertia: &V3, k: usize, h: f64) {
    let phi = h * lb[k] / inertia[k];
    let (s, c) = vec3::sin_cos(0.5 * phi);
    let mut e = [c, 0.0, 0.0, 0.0];
    e[k + 1] = s;
    *q = vec3::qmul(*q, e);
    let (a, b) = ((k + 1) % 3, (k + 2) % 3);
    let (sp, cp) = vec3::sin_cos(phi);
    let (la, lbb) = (lb[a], lb[b]);
    lb[a] = cp * la + sp * lbb;
    lb[b] = -sp * la + cp * lbb;
}

/// Free rotation of orientation `q` under constant space-frame angular momentum `l` for time `h`.
#[inline]
pub fn free_rotation(q: [f64; 4], l: V3, inertia: &V3, h: f64) -> [f64; 4] {
    let r = vec3::qmat(q);
    let mut lb = vec3::mat_t_vec(&r, l);
    let mut q = q;
    sub_rotation(&mut q, &mut lb, inertia, 0, 0.5 * h);
    sub_rotation(&mut q, &mut lb, inertia, 1, 0.5 * h);
    sub_rotation(&mut q, &mut lb, inertia, 2, h);
    sub_rotation(&mut q, &mut lb, inertia, 1, 0.5 * h);
    sub_rotation(&mut q, &mut lb, inertia, 0, 0.5 * h);
    vec3::qrenormalize(q)
}

/// Exact free rotation of an axisymmetric body (symmetry axis `k`, I_k = I_ax, the other two equal
/// I⊥; `inv_inertia` = 1/I per body axis) for time `h`: R(h) = Rot(L̂, |L| h/I⊥) · R(0) ·
/// Rot_body(e_k, (1/I_ax − 1/I⊥) L_k h), with L_k the (constant) body component of L along the
/// axis. Exact for any h: no splitting error.
#[inline(always)]
pub fn symmetric_top_rotation(q: [f64; 4], l: V3, inv_inertia: &V3, k: usize, h: f64) -> [f64; 4] {
    let lk = vec3::dot(vec3::qaxis(q, k), l);
    let ip = inv_inertia[(k + 1) % 3];
    // Rot(L̂, θ) with θ = |L| h/I⊥ as the quaternion (cos θ/2, sin(θ/2) L̂): for small angles
    // sin(θ/2)/|L| = c₀ sinc(θ/2) with c₀ = h/(2I⊥), from |L|² alone (no root, no division)
    let ln2 = vec3::norm2(l);
    let c0 = 0.5 * h * ip;
    let t = c0 * c0 * ln2;
    let ql = if t < vec3::SMALL_ANGLE_SQ {
        let (sinc, cos) = vec3::sinc_cos_sq(t);
        let a = vec3::scale(l, c0 * sinc);
        [cos, a[0], a[1], a[2]]
    } else {
        let ln = ln2.sqrt();
        let (s, c) = libm::sincos(c0 * ln);
        let a = vec3::scale(l, s / ln);
        [c, a[0], a[1], a[2]]
    };
    let beta = (inv_inertia[k] - ip) * lk * h;
    let (s, c) = vec3::sin_cos(0.5 * beta);
    let mut qb = [c, 0.0, 0.0, 0.0];
    qb[k + 1] = s;
    vec3::qrenormalize(vec3::qmul(vec3::qmul(ql, q), qb))
}

/// Half kick of one body: v += ½ dt F/m, L += ½ dt T (velocity Verlet).
#[inline(always)]
fn half_kick(s: &Species, dt: f64, v: &mut V3, l: &mut V3, f: &V3, t: &V3) {
    let hm = 0.5 * dt / s.mass;
    for k in 0..3 {
        v[k] += hm * f[k];
        l[k] += 0.5 * dt * t[k];
    }
}

/// Drift of one body over dt: x += dt v, and the free rotation of q under L (exact symmetric
/// top for axisymmetric bodies, NO_SQUISH otherwise).
#[inline(always)]
fn drift(s: &Species, dt: f64, x: &mut V3, v: &V3, q: &mut [f64; 4], l: &V3) {
    for k in 0..3 {
        x[k] += dt * v[k];
    }
    if !s.spherical {
        *q = match s.symmetry_axis {
            Some(k) => symmetric_top_rotation(*q, *l, &s.inv_inertia, k, dt),
            None => free_rotation(*q, *l, &s.inertia, dt),
        };
    }
}

/// First half of the step: half kick, drift and rotation of every mobile body.
pub fn initial_integrate(sys: &mut System, dt: f64) {
    let species = &sys.species;
    let b = &mut sys.bodies;
    (
        &mut b.x,
        &mut b.v,
        &mut b.q,
        &mut b.l,
        &mut b.omega,
        &b.f,
        &b.t,
        &b.species,
    )
        .into_par_iter()
        .with_min_len(1024)
        .for_each(|(x, v, q, l, om, f, t, &s)| {
            let s = &species[s as usize];
            if s.frozen {
                return;
            }
            half_kick(s, dt, v, l, f, t);
            drift(s, dt, x, v, q, l);
            *om = angular_velocity(s, *q, *l);
        });
}

/// Totals on every mobile body — Σ sphere forces + m g, and Σ (sphere torque + arm × sphere force)
/// about the centre of mass — then (when `kick`) the second half kick and ω from L.
pub fn final_integrate(sys: &mut System, dt: f64, gravity: V3, kick: bool) {
    let species = &sys.species;
    let sps = &sys.spheres;
    let b = &mut sys.bodies;
    (
        &mut b.v,
        &mut b.l,
        &mut b.omega,
        &mut b.f,
        &mut b.t,
        &b.x,
        &b.q,
        &b.species,
        &b.first_sphere,
    )
        .into_par_iter()
        .with_min_len(2048)
        .for_each(|(v, l, om, f, t, x, q, &s, &first)| {
            let s = &species[s as usize];
            if s.frozen {
                return;
            }
            let first = first as usize;
            if s.spherical {
                *f = vec3::add(sps.f[first], vec3::scale(gravity, s.mass));
                *t = sps.t[first];
            } else {
                let mut ft = vec3::scale(gravity, s.mass);
                let mut tt = [0.0; 3];
                for k in first..first + s.radii.len() {
                    ft = vec3::add(ft, sps.f[k]);
                    let arm = vec3::sub(sps.pos[k].x, *x);
                    tt = vec3::add(tt, vec3::add(sps.t[k], vec3::cross(arm, sps.f[k])));
                }
                *f = ft;
                *t = tt;
            }
            if !kick {
                return;
            }
            half_kick(s, dt, v, l, f, t);
            *om = angular_velocity(s, *q, *l);
        });
}

/// Raw pointers into the body and sphere arrays for the per-body step [`body_step`]: each call
/// writes one body's entries and its own contiguous range of spheres. The sphere positions are
/// read from `src` and written to `dst` (the same array in [`fused_final_initial`]; the next
/// buffer in the fused contact pass, which still reads the current one).
pub(crate) struct BodyPtrs {
    pub v: *mut V3,
    pub l: *mut V3,
    pub omega: *mut V3,
    pub x: *mut V3,
    pub q: *mut [f64; 4],
    pub src: *const Pos,
    pub dst: *mut Pos,
    pub kin: *mut Kin,
    /// Current sphere velocities (read by [`sphere_step`]; the same array as `kin` when the
    /// update is in place).
    pub kin_src: *const Kin,
    pub x_build: *const V3,
    /// Each sphere's reference velocity u of the build (`engine::rebuild`) [√(gd)].
    pub u_build: *const f64,
    /// Time since the build of the positions written [√(d/g)].
    pub tau: f64,
}

impl BodyPtrs {
    /// Sphere k's squared deviation at `x` from its build reference, as
    /// [`crate::engine::state::BuildRef::moved2`] [d²].
    ///
    /// # Safety
    /// k must be a sphere of the arrays.
    #[inline(always)]
    pub(crate) unsafe fn moved2(&self, k: usize, x: V3) -> f64 {
        // SAFETY: k is in range (the caller's contract).
        unsafe {
            let r =
                crate::engine::state::drifted(*self.x_build.add(k), *self.u_build.add(k), self.tau);
            vec3::norm2(vec3::sub(x, r))
        }
    }
}
// SAFETY: every task touches only the entries of its own body and of that body's spheres
// (disjoint ranges: the spheres of body b are first_sphere[b]..first_sphere[b] + n_b).
unsafe impl Sync for BodyPtrs {}
// SAFETY: as for `Sync`: the pointers are plain addresses into arrays of `f64` data.
unsafe impl Send for BodyPtrs {}

/// A pointer shared by the tasks of a pass that write disjoint entries through it.
#[derive(Clone, Copy)]
pub(crate) struct Shared<T>(pub *mut T);
// SAFETY: each user writes only the entries it owns (see the callers); the `T`s themselves move
// between threads that way, hence `T: Send`.
unsafe impl<T: Send> Sync for Shared<T> {}
// SAFETY: as for `Sync`.
unsafe impl<T: Send> Send for Shared<T> {}

/// One mobile body's [`final_integrate`] of this step followed by its [`initial_integrate`] and
/// [`System::update_spheres`] of the next one: totals from its spheres `f0..f0+n` (force + m g,
/// torque about the centre of mass), two half kicks, the drift and rotation, then its spheres'
/// new positions (into `dst`) and velocities, their accumulators cleared. Returns the largest
/// squared displacement of its spheres from their build reference ([`BodyPtrs::moved2`]) and the
/// first non-finite one.
///
/// `sf`, `st`: the sphere force and torque accumulators.
///
/// # Safety
/// `bi` and `f0..f0+n` must be in range, and no other thread may touch this body or its spheres.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn body_step(
    a: &BodyPtrs,
    sf: *mut V3,
    st: *mut V3,
    sp: &Species,
    bi: usize,
    f0: usize,
    dt: f64,
    gravity: V3,
) -> (f64, Option<usize>) {
    // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
    // operation below relies.
    unsafe {
        let n = sp.radii.len();
        let (v, l, om) = (&mut *a.v.add(bi), &mut *a.l.add(bi), &mut *a.omega.add(bi));
        let (x, q) = (&mut *a.x.add(bi), &mut *a.q.add(bi));
        // final_integrate (the totals stay local: no output reads them before the next
        // synchronised step recomputes them)
        let (f, t) = if sp.spherical {
            (
                vec3::add(*sf.add(f0), vec3::scale(gravity, sp.mass)),
                *st.add(f0),
            )
        } else {
            let mut ft = vec3::scale(gravity, sp.mass);
            let mut tt = [0.0; 3];
            for k in f0..f0 + n {
                let fk = *sf.add(k);
                ft = vec3::add(ft, fk);
                let arm = vec3::sub((*a.src.add(k)).x, *x);
                tt = vec3::add(tt, vec3::add(*st.add(k), vec3::cross(arm, fk)));
            }
            (ft, tt)
        };
        half_kick(sp, dt, v, l, &f, &t);
        // initial_integrate of the next step
        half_kick(sp, dt, v, l, &f, &t);
        drift(sp, dt, x, v, q, l);
        // one rotation matrix for ω and the sphere arms (the values angular_velocity and
        // update_spheres compute)
        let r = if sp.spherical {
            [[0.0; 3]; 3]
        } else {
            vec3::qmat(*q)
        };
        *om = if sp.spherical {
            angular_velocity(sp, *q, *l)
        } else {
            angular_velocity_r(sp, &r, *l)
        };
        // update_spheres of the next step
        let (x, v, om) = (*x, *v, *om);
        let mut moved = (0.0, None);
        for (c, k) in (f0..f0 + n).enumerate() {
            *sf.add(k) = [0.0; 3];
            *st.add(k) = [0.0; 3];
            let p = &mut *a.dst.add(k);
            let kk = &mut *a.kin.add(k);
            if sp.spherical {
                p.x = x;
                kk.v = v;
            } else {
                let arm = vec3::mat_vec(&r, sp.offsets[c]);
                p.x = vec3::add(x, arm);
                kk.v = vec3::add(v, vec3::cross(om, arm));
            }
            kk.w = om;
            let d2 = a.moved2(k, p.x);
            moved = merge_displacements(moved, displacement(d2, k));
        }
        moved
    }
}

/// [`body_step`] for a spherical body (sphere k), reading its position and velocity from the
/// sphere arrays and writing them only there: the body's own `x`, `v` and `omega` are left
/// behind (equal, bit for bit, to the sphere's until then; [`crate::engine::solver`] copies them back
/// before anything reads them). Only the angular momentum L is kept in the body arrays. Returns
/// the sphere's squared displacement from its build reference [d²] (non-finite when its state is:
/// [`displacement`] makes the result of it).
///
/// # Safety
/// As [`body_step`].
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn sphere_step(
    a: &BodyPtrs,
    sf: *mut V3,
    st: *mut V3,
    sp: &Species,
    bi: usize,
    k: usize,
    dt: f64,
    gravity: V3,
) -> f64 {
    // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
    // operation below relies.
    unsafe {
        let mut x = (*a.src.add(k)).x;
        let mut v = (*a.kin_src.add(k)).v;
        let l = &mut *a.l.add(bi);
        let f = vec3::add(*sf.add(k), vec3::scale(gravity, sp.mass));
        let t = *st.add(k);
        half_kick(sp, dt, &mut v, l, &f, &t);
        half_kick(sp, dt, &mut v, l, &f, &t);
        for c in 0..3 {
            x[c] += dt * v[c];
        }
        let om = vec3::scale(*l, sp.inv_inertia[0]); // angular_velocity of a sphere
        *sf.add(k) = [0.0; 3];
        *st.add(k) = [0.0; 3];
        (*a.dst.add(k)).x = x;
        let kk = &mut *a.kin.add(k);
        kk.v = v;
        kk.w = om;
        a.moved2(k, x)
    }
}

/// [`final_integrate`] of this step followed by [`initial_integrate`] and
/// [`System::update_spheres`] of the next one, in a single pass over the bodies: the same
/// floating-point operations in the same order, so the trajectory has the same bits, with half the
/// memory traffic. Returns what `update_spheres` returns.
pub fn fused_final_initial(
    sys: &mut System,
    dt: f64,
    gravity: V3,
    build: BuildRef<'_>,
) -> (f64, Option<usize>) {
    let nb = sys.n_bodies();
    let ns = sys.n_spheres();
    assert!(build.x.len() == ns && build.u.len() == ns);
    assert!(sys.spheres.pos.len() == ns && sys.spheres.kin.len() == ns);
    assert!(sys.spheres.f.len() == ns && sys.spheres.t.len() == ns);
    let species = &sys.species;
    let b = &mut sys.bodies;
    let s = &mut sys.spheres;
    let first = &b.first_sphere;
    let bsp = &b.species;
    let pos = s.pos.as_mut_ptr();
    let a = BodyPtrs {
        v: b.v.as_mut_ptr(),
        l: b.l.as_mut_ptr(),
        omega: b.omega.as_mut_ptr(),
        x: b.x.as_mut_ptr(),
        q: b.q.as_mut_ptr(),
        src: pos,
        dst: pos,
        kin: s.kin.as_mut_ptr(),
        kin_src: s.kin.as_ptr(),
        x_build: build.x.as_ptr(),
        u_build: build.u.as_ptr(),
        tau: build.tau,
    };
    let a = &a;
    let (sf, st) = (Shared(s.f.as_mut_ptr()), Shared(s.t.as_mut_ptr()));
    let (sf, st) = (&sf, &st);
    (0..nb)
        .into_par_iter()
        .with_min_len(1024)
        .map(|bi| {
            let sp = &species[bsp[bi] as usize];
            let f0 = first[bi] as usize;
            let n = sp.radii.len();
            assert!(f0 + n <= ns);
            // SAFETY: see `BodyPtrs`; indices checked above.
            unsafe {
                if !sp.frozen {
                    return body_step(a, sf.0, st.0, sp, bi, f0, dt, gravity);
                }
                let mut moved = (0.0, None);
                for k in f0..f0 + n {
                    *sf.0.add(k) = [0.0; 3];
                    *st.0.add(k) = [0.0; 3];
                    let d2 = a.moved2(k, (*a.src.add(k)).x);
                    moved = merge_displacements(moved, displacement(d2, k));
                }
                moved
            }
        })
        .reduce(|| (0.0, None), merge_displacements)
}
