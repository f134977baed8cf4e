//! The fused step: contact forces, plate contacts and every body's time step in one pass over
//! memory.
//!
//! In the contact loop a sphere's force is final at the end of its own row (no later row names
//! it, [`crate::engine::contact::kernel`]). So at that moment its plate contact is added, and when it is
//! the last sphere of its body, the body's second half kick of this step and the first half kick,
//! drift and sphere update of the next ([`crate::engine::integrate::body_step`]) are done there, while
//! its data is still in cache. The new sphere positions and velocities go to a second buffer,
//! because later rows (and, with threads, the other blocks) still read the current ones; the
//! buffers are swapped after the pass.
//!
//! A spherical body's state lives in its sphere's arrays during fused steps (its own `x`, `v` and
//! `omega` are copied back before a plain step or a rebuild: `Solver::sync_bodies`), which
//! saves a stream of body data per step.
//!
//! Every sphere and body sees exactly the operations of the separate passes (contacts, then the
//! plate, then [`crate::engine::integrate::fused_final_initial`]) in the same order, so the trajectory has
//! the same bits as the unfused step, for any number of threads.

use crate::engine::contact::kernel::{Finish, View};
use crate::engine::contact::law::{plate_pair, DampingTable, LawParams};
use crate::engine::dumbbell_lanes;
use crate::engine::integrate::{body_step, sphere_step, BodyPtrs};
use crate::engine::state::{displacement, merge_displacements, Kin, Pos};
use crate::geometry::body::Species;
use crate::support::vec3::{self, V3};

/// The plate contacts of the spheres near the plate.
pub(crate) struct Plate<'a> {
    pub law: LawParams,
    pub damping: &'a DampingTable,
    /// Candidate spheres, ascending.
    pub list: &'a [u32],
    /// Force from the plate on each candidate [mg].
    pub force: *mut V3,
    /// Plate springs, per sphere.
    pub shear: *mut V3,
    pub update: bool,
}

/// What [`crate::engine::contact::kernel::accumulate_with`] does with each final sphere in a fused step.
pub(crate) struct StepFinish<'a> {
    pub species: &'a [Species],
    /// Body of each sphere.
    pub body: &'a [u32],
    pub body_species: &'a [u16],
    pub first_sphere: &'a [u32],
    /// Current sphere positions and velocities (read; written in place by the serial pass only
    /// for spheres the loop is done with).
    pub pos: View<'a, Pos>,
    pub kin: View<'a, Kin>,
    pub ptrs: BodyPtrs,
    pub plate: Option<Plate<'a>>,
    pub dt: f64,
    pub gravity: V3,
}

// SAFETY: the raw pointers are written only as the `Finish` contract allows (the slots of the
// final sphere, of its body and of that body's spheres, owned by one block).
unsafe impl Sync for StepFinish<'_> {}

/// Per-block accumulator: largest squared displacement since the last build, first non-finite
/// sphere, the block's position in the plate list, and the dumbbells waiting for their lanes.
pub(crate) struct Acc {
    pub d2: f64,
    pub bad: Option<usize>,
    plate_at: usize,
    lanes: Waiting,
}

/// Final dumbbells of one species, gathered across batches of the contact loop until
/// [`dumbbell_lanes::LANES`] of them fill the lanes (a batch of 128 pairs finishes about twelve
/// bodies). A final body's spheres are read by no later pair, so its step may wait until the
/// lanes are full or the block's rows end; each body's step is the same either way.
struct Waiting {
    items: [(usize, usize); dumbbell_lanes::LANES],
    n: usize,
    species: usize,
}

impl Waiting {
    fn new() -> Waiting {
        Waiting {
            items: [(0, 0); dumbbell_lanes::LANES],
            n: 0,
            species: 0,
        }
    }
}

impl<'a> StepFinish<'a> {
    /// The plate contact of sphere i, if it is a candidate.
    #[inline(always)]
    unsafe fn plate(&self, i: usize, acc: &mut Acc, sf: *mut V3, st: *mut V3) {
        // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
        // operation below relies.
        unsafe {
            if let Some(pl) = &self.plate {
                if acc.plate_at < pl.list.len() && pl.list[acc.plate_at] as usize == i {
                    let wf = &mut *pl.force.add(acc.plate_at);
                    let (p, k) = (self.pos.get_unchecked(i), self.kin.get_unchecked(i));
                    match plate_pair(
                        &pl.law,
                        pl.damping,
                        p,
                        k,
                        &mut *pl.shear.add(i),
                        self.dt,
                        pl.update,
                    ) {
                        Some((ff, ww)) => {
                            *wf = ff;
                            let f = &mut *sf.add(i);
                            *f = vec3::add(*f, ff);
                            let t = &mut *st.add(i);
                            *t = vec3::sub(*t, vec3::scale(ww, p.r));
                        }
                        None => *wf = [0.0; 3],
                    }
                    acc.plate_at += 1;
                }
            }
        }
    }

    /// The steps of the waiting dumbbells, in lanes; none wait after it.
    ///
    /// # Safety
    /// As for [`Finish::done`], for each waiting body (final, of this block).
    #[inline(always)]
    unsafe fn flush(&self, w: &mut Waiting, sf: *mut V3, st: *mut V3) -> (f64, Option<usize>) {
        if w.n == 0 {
            return (0.0, None);
        }
        let (sp, items) = (&self.species[w.species], &w.items[..w.n]);
        w.n = 0;
        // SAFETY: as above (the caller's contract).
        unsafe { dumbbell_lanes::steps(&self.ptrs, sf, st, sp, items, self.dt, self.gravity) }
    }

    /// (body, first sphere, species) when sphere i is the last of a mobile body.
    #[inline(always)]
    unsafe fn last_of_body(&self, i: usize) -> Option<(usize, usize, &'a Species)> {
        // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
        // operation below relies.
        unsafe {
            let b = *self.body.get_unchecked(i);
            if i + 1 < self.body.len() && *self.body.get_unchecked(i + 1) == b {
                return None; // not the body's last sphere
            }
            let b = b as usize;
            let sp = &self.species[self.body_species[b] as usize];
            if sp.frozen {
                return None; // its forces stay for the base force; cleared after the pass
            }
            let f0 = self.first_sphere[b] as usize;
            debug_assert!(f0 + sp.radii.len() == i + 1);
            Some((b, f0, sp))
        }
    }
}

impl Finish for StepFinish<'_> {
    type Acc = Acc;

    fn begin(&self, lo: usize) -> Acc {
        let plate_at = self
            .plate
            .as_ref()
            .map_or(0, |p| p.list.partition_point(|&w| (w as usize) < lo));
        Acc {
            d2: 0.0,
            bad: None,
            plate_at,
            lanes: Waiting::new(),
        }
    }

    #[inline(always)]
    unsafe fn done(&self, i: usize, acc: &mut Acc, sf: *mut V3, st: *mut V3) {
        // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
        // operation below relies.
        unsafe {
            self.plate(i, acc, sf, st);
            if let Some((b, f0, sp)) = self.last_of_body(i) {
                let (d2, bad) = if sp.spherical {
                    displacement(
                        sphere_step(&self.ptrs, sf, st, sp, b, f0, self.dt, self.gravity),
                        f0,
                    )
                } else {
                    body_step(&self.ptrs, sf, st, sp, b, f0, self.dt, self.gravity)
                };
                (acc.d2, acc.bad) = merge_displacements((acc.d2, acc.bad), (d2, bad));
            }
        }
    }

    /// The plate contacts of the range first (a sphere's comes before its body's step, as in
    /// `done`), then the body steps; dumbbells go to [`dumbbell_lanes`] sixteen at a time.
    #[inline(always)]
    unsafe fn done_range(&self, lo: usize, hi: usize, acc: &mut Acc, sf: *mut V3, st: *mut V3) {
        // SAFETY: the caller upholds this function's `# Safety` contract, on which each unsafe
        // operation below relies.
        unsafe {
            for i in lo..hi {
                self.plate(i, acc, sf, st);
            }
            let mut moved = (acc.d2, acc.bad);
            // the spheres' finite displacements, as one maximum (exact in any order; a
            // non-finite one is merged with its sphere's index at once)
            let mut d2_spheres = 0.0f64;
            for i in lo..hi {
                let Some((b, f0, sp)) = self.last_of_body(i) else {
                    continue;
                };
                if sp.spherical {
                    let d2 = sphere_step(&self.ptrs, sf, st, sp, b, f0, self.dt, self.gravity);
                    if d2.is_finite() {
                        d2_spheres = if d2 > d2_spheres { d2 } else { d2_spheres };
                    } else {
                        moved = merge_displacements(moved, displacement(d2, f0));
                    }
                } else if dumbbell_lanes::fits(sp) {
                    let s = *self.body_species.get_unchecked(b) as usize;
                    let w = &mut acc.lanes;
                    if w.n == dumbbell_lanes::LANES || (w.n > 0 && s != w.species) {
                        moved = merge_displacements(moved, self.flush(w, sf, st));
                    }
                    w.species = s;
                    w.items[w.n] = (b, f0);
                    w.n += 1;
                } else {
                    let r = body_step(&self.ptrs, sf, st, sp, b, f0, self.dt, self.gravity);
                    moved = merge_displacements(moved, r);
                }
            }
            (acc.d2, acc.bad) = merge_displacements(moved, (d2_spheres, None));
        }
    }

    unsafe fn end(&self, acc: &mut Acc, sf: *mut V3, st: *mut V3) {
        // SAFETY: the waiting bodies are final and this block's (the caller's contract).
        unsafe {
            let r = self.flush(&mut acc.lanes, sf, st);
            (acc.d2, acc.bad) = merge_displacements((acc.d2, acc.bad), r);
        }
    }

    fn merge(a: Acc, b: Acc) -> Acc {
        let (d2, bad) = merge_displacements((a.d2, a.bad), (b.d2, b.bad));
        debug_assert!(
            a.lanes.n == 0 && b.lanes.n == 0,
            "a block ended with bodies waiting"
        );
        Acc {
            d2,
            bad,
            plate_at: 0,
            lanes: Waiting::new(),
        }
    }

    fn body_aligned(&self) -> Option<&[u32]> {
        Some(self.body)
    }
}
