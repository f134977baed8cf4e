//! The L3 law of [`crate::engine::contact::law::l3_pair`] for many contacts at once, in structure-of-arrays
//! lanes, so the compiler evaluates it with vector instructions.
//!
//! The contact loop ([`crate::engine::contact::kernel`]) packs the touching pairs of a batch into a
//! [`LaneBuf`] (inputs gathered per pair), runs [`law`] over the lanes, and then adds the results
//! to the spheres in pair order. Every lane does exactly the IEEE operations of `l3_pair`, in the
//! same order (Rust never fuses a multiply and an add, and vector square roots and divisions are
//! correctly rounded like scalar ones), so the forces have the same bits as the scalar law on any
//! CPU; the Coulomb branch of `l3_pair` becomes a select here. [`law`] picks the widest vector
//! instructions the CPU has (AVX-512, AVX2, or the SSE2 baseline) at run time.

use crate::engine::contact::law::LawParams;

/// Lanes per buffer.
pub const LANES: usize = 64;

type L = [f64; LANES];

/// The inputs and outputs of up to [`LANES`] contacts, one array per component.
#[repr(C, align(64))]
#[derive(Clone)]
pub struct LaneBuf {
    /// Separation x_i − x_j (minimum image) [d].
    pub dx: L,
    pub dy: L,
    pub dz: L,
    /// Radii [d].
    pub ri: L,
    pub rj: L,
    /// Centre velocities [√(gd)].
    pub vix: L,
    pub viy: L,
    pub viz: L,
    pub vjx: L,
    pub vjy: L,
    pub vjz: L,
    /// Angular velocities [√(g/d)].
    pub wix: L,
    pub wiy: L,
    pub wiz: L,
    pub wjx: L,
    pub wjy: L,
    pub wjz: L,
    /// Damping c_n, c_t of the pair.
    pub cn: L,
    pub ct: L,
    /// Tangential spring [d]: read, and replaced by its new value.
    pub sx: L,
    pub sy: L,
    pub sz: L,
    /// Out: force on i [mg].
    pub fx: L,
    pub fy: L,
    pub fz: L,
    /// Out: R_i (n × F_t), subtracted from the torque on i [mg d].
    pub tix: L,
    pub tiy: L,
    pub tiz: L,
    /// Out: R_j (n × F_t), subtracted from the torque on j [mg d].
    pub tjx: L,
    pub tjy: L,
    pub tjz: L,
    /// Out: n × F_t [mg] (kept per pair for stresses).
    pub wx: L,
    pub wy: L,
    pub wz: L,
    /// Out: overlap δ = R_i + R_j − r [d].
    pub overlap: L,
}

impl LaneBuf {
    /// A zeroed buffer on the heap (it is about 20 KB).
    pub fn new_boxed() -> Box<LaneBuf> {
        // SAFETY: all-zero bits are a valid LaneBuf (arrays of f64).
        unsafe {
            let layout = std::alloc::Layout::new::<LaneBuf>();
            let p = std::alloc::alloc_zeroed(layout) as *mut LaneBuf;
            if p.is_null() {
                std::alloc::handle_alloc_error(layout);
            }
            Box::from_raw(p)
        }
    }
}

/// `a` when `c`, else `b`, by bit masks (no branch; vectorises as a blend).
#[inline(always)]
pub(crate) fn select(c: bool, a: f64, b: f64) -> f64 {
    let m = (c as u64).wrapping_neg();
    f64::from_bits((a.to_bits() & m) | (b.to_bits() & !m))
}

/// The largest overlap excess δ − `lim2` min(R_i, R_j) over lanes `0..n` (−∞ for none): what
/// the contact loop reports against `run.max_overlap`. With `vector` (the CPU has AVX2), four
/// lanes at a time. Maximum and minimum are exact and ignore a NaN lane either way, so both give
/// the same value.
#[inline(always)]
pub(crate) fn overlap_excess(b: &LaneBuf, n: usize, lim2: f64, vector: bool) -> f64 {
    let n = n.min(LANES);
    let (mut e, mut l) = (f64::NEG_INFINITY, 0);
    #[cfg(target_arch = "x86_64")]
    if vector {
        // SAFETY: `vector` only where the CPU has AVX2 (the caller's check).
        (e, l) = unsafe { overlap_excess_avx2(b, n, lim2) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = vector;
    for l in l..n {
        e = e.max(b.overlap[l] - lim2 * b.ri[l].min(b.rj[l]));
    }
    e
}

/// [`overlap_excess`] over the whole groups of four lanes of `0..n`: (the maximum, lanes done).
///
/// # Safety
/// The CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn overlap_excess_avx2(b: &LaneBuf, n: usize, lim2: f64) -> (f64, usize) {
    use std::arch::x86_64::*;
    // SAFETY: the loads read lanes below n ≤ LANES.
    unsafe {
        let ld = |c: &L, l: usize| _mm256_loadu_pd(c.as_ptr().add(l));
        let lim = _mm256_set1_pd(lim2);
        let mut acc = _mm256_set1_pd(f64::NEG_INFINITY);
        let mut l = 0;
        while l + 4 <= n {
            let rmin = _mm256_min_pd(ld(&b.ri, l), ld(&b.rj, l));
            let x = _mm256_sub_pd(ld(&b.overlap, l), _mm256_mul_pd(lim, rmin));
            acc = _mm256_max_pd(x, acc); // a NaN x gives acc
            l += 4;
        }
        let mut a = [0.0; 4];
        _mm256_storeu_pd(a.as_mut_ptr(), acc);
        (a.iter().fold(f64::NEG_INFINITY, |m, &v| m.max(v)), l)
    }
}

/// The law over lanes `0..n` (n ≤ [`LANES`]); see `l3_pair` for the equations. `update`: add
/// v_t' dt to the springs (else they are only projected and truncated).
#[inline(always)]
fn law_body(p: &LawParams, b: &mut LaneBuf, n: usize, dt: f64, update: bool) {
    let n = n.min(LANES);
    let (kn, kt, mu) = (p.kn, p.kt, p.mu);
    for l in 0..n {
        let del = [b.dx[l], b.dy[l], b.dz[l]];
        let (ri, rj) = (b.ri[l], b.rj[l]);
        let vr = [
            b.vix[l] - b.vjx[l],
            b.viy[l] - b.vjy[l],
            b.viz[l] - b.vjz[l],
        ];
        let wsum = [
            b.wix[l] * ri + b.wjx[l] * rj,
            b.wiy[l] * ri + b.wjy[l] * rj,
            b.wiz[l] * ri + b.wjz[l] * rj,
        ];
        let rsq = del[0] * del[0] + del[1] * del[1] + del[2] * del[2];
        let r = rsq.sqrt();
        let rinv = 1.0 / r;
        let nv = [del[0] * rinv, del[1] * rinv, del[2] * rinv];
        let vnn = vr[0] * nv[0] + vr[1] * nv[1] + vr[2] * nv[2];
        let vt = [
            vr[0] - nv[0] * vnn,
            vr[1] - nv[1] * vnn,
            vr[2] - nv[2] * vnn,
        ];
        let wxn = [
            wsum[1] * nv[2] - wsum[2] * nv[1],
            wsum[2] * nv[0] - wsum[0] * nv[2],
            wsum[0] * nv[1] - wsum[1] * nv[0],
        ];
        let vtr = [vt[0] - wxn[0], vt[1] - wxn[1], vt[2] - wxn[2]];
        let overlap = (ri + rj) - r;
        let (cn, ct) = (b.cn[l], b.ct[l]);
        let fn_mag = kn * overlap - cn * vnn;
        let mut s = [b.sx[l], b.sy[l], b.sz[l]];
        if update {
            s = [s[0] + vtr[0] * dt, s[1] + vtr[1] * dt, s[2] + vtr[2] * dt];
        }
        let sn = s[0] * nv[0] + s[1] * nv[1] + s[2] * nv[2];
        s = [s[0] - nv[0] * sn, s[1] - nv[1] * sn, s[2] - nv[2] * sn];
        let mut ft = [
            -(kt * s[0] + ct * vtr[0]),
            -(kt * s[1] + ct * vtr[1]),
            -(kt * s[2] + ct * vtr[2]),
        ];
        let fs2 = ft[0] * ft[0] + ft[1] * ft[1] + ft[2] * ft[2];
        let flim = mu * fn_mag.abs();
        // Coulomb (sliding implies |F_t| > 0): scale F_t to the limit, the spring to match
        let slide = fs2 > flim * flim;
        let ratio = flim / fs2.sqrt();
        let slide_s = slide && kt > 0.0;
        for c in 0..3 {
            let cv = ct * vtr[c] / kt;
            s[c] = select(slide_s, ratio * (s[c] + cv) - cv, s[c]);
            ft[c] = select(slide, ft[c] * ratio, ft[c]);
        }
        b.sx[l] = s[0];
        b.sy[l] = s[1];
        b.sz[l] = s[2];
        b.fx[l] = nv[0] * fn_mag + ft[0];
        b.fy[l] = nv[1] * fn_mag + ft[1];
        b.fz[l] = nv[2] * fn_mag + ft[2];
        let w = [
            nv[1] * ft[2] - nv[2] * ft[1],
            nv[2] * ft[0] - nv[0] * ft[2],
            nv[0] * ft[1] - nv[1] * ft[0],
        ];
        b.wx[l] = w[0];
        b.wy[l] = w[1];
        b.wz[l] = w[2];
        b.tix[l] = w[0] * ri;
        b.tiy[l] = w[1] * ri;
        b.tiz[l] = w[2] * ri;
        b.tjx[l] = w[0] * rj;
        b.tjy[l] = w[1] * rj;
        b.tjz[l] = w[2] * rj;
        b.overlap[l] = overlap;
    }
}

/// Which vector instructions [`law`] uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    Avx512,
    Avx2,
    Baseline,
}

pub use crate::support::simd::{force_scalar, scalar_only};

impl Isa {
    /// The widest the CPU has (the baseline when [`scalar_only`]).
    pub fn detect() -> Isa {
        if scalar_only() {
            return Isa::Baseline;
        }
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Isa::Avx2;
            }
        }
        Isa::Baseline
    }

    /// Every variant this CPU can run (for tests).
    pub fn available() -> Vec<Isa> {
        let mut v = vec![Isa::Baseline];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                v.push(Isa::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                v.push(Isa::Avx512);
            }
        }
        v
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn law_avx512(p: &LawParams, b: &mut LaneBuf, n: usize, dt: f64, update: bool) {
    law_body(p, b, n, dt, update)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn law_avx2(p: &LawParams, b: &mut LaneBuf, n: usize, dt: f64, update: bool) {
    law_body(p, b, n, dt, update)
}

#[inline(never)]
fn law_baseline(p: &LawParams, b: &mut LaneBuf, n: usize, dt: f64, update: bool) {
    law_body(p, b, n, dt, update)
}

/// Evaluate the law on lanes `0..n` of `b` with the instructions of `isa`; an `isa` the CPU
/// lacks falls back to the baseline.
#[inline]
pub fn law(isa: Isa, p: &LawParams, b: &mut LaneBuf, n: usize, dt: f64, update: bool) {
    match isa {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 if std::arch::is_x86_feature_detected!("avx512f") => {
            // SAFETY: the CPU has AVX-512F (checked above).
            unsafe { law_avx512(p, b, n, dt, update) }
        }
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 if std::arch::is_x86_feature_detected!("avx2") => {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { law_avx2(p, b, n, dt, update) }
        }
        _ => law_baseline(p, b, n, dt, update),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::contact::law::l3_pair;
    use crate::support::rng::Rng;

    /// The overlap excess of the vector and scalar paths is the same, for any lane count, with
    /// a NaN overlap in a lane (ignored by both), and is the maximum taken pair by pair.
    #[test]
    fn the_overlap_excess_is_the_same_on_both_paths() {
        let mut rng = Rng::new(3);
        let mut b = LaneBuf::new_boxed();
        for l in 0..LANES {
            b.ri[l] = rng.range(0.4, 0.6);
            b.rj[l] = rng.range(0.4, 0.6);
            b.overlap[l] = rng.range(0.0, 0.2);
        }
        b.overlap[9] = f64::NAN;
        b.overlap[37] = 0.5; // the largest excess, in a group of four
        let vector = crate::support::simd::avx2_allowed();
        for n in [0, 1, 3, 4, 7, 10, 33, LANES] {
            let mut want = f64::NEG_INFINITY;
            for l in 0..n {
                want = want.max(b.overlap[l] - 0.04 * b.ri[l].min(b.rj[l]));
            }
            assert_eq!(
                overlap_excess(&b, n, 0.04, false).to_bits(),
                want.to_bits(),
                "{n}"
            );
            assert_eq!(
                overlap_excess(&b, n, 0.04, vector).to_bits(),
                want.to_bits(),
                "{n}"
            );
        }
        assert!(overlap_excess(&b, LANES, 0.04, vector) > 0.47);
    }

    /// Random contacts, sticking and sliding, with and without tangential damping and update:
    /// every lane variant gives the bits of the scalar law.
    #[test]
    fn lanes_give_the_bits_of_the_scalar_law() {
        let mut rng = Rng::new(7);
        for &(kt, ct_scale, update) in &[
            (2e5 * 2.0 / 7.0, 0.0, true),
            (2e5 * 2.0 / 7.0, 3.0, true),
            (2e5 * 2.0 / 7.0, 0.0, false),
            (0.0, 1.0, true),
        ] {
            let p = LawParams {
                kn: 2e5,
                kt,
                mu: 0.5,
            };
            let mut b = LaneBuf::new_boxed();
            let n = 61;
            let mut u = |a: f64| a * rng.range(-1.0, 1.0);
            for l in 0..n {
                b.ri[l] = 0.5;
                b.rj[l] = 0.5 + u(0.2).abs();
                let r = (b.ri[l] + b.rj[l]) * (1.0 - 1e-3 * u(1.0).abs());
                let dir = [u(1.0), u(1.0), u(1.0)];
                let dn = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
                b.dx[l] = dir[0] / dn * r;
                b.dy[l] = dir[1] / dn * r;
                b.dz[l] = dir[2] / dn * r;
                for a in [
                    &mut b.vix, &mut b.viy, &mut b.viz, &mut b.vjx, &mut b.vjy, &mut b.vjz,
                ] {
                    a[l] = u(3.0);
                }
                for a in [
                    &mut b.wix, &mut b.wiy, &mut b.wiz, &mut b.wjx, &mut b.wjy, &mut b.wjz,
                ] {
                    a[l] = u(5.0);
                }
                b.cn[l] = 30.0 + u(20.0);
                b.ct[l] = ct_scale * u(10.0).abs();
                // springs from none to far past the Coulomb limit
                let sm = [0.0, 1e-5, 1e-3, 1e-2][l % 4];
                b.sx[l] = u(sm);
                b.sy[l] = u(sm);
                b.sz[l] = u(sm);
            }
            let inputs = b.clone();
            let (mut slid, mut stuck) = (0, 0);
            for isa in Isa::available() {
                let mut lb = inputs.clone();
                law(isa, &p, &mut lb, n, 1e-4, update);
                for l in 0..n {
                    let del = [inputs.dx[l], inputs.dy[l], inputs.dz[l]];
                    let rsq = del[0] * del[0] + del[1] * del[1] + del[2] * del[2];
                    let (ri, rj) = (inputs.ri[l], inputs.rj[l]);
                    let vr = [
                        inputs.vix[l] - inputs.vjx[l],
                        inputs.viy[l] - inputs.vjy[l],
                        inputs.viz[l] - inputs.vjz[l],
                    ];
                    let wsum = [
                        inputs.wix[l] * ri + inputs.wjx[l] * rj,
                        inputs.wiy[l] * ri + inputs.wjy[l] * rj,
                        inputs.wiz[l] * ri + inputs.wjz[l] * rj,
                    ];
                    let mut s = [inputs.sx[l], inputs.sy[l], inputs.sz[l]];
                    let s0 = s;
                    let (f, w, ov) = l3_pair(
                        &p,
                        inputs.cn[l],
                        inputs.ct[l],
                        del,
                        rsq,
                        ri + rj,
                        vr,
                        wsum,
                        &mut s,
                        1e-4,
                        update,
                    );
                    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    let got = [
                        lb.fx[l],
                        lb.fy[l],
                        lb.fz[l],
                        lb.wx[l],
                        lb.wy[l],
                        lb.wz[l],
                        lb.sx[l],
                        lb.sy[l],
                        lb.sz[l],
                        lb.overlap[l],
                        lb.tix[l],
                        lb.tjz[l],
                    ];
                    let want = [
                        f[0],
                        f[1],
                        f[2],
                        w[0],
                        w[1],
                        w[2],
                        s[0],
                        s[1],
                        s[2],
                        ov,
                        w[0] * ri,
                        w[2] * rj,
                    ];
                    assert_eq!(bits(&got), bits(&want), "{isa:?} lane {l}");
                    if isa == Isa::Baseline {
                        // at the Coulomb limit after the law: sliding
                        let nv = [
                            del[0] / rsq.sqrt(),
                            del[1] / rsq.sqrt(),
                            del[2] / rsq.sqrt(),
                        ];
                        let fnm = f[0] * nv[0] + f[1] * nv[1] + f[2] * nv[2];
                        let ftv = [f[0] - nv[0] * fnm, f[1] - nv[1] * fnm, f[2] - nv[2] * fnm];
                        let ftm = (ftv[0] * ftv[0] + ftv[1] * ftv[1] + ftv[2] * ftv[2]).sqrt();
                        if ftm > (1.0 - 1e-9) * p.mu * fnm.abs() && s != s0 {
                            slid += 1;
                        } else {
                            stuck += 1;
                        }
                    }
                }
            }
            assert!(
                slid >= 5 && stuck >= 5,
                "{slid} sliding, {stuck} sticking lanes"
            );
        }
    }
}
