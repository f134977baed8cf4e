//! Neighbour search over component spheres: a cell grid for the build, then a half Verlet list
//! with skin, rebuilt when a pair could have closed the skin since the last build
//! (`engine::rebuild`: the flow rule, or LAMMPS's test of a sphere moved by skin/2).
//!
//! Periodic images in x and z are one mechanism: every pair carries the image shift of its second
//! sphere (x_i − x_j − shift is the minimum-image separation), fixed between rebuilds. Ghost
//! spheres of a future domain decomposition would enter the same table as (index, shift) entries.
//!
//! The list is stored by rows: the pairs of sphere i are `row_start[i]..row_start[i+1]`, with j > i.
//! A transposed index (`trans_start`, `trans_pair`) lists, for each sphere, the pairs in which it
//! is the second partner, in increasing pair order, so forces can be gathered per sphere without
//! locks and in a fixed order.

use crate::engine::rebuild::BuildDrift;
use crate::engine::state::{BuildRef, Pos, SimBox, Spheres};
use crate::support::vec3::{self, V3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The half Verlet list.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct NeighborList {
    pub(crate) pair_i: Vec<u32>,
    pub(crate) pair_j: Vec<u32>,
    /// Image code of j (index into `shift_table`): the separation is x_i − x_j − shift [d].
    pub(crate) image: Vec<u8>,
    /// The nine image shifts (kx, 0, kz)·(lx, lz) for kx, kz ∈ {−1, 0, 1}; code = 3(kx+1) + kz+1.
    /// Private: only `build` sets it, always with `shift_columns`.
    shift_table: [V3; 9],
    /// `shift_table` by component for the vector passes, made with it (not serialized: a list
    /// read from a checkpoint gets it from [`NeighborList::validate`]).
    #[serde(skip)]
    shift_columns: ShiftColumns,
    pub(crate) row_start: Vec<u32>,
    pub(crate) trans_start: Vec<u32>,
    pub(crate) trans_pair: Vec<u32>,
    /// Sphere positions at the last build.
    pub(crate) x_build: Vec<V3>,
    /// The rebuild rule and the flow reference of the last build (not in the state's
    /// serialization: checkpoints of format 3 carry it beside it; see `engine::rebuild`).
    #[serde(skip)]
    pub(crate) drift: BuildDrift,
    /// Verlet skin [d].
    pub skin: f64,
    /// Number of builds so far.
    pub builds: u64,
    /// The sphere count the list is known to be well formed for: set by [`NeighborList::build`]
    /// and [`NeighborList::validate`], never deserialized. The force loop reads the index arrays
    /// without bounds checks and refuses a list that is not marked valid for its sphere count, so
    /// no list that safe code can make (by deserializing, say) reaches those reads unchecked.
    #[serde(skip)]
    valid_for: Option<usize>,
}

impl NeighborList {
    pub fn new(skin: f64) -> Self {
        NeighborList {
            skin,
            ..Default::default()
        }
    }

    /// First partner of each pair.
    pub fn pair_i(&self) -> &[u32] {
        &self.pair_i
    }

    /// Second partner of each pair (j > i).
    pub fn pair_j(&self) -> &[u32] {
        &self.pair_j
    }

    /// Pairs of row i are `row_start[i]..row_start[i+1]`.
    pub fn row_start(&self) -> &[u32] {
        &self.row_start
    }

    /// The pairs in which each sphere is the second partner: `trans_pair[trans_start[j]..
    /// trans_start[j+1]]`, in increasing pair order.
    pub fn transposed(&self) -> (&[u32], &[u32]) {
        (&self.trans_start, &self.trans_pair)
    }

    /// Sphere positions at the last build [d] (empty before the first).
    pub fn x_build(&self) -> &[V3] {
        &self.x_build
    }

    /// Forget the last build, so that the next step rebuilds (after a change of `skin`, say).
    pub fn invalidate(&mut self) {
        self.x_build.clear();
        // no reference either; the rule stays
        self.drift = BuildDrift {
            rule: self.drift.rule,
            ..Default::default()
        };
    }

    /// After the state's step count was reset to 0 (a poured deck timed from step 0): the flow
    /// reference's τ counts from step 0 too. It then runs behind the time since the build, which
    /// the bound allows (`engine::rebuild`: any τ ≥ 0 used alike gives a valid bound).
    pub fn restart_step_count(&mut self) {
        self.drift.step = 0;
    }

    /// The sphere count the list is marked well formed for (see [`NeighborList::validate`]).
    pub fn valid_for(&self) -> Option<usize> {
        self.valid_for
    }

    /// Check the list with [`NeighborList::is_consistent`] and mark it valid for `n` spheres if
    /// it is (a list read from a checkpoint); returns whether it is.
    pub fn validate(&mut self, n: usize) -> bool {
        if self.drift.u.len() != self.x_build.len() {
            // a list deserialized on its own (the reference is not part of it), or read from a
            // checkpoint of format 2: the rule that built it
            self.drift = BuildDrift::displacement(self.x_build.len());
        }
        let ok = self.is_consistent(n);
        self.valid_for = ok.then_some(n);
        self.shift_columns = ShiftColumns::of(&self.shift_table);
        ok
    }

    /// The nine image shifts by code [d].
    pub(crate) fn shift_table(&self) -> &[V3; 9] {
        &self.shift_table
    }

    /// [`NeighborList::shift_table`] by component (set by `build` and `validate`; a list that
    /// went through neither has the default, which sends the vector passes to the scalar one).
    pub(crate) fn shift_columns(&self) -> &ShiftColumns {
        &self.shift_columns
    }

    pub fn n_pairs(&self) -> usize {
        self.pair_i.len()
    }

    /// Whether the list must be rebuilt before the positions of step `pos_step` are used:
    /// `e2max` is the largest squared displacement of a sphere from its build reference
    /// ([`BuildRef::moved2`]), and the rule is [`BuildDrift::needs_rebuild`].
    pub fn needs_rebuild(&self, e2max: f64, pos_step: u64, dt: f64) -> bool {
        self.x_build.is_empty() || self.drift.needs_rebuild(e2max, self.skin, pos_step, dt)
    }

    /// The most a listed gap can have closed since the build ([`BuildDrift::closing_bound`];
    /// infinite before the first build).
    pub fn closing_bound(&self, e2max: f64, pos_step: u64, dt: f64) -> f64 {
        if self.x_build.is_empty() {
            return f64::INFINITY;
        }
        self.drift.closing_bound(e2max, pos_step, dt)
    }

    /// The build reference for the positions of step `pos_step` (None before the first build).
    pub fn build_ref(&self, pos_step: u64, dt: f64) -> Option<BuildRef<'_>> {
        (!self.x_build.is_empty()).then(|| BuildRef {
            x: &self.x_build,
            u: &self.drift.u,
            tau: self.drift.tau(pos_step, dt),
        })
    }

    /// The rule and flow reference of the last build.
    pub fn drift(&self) -> &BuildDrift {
        &self.drift
    }

    /// Set the rule and flow reference (by the solver after each build, and from a
    /// checkpoint); `drift.u` must hold one entry per sphere of the build.
    pub fn set_drift(&mut self, drift: BuildDrift) {
        assert!(
            drift.u.len() == self.x_build.len(),
            "one reference velocity per sphere"
        );
        self.drift = drift;
    }

    /// Build the list from scratch. Pairs of the same body and pairs of two frozen spheres are
    /// excluded; a pair is listed when r < R_i + R_j + skin.
    pub fn build(&mut self, sp: &Spheres, sim_box: &SimBox) {
        self.build_with(sp, sim_box, true)
    }

    /// [`NeighborList::build`], with the vector candidate scan where `simd` and the CPU has it
    /// (the list is the same either way).
    pub(crate) fn build_with(&mut self, sp: &Spheres, sim_box: &SimBox, simd: bool) {
        let n = sp.pos.len();
        let skin = self.skin;
        let rmax = sp.pos.iter().map(|k| k.r).fold(0.0, f64::max);
        let cutoff = 2.0 * rmax + skin;
        let xs: Vec<V3> = sp.pos.iter().map(|k| k.x).collect();
        let grid = CellGrid::new(&xs, sim_box, cutoff);
        let (cell_start, cell_items, cell_of) = grid.bin(&xs);
        let frozen: Vec<bool> = sp.kin.iter().map(|k| k.frozen != 0).collect();
        let cand = Candidates::in_cell_order(sp, &frozen, &cell_items);
        let stencils = grid.stencils(&cell_start);
        let search = PairSearch {
            simd: simd && crate::support::simd::avx2_allowed(),
            sp,
            sim_box,
            frozen: &frozen,
            grid: &grid,
            cell_start: &cell_start,
            cell_items: &cell_items,
            cell_of: &cell_of,
            cand: &cand,
            stencils: &stencils,
            skin,
            hx: 0.5 * sim_box.lx,
            hz: 0.5 * sim_box.lz,
        };

        const CHUNK: usize = 256;
        let chunks: Vec<ChunkPairs> = (0..n.div_ceil(CHUNK))
            .into_par_iter()
            .map(|c| search.chunk(c * CHUNK, ((c + 1) * CHUNK).min(n)))
            .collect();

        let rows = concatenate_rows(chunks, n);
        let (trans_start, trans_pair) = transpose(&rows.pair_j, n);
        self.pair_i = rows.pair_i;
        self.pair_j = rows.pair_j;
        self.image = rows.image;
        self.shift_table = image_shift_table(sim_box);
        self.shift_columns = ShiftColumns::of(&self.shift_table);
        self.row_start = rows.row_start;
        self.trans_start = trans_start;
        self.trans_pair = trans_pair;
        self.x_build = xs;
        self.drift = BuildDrift::displacement(n);
        self.builds += 1;
        self.valid_for = Some(n);
    }

    /// Whether the list is well formed for `n` spheres (rows monotone, partners in range and
    /// after their row, arrays of matching lengths). A list from a checkpoint is checked with it.
    pub fn is_consistent(&self, n: usize) -> bool {
        let np = self.pair_j.len();
        if self.row_start.is_empty() {
            return np == 0;
        }
        self.row_start.len() == n + 1
            && self.row_start[0] == 0
            && self.row_start[n] as usize == np
            && self.row_start.windows(2).all(|w| w[0] <= w[1])
            && self.pair_i.len() == np
            && self.image.len() == np
            && self.image.iter().all(|&c| c < 9)
            && (0..np).all(|k| {
                let (i, j) = (self.pair_i[k] as usize, self.pair_j[k] as usize);
                i < j
                    && j < n
                    && (self.row_start[i] as usize..self.row_start[i + 1] as usize).contains(&k)
            })
            && self.trans_start.len() == n + 1
            && self.trans_pair.len() == np
            && self.trans_pair.iter().all(|&k| (k as usize) < np)
            && self.x_build.len() == n
    }

    /// The image shift of pair k [d].
    #[inline(always)]
    pub fn shift(&self, k: usize) -> V3 {
        self.shift_table[self.image[k] as usize]
    }

    /// The pair index of (i, j), i < j, if listed.
    pub fn find(&self, i: usize, j: usize) -> Option<usize> {
        let (lo, hi) = (self.row_start[i] as usize, self.row_start[i + 1] as usize);
        (lo..hi).find(|&k| self.pair_j[k] as usize == j)
    }
}

/// The pairs found for one chunk of consecutive spheres: (pair count of each sphere, second
/// partners, image codes), rows in sphere order.
type ChunkPairs = (Vec<u32>, Vec<u32>, Vec<u8>);

/// What the pair search of [`NeighborList::build`] reads: the spheres, the cell grid and its
/// binning, and the cut-off terms.
struct PairSearch<'a> {
    /// Scan candidates four at a time with AVX2.
    simd: bool,
    sp: &'a Spheres,
    sim_box: &'a SimBox,
    /// Whether each sphere belongs to a frozen body.
    frozen: &'a [bool],
    grid: &'a CellGrid,
    /// Spheres of cell c are `cell_items[cell_start[c]..cell_start[c+1]]`, ascending.
    cell_start: &'a [u32],
    cell_items: &'a [u32],
    /// The (x, y, z) cell of each sphere.
    cell_of: &'a [(u32, u32, u32)],
    /// What the search reads of each sphere, in `cell_items` order.
    cand: &'a Candidates,
    /// Each cell's neighbourhood, in search order.
    stencils: &'a [Stencil],
    /// Verlet skin [d].
    skin: f64,
    /// Half box lengths lx/2, lz/2 [d] (the nearest-image thresholds).
    hx: f64,
    hz: f64,
}

impl PairSearch<'_> {
    /// The rows of spheres `lo..hi`: each sphere's partners j > i in the 27 cells around its own
    /// (periodic in x and z, bounded in y), cell by cell in the order of [`CellGrid::stencils`].
    fn chunk(&self, lo: usize, hi: usize) -> ChunkPairs {
        let mut counts = Vec::with_capacity(hi - lo);
        let mut js: Vec<u32> = Vec::with_capacity((hi - lo) * 8);
        let mut shifts: Vec<u8> = Vec::with_capacity((hi - lo) * 8);
        let mut qs: Vec<u32> = Vec::new();
        let grid = self.grid;
        for i in lo..hi {
            let before = js.len();
            let ki = &self.sp.pos[i];
            let probe = Probe {
                i,
                x: ki.x,
                r: ki.r,
                frozen: self.frozen[i],
                body: self.sp.body[i],
            };
            let (cx, cy, cz) = self.cell_of[i];
            let st = &self.stencils[grid.index(cx as usize, cy as usize, cz as usize)];
            // the candidates (places in `cell_items`), cell by cell: a cell's items ascend, so
            // those up to i, which are not partners, are skipped unread
            qs.clear();
            for &cell in &st.cells[..st.n as usize] {
                let cell = cell as usize;
                let (a, b) = (
                    self.cell_start[cell] as usize,
                    self.cell_start[cell + 1] as usize,
                );
                let later = a + self.cell_items[a..b].partition_point(|&j| j as usize <= i);
                qs.extend(later as u32..b as u32);
            }
            // room for every candidate, so the scans write without checks
            js.reserve(qs.len());
            shifts.reserve(qs.len());
            self.scan(probe, &qs, &mut js, &mut shifts);
            counts.push((js.len() - before) as u32);
        }
        (counts, js, shifts)
    }

    /// Append to `js`/`shifts` the partners of sphere i among the candidates `qs` (places in
    /// `cell_items`, every item j > i): of another body, not both frozen, and
    /// |x_i − x_j − shift| < R_i + R_j + skin at the nearest image. The caller reserved room
    /// for every candidate.
    fn scan(&self, probe: Probe, qs: &[u32], js: &mut Vec<u32>, shifts: &mut Vec<u8>) {
        assert!(js.capacity() - js.len() >= qs.len());
        assert!(shifts.capacity() - shifts.len() >= qs.len());
        assert!(qs.iter().all(|&q| (q as usize) < self.cell_items.len()));
        let (jp, sp_) = (js.as_mut_ptr(), shifts.as_mut_ptr());
        let mut done = 0;
        let mut nj = js.len();
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: the CPU has AVX2 (`pass_kind`), every q is in range and there is room for
            // every candidate (checked above)
            (done, nj) = unsafe { self.scan_avx2(probe, qs, jp, sp_, nj) };
        }
        // SAFETY: as above
        nj = unsafe { self.scan_scalar(probe, &qs[done..], jp, sp_, nj) };
        // SAFETY: entries up to nj were written
        unsafe {
            js.set_len(nj);
            shifts.set_len(nj);
        }
    }

    /// The scalar scan, branch-free: every candidate is written at `nj`, which advances only
    /// for a listed pair. Returns the new count.
    ///
    /// # Safety
    /// Every q in range of `cell_items`; room for `qs.len()` entries at `jp + nj`, `sp_ + nj`.
    #[inline(always)]
    unsafe fn scan_scalar(
        &self,
        probe: Probe,
        qs: &[u32],
        jp: *mut u32,
        sp_: *mut u8,
        mut nj: usize,
    ) -> usize {
        let (hx, hz, skin) = (self.hx, self.hz, self.skin);
        let (lx, lz) = (self.sim_box.lx, self.sim_box.lz);
        let c = self.cand;
        for &q in qs {
            let q = q as usize;
            // SAFETY: q is in range (the caller's contract), the arrays have cell_items' length
            let (j, kj, bj, fj) = unsafe {
                (
                    *self.cell_items.get_unchecked(q),
                    c.pos.get_unchecked(q),
                    *c.body.get_unchecked(q),
                    *c.frozen.get_unchecked(q),
                )
            };
            debug_assert!(j as usize > probe.i);
            let d = vec3::sub(probe.x, kj.x);
            // the nearest image (|d| < 3/2 of the box here): the
            // nearest integer to d/L, by comparisons
            let kx = (d[0] > hx) as i32 - (d[0] < -hx) as i32;
            let kz = (d[2] > hz) as i32 - (d[2] < -hz) as i32;
            let d = [d[0] - kx as f64 * lx, d[1], d[2] - kz as f64 * lz];
            let rc = probe.r + kj.r + skin;
            let take = (bj != probe.body) & !(probe.frozen & fj) & (vec3::norm2(d) < rc * rc);
            // SAFETY: room for every candidate (the caller's contract)
            unsafe {
                *jp.add(nj) = j;
                *sp_.add(nj) = (3 * (kx + 1) + kz + 1) as u8;
            }
            nj += take as usize;
        }
        nj
    }

    /// The scan of [`PairSearch::scan_scalar`] four candidates at a time, with the same IEEE
    /// operations in the same order: the candidates' rows are loaded whole and transposed, the
    /// image and the test are compare masks, and the listed ones are packed with
    /// [`PACK4`](crate::support::simd::PACK4). Returns (candidates done, count).
    ///
    /// # Safety
    /// As for `scan_scalar`, and the CPU has AVX2 and POPCNT.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,popcnt")]
    unsafe fn scan_avx2(
        &self,
        probe: Probe,
        qs: &[u32],
        jp: *mut u32,
        sp_: *mut u8,
        mut nj: usize,
    ) -> (usize, usize) {
        use crate::support::simd::PACK4;
        use std::arch::x86_64::*;
        // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
        // operation below relies.
        unsafe {
            let c = self.cand;
            // the low byte of each 32-bit lane, packed into the low 4 bytes
            let bytes = _mm_setr_epi8(0, 4, 8, 12, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1);
            let mut k = 0;
            while k + 4 <= qs.len() {
                let q = [0, 1, 2, 3].map(|l| qs[k + l] as usize);
                let (mut m, code) = self.test4(&probe, q);
                for (l, &ql) in q.iter().enumerate() {
                    let other = (*c.body.get_unchecked(ql) != probe.body)
                        & !(probe.frozen & *c.frozen.get_unchecked(ql));
                    m &= !((!other as u32) << l);
                }
                let lanes = _mm_loadu_si128(PACK4[m as usize].as_ptr() as *const __m128i);
                let jv = _mm_setr_epi32(
                    *self.cell_items.get_unchecked(q[0]) as i32,
                    *self.cell_items.get_unchecked(q[1]) as i32,
                    *self.cell_items.get_unchecked(q[2]) as i32,
                    *self.cell_items.get_unchecked(q[3]) as i32,
                );
                let jpk = _mm_castps_si128(_mm_permutevar_ps(_mm_castsi128_ps(jv), lanes));
                _mm_storeu_si128(jp.add(nj) as *mut __m128i, jpk);
                let cpk = _mm_castps_si128(_mm_permutevar_ps(_mm_castsi128_ps(code), lanes));
                let cb = _mm_cvtsi128_si32(_mm_shuffle_epi8(cpk, bytes));
                (sp_.add(nj) as *mut i32).write_unaligned(cb);
                nj += m.count_ones() as usize;
                k += 4;
            }
            (k, nj)
        }
    }

    /// The distance test of `scan_scalar` for the candidates at places `q`: the mask of those
    /// within the cut-off at their nearest image, and their image codes 3 (kx + 1) + kz + 1.
    ///
    /// # Safety
    /// The CPU has AVX2; every q in range of `cell_items`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn test4(&self, probe: &Probe, q: [usize; 4]) -> (u32, std::arch::x86_64::__m128i) {
        use std::arch::x86_64::*;
        // SAFETY: the caller upholds this function's `# Safety` contract.
        unsafe {
            let splat = _mm256_set1_pd;
            let [xj, yj, zj, rj] = crate::support::simd::rows4(self.cand.pos.as_ptr().cast(), q);
            let one = splat(1.0);
            // the nearest image: k = (d > h) − (d < −h), as ±1.0 or 0.0, then d − k L
            let image = |d: __m256d, h: f64, l: f64| {
                let gt = _mm256_and_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(d, splat(h)), one);
                let lt = _mm256_and_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(d, splat(-h)), one);
                let k = _mm256_sub_pd(gt, lt);
                (k, _mm256_sub_pd(d, _mm256_mul_pd(k, splat(l))))
            };
            let (kx, dx) = image(
                _mm256_sub_pd(splat(probe.x[0]), xj),
                self.hx,
                self.sim_box.lx,
            );
            let dy = _mm256_sub_pd(splat(probe.x[1]), yj);
            let (kz, dz) = image(
                _mm256_sub_pd(splat(probe.x[2]), zj),
                self.hz,
                self.sim_box.lz,
            );
            let n2 = _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)),
                _mm256_mul_pd(dz, dz),
            );
            let rc = _mm256_add_pd(_mm256_add_pd(splat(probe.r), rj), splat(self.skin));
            let m = _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(n2, _mm256_mul_pd(rc, rc)));
            // exact small integers
            let code = _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(splat(3.0), _mm256_add_pd(kx, one)), kz),
                one,
            );
            (m as u32, _mm256_cvtpd_epi32(code))
        }
    }
}

/// What the pair search reads of each candidate sphere, copied in `cell_items` order, so that a
/// cell's candidates lie side by side in memory.
struct Candidates {
    pos: Vec<Pos>,
    body: Vec<u32>,
    frozen: Vec<bool>,
}

impl Candidates {
    fn in_cell_order(sp: &Spheres, frozen: &[bool], cell_items: &[u32]) -> Candidates {
        Candidates {
            pos: cell_items.iter().map(|&j| sp.pos[j as usize]).collect(),
            body: cell_items.iter().map(|&j| sp.body[j as usize]).collect(),
            frozen: cell_items.iter().map(|&j| frozen[j as usize]).collect(),
        }
    }
}

/// A cell's neighbourhood: the cells `cells[..n]` (27, fewer at the top and bottom), in the
/// order y, then z, then x, each from −1 to +1, and how many spheres they hold.
#[derive(Clone, Copy)]
struct Stencil {
    n: u8,
    cells: [u32; 27],
    items: u32,
}

/// The sphere whose partners [`PairSearch::scan_cell`] seeks: index, centre [d], radius [d],
/// whether frozen, body.
#[derive(Clone, Copy)]
struct Probe {
    i: usize,
    x: V3,
    r: f64,
    frozen: bool,
    body: u32,
}

/// The row-major pair arrays of a build: chunks joined in sphere order.
struct PairRows {
    pair_i: Vec<u32>,
    pair_j: Vec<u32>,
    image: Vec<u8>,
    row_start: Vec<u32>,
}

/// Join the chunks' rows into the list's arrays (pair i of each pair, row starts), in sphere
/// order.
fn concatenate_rows(chunks: Vec<ChunkPairs>, n: usize) -> PairRows {
    let total: usize = chunks.iter().map(|c| c.1.len()).sum();
    let mut pair_i = Vec::with_capacity(total);
    let mut pair_j = Vec::with_capacity(total);
    let mut image = Vec::with_capacity(total);
    let mut row_start = Vec::with_capacity(n + 1);
    row_start.push(0u32);
    let mut i = 0u32;
    for (counts, js, shifts) in chunks {
        for c in counts {
            for _ in 0..c {
                pair_i.push(i);
            }
            row_start.push(row_start.last().unwrap() + c);
            i += 1;
        }
        pair_j.extend_from_slice(&js);
        image.extend_from_slice(&shifts);
    }
    PairRows {
        pair_i,
        pair_j,
        image,
        row_start,
    }
}

/// The transposed index (trans_start, trans_pair): the pairs in which each of the `n` spheres
/// is the second partner, in pair order (a counting sort of `pair_j`).
fn transpose(pair_j: &[u32], n: usize) -> (Vec<u32>, Vec<u32>) {
    let mut trans_start = vec![0u32; n + 1];
    for &j in pair_j {
        trans_start[j as usize + 1] += 1;
    }
    for k in 0..n {
        trans_start[k + 1] += trans_start[k];
    }
    let mut fill = trans_start.clone();
    let mut trans_pair = vec![0u32; pair_j.len()];
    for (k, &j) in pair_j.iter().enumerate() {
        trans_pair[fill[j as usize] as usize] = k as u32;
        fill[j as usize] += 1;
    }
    (trans_start, trans_pair)
}

/// The nine image shifts (kx − 1, 0, kz − 1)·(lx, lz) [d], indexed by code 3·kx + kz.
fn image_shift_table(sim_box: &SimBox) -> [V3; 9] {
    let mut table = [[0.0; 3]; 9];
    for kx in 0..3 {
        for kz in 0..3 {
            table[3 * kx + kz] = [
                (kx as f64 - 1.0) * sim_box.lx,
                0.0,
                (kz as f64 - 1.0) * sim_box.lz,
            ];
        }
    }
    table
}

/// The nine image shifts by component, for the vector distance pass and gather
/// ([`crate::engine::contact::touch`], [`crate::engine::contact::gather`]), made once per build
/// rather than in each of their calls.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct ShiftColumns {
    /// The shifts' x components [d], by image code.
    pub x: [f64; 9],
    /// The shifts' z components [d], by image code.
    pub z: [f64; 9],
    /// Every shift's y is +0.0, as in a box periodic in x and z only (every chute), so the
    /// vector passes leave it out: d − (+0.0) is d bit for bit, NaN and −0.0 included. When
    /// false (the default, and any other box) they take the scalar path.
    pub y_zero: bool,
}

/// Equal bit for bit (so −0.0 ≠ +0.0 and a NaN equals itself): what the vector passes need.
impl PartialEq for ShiftColumns {
    fn eq(&self, o: &ShiftColumns) -> bool {
        let bits = |a: &[f64; 9]| a.map(f64::to_bits);
        bits(&self.x) == bits(&o.x) && bits(&self.z) == bits(&o.z) && self.y_zero == o.y_zero
    }
}

impl ShiftColumns {
    pub(crate) fn of(table: &[V3; 9]) -> ShiftColumns {
        ShiftColumns {
            x: table.map(|s| s[0]),
            z: table.map(|s| s[2]),
            y_zero: table.iter().all(|s| s[1].to_bits() == 0),
        }
    }
}

/// Cell index `c` ∈ [−1, n] wrapped into 0..n (no division).
#[inline(always)]
fn wrap_cell(c: i64, n: usize) -> usize {
    let n = n as i64;
    (if c < 0 {
        c + n
    } else if c >= n {
        c - n
    } else {
        c
    }) as usize
}

/// A cell grid over the box: periodic in x and z, bounded in y by the spheres' extent.
pub struct CellGrid {
    pub nx: usize,
    pub ny: usize,
    pub nz: usize,
    wx: f64,
    wy: f64,
    wz: f64,
    y0: f64,
    lx: f64,
    lz: f64,
}

impl CellGrid {
    /// Cells at least `cutoff` wide; at least 3 per periodic direction.
    pub fn new(x: &[V3], sim_box: &SimBox, cutoff: f64) -> CellGrid {
        let (mut ylo, mut yhi) = (f64::INFINITY, f64::NEG_INFINITY);
        for p in x {
            ylo = ylo.min(p[1]);
            yhi = yhi.max(p[1]);
        }
        if !ylo.is_finite() {
            ylo = 0.0;
            yhi = 0.0;
        }
        let nx = ((sim_box.lx / cutoff).floor() as usize).max(3);
        let nz = ((sim_box.lz / cutoff).floor() as usize).max(3);
        let ny = (((yhi - ylo) / cutoff).floor() as usize + 1).max(1);
        CellGrid {
            nx,
            ny,
            nz,
            wx: sim_box.lx / nx as f64,
            wy: cutoff,
            wz: sim_box.lz / nz as f64,
            y0: ylo,
            lx: sim_box.lx,
            lz: sim_box.lz,
        }
    }

    #[inline]
    pub fn index(&self, x: usize, y: usize, z: usize) -> usize {
        (y * self.nz + z) * self.nx + x
    }

    pub fn n_cells(&self) -> usize {
        self.nx * self.ny * self.nz
    }

    /// The (x, y, z) cell of a position.
    #[inline]
    pub fn cell_of(&self, p: V3) -> (usize, usize, usize) {
        let xw = p[0].rem_euclid(self.lx);
        let zw = p[2].rem_euclid(self.lz);
        let cx = ((xw / self.wx) as usize).min(self.nx - 1);
        let cz = ((zw / self.wz) as usize).min(self.nz - 1);
        let cy = (((p[1] - self.y0) / self.wy).max(0.0) as usize).min(self.ny - 1);
        (cx, cy, cz)
    }

    /// Every cell's neighbourhood (periodic in x and z, bounded in y), indexed like the cells;
    /// `cell_start` (from [`CellGrid::bin`]) gives the spheres each holds.
    fn stencils(&self, cell_start: &[u32]) -> Vec<Stencil> {
        let mut out = Vec::with_capacity(self.n_cells());
        for cy in 0..self.ny {
            for cz in 0..self.nz {
                for cx in 0..self.nx {
                    let mut st = Stencil {
                        n: 0,
                        cells: [0; 27],
                        items: 0,
                    };
                    for dy in -1i64..=1 {
                        let y = cy as i64 + dy;
                        if y < 0 || y >= self.ny as i64 {
                            continue;
                        }
                        for dz in -1i64..=1 {
                            let z = wrap_cell(cz as i64 + dz, self.nz);
                            for dx in -1i64..=1 {
                                let x = wrap_cell(cx as i64 + dx, self.nx);
                                let c = self.index(x, y as usize, z);
                                st.cells[st.n as usize] = c as u32;
                                st.n += 1;
                                st.items += cell_start[c + 1] - cell_start[c];
                            }
                        }
                    }
                    out.push(st);
                }
            }
        }
        debug_assert_eq!(out.len(), self.n_cells());
        out
    }

    /// Counting sort of the spheres into cells: (cell_start, items, cell of each sphere).
    #[allow(clippy::type_complexity)]
    pub fn bin(&self, x: &[V3]) -> (Vec<u32>, Vec<u32>, Vec<(u32, u32, u32)>) {
        let cells: Vec<(u32, u32, u32)> = x
            .iter()
            .map(|&p| {
                let (a, b, c) = self.cell_of(p);
                (a as u32, b as u32, c as u32)
            })
            .collect();
        let nc = self.n_cells();
        let mut start = vec![0u32; nc + 1];
        for &(a, b, c) in &cells {
            start[self.index(a as usize, b as usize, c as usize) + 1] += 1;
        }
        for k in 0..nc {
            start[k + 1] += start[k];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; x.len()];
        for (i, &(a, b, c)) in cells.iter().enumerate() {
            let cell = self.index(a as usize, b as usize, c as usize);
            items[fill[cell] as usize] = i as u32;
            fill[cell] += 1;
        }
        (start, items, cells)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::state::{Kin, Pos};
    use crate::support::rng::Rng;

    /// Random spheres of two sizes in a periodic box (so a cell's spheres are far apart in
    /// index), some in pairs of one body, some frozen: the list holds, row by row, exactly the
    /// pairs j > i that a search over every pair at the nearest image finds, each with the image
    /// shift that brings it there, and the scalar and vector scans agree pair for pair.
    #[test]
    fn the_list_is_every_pair_within_the_cutoff() {
        let mut rng = Rng::new(7);
        let n = 900;
        let sim_box = SimBox { lx: 9.0, lz: 7.5 };
        let mut sp = Spheres::default();
        for k in 0..n {
            let r = if rng.below(3) == 0 { 0.581 } else { 0.5 };
            sp.pos.push(Pos {
                x: [
                    rng.range(0.0, sim_box.lx),
                    rng.range(0.0, 6.0),
                    rng.range(0.0, sim_box.lz),
                ],
                r,
            });
            sp.kin.push(Kin {
                frozen: (k % 11 == 0) as u32,
                ..Kin::default()
            });
            // the first 200 spheres in bodies of two (2m, 2m + 1), the rest alone
            let body = if k < 200 { k / 2 } else { 1000 + k };
            sp.body.push(body as u32);
            sp.id.push(k as u32);
        }
        let skin = 0.2;
        let mut nl = NeighborList::new(skin);
        nl.build(&sp, &sim_box);
        // the scalar scan gives the very same list as the vector one (where the CPU has it)
        let mut scalar = NeighborList::new(skin);
        scalar.build_with(&sp, &sim_box, false);
        assert_eq!(nl.pair_i, scalar.pair_i);
        assert_eq!(nl.pair_j, scalar.pair_j);
        assert_eq!(nl.image, scalar.image);
        assert_eq!(nl.row_start, scalar.row_start);
        let mut brute = vec![Vec::new(); n];
        for (i, row) in brute.iter_mut().enumerate() {
            for j in i + 1..n {
                if sp.body[i] == sp.body[j] || (sp.frozen(i) && sp.frozen(j)) {
                    continue;
                }
                let d = vec3::sub(sp.pos[i].x, sp.pos[j].x);
                let s = sim_box.min_image_shift(d);
                let rc = sp.pos[i].r + sp.pos[j].r + skin;
                if vec3::norm2(vec3::sub(d, s)) < rc * rc {
                    row.push((j as u32, s));
                }
            }
        }
        let total: usize = brute.iter().map(Vec::len).sum();
        assert!(total > 2 * n, "{total} pairs: too few to test");
        for (i, want) in brute.iter_mut().enumerate() {
            let (lo, hi) = (nl.row_start[i] as usize, nl.row_start[i + 1] as usize);
            let mut got: Vec<(u32, V3)> = (lo..hi)
                .map(|k| {
                    assert_eq!(nl.pair_i[k] as usize, i);
                    (nl.pair_j[k], nl.shift_table[nl.image[k] as usize])
                })
                .collect();
            got.sort_by_key(|p| p.0);
            want.sort_by_key(|p| p.0);
            assert_eq!(&got, want, "row {i}");
        }
        // the shifts by component, made by the build and again for a list read back from a
        // checkpoint (without them the vector passes would fall back to the scalar path)
        let cols = ShiftColumns::of(&nl.shift_table);
        assert!(cols.y_zero && cols.x[0] == -sim_box.lx && cols.z[8] == sim_box.lz);
        assert_eq!(nl.shift_columns, cols);
        let bytes = postcard::to_stdvec(&nl).unwrap();
        let mut back: NeighborList = postcard::from_bytes(&bytes).unwrap();
        assert!(!back.shift_columns.y_zero, "not serialized");
        assert!(back.validate(n));
        assert_eq!(back.shift_columns, cols);
    }
}
