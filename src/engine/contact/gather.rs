//! The gather of the contact loop ([`crate::engine::contact::kernel`]): the inputs of the
//! touching pairs of a batch copied into the law's lanes ([`LaneBuf`]), one lane per pair in pair
//! order.
//!
//! A lane holds x_i − x_j − shift, both radii, both spheres' velocities and angular velocities,
//! the pair's damping c_n and c_t, and its tangential spring. The scalar gather copies them one
//! value at a time. With AVX2 four pairs go at once: each sphere's `Pos` row and two
//! overlapping 32-byte rows of its `Kin` are loaded whole and transposed, and the species of the
//! four pairs index the damping table by one gather each. Every value is copied, and the
//! separation is computed with the same two subtractions, so both gathers fill the lanes with
//! the same bits. Written by hand: the compiler does not vectorise a gather of structs.

use crate::engine::contact::lanes::{LaneBuf, LANES};
use crate::engine::contact::law::DampingTable;
use crate::engine::neighbor::ShiftColumns;
use crate::engine::state::{Kin, Pos};
use crate::support::vec3::{self, V3};

/// The arrays the gather reads.
#[derive(Clone, Copy)]
pub(crate) struct Sources<'a> {
    pub pair_i: *const u32,
    pub pair_j: *const u32,
    /// Image code of each pair (index into `shift`).
    pub image: *const u8,
    pub shift: &'a [V3; 9],
    /// `shift` by component (the vector gather's).
    pub columns: &'a ShiftColumns,
    pub pos: *const Pos,
    pub kin: *const Kin,
    pub shear: *const V3,
    pub damping: &'a DampingTable,
}

/// Fill lanes `0..hit.len()` of `b` with the inputs of pairs `hit` (at most `LANES`), with AVX2
/// when `vector` (the CPU has it and vector code is on).
///
/// # Safety
/// Every pair of `hit` and every sphere it names lie in the arrays of `s`; every sphere's species
/// is below the damping table's `n_species`; `vector` only where the CPU has AVX2.
#[inline(always)]
pub(crate) unsafe fn gather(s: &Sources, hit: &[u32], b: &mut LaneBuf, vector: bool) {
    // SAFETY: the caller upholds this function's `# Safety` contract.
    unsafe {
        let mut l = 0;
        #[cfg(target_arch = "x86_64")]
        if vector {
            l = gather_avx2(s, hit, b);
        }
        #[cfg(not(target_arch = "x86_64"))]
        let _ = vector;
        while l < hit.len() {
            gather_one(s, *hit.get_unchecked(l) as usize, b, l);
            l += 1;
        }
    }
}

/// Lane `l` of `b` from pair `k`, one value at a time.
///
/// # Safety
/// As for [`gather`], for pair k; l < `LANES`.
#[inline(always)]
unsafe fn gather_one(s: &Sources, k: usize, b: &mut LaneBuf, l: usize) {
    // SAFETY: the caller upholds this function's `# Safety` contract.
    unsafe {
        let i = *s.pair_i.add(k) as usize;
        let j = *s.pair_j.add(k) as usize;
        let (pi, pj) = (&*s.pos.add(i), &*s.pos.add(j));
        let shift = *s.shift.get_unchecked(*s.image.add(k) as usize);
        let del = vec3::sub(vec3::sub(pi.x, pj.x), shift);
        let (ki, kj) = (&*s.kin.add(i), &*s.kin.add(j));
        let pidx = ki.sp as usize * s.damping.n_species + kj.sp as usize;
        let sh = *s.shear.add(k);
        *b.dx.get_unchecked_mut(l) = del[0];
        *b.dy.get_unchecked_mut(l) = del[1];
        *b.dz.get_unchecked_mut(l) = del[2];
        *b.ri.get_unchecked_mut(l) = pi.r;
        *b.rj.get_unchecked_mut(l) = pj.r;
        *b.vix.get_unchecked_mut(l) = ki.v[0];
        *b.viy.get_unchecked_mut(l) = ki.v[1];
        *b.viz.get_unchecked_mut(l) = ki.v[2];
        *b.vjx.get_unchecked_mut(l) = kj.v[0];
        *b.vjy.get_unchecked_mut(l) = kj.v[1];
        *b.vjz.get_unchecked_mut(l) = kj.v[2];
        *b.wix.get_unchecked_mut(l) = ki.w[0];
        *b.wiy.get_unchecked_mut(l) = ki.w[1];
        *b.wiz.get_unchecked_mut(l) = ki.w[2];
        *b.wjx.get_unchecked_mut(l) = kj.w[0];
        *b.wjy.get_unchecked_mut(l) = kj.w[1];
        *b.wjz.get_unchecked_mut(l) = kj.w[2];
        *b.cn.get_unchecked_mut(l) = s.damping.cn[pidx];
        *b.ct.get_unchecked_mut(l) = s.damping.ct[pidx];
        *b.sx.get_unchecked_mut(l) = sh[0];
        *b.sy.get_unchecked_mut(l) = sh[1];
        *b.sz.get_unchecked_mut(l) = sh[2];
    }
}

/// `f64`s from the start of a `Kin` to its angular velocity, and to its species word: the two
/// overlapping rows (v, w_x) and (w, species | frozen) cover it without reading past its end.
const KIN_F64: usize = std::mem::size_of::<Kin>() / 8;
const KIN_W: usize = std::mem::offset_of!(Kin, w) / 8;
const _: () = assert!(KIN_F64 == 7 && KIN_W == 3 && std::mem::offset_of!(Kin, sp) == 48);

/// The lanes of whole groups of four pairs of `hit`; returns how many it filled (a multiple of
/// four; the rest go to [`gather_one`]).
///
/// # Safety
/// As for [`gather`], on a CPU with AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn gather_avx2(s: &Sources, hit: &[u32], b: &mut LaneBuf) -> usize {
    use crate::support::simd::{rows4, rows4_at, transpose4};
    use std::arch::x86_64::*;
    // SAFETY: the caller upholds this function's `# Safety` contract; the rows read lie inside
    // the `Pos` and `Kin` entries named (see `KIN_F64`), the shear rows are read by a masked load
    // of three lanes, and the lanes written are below `hit.len()` ≤ LANES.
    unsafe {
        let ns = s.damping.n_species;
        assert!(s.damping.cn.len() >= ns * ns && s.damping.ct.len() >= ns * ns);
        debug_assert_eq!(*s.columns, ShiftColumns::of(s.shift));
        let (tx, tz) = (&s.columns.x, &s.columns.z);
        if !s.columns.y_zero {
            return 0; // all to `gather_one`; see `dy` below
        }
        let (pos, kin) = (s.pos as *const f64, s.kin as *const f64);
        let three = _mm256_set_epi64x(0, -1, -1, -1);
        let low32 = _mm256_set1_epi64x(u32::MAX as i64);
        let (nsv, last) = (
            _mm256_set1_epi64x(ns as i64),
            _mm256_set1_epi64x((ns * ns) as i64 - 1),
        );
        let mut l = 0;
        while l + 4 <= hit.len() {
            let k = [0, 1, 2, 3].map(|q| *hit.get_unchecked(l + q) as usize);
            let i = k.map(|k| *s.pair_i.add(k) as usize);
            let j = k.map(|k| *s.pair_j.add(k) as usize);
            let [xi, yi, zi, ri] = rows4(pos, i);
            let [xj, yj, zj, rj] = rows4(pos, j);
            let img = _mm_set_epi32(
                *s.image.add(k[3]) as i32,
                *s.image.add(k[2]) as i32,
                *s.image.add(k[1]) as i32,
                *s.image.add(k[0]) as i32,
            );
            let shx = _mm256_i32gather_pd::<8>(tx.as_ptr(), img);
            let shz = _mm256_i32gather_pd::<8>(tz.as_ptr(), img);
            let put =
                |dst: &mut [f64; LANES], v: __m256d| _mm256_storeu_pd(dst.as_mut_ptr().add(l), v);
            put(&mut b.dx, _mm256_sub_pd(_mm256_sub_pd(xi, xj), shx));
            // periodic in x and z only: the shift's y is +0.0 (checked above), and
            // d − (+0.0) is d bit for bit
            put(&mut b.dy, _mm256_sub_pd(yi, yj));
            put(&mut b.dz, _mm256_sub_pd(_mm256_sub_pd(zi, zj), shz));
            put(&mut b.ri, ri);
            put(&mut b.rj, rj);
            let [vix, viy, viz, _] = rows4_at(i.map(|i| kin.add(KIN_F64 * i)));
            let [wix, wiy, wiz, spi] = rows4_at(i.map(|i| kin.add(KIN_F64 * i + KIN_W)));
            let [vjx, vjy, vjz, _] = rows4_at(j.map(|j| kin.add(KIN_F64 * j)));
            let [wjx, wjy, wjz, spj] = rows4_at(j.map(|j| kin.add(KIN_F64 * j + KIN_W)));
            put(&mut b.vix, vix);
            put(&mut b.viy, viy);
            put(&mut b.viz, viz);
            put(&mut b.vjx, vjx);
            put(&mut b.vjy, vjy);
            put(&mut b.vjz, vjz);
            put(&mut b.wix, wix);
            put(&mut b.wiy, wiy);
            put(&mut b.wiz, wiz);
            put(&mut b.wjx, wjx);
            put(&mut b.wjy, wjy);
            put(&mut b.wjz, wjz);
            // species in the low 32 bits of the last word, `frozen` in the high 32
            let spj = _mm256_and_si256(_mm256_castpd_si256(spj), low32);
            let pidx = _mm256_add_epi64(_mm256_mul_epu32(_mm256_castpd_si256(spi), nsv), spj);
            if _mm256_movemask_pd(_mm256_castsi256_pd(_mm256_cmpgt_epi64(pidx, last))) != 0 {
                panic!("a sphere's species is outside the damping table");
            }
            put(
                &mut b.cn,
                _mm256_i64gather_pd::<8>(s.damping.cn.as_ptr(), pidx),
            );
            put(
                &mut b.ct,
                _mm256_i64gather_pd::<8>(s.damping.ct.as_ptr(), pidx),
            );
            let sh = k.map(|k| _mm256_maskload_pd(s.shear.add(k) as *const f64, three));
            let [sx, sy, sz, _] = transpose4(sh);
            put(&mut b.sx, sx);
            put(&mut b.sy, sy);
            put(&mut b.sz, sz);
            l += 4;
        }
        l
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both gathers fill the lanes with the same bits, for pairs of three species, all nine image
    /// codes and springs of every sign, in any lane count (whole groups of four and a tail).
    #[test]
    fn vector_and_scalar_gathers_fill_the_same_lanes() {
        let n = 40;
        let mut r = 0x9e37_79b9_7f4a_7c15u64;
        let mut rnd = || {
            r ^= r << 13;
            r ^= r >> 7;
            r ^= r << 17;
            (r >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let pos: Vec<Pos> = (0..n)
            .map(|_| Pos {
                x: [rnd() * 20.0, rnd() * 20.0, rnd() * 20.0],
                r: 0.5 + rnd() * 0.1,
            })
            .collect();
        let kin: Vec<Kin> = (0..n)
            .map(|q| Kin {
                v: [rnd(), rnd(), rnd()],
                w: [rnd(), rnd(), rnd()],
                sp: (q % 3) as u32,
                frozen: (q % 5 == 0) as u32,
            })
            .collect();
        let np = 61;
        let pair_i: Vec<u32> = (0..np).map(|k| (k * 7 % n) as u32).collect();
        let pair_j: Vec<u32> = (0..np).map(|k| ((k * 11 + 3) % n) as u32).collect();
        let image: Vec<u8> = (0..np).map(|k| (k % 9) as u8).collect();
        let shear: Vec<V3> = (0..np).map(|_| [rnd(), rnd(), rnd()]).collect();
        let shift: [V3; 9] = std::array::from_fn(|c| [c as f64 - 4.0, 0.0, 2.0 * c as f64]);
        let damping = DampingTable {
            n_species: 3,
            cn: (0..9).map(|q| 1.0 + q as f64).collect(),
            ct: (0..9).map(|q| 0.5 + q as f64).collect(),
            cn_wall: vec![0.0; 3],
            ct_wall: vec![0.0; 3],
            min_contact_time: 1.0,
            description: String::new(),
        };
        let s = Sources {
            pair_i: pair_i.as_ptr(),
            pair_j: pair_j.as_ptr(),
            image: image.as_ptr(),
            shift: &shift,
            columns: &ShiftColumns::of(&shift),
            pos: pos.as_ptr(),
            kin: kin.as_ptr(),
            shear: shear.as_ptr(),
            damping: &damping,
        };
        let vector = crate::support::simd::avx2_allowed();
        for m in [1, 4, 7, 33, LANES] {
            let hit: Vec<u32> = (0..m as u32).map(|q| (q * 5 + 1) % np as u32).collect();
            let (mut a, mut b) = (LaneBuf::new_boxed(), LaneBuf::new_boxed());
            // SAFETY: every pair and sphere index is in range; species < 3; AVX2 checked
            unsafe {
                gather(&s, &hit, &mut a, false);
                gather(&s, &hit, &mut b, vector);
            }
            let lanes = |x: &LaneBuf| {
                let cols = [
                    &x.dx, &x.dy, &x.dz, &x.ri, &x.rj, &x.vix, &x.viy, &x.viz, &x.vjx, &x.vjy,
                    &x.vjz, &x.wix, &x.wiy, &x.wiz, &x.wjx, &x.wjy, &x.wjz, &x.cn, &x.ct, &x.sx,
                    &x.sy, &x.sz,
                ];
                cols.map(|c| c[..m].iter().map(|v| v.to_bits()).collect::<Vec<_>>())
            };
            assert_eq!(lanes(&a), lanes(&b), "{m} lanes");
            // and the scalar lanes are the pairs' own values
            let k = hit[m - 1] as usize;
            let (i, j) = (pair_i[k] as usize, pair_j[k] as usize);
            let want = vec3::sub(vec3::sub(pos[i].x, pos[j].x), shift[image[k] as usize]);
            assert_eq!([a.dx[m - 1], a.dy[m - 1], a.dz[m - 1]], want);
            assert_eq!(
                a.cn[m - 1],
                damping.cn[kin[i].sp as usize * 3 + kin[j].sp as usize]
            );
            assert_eq!(a.wjz[m - 1], kin[j].w[2]);
        }
        // a shift table with y components (not a chute's) takes the scalar gather, alike
        let tilted: [V3; 9] = std::array::from_fn(|c| [c as f64, 0.5, -(c as f64)]);
        let s2 = Sources {
            shift: &tilted,
            columns: &ShiftColumns::of(&tilted),
            ..s
        };
        let hit: Vec<u32> = (0..LANES as u32).map(|q| q % np as u32).collect();
        let (mut a, mut b) = (LaneBuf::new_boxed(), LaneBuf::new_boxed());
        // SAFETY: as above
        unsafe {
            gather(&s2, &hit, &mut a, false);
            gather(&s2, &hit, &mut b, vector);
        }
        assert_eq!(a.dy.map(f64::to_bits), b.dy.map(f64::to_bits));
        assert_eq!(
            a.dy[3],
            pos[pair_i[3] as usize].x[1] - pos[pair_j[3] as usize].x[1] - 0.5
        );
    }
}
