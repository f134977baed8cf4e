//! The sphere–sphere force loop over the half Verlet list, serial or split into index blocks, with
//! the same bits either way.
//!
//! Serial: rows i = 0..n in order; for each listed pair (i, j > i) the force is added to sphere i
//! and subtracted from sphere j. So every sphere receives first the pairs where it is the second
//! partner (in pair order), then its own row.
//!
//! The pairs are done in batches of [`BATCH`] consecutive pairs (across rows), in two passes: a
//! branch-free distance test that packs the indices of the touching pairs, then the contact law
//! over those only. So the loop does
//! not pay a mispredicted branch for every pair, and it reads the springs (`shear`) of touching
//! pairs only: `live[k]` says whether pair k's spring may be non-zero, and a pair that stops
//! touching has its spring cleared through it.
//!
//! In fused steps the distance pass may run over the near pairs only
//! ([`crate::engine::contact::near`]: the pairs whose gap at the build the list may have closed
//! since), from their own arrays, naming the list's pairs in the touching set; the law and the
//! sums read the list as always. The pairs left out cannot touch, so the sums are the same.
//!
//! Blocked (T threads): the spheres are cut into T contiguous index blocks with about equal
//! numbers of pairs.
//! - Phase 1: each block evaluates the *cross* pairs whose second sphere j is in the block and
//!   whose first sphere is in an earlier block (walking j's transposed list, in pair order), adding
//!   only to j, with the spring read but not written.
//! - Phase 2: each block runs the serial loop over its own rows, adding to j only when j is in the
//!   block, and writes every spring of its rows.
//!
//! Each sphere thus sees exactly the serial sequence of operations, and a cross pair is evaluated
//! twice from the same inputs (identical bits). Springs of cross pairs are read in phase 1 and
//! written only in phase 2 once every later block has signalled that its phase 1 is done (a
//! block's rows that name no later block run before that wait, [`BlockPlan`]); force slots of a
//! block are written only by that block.

use crate::engine::contact::gather;
use crate::engine::contact::lanes::{self, Isa, LaneBuf, LANES};
use crate::engine::contact::law::{l3_pair, DampingTable, LawParams};
use crate::engine::contact::near::NearList;
use crate::engine::contact::touch::{self, PairArrays};
use crate::engine::neighbor::NeighborList;
use crate::engine::state::{Kin, Pos};
use crate::support::team::Team;
use crate::support::vec3::{self, V3};
use rayon::prelude::*;
use std::marker::PhantomData;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// Pairs per batch of the two-pass loop.
const BATCH: usize = 128;

/// Where the per-pair forces go when they are kept (stresses, contact records).
pub struct PairStore<'a> {
    pub touch: &'a mut [bool],
    pub force: &'a mut [V3],
    pub w: &'a mut [V3],
}

/// A read-only view of a particle array, by raw pointer: in the fused step the body updates
/// write, in place, entries that the loop has finished reading ([`crate::engine::fused`]), so no shared
/// reference may claim the whole array unchanged.
pub struct View<'a, T> {
    ptr: *const T,
    len: usize,
    _borrow: PhantomData<&'a [T]>,
}

impl<T> Clone for View<'_, T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for View<'_, T> {}
// SAFETY: a view only reads `T`s, as a `&[T]` would, so it may cross threads when `&T` may
// (`T: Sync`); its users see to it that no entry is read while it is written.
unsafe impl<T: Sync> Send for View<'_, T> {}
// SAFETY: as for `Send`: shared access is reads of `T: Sync` only.
unsafe impl<T: Sync> Sync for View<'_, T> {}

impl<'a, T> View<'a, T> {
    /// A view of a slice, borrowing it for `'a`.
    pub fn new(s: &'a [T]) -> View<'a, T> {
        View {
            ptr: s.as_ptr(),
            len: s.len(),
            _borrow: PhantomData,
        }
    }

    /// A view of `len` entries at `ptr`.
    ///
    /// # Safety
    /// `ptr` must point to `len` initialised entries that stay allocated for `'a`.
    pub unsafe fn from_raw(ptr: *const T, len: usize) -> View<'a, T> {
        View {
            ptr,
            len,
            _borrow: PhantomData,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn as_ptr(&self) -> *const T {
        self.ptr
    }

    /// # Safety
    /// i < len, and entry i is not being written.
    #[inline(always)]
    pub unsafe fn get_unchecked(&self, i: usize) -> &'a T {
        // SAFETY: i < len (the caller's contract), and the entries live for 'a (construction).
        unsafe { &*self.ptr.add(i) }
    }
}

/// Inputs of the loop.
pub struct Inputs<'a> {
    pub law: LawParams,
    pub damping: &'a DampingTable,
    pub nl: &'a NeighborList,
    /// The near pairs of `nl` ([`crate::engine::contact::near`]), or None for every pair. With
    /// them, `Outputs::live` holds the near pairs' flags and no per-pair forces are stored.
    pub near: Option<&'a NearList>,
    pub pos: View<'a, Pos>,
    pub kin: View<'a, Kin>,
    pub dt: f64,
    pub update: bool,
    /// Overlaps above this fraction of the smaller diameter are reported (`run.max_overlap`).
    pub overlap_limit: f64,
}

/// The mutable per-sphere and per-pair arrays of the loop.
pub struct Outputs<'a> {
    /// Force on each sphere [mg] (holds zeros or earlier terms on entry).
    pub f: &'a mut [V3],
    /// Torque on each sphere about its centre [mg d].
    pub t: &'a mut [V3],
    /// Tangential spring of each pair [d].
    pub shear: &'a mut [V3],
    /// Non-zero where the spring of the pair may be non-zero.
    pub live: &'a mut [u8],
    pub store: Option<PairStore<'a>>,
}

/// What happens to a sphere once its force and torque of the step are final: nothing for a plain
/// force evaluation, or the plate contact and (at the last sphere of a body) the body's time step
/// for the fused step ([`crate::engine::solver`]). In the serial loop sphere i is final at the end of row
/// i (no later row names it); in a block, likewise, since its cross pairs came in phase 1.
pub trait Finish: Sync {
    /// Per-block accumulator (largest displacement, first bad sphere, ...).
    type Acc: Send;
    /// The accumulator of the block that starts at sphere `lo`.
    fn begin(&self, lo: usize) -> Self::Acc;
    /// Sphere i is final; `f` and `t` are the loop's force and torque accumulators.
    ///
    /// # Safety
    /// Called once per sphere, from the one thread that owns its block; it may write the slots of
    /// sphere i, and of i's body and its spheres when i is the body's last sphere (blocks never
    /// split a body), but must not write positions or velocities the loop still reads.
    unsafe fn done(&self, i: usize, acc: &mut Self::Acc, f: *mut V3, t: *mut V3);
    /// Spheres `lo..hi`, in order, are final: by default [`Finish::done`] for each.
    ///
    /// # Safety
    /// As for [`Finish::done`], for each sphere of the range.
    #[inline(always)]
    unsafe fn done_range(&self, lo: usize, hi: usize, acc: &mut Self::Acc, f: *mut V3, t: *mut V3) {
        // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
        // operation below relies.
        unsafe {
            for i in lo..hi {
                self.done(i, acc, f, t);
            }
        }
    }
    /// The rows of a run of [`rows`] are all done: finish whatever `done_range` left waiting.
    ///
    /// # Safety
    /// As for [`Finish::done`], for the spheres of the rows just run.
    #[inline(always)]
    unsafe fn end(&self, _acc: &mut Self::Acc, _f: *mut V3, _t: *mut V3) {}
    /// Combine two blocks' accumulators (exact and order-independent).
    fn merge(a: Self::Acc, b: Self::Acc) -> Self::Acc;
    /// Whether block bounds must fall between bodies.
    fn body_aligned(&self) -> Option<&[u32]> {
        None
    }
}

/// The plain force evaluation: nothing happens at the end of a row.
pub struct NoFinish;

impl Finish for NoFinish {
    type Acc = ();
    fn begin(&self, _lo: usize) {}
    #[inline(always)]
    unsafe fn done(&self, _i: usize, _acc: &mut (), _f: *mut V3, _t: *mut V3) {}
    fn merge(_a: (), _b: ()) {}
}

#[derive(Clone, Copy)]
struct Ptrs {
    f: *mut V3,
    t: *mut V3,
    shear: *mut V3,
    live: *mut u8,
    touch: *mut bool,
    pf: *mut V3,
    pw: *mut V3,
    store: bool,
}
// SAFETY: see the module documentation: blocks write disjoint slots in each phase.
unsafe impl Send for Ptrs {}
// SAFETY: as for `Send`.
unsafe impl Sync for Ptrs {}

/// The force of a touching pair (i, j) of separation `del` = x_i − x_j − shift, |del|² = `rsq`:
/// (force on i, n × F_t, overlap). `shear` is updated in place.
///
/// # Safety
/// i, j < n (a checked list).
#[inline(always)]
unsafe fn touching(
    inp: &Inputs,
    ki: &Kin,
    ri: f64,
    j: usize,
    del: V3,
    rsq: f64,
    shear: &mut V3,
) -> (V3, V3, f64) {
    // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
    // operation below relies.
    unsafe {
        let rj = inp.pos.get_unchecked(j).r;
        let kj = inp.kin.get_unchecked(j);
        let pidx = ki.sp as usize * inp.damping.n_species + kj.sp as usize;
        let vr = vec3::sub(ki.v, kj.v);
        let wsum = vec3::add(vec3::scale(ki.w, ri), vec3::scale(kj.w, rj));
        l3_pair(
            &inp.law,
            inp.damping.cn[pidx],
            inp.damping.ct[pidx],
            del,
            rsq,
            ri + rj,
            vr,
            wsum,
            shear,
            inp.dt,
            inp.update,
        )
    }
}

/// Run the loop over rows `lo..hi`, adding to partners j only when `j < jmax`; returns the largest
/// overlap excess δ − limit·2 min(R_i, R_j) (negative when every overlap is within the limit).
///
/// The pairs of the rows are taken in batches of at most [`BATCH`] consecutive pairs, across row
/// boundaries (a row has only a few pairs, and a loop per row paid two mispredicted loop exits per
/// sphere): a distance pass packs the touching pairs of the batch, the law runs over them in pair
/// order, adding straight into the force slots, and then every sphere whose row ended in the
/// batch is handed to `fin`. Each sphere still receives its terms in pair order, so the bits are
/// those of a loop row by row.
///
/// # Safety
/// The pointers must be valid for the list's spheres and pairs (`live`: for the near pairs' own
/// flags where `inp.near` is set, checked by `accumulate_with`), and no other thread may touch
/// the force slots of spheres in `lo..jmax` or the springs, flags and stores of the pairs of rows
/// `lo..hi`.
unsafe fn rows<F: Finish>(
    inp: &Inputs,
    p: Ptrs,
    fin: &F,
    lo: usize,
    hi: usize,
    jmax: usize,
) -> (f64, F::Acc) {
    // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
    // operation below relies.
    unsafe {
        let nl = inp.nl;
        let mut acc = fin.begin(lo);
        let lim2 = 2.0 * inp.overlap_limit;
        let mut excess = f64::NEG_INFINITY;
        let mut hit = [0u32; BATCH];
        let isa = Isa::detect();
        let kind = touch::pass_kind();
        // the distance pass runs over the near pairs where there are some (their own arrays,
        // the list's indices in `hit`), else over every pair; the rest reads the list
        let (pi, pj, pimg, map, pass_rows) = match inp.near {
            Some(nr) => (
                nr.pair_i.as_ptr(),
                nr.pair_j.as_ptr(),
                nr.image.as_ptr(),
                nr.map.as_ptr(),
                &nr.row_start,
            ),
            None => (
                nl.pair_i.as_ptr(),
                nl.pair_j.as_ptr(),
                nl.image.as_ptr(),
                std::ptr::null(),
                &nl.row_start,
            ),
        };
        let pairs = PairArrays {
            pair_i: pi,
            pair_j: pj,
            image: pimg,
            map,
            shift: nl.shift_table(),
            columns: nl.shift_columns(),
            pos: inp.pos.as_ptr(),
            live: p.live,
            shear: p.shear,
            touch: if p.store {
                p.touch
            } else {
                std::ptr::null_mut()
            },
        };
        let src = gather::Sources {
            pair_i: nl.pair_i.as_ptr(),
            pair_j: nl.pair_j.as_ptr(),
            image: nl.image.as_ptr(),
            shift: nl.shift_table(),
            columns: nl.shift_columns(),
            pos: inp.pos.as_ptr(),
            kin: inp.kin.as_ptr(),
            shear: p.shear,
            damping: inp.damping,
        };
        let vector = crate::support::simd::avx2_allowed();
        // this thread's lanes from its last pass (a fresh one the first time)
        let mut buf = PASS_LANES.take().unwrap_or_else(LaneBuf::new_boxed);
        let rs = |i: usize| *pass_rows.get_unchecked(i) as usize;
        let (k_lo, k_hi) = (rs(lo), rs(hi));
        let list_hi = *nl.row_start.get_unchecked(hi) as usize;
        let mut next = lo; // the next sphere to hand to `fin`
        let mut c0 = k_lo;
        loop {
            let c1 = (c0 + BATCH).min(k_hi);
            // pass 1: distance test, touching pairs packed into `hit`
            let nh = touch::pass(&pairs, c0, c1, &mut hit, kind);
            // pass 2: the contact law for the touching pairs, in lanes: gather, law, then add in
            // pair order (the separation is computed again: keeping it from pass 1 measured slower)
            let mut h0 = 0;
            while h0 < nh {
                let m = (nh - h0).min(LANES);
                gather::gather(&src, hit.get_unchecked(h0..h0 + m), &mut buf, vector);
                lanes::law(isa, &inp.law, &mut buf, m, inp.dt, inp.update);
                let b = &*buf;
                for l in 0..m {
                    let k = *hit.get_unchecked(h0 + l) as usize;
                    let i = *nl.pair_i.get_unchecked(k) as usize;
                    let j = *nl.pair_j.get_unchecked(k) as usize;
                    *p.shear.add(k) = [
                        *b.sx.get_unchecked(l),
                        *b.sy.get_unchecked(l),
                        *b.sz.get_unchecked(l),
                    ];
                    let ff = [
                        *b.fx.get_unchecked(l),
                        *b.fy.get_unchecked(l),
                        *b.fz.get_unchecked(l),
                    ];
                    let fi = &mut *p.f.add(i);
                    *fi = vec3::add(*fi, ff);
                    let ti = &mut *p.t.add(i);
                    *ti = vec3::sub(
                        *ti,
                        [
                            *b.tix.get_unchecked(l),
                            *b.tiy.get_unchecked(l),
                            *b.tiz.get_unchecked(l),
                        ],
                    );
                    if j < jmax {
                        let fj = &mut *p.f.add(j);
                        *fj = vec3::sub(*fj, ff);
                        let tj = &mut *p.t.add(j);
                        *tj = vec3::sub(
                            *tj,
                            [
                                *b.tjx.get_unchecked(l),
                                *b.tjy.get_unchecked(l),
                                *b.tjz.get_unchecked(l),
                            ],
                        );
                    }
                    if p.store {
                        *p.pf.add(k) = ff;
                        *p.pw.add(k) = [
                            *b.wx.get_unchecked(l),
                            *b.wy.get_unchecked(l),
                            *b.wz.get_unchecked(l),
                        ];
                    }
                }
                excess = excess.max(lanes::overlap_excess(b, m, lim2, vector));
                h0 += m;
            }
            // every sphere whose row ended in this batch is final (no later pair names it): the
            // rows ending by the list's pair c1 (with near pairs: by the list's index of the
            // next near pair; the pairs between cannot touch), found by a binary search of the
            // row starts (a walk sphere by sphere cost about 11 instructions per sphere,
            // callgrind)
            let done_to = if map.is_null() {
                c1
            } else if c1 < k_hi {
                *map.add(c1) as usize
            } else {
                list_hi
            };
            let first = next;
            next += nl
                .row_start
                .get_unchecked(next + 1..=hi)
                .partition_point(|&s| s as usize <= done_to);
            fin.done_range(first, next, &mut acc, p.f, p.t);
            if c1 == k_hi {
                break;
            }
            c0 = c1;
        }
        debug_assert!(next == hi);
        fin.end(&mut acc, p.f, p.t);
        PASS_LANES.set(Some(buf));
        (excess, acc)
    }
}

thread_local! {
    /// Each thread's lanes for [`rows`], kept between passes: zeroing a fresh 20 kB buffer for
    /// every pass was 1.0 % of a step's instructions on the full-depth EV2 state (callgrind,
    /// 2 940 bodies). Lanes a batch does not fill keep an earlier batch's values (at first
    /// zeros), whose results are never read.
    static PASS_LANES: std::cell::Cell<Option<Box<LaneBuf>>> = const { std::cell::Cell::new(None) };
}

/// Phase 1 for block `lo..hi`: the cross pairs (first sphere before `lo`) of its spheres `js`
/// (those that have any, ascending), in pair order, added to their second sphere only; springs
/// are read, not written.
///
/// # Safety
/// As for [`rows`], for the force slots of `lo..hi`; the springs must not be written concurrently.
unsafe fn cross(inp: &Inputs, p: Ptrs, lo: usize, js: &[u32]) {
    // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
    // operation below relies.
    unsafe {
        let nl = inp.nl;
        for &j in js {
            let j = j as usize;
            let pj = *inp.pos.get_unchecked(j);
            let mut fj = *p.f.add(j);
            let mut tj = *p.t.add(j);
            let (t0, t1) = (
                *nl.trans_start.get_unchecked(j) as usize,
                *nl.trans_start.get_unchecked(j + 1) as usize,
            );
            for &k in nl.trans_pair.get_unchecked(t0..t1) {
                let k = k as usize;
                let i = *nl.pair_i.get_unchecked(k) as usize;
                if i >= lo {
                    break; // the rest of j's pairs come from its own block, in pair order
                }
                let pi = inp.pos.get_unchecked(i);
                let del = vec3::sub(
                    vec3::sub(pi.x, pj.x),
                    *nl.shift_table()
                        .get_unchecked(*nl.image.get_unchecked(k) as usize),
                );
                let rsq = vec3::norm2(del);
                let rs = pi.r + pj.r;
                let touch = rsq < rs * rs; // the test of `rows` (a NaN distance does not touch)
                if !touch {
                    continue;
                }
                let mut sh = *p.shear.add(k);
                let ki = inp.kin.get_unchecked(i);
                let (ff, ww, _) = touching(inp, ki, pi.r, j, del, rsq, &mut sh);
                fj = vec3::sub(fj, ff);
                tj = vec3::sub(tj, vec3::scale(ww, pj.r));
            }
            *p.f.add(j) = fj;
            *p.t.add(j) = tj;
        }
    }
}

/// Block boundaries over `n` spheres where the rows before boundary b hold about `target(b)`
/// pairs; with `body` (the body of each sphere), moved forward so that no body is split.
fn bounds_for(
    nl: &NeighborList,
    n: usize,
    blocks: usize,
    body: Option<&[u32]>,
    target: impl Fn(usize) -> f64,
) -> Vec<usize> {
    let mut bounds = Vec::with_capacity(blocks + 1);
    bounds.push(0);
    for b in 1..blocks {
        let t = target(b).clamp(0.0, u32::MAX as f64) as u32;
        let mut i = nl.row_start[..=n].partition_point(|&s| s < t).min(n);
        if let Some(body) = body {
            while i > 0 && i < n && body[i] == body[i - 1] {
                i += 1;
            }
        }
        let prev = *bounds.last().unwrap();
        bounds.push(i.clamp(prev, n));
    }
    bounds.push(n);
    bounds
}

/// How the spheres are cut into blocks for one neighbour list.
///
/// - `bounds`: the blocks. At first they hold equal numbers of pairs; each new plan then moves
///   them by the busy times measured with the previous one (the time per pair of each block), so
///   the blocks take equally long. The cut decides only which thread does what, never the bits.
/// - `split[b]`: the first row of block b with a pair into a later block. The rows before it
///   touch no sphere and no spring of another block, so block b does them while the later blocks
///   evaluate their cross pairs.
/// - `cross[b]`: the spheres of block b that have cross pairs (a first sphere in an earlier
///   block), ascending.
///
/// A plan is only used with the list it was made for ([`BlockPlan::fits`]): its rows decide
/// which writes may run concurrently.
#[derive(Debug, Default)]
pub struct BlockPlan {
    bounds: Vec<usize>,
    split: Vec<usize>,
    cross: Vec<Vec<u32>>,
    /// The list it was made for: build count, spheres, pairs, and where its pairs are stored.
    builds: u64,
    n: usize,
    n_pairs: usize,
    list_at: usize,
    blocks: usize,
    /// Busy time of each block so far [ns], and the steps timed.
    busy_ns: Vec<AtomicU64>,
    steps: AtomicU64,
    /// Where the team's time went, over every plan since the first (carried from plan to plan).
    totals: TeamTotals,
}

/// Where a worker team's time went in the threaded contact passes [ns], summed over steps:
/// the passes' wall time, and per block the time from the pass's start to the block's start
/// (for a helper, the time it took to take up the job; for member 0, the caller, the time it
/// took to hand the job out), its busy time and its wait at the cross springs (for the later
/// blocks to have read theirs). The rest, `pass − start − busy − cross_wait`, is the block's
/// wait at the end of the pass, for the slowest block and for the team's join.
#[derive(Debug, Default)]
pub struct TeamTotals {
    pub passes: AtomicU64,
    pub pass_ns: AtomicU64,
    pub start_ns: Vec<AtomicU64>,
    pub busy_ns: Vec<AtomicU64>,
    pub cross_wait_ns: Vec<AtomicU64>,
}

/// [`TeamTotals`] in seconds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TeamSeconds {
    pub passes: u64,
    pub pass: f64,
    pub start: Vec<f64>,
    pub busy: Vec<f64>,
    pub cross_wait: Vec<f64>,
}

impl TeamTotals {
    fn new(blocks: usize, prev: Option<&TeamTotals>) -> TeamTotals {
        let same = prev.filter(|p| p.busy_ns.len() == blocks);
        // per block, the previous plan's counter (same block count) or zero
        let per_block = |field: fn(&TeamTotals) -> &Vec<AtomicU64>| -> Vec<AtomicU64> {
            (0..blocks)
                .map(|b| {
                    let v = same.and_then(|p| field(p).get(b));
                    AtomicU64::new(v.map_or(0, |a| a.load(Ordering::Relaxed)))
                })
                .collect()
        };
        TeamTotals {
            passes: AtomicU64::new(same.map_or(0, |p| p.passes.load(Ordering::Relaxed))),
            pass_ns: AtomicU64::new(same.map_or(0, |p| p.pass_ns.load(Ordering::Relaxed))),
            start_ns: per_block(|p| &p.start_ns),
            busy_ns: per_block(|p| &p.busy_ns),
            cross_wait_ns: per_block(|p| &p.cross_wait_ns),
        }
    }

    /// The totals in seconds.
    pub fn seconds(&self) -> TeamSeconds {
        let s = |a: &AtomicU64| a.load(Ordering::Relaxed) as f64 * 1e-9;
        TeamSeconds {
            passes: self.passes.load(Ordering::Relaxed),
            pass: s(&self.pass_ns),
            start: self.start_ns.iter().map(s).collect(),
            busy: self.busy_ns.iter().map(s).collect(),
            cross_wait: self.cross_wait_ns.iter().map(s).collect(),
        }
    }
}

impl BlockPlan {
    /// The plan for `blocks` blocks over the list's `n` spheres (`body`: no body split);
    /// `prev`, the plan used so far, lends its measured speeds.
    pub fn new(
        nl: &NeighborList,
        n: usize,
        blocks: usize,
        body: Option<&[u32]>,
        prev: Option<&BlockPlan>,
    ) -> BlockPlan {
        let np = nl.n_pairs() as f64;
        // cost per pair of each previous block, as a density over the pair index
        let density: Option<(Vec<f64>, Vec<f64>)> = prev.and_then(|pl| {
            let steps = pl.steps.load(Ordering::Relaxed);
            if pl.blocks != blocks || steps < 20 || pl.bounds.len() != blocks + 1 {
                return None;
            }
            let edges: Vec<f64> = pl
                .bounds
                .iter()
                .map(|&i| nl.row_start[i.min(n)] as f64)
                .collect();
            let rate: Vec<f64> = (0..blocks)
                .map(|b| {
                    let t = pl.busy_ns[b].load(Ordering::Relaxed) as f64;
                    t / (edges[b + 1] - edges[b]).max(1.0)
                })
                .collect();
            (rate.iter().all(|r| r.is_finite() && *r > 0.0)).then_some((edges, rate))
        });
        let bounds = match density {
            None => bounds_for(nl, n, blocks, body, |b| b as f64 * np / blocks as f64),
            Some((edges, rate)) => {
                // cumulative cost at pair index x (piecewise linear over the old blocks),
                // inverted at equal shares; blended half-way with the old cut against noise
                let seg = |b: usize| rate[b] * (edges[b + 1] - edges[b]);
                let total: f64 = (0..blocks).map(seg).sum();
                bounds_for(nl, n, blocks, body, |b| {
                    let goal = total * b as f64 / blocks as f64;
                    let mut acc = 0.0;
                    let mut x = edges[blocks];
                    for c in 0..blocks {
                        if acc + seg(c) >= goal {
                            x = edges[c] + (goal - acc) / rate[c];
                            break;
                        }
                        acc += seg(c);
                    }
                    0.5 * (x + edges[b])
                })
            }
        };
        let split = (0..blocks)
            .map(|b| {
                let (lo, hi) = (bounds[b], bounds[b + 1]);
                (lo..hi)
                    .find(|&i| {
                        let (k0, k1) = (nl.row_start[i] as usize, nl.row_start[i + 1] as usize);
                        nl.pair_j[k0..k1].iter().any(|&j| j as usize >= hi)
                    })
                    .unwrap_or(hi)
            })
            .collect();
        let cross = (0..blocks)
            .map(|b| {
                let (lo, hi) = (bounds[b], bounds[b + 1]);
                (lo..hi)
                    .filter(|&j| {
                        let t0 = nl.trans_start[j] as usize;
                        t0 < nl.trans_start[j + 1] as usize
                            && (nl.pair_i[nl.trans_pair[t0] as usize] as usize) < lo
                    })
                    .map(|j| j as u32)
                    .collect()
            })
            .collect();
        BlockPlan {
            bounds,
            split,
            cross,
            builds: nl.builds,
            n,
            n_pairs: nl.n_pairs(),
            list_at: nl.pair_j.as_ptr() as usize,
            blocks,
            busy_ns: (0..blocks).map(|_| AtomicU64::new(0)).collect(),
            steps: AtomicU64::new(0),
            totals: TeamTotals::new(blocks, prev.map(|p| &p.totals)),
        }
    }

    /// Where the team's time went so far ([`TeamTotals`]).
    pub fn totals(&self) -> &TeamTotals {
        &self.totals
    }

    /// Count `ns` nanoseconds of busy time for block `b`, and `steps` timed steps.
    pub fn add_busy(&self, b: usize, ns: u64, steps: u64) {
        self.busy_ns[b].fetch_add(ns, Ordering::Relaxed);
        self.steps.fetch_add(steps, Ordering::Relaxed);
    }

    /// Whether it was made for this very list (same build, sizes and storage) and block count.
    pub fn fits(&self, nl: &NeighborList, blocks: usize) -> bool {
        self.builds == nl.builds
            && self.blocks == blocks
            && self.n == nl.row_start.len().saturating_sub(1)
            && self.n_pairs == nl.n_pairs()
            && self.list_at == nl.pair_j.as_ptr() as usize
            && !nl.x_build.is_empty()
    }

    /// The block bounds (sphere indices, `blocks + 1` of them).
    pub fn bounds(&self) -> &[usize] {
        &self.bounds
    }

    /// The first row of each block that names a later block.
    pub fn split(&self) -> &[usize] {
        &self.split
    }

    /// The spheres of each block that have cross pairs.
    pub fn cross(&self) -> &[Vec<u32>] {
        &self.cross
    }
}

/// Add every pair's force and torque to `out.f` and `out.t`, update the springs, keep per-pair
/// forces in `out.store`; returns the largest overlap excess δ − limit·2 min(R_i, R_j) (positive
/// when some pair overlaps more than `inp.overlap_limit` of its smaller diameter). With `blocks` = 1
/// this is the serial loop.
pub fn accumulate(inp: &Inputs, out: Outputs, blocks: usize) -> f64 {
    accumulate_with(inp, out, &NoFinish, blocks, None, None).0
}

/// [`accumulate`], handing every sphere to `fin` once its force is final; returns the overlap
/// excess and the merged accumulators of the blocks. With a `team` of `blocks` members, member b
/// runs block b (both phases, with a barrier between them) instead of the rayon pool.
pub fn accumulate_with<F: Finish>(
    inp: &Inputs,
    out: Outputs,
    fin: &F,
    blocks: usize,
    team: Option<&Team>,
    plan: Option<&BlockPlan>,
) -> (f64, F::Acc) {
    let n = inp.pos.len();
    let nl = inp.nl;
    let np = nl.n_pairs();
    assert!(inp.kin.len() == n && out.f.len() == n && out.t.len() == n);
    // the unchecked reads below rely on the list's contents, which only `build` and `validate`
    // vouch for
    assert!(
        nl.valid_for() == Some(n),
        "neighbour list not validated for {n} spheres"
    );
    assert!(nl.row_start.len() == n + 1 && out.shear.len() == np);
    match inp.near {
        Some(nr) => {
            // their arrays are copies of this list's (`NearPairs::new`)
            assert!(nr.fits(nl) && out.live.len() == nr.len() && out.store.is_none());
            assert!(nr.pair_i.len() == nr.len() && nr.pair_j.len() == nr.len());
            assert!(nr.image.len() == nr.len() && nr.row_start.len() == n + 1);
        }
        None => assert!(out.live.len() == np),
    }
    assert!(nl.trans_start.len() == n + 1 && nl.pair_i.len() == np && nl.image.len() == np);
    assert!(inp.damping.cn.len() >= inp.damping.n_species * inp.damping.n_species);
    let (touch, pf, pw, has_store) = match out.store {
        Some(s) => {
            assert!(s.touch.len() == np && s.force.len() == np && s.w.len() == np);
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
        f: out.f.as_mut_ptr(),
        t: out.t.as_mut_ptr(),
        shear: out.shear.as_mut_ptr(),
        live: out.live.as_mut_ptr(),
        touch,
        pf,
        pw,
        store: has_store,
    };
    let blocks = blocks.clamp(1, n.max(1));
    if blocks == 1 {
        // SAFETY: one thread owns everything.
        return unsafe { rows(inp, p, fin, 0, n, n) };
    }
    let own;
    let plan = match plan {
        Some(pl) if pl.fits(nl, blocks) && pl.n == n => pl,
        _ => {
            own = BlockPlan::new(nl, n, blocks, fin.body_aligned(), None);
            &own
        }
    };
    let bounds = &plan.bounds;
    if let Some(body) = fin.body_aligned() {
        assert!(bounds[1..blocks]
            .iter()
            .all(|&i| i == 0 || i >= n || body[i] != body[i - 1]));
    }
    // SAFETY: phase 1 block b writes only the force slots of its spheres and reads springs;
    // phase 2 block b writes the force slots of its spheres and the springs/stores of its rows,
    // and `fin` writes only what its contract allows.
    let parts: Vec<(f64, F::Acc)> = match team {
        Some(team) if team.size() == blocks => {
            type Slot<A> = Mutex<Option<(f64, A)>>;
            let slots: Vec<Slot<F::Acc>> = (0..blocks).map(|_| Mutex::new(None)).collect();
            let crossed: Vec<AtomicBool> = (0..blocks).map(|_| AtomicBool::new(false)).collect();
            let t_pass = Instant::now();
            team.run(&|b| {
                let (lo, hi) = (bounds[b], bounds[b + 1]);
                let split = plan.split[b].clamp(lo, hi);
                // the cross pairs of this block, then the rows that name no sphere of a later
                // block (their springs are no other block's cross pairs); the rest once every
                // later block has read its cross springs
                let t0 = Instant::now();
                let start = t0.saturating_duration_since(t_pass).as_nanos() as u64;
                plan.totals.start_ns[b].fetch_add(start, Ordering::Relaxed);
                // SAFETY: phase 1 of block b writes only the force slots of its own spheres
                // (see above).
                unsafe { cross(inp, p, lo, &plan.cross[b]) };
                crossed[b].store(true, Ordering::Release);
                // SAFETY: rows lo..split name no sphere of a later block, so their springs are
                // no other block's cross pairs.
                let a = unsafe { rows(inp, p, fin, lo, split, hi) };
                let t1 = Instant::now();
                team.wait_for(|| crossed[b + 1..].iter().all(|c| c.load(Ordering::Acquire)));
                let t2 = Instant::now();
                // SAFETY: every later block has read its cross springs (the wait above).
                let r = unsafe { rows(inp, p, fin, split, hi, hi) };
                let busy = (t1 - t0) + t2.elapsed();
                plan.add_busy(b, busy.as_nanos() as u64, (b == 0) as u64);
                let totals = &plan.totals;
                totals.busy_ns[b].fetch_add(busy.as_nanos() as u64, Ordering::Relaxed);
                let wait = (t2 - t1).as_nanos() as u64;
                totals.cross_wait_ns[b].fetch_add(wait, Ordering::Relaxed);
                let r = (a.0.max(r.0), F::merge(a.1, r.1));
                *slots[b].lock().unwrap() = Some(r);
            });
            let totals = &plan.totals;
            totals.passes.fetch_add(1, Ordering::Relaxed);
            let pass = t_pass.elapsed().as_nanos() as u64;
            totals.pass_ns.fetch_add(pass, Ordering::Relaxed);
            slots
                .into_iter()
                .map(|m| m.into_inner().unwrap().expect("every block ran"))
                .collect()
        }
        _ => {
            // SAFETY: phase 1 of block b writes only the force slots of its own spheres.
            (0..blocks).into_par_iter().for_each(|b| unsafe {
                cross(inp, p, bounds[b], &plan.cross[b]);
            });
            (0..blocks)
                .into_par_iter()
                // SAFETY: phase 2 runs after every phase 1 (the first pass has joined).
                .map(|b| unsafe { rows(inp, p, fin, bounds[b], bounds[b + 1], bounds[b + 1]) })
                .collect()
        }
    };
    let mut it = parts.into_iter();
    let first = it.next().expect("at least one block");
    it.fold(first, |a, b| (a.0.max(b.0), F::merge(a.1, b.1)))
}
