//! The sphere–sphere force loop over the half Verlet list, serial or split into index blocks, with
//! the same bits either way.
//!
//! Serial: rows i = 0..n in order; for each listed pair (i, j > i) the force is added to sphere i
//! and subtracted from sphere j. So every sphere receives first the pairs where it is the second
//! partner (in pair order), then its own row.
//!
//! Blocked (T threads): the spheres are cut into T contiguous index blocks.
//! - Phase 1: each block evaluates the *cross* pairs whose second sphere j is in the block and
//!   whose first sphere is in an earlier block (walking j's transposed list, in pair order), adding
//!   only to j, with the spring read but not written.
//! - Phase 2: each block runs the serial loop over its own rows, adding to j only when j is in the
//!   block, and writes every spring of its rows.
//!
//! Each sphere thus sees exactly the serial sequence of operations, and a cross pair is evaluated
//! twice from the same inputs (identical bits). Springs are read in phase 1 and written only in
//! phase 2, after a barrier; force slots of a block are written only by that block.

use crate::contact::law::{l3_pair, DampingTable, LawParams};
use crate::neighbor::NeighborList;
use crate::state::{Kin, Pos};
use crate::vec3::{self, V3};
use rayon::prelude::*;

/// Where the per-pair forces go when they are kept (stresses, contact records).
pub struct PairStore<'a> {
    pub touch: &'a mut [bool],
    pub force: &'a mut [V3],
    pub w: &'a mut [V3],
}

/// Inputs of the loop.
pub struct Inputs<'a> {
    pub law: LawParams,
    pub damping: &'a DampingTable,
    pub nl: &'a NeighborList,
    pub pos: &'a [Pos],
    pub kin: &'a [Kin],
    pub dt: f64,
    pub update: bool,
}

#[derive(Clone, Copy)]
struct Ptrs {
    f: *mut V3,
    t: *mut V3,
    shear: *mut V3,
    touch: *mut bool,
    pf: *mut V3,
    pw: *mut V3,
    store: bool,
}
// SAFETY: see the module documentation: blocks write disjoint slots in each phase.
unsafe impl Send for Ptrs {}
unsafe impl Sync for Ptrs {}

/// The force of listed pair k (i < j) if the spheres touch: (force on i, n × F_t, overlap ratio).
/// `shear` is updated in place.
#[inline(always)]
fn pair(inp: &Inputs, i: usize, j: usize, im: u8, shear: &mut V3) -> Option<(V3, V3, f64)> {
    // SAFETY of the callers' unchecked indexing: i, j < n (checked list).
    let (pi, pj) = unsafe { (inp.pos.get_unchecked(i), inp.pos.get_unchecked(j)) };
    let del = vec3::sub(vec3::sub(pi.x, pj.x), inp.nl.shift_table[im as usize]);
    let rsq = vec3::norm2(del);
    let radsum = pi.r + pj.r;
    if rsq >= radsum * radsum {
        return None;
    }
    let (vi, vj) = unsafe { (inp.kin.get_unchecked(i), inp.kin.get_unchecked(j)) };
    let pidx = vi.sp as usize * inp.damping.n_species + vj.sp as usize;
    let vr = vec3::sub(vi.v, vj.v);
    let wsum = vec3::add(vec3::scale(vi.w, pi.r), vec3::scale(vj.w, pj.r));
    let (ff, ww, overlap) = l3_pair(
        &inp.law,
        inp.damping.cn[pidx],
        inp.damping.ct[pidx],
        del,
        rsq,
        radsum,
        vr,
        wsum,
        shear,
        inp.dt,
        inp.update,
    );
    Some((ff, ww, overlap / (2.0 * pi.r.min(pj.r))))
}

/// Run the loop over rows `lo..hi`, adding to partners j only when `j < jmax`.
///
/// # Safety
/// The pointers must be valid for the list's spheres and pairs, and no other thread may touch the
/// force slots of spheres in `lo..jmax` or the springs and stores of the pairs of rows `lo..hi`.
unsafe fn rows(inp: &Inputs, p: Ptrs, lo: usize, hi: usize, jmax: usize) -> f64 {
    let nl = inp.nl;
    let mut max_ratio: f64 = 0.0;
    for i in lo..hi {
        let ri = inp.pos.get_unchecked(i).r;
        let mut fi = *p.f.add(i);
        let mut ti = *p.t.add(i);
        for k in nl.row_start[i] as usize..nl.row_start[i + 1] as usize {
            let j = *nl.pair_j.get_unchecked(k) as usize;
            let sh = &mut *p.shear.add(k);
            match pair(inp, i, j, *nl.image.get_unchecked(k), sh) {
                None => {
                    if *sh != [0.0; 3] {
                        *sh = [0.0; 3];
                    }
                    if p.store {
                        *p.touch.add(k) = false;
                    }
                }
                Some((ff, ww, ratio)) => {
                    fi = vec3::add(fi, ff);
                    ti = vec3::sub(ti, vec3::scale(ww, ri));
                    if j < jmax {
                        let rj = inp.pos.get_unchecked(j).r;
                        let fj = &mut *p.f.add(j);
                        *fj = vec3::sub(*fj, ff);
                        let tj = &mut *p.t.add(j);
                        *tj = vec3::sub(*tj, vec3::scale(ww, rj));
                    }
                    if p.store {
                        *p.touch.add(k) = true;
                        *p.pf.add(k) = ff;
                        *p.pw.add(k) = ww;
                    }
                    max_ratio = max_ratio.max(ratio);
                }
            }
        }
        *p.f.add(i) = fi;
        *p.t.add(i) = ti;
    }
    max_ratio
}

/// Phase 1 for block `lo..hi`: the cross pairs (first sphere before `lo`) of its spheres, in pair
/// order, added to their second sphere only; springs are read, not written.
///
/// # Safety
/// As for [`rows`], for the force slots of `lo..hi`; the springs must not be written concurrently.
unsafe fn cross(inp: &Inputs, p: Ptrs, lo: usize, hi: usize) {
    let nl = inp.nl;
    for j in lo..hi {
        let rj = inp.pos.get_unchecked(j).r;
        let mut fj = *p.f.add(j);
        let mut tj = *p.t.add(j);
        for &k in &nl.trans_pair[nl.trans_start[j] as usize..nl.trans_start[j + 1] as usize] {
            let k = k as usize;
            let i = *nl.pair_i.get_unchecked(k) as usize;
            if i >= lo {
                break; // the rest of j's pairs come from its own block, in pair order
            }
            let mut sh = *p.shear.add(k);
            if let Some((ff, ww, _)) = pair(inp, i, j, *nl.image.get_unchecked(k), &mut sh) {
                fj = vec3::sub(fj, ff);
                tj = vec3::sub(tj, vec3::scale(ww, rj));
            }
        }
        *p.f.add(j) = fj;
        *p.t.add(j) = tj;
    }
}

/// Add every pair's force and torque to `f` and `t` (which hold zeros, or earlier terms), update
/// the springs `shear`, keep per-pair forces in `store`; returns the largest overlap over the
/// smaller diameter. With `blocks` = 1 this is the serial loop.
pub fn accumulate(
    inp: &Inputs,
    f: &mut [V3],
    t: &mut [V3],
    shear: &mut [V3],
    store: Option<PairStore>,
    blocks: usize,
) -> f64 {
    let n = inp.pos.len();
    let nl = inp.nl;
    assert!(inp.kin.len() == n && f.len() == n && t.len() == n);
    assert!(nl.row_start.len() == n + 1 && shear.len() == nl.n_pairs());
    assert!(nl.trans_start.len() == n + 1 && nl.pair_i.len() == nl.n_pairs());
    let (touch, pf, pw, has_store) = match store {
        Some(s) => {
            assert!(
                s.touch.len() == nl.n_pairs()
                    && s.force.len() == nl.n_pairs()
                    && s.w.len() == nl.n_pairs()
            );
            (
                s.touch.as_mut_ptr(),
                s.force.as_mut_ptr(),
                s.w.as_mut_ptr(),
                true,
            )
        }
        None => (
            std::ptr::null_mut(),
            std::ptr::null_mut(),
            std::ptr::null_mut(),
            false,
        ),
    };
    let p = Ptrs {
        f: f.as_mut_ptr(),
        t: t.as_mut_ptr(),
        shear: shear.as_mut_ptr(),
        touch,
        pf,
        pw,
        store: has_store,
    };
    let blocks = blocks.clamp(1, n.max(1));
    if blocks == 1 {
        // SAFETY: one thread owns everything.
        return unsafe { rows(inp, p, 0, n, n) };
    }
    let bounds: Vec<usize> = (0..=blocks).map(|b| b * n / blocks).collect();
    // SAFETY: phase 1 block b writes only the force slots of its spheres and reads springs;
    // phase 2 block b writes the force slots of its spheres and the springs/stores of its rows.
    (0..blocks).into_par_iter().for_each(|b| unsafe {
        cross(inp, p, bounds[b], bounds[b + 1]);
    });
    (0..blocks)
        .into_par_iter()
        .map(|b| unsafe { rows(inp, p, bounds[b], bounds[b + 1], bounds[b + 1]) })
        .reduce(|| 0.0, f64::max)
}
