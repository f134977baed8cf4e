//! The distance pass of the contact loop ([`crate::engine::contact::kernel`]): which listed pairs of a
//! batch touch, packed in pair order, with the per-pair `live` flags kept up to date (a pair that
//! stops touching has its spring cleared).
//!
//! The scalar pass is branch-free except for the rare cleared spring. On CPUs with AVX-512 the
//! same test runs eight pairs at a time (gathered positions, a compare mask, a compress-store of
//! the touching indices). Both compute |x_i − x_j − shift|² and (R_i + R_j)² with the same IEEE
//! operations in the same order, so they decide every pair alike.

use crate::engine::neighbor::ShiftColumns;
use crate::engine::state::Pos;
use crate::support::vec3::V3;

/// The pair and sphere arrays the pass reads and writes.
#[derive(Clone, Copy)]
pub(crate) struct PairArrays<'a> {
    pub pair_i: *const u32,
    pub pair_j: *const u32,
    pub image: *const u8,
    pub shift: &'a [V3; 9],
    /// `shift` by component (the vector passes').
    pub columns: &'a ShiftColumns,
    pub pos: *const Pos,
    pub live: *mut u8,
    pub shear: *mut V3,
    /// Per-pair touch flags to write, or null.
    pub touch: *mut bool,
    /// Null, or the list's pair index of each pair of these arrays (the near pairs,
    /// [`crate::engine::contact::near`]): then `hit` receives those indices and the springs are
    /// indexed by them, while `live` is the arrays' own.
    pub map: *const u32,
}

impl PairArrays<'_> {
    /// The list's index of pair k of these arrays.
    #[inline(always)]
    unsafe fn listed<const MAPPED: bool>(&self, k: usize) -> usize {
        // SAFETY: with a map, it holds every pair of the arrays (the caller's contract).
        unsafe {
            if MAPPED {
                *self.map.add(k) as usize
            } else {
                k
            }
        }
    }
}

/// Which distance pass runs: all three decide every pair alike.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum PassKind {
    Scalar,
    /// Four pairs at a time: positions loaded as rows and transposed, a compare mask, the
    /// touching indices from a 16-entry table.
    Avx2,
    /// Eight pairs at a time: gathers, a compare mask, a compress-store.
    Avx512,
}

/// The widest pass this CPU runs (scalar when `GRANFLOW_SCALAR=1` or `force_scalar`).
pub(crate) fn pass_kind() -> PassKind {
    if crate::support::simd::scalar_only() {
        return PassKind::Scalar;
    }
    available().pop().unwrap_or(PassKind::Scalar)
}

/// Every pass this CPU can run, narrowest first (for tests).
pub(crate) fn available() -> Vec<PassKind> {
    let mut v = vec![PassKind::Scalar];
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        if has!("avx2") && has!("popcnt") {
            v.push(PassKind::Avx2);
        }
        if has!("avx512f") && has!("avx512vl") && has!("bmi2") {
            v.push(PassKind::Avx512);
        }
    }
    v
}

/// Test pairs `c0..c1`: the indices of the touching ones go to `hit[..n]` in increasing order;
/// returns n. With a `map` the indices are the list's (`map[k]`), and no touch flags are kept.
///
/// # Safety
/// The arrays must hold every pair of `c0..c1` and every sphere they name; `hit` must hold
/// `c1 − c0` entries; `kind` must be one of [`available`]. With a map: it holds an entry for
/// every pair of `c0..c1`, each below the length of `shear`; `live` holds the arrays' own
/// flags (indexed like the pair arrays).
#[inline(always)]
pub(crate) unsafe fn pass(
    a: &PairArrays,
    c0: usize,
    c1: usize,
    hit: &mut [u32],
    kind: PassKind,
) -> usize {
    // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
    // operation below relies.
    unsafe {
        if a.map.is_null() {
            return pass_of::<false>(a, c0, c1, hit, kind);
        }
        assert!(
            a.touch.is_null(),
            "touch flags are kept by the pass over every pair"
        );
        pass_of::<true>(a, c0, c1, hit, kind)
    }
}

/// [`pass`] with or without a map.
#[inline(always)]
unsafe fn pass_of<const MAPPED: bool>(
    a: &PairArrays,
    c0: usize,
    c1: usize,
    hit: &mut [u32],
    kind: PassKind,
) -> usize {
    // SAFETY: as for `pass`.
    unsafe {
        match kind {
            #[cfg(target_arch = "x86_64")]
            PassKind::Avx512 => pass_avx512::<MAPPED>(a, c0, c1, hit),
            #[cfg(target_arch = "x86_64")]
            PassKind::Avx2 => pass_avx2::<MAPPED>(a, c0, c1, hit),
            _ => pass_scalar::<MAPPED>(a, c0, c1, hit, 0),
        }
    }
}

/// The scalar pass over `c0..c1`, appending to `hit` from `nh`; returns the new count.
#[inline(always)]
unsafe fn pass_scalar<const MAPPED: bool>(
    a: &PairArrays,
    c0: usize,
    c1: usize,
    hit: &mut [u32],
    mut nh: usize,
) -> usize {
    // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
    // operation below relies.
    unsafe {
        for k in c0..c1 {
            let i = *a.pair_i.add(k) as usize;
            let j = *a.pair_j.add(k) as usize;
            let pi = &*a.pos.add(i);
            let pj = &*a.pos.add(j);
            let sh = a.shift.get_unchecked(*a.image.add(k) as usize);
            let del = [
                pi.x[0] - pj.x[0] - sh[0],
                pi.x[1] - pj.x[1] - sh[1],
                pi.x[2] - pj.x[2] - sh[2],
            ];
            let rsq = del[0] * del[0] + del[1] * del[1] + del[2] * del[2];
            let rs = pi.r + pj.r;
            let t = rsq < rs * rs; // a NaN distance does not touch
            *hit.get_unchecked_mut(nh) = a.listed::<MAPPED>(k) as u32;
            nh += t as usize;
            // one rarely taken branch: the pair stopped touching
            let live = a.live.add(k);
            let was = *live;
            *live = t as u8;
            if was > t as u8 {
                *a.shear.add(a.listed::<MAPPED>(k)) = [0.0; 3];
            }
            if !a.touch.is_null() {
                *a.touch.add(k) = t;
            }
        }
        nh
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,bmi2")]
unsafe fn pass_avx512<const MAPPED: bool>(
    a: &PairArrays,
    c0: usize,
    c1: usize,
    hit: &mut [u32],
) -> usize {
    // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
    // operation below relies.
    unsafe {
        use std::arch::x86_64::*;
        // the nine image shifts, one table per component (codes 0–7 in the first, 8 in the second)
        let tab = |c: usize| {
            let s = a.shift;
            (
                _mm512_setr_pd(
                    s[0][c], s[1][c], s[2][c], s[3][c], s[4][c], s[5][c], s[6][c], s[7][c],
                ),
                _mm512_set1_pd(s[8][c]),
            )
        };
        let (sx0, sx1) = tab(0);
        let (sy0, sy1) = tab(1);
        let (sz0, sz1) = tab(2);
        let base = a.pos as *const f64;
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mut nh = 0usize;
        let mut k = c0;
        while k + 8 <= c1 {
            let vi = _mm256_slli_epi32::<2>(_mm256_loadu_si256(a.pair_i.add(k) as *const __m256i));
            let vj = _mm256_slli_epi32::<2>(_mm256_loadu_si256(a.pair_j.add(k) as *const __m256i));
            // Pos is four f64 (x, y, z, r): index 4i + component
            let g = |v: __m256i, c: usize| _mm512_i32gather_pd::<8>(v, base.add(c));
            let img = _mm512_cvtepu8_epi64(_mm_loadl_epi64(a.image.add(k) as *const __m128i));
            let shx = _mm512_permutex2var_pd(sx0, img, sx1);
            let shy = _mm512_permutex2var_pd(sy0, img, sy1);
            let shz = _mm512_permutex2var_pd(sz0, img, sz1);
            let dx = _mm512_sub_pd(_mm512_sub_pd(g(vi, 0), g(vj, 0)), shx);
            let dy = _mm512_sub_pd(_mm512_sub_pd(g(vi, 1), g(vj, 1)), shy);
            let dz = _mm512_sub_pd(_mm512_sub_pd(g(vi, 2), g(vj, 2)), shz);
            let rsq = _mm512_add_pd(
                _mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy)),
                _mm512_mul_pd(dz, dz),
            );
            let rs = _mm512_add_pd(g(vi, 3), g(vj, 3));
            let m = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(rsq, _mm512_mul_pd(rs, rs));
            let ks = if MAPPED {
                _mm256_loadu_si256(a.map.add(k) as *const __m256i)
            } else {
                _mm256_add_epi32(_mm256_set1_epi32(k as i32), lane)
            };
            _mm256_mask_compressstoreu_epi32(hit.as_mut_ptr().add(nh) as *mut i32, m, ks);
            nh += m.count_ones() as usize;
            // live flags, one byte per pair
            let now = _pdep_u64(m as u64, 0x0101_0101_0101_0101);
            let lp = a.live.add(k) as *mut u64;
            let was = lp.read_unaligned();
            lp.write_unaligned(now);
            let stopped = was & !now;
            if stopped != 0 {
                for b in 0..8 {
                    if (stopped >> (8 * b)) & 1 != 0 {
                        *a.shear.add(a.listed::<MAPPED>(k + b)) = [0.0; 3];
                    }
                }
            }
            if !a.touch.is_null() {
                (a.touch.add(k) as *mut u64).write_unaligned(now);
            }
            k += 8;
        }
        pass_scalar::<MAPPED>(a, k, c1, hit, nh)
    }
}

/// The distance test of four pairs with AVX2. The spheres' `Pos` rows (x, y, z, r) are loaded
/// whole and transposed into component vectors, which costs fewer micro-operations than gathers
/// on the AMD cores of the development machine; the image shifts' x and z come from two small
/// gathers (their y is +0.0 in every chute, [`ShiftColumns::y_zero`]).
/// The arithmetic is the scalar pass's, operation for operation.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
unsafe fn pass_avx2<const MAPPED: bool>(
    a: &PairArrays,
    c0: usize,
    c1: usize,
    hit: &mut [u32],
) -> usize {
    // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
    // operation below relies.
    unsafe {
        use crate::support::simd::{rows4, PACK4};
        use std::arch::x86_64::*;
        debug_assert_eq!(*a.columns, ShiftColumns::of(a.shift));
        let (tx, tz) = (&a.columns.x, &a.columns.z);
        if !a.columns.y_zero {
            return pass_scalar::<MAPPED>(a, c0, c1, hit, 0); // see `dy` below
        }
        let base = a.pos as *const f64;
        let rows = |idx: &[u32; 4]| rows4(base, idx.map(|i| i as usize));
        let mut nh = 0usize;
        let mut k = c0;
        while k + 4 <= c1 {
            let ii = (a.pair_i.add(k) as *const [u32; 4]).read_unaligned();
            let jj = (a.pair_j.add(k) as *const [u32; 4]).read_unaligned();
            let [xi, yi, zi, ri] = rows(&ii);
            let [xj, yj, zj, rj] = rows(&jj);
            let img = _mm_cvtepu8_epi32(_mm_cvtsi32_si128(
                (a.image.add(k) as *const i32).read_unaligned(),
            ));
            let shx = _mm256_i32gather_pd::<8>(tx.as_ptr(), img);
            let shz = _mm256_i32gather_pd::<8>(tz.as_ptr(), img);
            let dx = _mm256_sub_pd(_mm256_sub_pd(xi, xj), shx);
            // every image shift has y = +0.0 (`ShiftColumns::y_zero`, checked above)
            let dy = _mm256_sub_pd(yi, yj);
            let dz = _mm256_sub_pd(_mm256_sub_pd(zi, zj), shz);
            let rsq = _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)),
                _mm256_mul_pd(dz, dz),
            );
            let rs = _mm256_add_pd(ri, rj);
            let m =
                _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(rsq, _mm256_mul_pd(rs, rs))) as u32;
            let lanes = _mm_loadu_si128(PACK4[m as usize].as_ptr() as *const __m128i);
            let ks = if MAPPED {
                // the map's entries of the touching lanes, packed (`lanes` holds lane numbers)
                let mk = _mm_loadu_si128(a.map.add(k) as *const __m128i);
                _mm_castps_si128(_mm_permutevar_ps(_mm_castsi128_ps(mk), lanes))
            } else {
                _mm_add_epi32(_mm_set1_epi32(k as i32), lanes)
            };
            _mm_storeu_si128(hit.as_mut_ptr().add(nh) as *mut __m128i, ks);
            nh += m.count_ones() as usize;
            // live flags, one byte per pair: bit l of m to bit 8l
            let now = (m.wrapping_mul(0x0020_4081)) & 0x0101_0101;
            let lp = a.live.add(k) as *mut u32;
            let was = lp.read_unaligned();
            lp.write_unaligned(now);
            let stopped = was & !now;
            if stopped != 0 {
                for b in 0..4 {
                    if (stopped >> (8 * b)) & 1 != 0 {
                        *a.shear.add(a.listed::<MAPPED>(k + b)) = [0.0; 3];
                    }
                }
            }
            if !a.touch.is_null() {
                (a.touch.add(k) as *mut u32).write_unaligned(now);
            }
            k += 4;
        }
        pass_scalar::<MAPPED>(a, k, c1, hit, nh)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::support::rng::Rng;

    /// `np` random pairs of `n` random spheres in a cube of side `side`, with the chute's nine
    /// image shifts (y = 0).
    struct Fixture {
        pos: Vec<Pos>,
        pair_i: Vec<u32>,
        pair_j: Vec<u32>,
        image: Vec<u8>,
        shift: [V3; 9],
    }

    fn fixture(rng: &mut Rng, n: usize, np: usize, side: f64) -> Fixture {
        let pos = (0..n)
            .map(|_| Pos {
                x: [
                    rng.range(0.0, side),
                    rng.range(0.0, side),
                    rng.range(0.0, side),
                ],
                r: rng.range(0.4, 0.7),
            })
            .collect();
        let mut shift = [[0.0; 3]; 9];
        for (c, s) in shift.iter_mut().enumerate() {
            *s = [(c / 3) as f64 - 1.0, 0.0, (c % 3) as f64 - 1.0];
        }
        Fixture {
            pos,
            pair_i: (0..np).map(|_| rng.below(n) as u32).collect(),
            pair_j: (0..np).map(|_| rng.below(n) as u32).collect(),
            image: (0..np).map(|_| rng.below(9) as u8).collect(),
            shift,
        }
    }

    impl Fixture {
        /// The arrays of the fixture, with these flags, springs, touch flags and map.
        fn arrays<'a>(
            &'a self,
            columns: &'a ShiftColumns,
            live: &mut [u8],
            shear: &mut [V3],
            touch: *mut bool,
            map: *const u32,
        ) -> PairArrays<'a> {
            PairArrays {
                pair_i: self.pair_i.as_ptr(),
                pair_j: self.pair_j.as_ptr(),
                image: self.image.as_ptr(),
                shift: &self.shift,
                columns,
                pos: self.pos.as_ptr(),
                live: live.as_mut_ptr(),
                shear: shear.as_mut_ptr(),
                touch,
                map,
            }
        }
    }

    /// The hits of every pair of `a` (`np` of them), tested in batches of uneven length, so
    /// that the vector passes also run their scalar tails.
    ///
    /// # Safety
    /// `a` holds `np` pairs of in-range spheres (and, with a map, `np` entries below the
    /// springs' length).
    unsafe fn hits_in_batches(a: &PairArrays, np: usize, kind: PassKind) -> Vec<u32> {
        let mut hits = Vec::new();
        let mut c0 = 0;
        for len in [5usize, 128, 77, 8, 300, 1, 481] {
            let c1 = (c0 + len).min(np);
            let mut hit = vec![0u32; c1 - c0];
            // SAFETY: the caller's contract, and c1 <= np.
            let nh = unsafe { pass(a, c0, c1, &mut hit, kind) };
            hits.extend_from_slice(&hit[..nh]);
            c0 = c1;
        }
        assert_eq!(c0, np, "the batches cover every pair");
        hits
    }

    /// Random pairs (some at NaN positions, some whose springs must be cleared): each vector
    /// pass this CPU has gives the scalar pass's hits, flags and springs.
    #[test]
    fn vector_and_scalar_passes_agree() {
        let mut rng = Rng::new(3);
        let np = 1000;
        let mut f = fixture(&mut rng, 300, np, 2.5);
        f.pos[17].x[1] = f64::NAN;
        let columns = ShiftColumns::of(&f.shift);
        let live0: Vec<u8> = (0..np).map(|_| rng.below(2) as u8).collect();
        let shear0: Vec<V3> = (0..np).map(|k| [k as f64, 1.0, 2.0]).collect();
        let run = |kind: PassKind| {
            let mut live = live0.clone();
            let mut shear = shear0.clone();
            let mut touch = vec![false; np];
            let a = f.arrays(
                &columns,
                &mut live,
                &mut shear,
                touch.as_mut_ptr(),
                std::ptr::null(),
            );
            // SAFETY: the fixture holds np pairs of in-range spheres.
            let hits = unsafe { hits_in_batches(&a, np, kind) };
            (hits, live, shear, touch)
        };
        let s = run(PassKind::Scalar);
        assert!(s.0.len() > 50 && s.0.len() < 900, "{} touching", s.0.len());
        assert!(
            s.2.iter().zip(&shear0).any(|(a, b)| a != b),
            "no spring cleared"
        );
        for kind in available() {
            let v = run(kind);
            assert_eq!(s.0, v.0, "{kind:?}");
            assert_eq!(s.1, v.1, "{kind:?}");
            assert_eq!(s.2, v.2, "{kind:?}");
            assert_eq!(s.3, v.3, "{kind:?}");
        }
    }

    /// With a map (the near pairs' own arrays), every pass gives the list's indices of the
    /// touching pairs, keeps the arrays' own flags and clears the list's springs: what the
    /// scalar pass over the same arrays gives, translated through the map.
    #[test]
    fn mapped_passes_name_the_lists_pairs() {
        let mut rng = Rng::new(8);
        let np = 900;
        let map: Vec<u32> = (0..np as u32).filter(|_| rng.below(5) < 3).collect();
        let m = map.len();
        let f = fixture(&mut rng, 200, m, 2.0);
        let columns = ShiftColumns::of(&f.shift);
        let live0: Vec<u8> = (0..m).map(|_| rng.below(2) as u8).collect();
        let shear0: Vec<V3> = (0..np).map(|k| [k as f64 + 1.0, 1.0, 2.0]).collect();
        let run = |kind: PassKind, mapped: bool| {
            let mut live = live0.clone();
            let mut shear = shear0.clone();
            let null = std::ptr::null_mut();
            let hits = if mapped {
                let a = f.arrays(&columns, &mut live, &mut shear, null, map.as_ptr());
                // SAFETY: m pairs of in-range spheres, and the map's m entries below np.
                unsafe { hits_in_batches(&a, m, kind) }
            } else {
                // the arrays' own springs, put back at the list's indices afterwards
                let mut own: Vec<V3> = map.iter().map(|&k| shear0[k as usize]).collect();
                let a = f.arrays(&columns, &mut live, &mut own, null, std::ptr::null());
                // SAFETY: m pairs of in-range spheres.
                let hits = unsafe { hits_in_batches(&a, m, kind) };
                for (&k, s) in map.iter().zip(&own) {
                    shear[k as usize] = *s;
                }
                hits.iter().map(|&h| map[h as usize]).collect()
            };
            (hits, live, shear)
        };
        let want = run(PassKind::Scalar, false);
        assert!(
            want.0.len() > 30 && want.0.len() < m - 30,
            "{} touching",
            want.0.len()
        );
        assert!(
            want.2.iter().zip(&shear0).any(|(a, b)| a != b),
            "no spring cleared"
        );
        for kind in available() {
            assert_eq!(run(kind, true), want, "{kind:?}");
        }
    }
}
