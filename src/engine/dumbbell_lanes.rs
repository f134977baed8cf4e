//! [`crate::engine::integrate::body_step`] for up to [`LANES`] two-sphere axisymmetric bodies (dumbbells)
//! at once, in structure-of-arrays lanes the compiler turns into vector instructions.
//!
//! One body step is a long chain of dependent operations (kicks, the two rotations of the
//! symmetric top, renormalisation, the rotation matrix, the new sphere states), so one body at a
//! time leaves the CPU waiting; sixteen independent chains side by side do not. Every lane does
//! the IEEE operations of `body_step` in the same order (no fused multiply-adds; the branches of
//! the scalar code become selects), so the bits are the same. A lane whose rotation angle is not
//! small (the scalar code then calls the C library's sine) or whose state is not finite is done by
//! the scalar `body_step` instead.

#![allow(clippy::needless_range_loop)] // lane loops index several arrays at once

use crate::engine::contact::lanes::select;
use crate::engine::integrate::{body_step, BodyPtrs};
use crate::engine::state::{displacement, merge_displacements};
use crate::geometry::body::Species;
use crate::support::vec3::{SMALL_ANGLE_SQ, V3};

/// Bodies per call (16: the compiler does not vectorise shorter loops).
pub(crate) const LANES: usize = 16;

type L = [f64; LANES];

#[derive(Default)]
struct Buf {
    // inputs
    f: [[L; 3]; 2],
    t: [[L; 3]; 2],
    sx: [[L; 3]; 2],
    x: [L; 3],
    v: [L; 3],
    l: [L; 3],
    q: [L; 4],
    xb: [[L; 3]; 2],
    // outputs (x, v, l, q in place)
    om: [L; 3],
    px: [[L; 3]; 2],
    pv: [[L; 3]; 2],
    d2: [L; 2],
    /// The lane needs the scalar step.
    scalar: [bool; LANES],
}

/// Sixteen lanes of f64 with the IEEE operations lane by lane (each a fixed loop of 16, which the
/// compiler turns into vector instructions).
#[derive(Clone, Copy)]
struct F(L);

impl F {
    #[inline(always)]
    fn map2(a: F, b: F, op: impl Fn(f64, f64) -> f64) -> F {
        let mut r = [0.0; LANES];
        for i in 0..LANES {
            r[i] = op(a.0[i], b.0[i]);
        }
        F(r)
    }
    #[inline(always)]
    fn splat(x: f64) -> F {
        F([x; LANES])
    }
    #[inline(always)]
    fn sqrt(self) -> F {
        let mut r = self.0;
        for x in r.iter_mut() {
            *x = x.sqrt();
        }
        F(r)
    }
    /// a < b, lane by lane.
    #[inline(always)]
    fn lt(a: F, b: F) -> [bool; LANES] {
        let mut r = [false; LANES];
        for i in 0..LANES {
            r[i] = a.0[i] < b.0[i];
        }
        r
    }
    #[inline(always)]
    fn select(c: [bool; LANES], a: F, b: F) -> F {
        let mut r = [0.0; LANES];
        for i in 0..LANES {
            r[i] = select(c[i], a.0[i], b.0[i]);
        }
        F(r)
    }
    #[inline(always)]
    fn abs(self) -> F {
        let mut r = self.0;
        for x in r.iter_mut() {
            *x = x.abs();
        }
        F(r)
    }
}

impl std::ops::Add for F {
    type Output = F;
    #[inline(always)]
    fn add(self, o: F) -> F {
        F::map2(self, o, |a, b| a + b)
    }
}
impl std::ops::Sub for F {
    type Output = F;
    #[inline(always)]
    fn sub(self, o: F) -> F {
        F::map2(self, o, |a, b| a - b)
    }
}
impl std::ops::Mul for F {
    type Output = F;
    #[inline(always)]
    fn mul(self, o: F) -> F {
        F::map2(self, o, |a, b| a * b)
    }
}
impl std::ops::Div for F {
    type Output = F;
    #[inline(always)]
    fn div(self, o: F) -> F {
        F::map2(self, o, |a, b| a / b)
    }
}

type F3 = [F; 3];
type F4 = [F; 4];

#[inline(always)]
fn add3(a: F3, b: F3) -> F3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline(always)]
fn sub3(a: F3, b: F3) -> F3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline(always)]
fn scale3(a: F3, s: F) -> F3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
#[inline(always)]
fn dot3(a: F3, b: F3) -> F {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline(always)]
fn cross3(a: F3, b: F3) -> F3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
/// vec3::qmul.
#[inline(always)]
fn qmul(p: F4, q: F4) -> F4 {
    [
        p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3],
        p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2],
        p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1],
        p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0],
    ]
}
/// vec3::qmat.
#[inline(always)]
fn qmat(q: F4) -> [F3; 3] {
    let [w, x, y, z] = q;
    let (one, two) = (F::splat(1.0), F::splat(2.0));
    [
        [
            one - two * (y * y + z * z),
            two * (x * y - w * z),
            two * (x * z + w * y),
        ],
        [
            two * (x * y + w * z),
            one - two * (x * x + z * z),
            two * (y * z - w * x),
        ],
        [
            two * (x * z - w * y),
            two * (y * z + w * x),
            one - two * (x * x + y * y),
        ],
    ]
}
/// vec3::sinc_cos_sq.
#[inline(always)]
fn sinc_cos_sq(t: F) -> (F, F) {
    let c = F::splat;
    let sinc = c(1.0) + t * (c(-1.0 / 6.0) + t * (c(1.0 / 120.0) + t * c(-1.0 / 5040.0)));
    let cos =
        c(1.0) + t * (c(-0.5) + t * (c(1.0 / 24.0) + t * (c(-1.0 / 720.0) + t * c(1.0 / 40320.0))));
    (sinc, cos)
}

/// The arithmetic of `body_step` for two-sphere bodies with symmetry axis `K`, on every lane
/// (unused lanes hold a resting unit body; their results are dropped).
#[inline(always)]
fn step_lanes<const K: usize>(b: &mut Buf, sp: &Species, dt: f64, g: V3) {
    let m = F::splat(sp.mass);
    let ld3 = |a: &[L; 3]| [F(a[0]), F(a[1]), F(a[2])];
    let x0 = ld3(&b.x);
    // totals: gravity, then the spheres in order (force, then torque + arm × force)
    let mut ft = [F::splat(g[0]) * m, F::splat(g[1]) * m, F::splat(g[2]) * m];
    let mut tt = [F::splat(0.0); 3];
    for c in 0..2 {
        let fk = ld3(&b.f[c]);
        ft = add3(ft, fk);
        let arm = sub3(ld3(&b.sx[c]), x0);
        tt = add3(tt, add3(ld3(&b.t[c]), cross3(arm, fk)));
    }
    // two half kicks
    let hm = F::splat(0.5 * dt) / m;
    let hd = F::splat(0.5 * dt);
    let (mut v, mut lm) = (ld3(&b.v), ld3(&b.l));
    for _ in 0..2 {
        for c in 0..3 {
            v[c] = v[c] + hm * ft[c];
            lm[c] = lm[c] + hd * tt[c];
        }
    }
    let dtv = F::splat(dt);
    let x = [x0[0] + dtv * v[0], x0[1] + dtv * v[1], x0[2] + dtv * v[2]];
    // symmetric top (integrate::symmetric_top_rotation, small-angle branch)
    let q = [F(b.q[0]), F(b.q[1]), F(b.q[2]), F(b.q[3])];
    let ii = sp.inv_inertia.map(F::splat);
    let r0 = qmat(q);
    let lk = dot3([r0[0][K], r0[1][K], r0[2][K]], lm);
    let ip = ii[(K + 1) % 3];
    let ln2 = dot3(lm, lm);
    let c0 = F::splat(0.5) * dtv * ip;
    let t = c0 * c0 * ln2;
    let (sinc, cos) = sinc_cos_sq(t);
    let a = scale3(lm, c0 * sinc);
    let ql = [cos, a[0], a[1], a[2]];
    let beta = (ii[K] - ip) * lk * dtv;
    let hb = F::splat(0.5) * beta;
    let tb = hb * hb;
    let (sincb, cosb) = sinc_cos_sq(tb);
    let mut qb = [cosb, F::splat(0.0), F::splat(0.0), F::splat(0.0)];
    qb[K + 1] = hb * sincb;
    let qn = qmul(qmul(ql, q), qb);
    // vec3::qrenormalize, both branches
    let n2 = qn[0] * qn[0] + qn[1] * qn[1] + qn[2] * qn[2] + qn[3] * qn[3];
    let near = F::lt((n2 - F::splat(1.0)).abs(), F::splat(1e-9));
    let fnear = F::splat(1.5) - F::splat(0.5) * n2;
    let inv = F::splat(1.0) / n2.sqrt();
    let qr = [
        F::select(near, qn[0] * fnear, qn[0] * inv),
        F::select(near, qn[1] * fnear, qn[1] * inv),
        F::select(near, qn[2] * fnear, qn[2] * inv),
        F::select(near, qn[3] * fnear, qn[3] * inv),
    ];
    let small = F::lt(t, F::splat(SMALL_ANGLE_SQ));
    let smallb = F::lt(tb, F::splat(SMALL_ANGLE_SQ));
    for l in 0..LANES {
        b.scalar[l] = !(small[l] & smallb[l]);
    }
    // ω and the sphere states (body_step after the drift)
    let r = qmat(qr);
    let ax = [r[0][K], r[1][K], r[2][K]];
    let cc = (ii[K] - ip) * dot3(lm, ax);
    let om = add3(scale3(lm, ip), scale3(ax, cc));
    for c in 0..2 {
        let offs = sp.offsets[c].map(F::splat);
        let arm = [dot3(r[0], offs), dot3(r[1], offs), dot3(r[2], offs)];
        let px = add3(x, arm);
        let pv = add3(v, cross3(om, arm));
        let d = sub3(px, ld3(&b.xb[c]));
        b.d2[c] = dot3(d, d).0;
        for d in 0..3 {
            b.px[c][d] = px[d].0;
            b.pv[c][d] = pv[d].0;
        }
    }
    for d in 0..3 {
        b.v[d] = v[d].0;
        b.l[d] = lm[d].0;
        b.x[d] = x[d].0;
        b.om[d] = om[d].0;
    }
    for d in 0..4 {
        b.q[d] = qr[d].0;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn step_avx512<const K: usize>(b: &mut Buf, sp: &Species, dt: f64, g: V3) {
    step_lanes::<K>(b, sp, dt, g)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn step_avx2<const K: usize>(b: &mut Buf, sp: &Species, dt: f64, g: V3) {
    step_lanes::<K>(b, sp, dt, g)
}

fn step_baseline<const K: usize>(b: &mut Buf, sp: &Species, dt: f64, g: V3) {
    step_lanes::<K>(b, sp, dt, g)
}

fn step_isa<const K: usize>(
    isa: crate::engine::contact::lanes::Isa,
    b: &mut Buf,
    sp: &Species,
    dt: f64,
    g: V3,
) {
    use crate::engine::contact::lanes::Isa;
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 if std::arch::is_x86_feature_detected!("avx512f") => {
            // SAFETY: the CPU has AVX-512F (checked above).
            unsafe { step_avx512::<K>(b, sp, dt, g) }
        }
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 if std::arch::is_x86_feature_detected!("avx2") => {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { step_avx2::<K>(b, sp, dt, g) }
        }
        _ => step_baseline::<K>(b, sp, dt, g),
    }
}

/// Whether `body_step` of this species can go to [`steps`]: a mobile two-sphere body with a
/// symmetry axis.
pub(crate) fn fits(sp: &Species) -> bool {
    !sp.frozen && !sp.spherical && sp.radii.len() == 2 && sp.symmetry_axis.is_some()
}

/// `body_step` for the bodies `(body, first sphere)` of `items` (at most [`LANES`]), all of
/// species `sp` (which [`fits`]); returns the merged displacement result. One species per call:
/// its mass, inertia and sphere offsets are the same in every lane, so they are not copied.
///
/// # Safety
/// As for `body_step`, for every listed body.
pub(crate) unsafe fn steps(
    a: &BodyPtrs,
    sf: *mut V3,
    st: *mut V3,
    sp: &Species,
    items: &[(usize, usize)],
    dt: f64,
    gravity: V3,
) -> (f64, Option<usize>) {
    // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
    // operation below relies.
    unsafe { PADDED.with_borrow_mut(|b| steps_in(b, a, sf, st, sp, items, dt, gravity)) }
}

thread_local! {
    /// The lanes of this thread, kept between calls: zeroing a fresh 8 kB buffer for every
    /// call cost more instructions than the bodies' steps (callgrind, dumbbell deck). The lanes a
    /// call does not fill keep an earlier call's finite values (at first: unit quaternions), and
    /// their results are not read.
    static PADDED: std::cell::RefCell<Box<Buf>> = std::cell::RefCell::new(Box::new(Buf {
        q: [[1.0; LANES], [0.0; LANES], [0.0; LANES], [0.0; LANES]],
        ..Buf::default()
    }));
}

/// [`steps`] with the lanes `b`.
///
/// # Safety
/// As for [`steps`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn steps_in(
    b: &mut Buf,
    a: &BodyPtrs,
    sf: *mut V3,
    st: *mut V3,
    sp: &Species,
    items: &[(usize, usize)],
    dt: f64,
    gravity: V3,
) -> (f64, Option<usize>) {
    // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
    // operation below relies.
    unsafe {
        let n = items.len().min(LANES);
        let vector = crate::support::simd::avx2_allowed();
        load_lanes(b, a, sf, st, &items[..n], vector);
        let isa = crate::engine::contact::lanes::Isa::detect();
        match sp.symmetry_axis.unwrap_or(0) {
            0 => step_isa::<0>(isa, b, sp, dt, gravity),
            1 => step_isa::<1>(isa, b, sp, dt, gravity),
            _ => step_isa::<2>(isa, b, sp, dt, gravity),
        }
        // groups of four lanes without a scalar one by AVX2, the rest lane by lane
        let mut moved = (0.0, None);
        let mut l = 0;
        while l < n {
            let group = if vector && l + 4 <= n { 4 } else { 1 };
            #[cfg(target_arch = "x86_64")]
            if group == 4 && !b.scalar[l..l + 4].iter().any(|&s| s) {
                store_four_avx2(b, a, sf, st, &items[l..l + 4], l);
                l += 4;
                continue;
            }
            for (l, &(bi, f0)) in items.iter().enumerate().skip(l).take(group) {
                if b.scalar[l] {
                    let r = body_step(a, sf, st, sp, bi, f0, dt, gravity);
                    moved = merge_displacements(moved, r);
                } else {
                    store_one(b, a, sf, st, l, bi, f0);
                }
            }
            l += group;
        }
        merge_displacements(moved, lane_displacements(b, items, n))
    }
}

/// The displacement result (largest d² since the last build, first non-finite sphere) of the
/// spheres of lanes `0..n` that were done in lanes. When every one is finite (the rule) this is
/// a branch-free maximum over the lanes, which the compiler vectorises; it equals the ordered
/// merge because the maximum of finite numbers does not depend on the order. Otherwise the
/// spheres are merged one by one.
#[inline(always)]
fn lane_displacements(b: &Buf, items: &[(usize, usize)], n: usize) -> (f64, Option<usize>) {
    let mut m = [0.0f64; LANES];
    let mut finite = true;
    for l in 0..LANES {
        let used = l < n && !b.scalar[l];
        for c in 0..2 {
            let d = b.d2[c][l];
            finite &= !used | d.is_finite();
            let d = if used { d } else { 0.0 };
            m[l] = if d > m[l] { d } else { m[l] };
        }
    }
    if finite {
        return (m.iter().fold(0.0, |a, &x| if x > a { x } else { a }), None);
    }
    let mut r = (0.0, None);
    for (l, &(_, f0)) in items.iter().enumerate().take(n) {
        if !b.scalar[l] {
            for c in 0..2 {
                r = merge_displacements(r, displacement(b.d2[c][l], f0 + c));
            }
        }
    }
    r
}

/// The results of lane `l` (body `bi`, spheres `f0`, `f0 + 1`) back to the arrays: the body's
/// state, its spheres' new positions and velocities, and their force slots cleared.
///
/// # Safety
/// As for [`steps`].
#[inline(always)]
unsafe fn store_one(
    b: &Buf,
    a: &BodyPtrs,
    sf: *mut V3,
    st: *mut V3,
    l: usize,
    bi: usize,
    f0: usize,
) {
    // SAFETY: the caller upholds this function's `# Safety` contract.
    unsafe {
        *a.x.add(bi) = [b.x[0][l], b.x[1][l], b.x[2][l]];
        *a.v.add(bi) = [b.v[0][l], b.v[1][l], b.v[2][l]];
        *a.l.add(bi) = [b.l[0][l], b.l[1][l], b.l[2][l]];
        *a.q.add(bi) = [b.q[0][l], b.q[1][l], b.q[2][l], b.q[3][l]];
        let om = [b.om[0][l], b.om[1][l], b.om[2][l]];
        *a.omega.add(bi) = om;
        for c in 0..2 {
            let k = f0 + c;
            *sf.add(k) = [0.0; 3];
            *st.add(k) = [0.0; 3];
            (*a.dst.add(k)).x = [b.px[c][0][l], b.px[c][1][l], b.px[c][2][l]];
            let kk = &mut *a.kin.add(k);
            kk.v = [b.pv[c][0][l], b.pv[c][1][l], b.pv[c][2][l]];
            kk.w = om;
        }
    }
}

/// The inputs of the bodies `items` into lanes `0..items.len()`: their spheres' forces,
/// torques, positions and positions at the last build, and their centre, velocity, angular
/// momentum and orientation. With `vector`, four bodies at a time by AVX2 transposes.
///
/// # Safety
/// As for [`steps`]; `vector` only where the CPU has AVX2.
#[inline(always)]
unsafe fn load_lanes(
    b: &mut Buf,
    a: &BodyPtrs,
    sf: *mut V3,
    st: *mut V3,
    items: &[(usize, usize)],
    vector: bool,
) {
    // SAFETY: the caller upholds this function's `# Safety` contract.
    unsafe {
        let mut from = 0;
        #[cfg(target_arch = "x86_64")]
        if vector {
            while from + 4 <= items.len() {
                load_four_avx2(b, a, sf, st, &items[from..from + 4], from);
                from += 4;
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = vector;
        for (l, &(bi, f0)) in items.iter().enumerate().skip(from) {
            for c in 0..2 {
                let k = f0 + c;
                let xb = crate::engine::state::drifted(*a.x_build.add(k), *a.u_build.add(k), a.tau);
                let (f, t, p) = (*sf.add(k), *st.add(k), (*a.src.add(k)).x);
                for d in 0..3 {
                    b.f[c][d][l] = f[d];
                    b.t[c][d][l] = t[d];
                    b.sx[c][d][l] = p[d];
                    b.xb[c][d][l] = xb[d];
                }
            }
            load_body(b, a, l, bi);
        }
    }
}

/// Lane `l`'s body state: centre, velocity, angular momentum and orientation of body `bi`.
///
/// # Safety
/// As for [`steps`].
#[inline(always)]
unsafe fn load_body(b: &mut Buf, a: &BodyPtrs, l: usize, bi: usize) {
    // SAFETY: the caller upholds this function's `# Safety` contract.
    unsafe {
        let (x, v, lm, q) = (*a.x.add(bi), *a.v.add(bi), *a.l.add(bi), *a.q.add(bi));
        for d in 0..3 {
            b.x[d][l] = x[d];
            b.v[d][l] = v[d];
            b.l[d][l] = lm[d];
        }
        for d in 0..4 {
            b.q[d][l] = q[d];
        }
    }
}

/// Lanes `l0..l0 + 4` from the four bodies `items`. A body's two spheres are consecutive, so
/// each per-sphere `V3` array gives six `f64` in a row: one 32-byte row and one 16-byte pair.
/// The transposes only move values (the bits are those of the scalar copy).
///
/// # Safety
/// As for [`steps`], on a CPU with AVX2; `l0 + 4 ≤ LANES`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn load_four_avx2(
    b: &mut Buf,
    a: &BodyPtrs,
    sf: *const V3,
    st: *const V3,
    items: &[(usize, usize)],
    l0: usize,
) {
    use crate::support::simd::rows4_at;
    use std::arch::x86_64::*;
    // SAFETY: every row read lies inside the two spheres' entries (six f64 from 3 f0) or the
    // sphere's `Pos` (four f64) or the body's quaternion; lanes l0..l0 + 4 exist.
    unsafe {
        let f0 = [0, 1, 2, 3].map(|q| items[q].1);
        let put = |dst: &mut L, v: __m256d| _mm256_storeu_pd(dst.as_mut_ptr().add(l0), v);
        let six = |base: *const f64, dst: &mut [[L; 3]; 2]| {
            let [x0, y0, z0, x1] = rows4_at(f0.map(|f| base.add(3 * f)));
            let t = f0.map(|f| _mm_loadu_pd(base.add(3 * f + 4)));
            let lo = |u: __m128d, w: __m128d| _mm_unpacklo_pd(u, w);
            let hi = |u: __m128d, w: __m128d| _mm_unpackhi_pd(u, w);
            let y1 = _mm256_set_m128d(lo(t[2], t[3]), lo(t[0], t[1]));
            let z1 = _mm256_set_m128d(hi(t[2], t[3]), hi(t[0], t[1]));
            for (d, v) in [(0, x0), (1, y0), (2, z0)] {
                put(&mut dst[0][d], v);
            }
            for (d, v) in [(0, x1), (1, y1), (2, z1)] {
                put(&mut dst[1][d], v);
            }
        };
        six(sf as *const f64, &mut b.f);
        six(st as *const f64, &mut b.t);
        six(a.x_build as *const f64, &mut b.xb);
        // the build reference advanced by the flow (`state::drifted`, the scalar operation)
        for (q, &f) in f0.iter().enumerate() {
            for c in 0..2 {
                let x = &mut b.xb[c][0][l0 + q];
                *x += *a.u_build.add(f + c) * a.tau;
            }
        }
        for c in 0..2 {
            let [x, y, z, _] = rows4_at(f0.map(|f| a.src.add(f + c) as *const f64));
            for (d, v) in [(0, x), (1, y), (2, z)] {
                put(&mut b.sx[c][d], v);
            }
        }
        for (q, &(bi, _)) in items.iter().enumerate().take(4) {
            load_body(b, a, l0 + q, bi);
        }
    }
}

/// [`store_one`] for lanes `l0..l0 + 4` (none of them scalar) and the bodies `items`: the
/// spheres' positions, velocities and angular velocities and the bodies' orientations by AVX2
/// transposes, the rest as in [`store_one`].
///
/// # Safety
/// As for [`steps`], on a CPU with AVX2; `l0 + 4 ≤ LANES`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn store_four_avx2(
    b: &Buf,
    a: &BodyPtrs,
    sf: *mut V3,
    st: *mut V3,
    items: &[(usize, usize)],
    l0: usize,
) {
    use crate::support::simd::transpose4;
    use std::arch::x86_64::*;
    // SAFETY: every store lies inside the entries of the four bodies and of their spheres: a
    // `Pos` gets its three coordinates (not its radius), a `Kin` its v and w (the first six f64).
    unsafe {
        let get = |src: &L| _mm256_loadu_pd(src.as_ptr().add(l0));
        let zero = _mm256_setzero_pd();
        let q = transpose4([get(&b.q[0]), get(&b.q[1]), get(&b.q[2]), get(&b.q[3])]);
        let (omy, omz) = (get(&b.om[1]), get(&b.om[2]));
        // (ω_y, ω_z) of lanes 0 and 2 in `yz02`, of lanes 1 and 3 in `yz13`
        let (yz02, yz13) = (_mm256_unpacklo_pd(omy, omz), _mm256_unpackhi_pd(omy, omz));
        let yz = [
            _mm256_castpd256_pd128(yz02),
            _mm256_castpd256_pd128(yz13),
            _mm256_extractf128_pd::<1>(yz02),
            _mm256_extractf128_pd::<1>(yz13),
        ];
        let mut px = [[zero; 4]; 2];
        let mut vw = [[zero; 4]; 2];
        for c in 0..2 {
            px[c] = transpose4([get(&b.px[c][0]), get(&b.px[c][1]), get(&b.px[c][2]), zero]);
            vw[c] = transpose4([
                get(&b.pv[c][0]),
                get(&b.pv[c][1]),
                get(&b.pv[c][2]),
                get(&b.om[0]),
            ]);
        }
        for (u, &(bi, f0)) in items.iter().enumerate().take(4) {
            let l = l0 + u;
            *a.x.add(bi) = [b.x[0][l], b.x[1][l], b.x[2][l]];
            *a.v.add(bi) = [b.v[0][l], b.v[1][l], b.v[2][l]];
            *a.l.add(bi) = [b.l[0][l], b.l[1][l], b.l[2][l]];
            _mm256_storeu_pd(a.q.add(bi) as *mut f64, q[u]);
            *a.omega.add(bi) = [b.om[0][l], b.om[1][l], b.om[2][l]];
            let (f, t) = (sf.add(f0) as *mut f64, st.add(f0) as *mut f64);
            _mm256_storeu_pd(f, zero);
            _mm_storeu_pd(f.add(4), _mm256_castpd256_pd128(zero));
            _mm256_storeu_pd(t, zero);
            _mm_storeu_pd(t.add(4), _mm256_castpd256_pd128(zero));
            for c in 0..2 {
                let p = a.dst.add(f0 + c) as *mut f64;
                _mm_storeu_pd(p, _mm256_castpd256_pd128(px[c][u]));
                _mm_store_sd(p.add(2), _mm256_extractf128_pd::<1>(px[c][u]));
                let k = a.kin.add(f0 + c) as *mut f64;
                _mm256_storeu_pd(k, vw[c][u]);
                _mm_storeu_pd(k.add(4), yz[u]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::state::{Kin, Pos};
    use crate::geometry::shape::ClumpTemplate;
    use crate::support::vec3;
    use std::f64::consts::PI;

    /// Twenty dumbbells of two species, one spinning so fast that its lane falls back to the
    /// scalar step, one with a NaN force, one whose sphere has a NaN position at the last build:
    /// every result has the bits of `body_step`, and the displacement result is the same. The calls of
    /// thirteen and seven bodies take the four-lane copies (AVX2 CPUs), groups with a scalar
    /// lane and the lane-by-lane tails; swapping two components in either copy fails here.
    #[test]
    fn lanes_give_the_bits_of_body_step() {
        let a_sp =
            Species::from_template("a", ClumpTemplate::dumbbell(1.0, 1.4), 6.0 / PI, false, 1.0)
                .unwrap();
        let b_sp =
            Species::from_template("b", ClumpTemplate::dumbbell(0.8, 1.8), 6.0 / PI, false, 1.0)
                .unwrap();
        assert!(fits(&a_sp) && fits(&b_sp));
        let nb = 20;
        let mut rng = crate::support::rng::Rng::new(11);
        let mut u = |s: f64| s * rng.range(-1.0, 1.0);
        let sp: Vec<&Species> = (0..nb)
            .map(|k| if k % 3 == 0 { &b_sp } else { &a_sp })
            .collect();
        let x: Vec<V3> = (0..nb).map(|_| [u(5.0), u(5.0), u(5.0)]).collect();
        let v: Vec<V3> = (0..nb).map(|_| [u(2.0), u(2.0), u(2.0)]).collect();
        let mut l: Vec<V3> = (0..nb).map(|_| [u(1.0), u(1.0), u(1.0)]).collect();
        l[5] = [3e3, -2e3, 1e3]; // a rotation angle far from small
        let q: Vec<[f64; 4]> = (0..nb)
            .map(|_| vec3::qnormalize([u(1.0), u(1.0), u(1.0), u(1.0)]))
            .collect();
        let omega = vec![[0.0; 3]; nb];
        let ns = 2 * nb;
        let pos: Vec<Pos> = (0..ns)
            .map(|k| Pos {
                x: vec3::add(x[k / 2], [u(0.3), u(0.3), u(0.3)]),
                r: 0.5,
            })
            .collect();
        let kin = vec![Kin::default(); ns];
        let mut f: Vec<V3> = (0..ns).map(|_| [u(50.0), u(50.0), u(50.0)]).collect();
        f[13] = [f64::NAN, 0.0, 0.0];
        let t: Vec<V3> = (0..ns).map(|_| [u(5.0), u(5.0), u(5.0)]).collect();
        let xb: Vec<V3> = pos
            .iter()
            .map(|p| vec3::add(p.x, [0.01, 0.0, -0.02]))
            .collect();
        let mut xb = xb;
        xb[2][1] = f64::NAN; // a lane done in lanes with a non-finite displacement
                             // reference velocities of the flow rule: the lanes and the scalar step agree on them
        let ub: Vec<f64> = (0..ns).map(|_| u(3.0)).collect();
        let run = |lanes: bool| {
            let (mut x, mut v, mut l, mut q, mut om) =
                (x.clone(), v.clone(), l.clone(), q.clone(), omega.clone());
            let (mut pos, mut kin, mut f, mut t) = (pos.clone(), kin.clone(), f.clone(), t.clone());
            let src = pos.clone();
            let a = BodyPtrs {
                v: v.as_mut_ptr(),
                l: l.as_mut_ptr(),
                omega: om.as_mut_ptr(),
                x: x.as_mut_ptr(),
                q: q.as_mut_ptr(),
                src: src.as_ptr(),
                dst: pos.as_mut_ptr(),
                kin: kin.as_mut_ptr(),
                kin_src: src.as_ptr() as *const Kin,
                x_build: xb.as_ptr(),
                u_build: ub.as_ptr(),
                tau: 0.25,
            };
            let items: Vec<(usize, usize)> = (0..nb).map(|k| (k, 2 * k)).collect();
            let g = [0.4, -0.9, 0.0];
            // SAFETY: the pointers come from live vectors of nb bodies and 2 nb spheres, and
            // each item names a distinct body.
            let moved = unsafe {
                if lanes {
                    // one call per species and at most LANES bodies, in body order
                    let mut m = (0.0, None);
                    for which in [&a_sp, &b_sp] {
                        let mine: Vec<(usize, usize)> = items
                            .iter()
                            .copied()
                            .filter(|&(bi, _)| std::ptr::eq(sp[bi], which))
                            .collect();
                        for chunk in mine.chunks(LANES) {
                            let r =
                                steps(&a, f.as_mut_ptr(), t.as_mut_ptr(), which, chunk, 1e-4, g);
                            m = merge_displacements(m, r);
                        }
                    }
                    m
                } else {
                    let mut m = (0.0, None);
                    for &(bi, f0) in &items {
                        m = merge_displacements(
                            m,
                            body_step(&a, f.as_mut_ptr(), t.as_mut_ptr(), sp[bi], bi, f0, 1e-4, g),
                        );
                    }
                    m
                }
            };
            let bits = |s: &[f64]| s.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            let mut all = Vec::new();
            for k in 0..nb {
                all.extend(bits(&x[k]));
                all.extend(bits(&v[k]));
                all.extend(bits(&l[k]));
                all.extend(bits(&q[k]));
                all.extend(bits(&om[k]));
            }
            for k in 0..ns {
                all.extend(bits(&pos[k].x));
                all.extend(bits(&kin[k].v));
                all.extend(bits(&kin[k].w));
                all.extend(bits(&f[k]));
                all.extend(bits(&t[k]));
            }
            (all, moved.0.to_bits(), moved.1)
        };
        let scalar = run(false);
        assert_eq!(scalar.2, Some(2), "the first non-finite sphere is reported");
        assert_eq!(run(true), scalar);
    }
}
