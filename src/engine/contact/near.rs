//! The near pairs: the listed pairs that can touch before the list's closing bound grows past
//! their gap at the last build, the only ones the distance pass needs to test.
//!
//! A pair is listed when its gap at the build, g₀ = |r(0)| − R_i − R_j, is below the skin. Both
//! rebuild rules bound how far any listed gap can have closed since the build
//! ([`crate::engine::rebuild`]): by b = 2e + (2 R_max + skin) G τ under the flow rule (e the larger
//! of the largest deviation of a mobile sphere from the flow reference and the base's largest
//! |u| τ, G the profile's Lipschitz constant) and by
//! b = 2e under the displacement test (e the largest displacement). So
//!
//!   gap(τ) ≥ g₀ − b(τ),
//!
//! and a pair with g₀ > b(τ) does not touch at τ: its distance test would say "no", its spring
//! is zero and stays zero. The rule rebuilds the list once b reaches the skin; before that, a
//! distance pass over the pairs with g₀ ≤ L for a level L ≥ b finds every touching pair. Early
//! in a list's life b is small, so the pass skips the pairs whose gap is wider than it
//! (measured: 16 % of the listed pairs on the `spheres` deck, 23 % on `dumbbells`, 32 % on the
//! full-depth EV2 state).
//!
//! The skipped pairs contribute nothing to any force sum (a pair that does not touch adds no
//! term), and the near pairs keep the list's pair order, so every sphere receives the same terms
//! in the same order: the bits are those of the pass over every pair.
//!
//! The levels are fixed fractions of the skin ([`LEVELS`]); when the bound passes the current
//! level the near pairs are chosen again (a pass over the pairs: once per level in a list's
//! life, and after each synchronised step, an output step, whose pass tests every pair).
//! A pair whose spring may be non-zero (its `live` flag) is always kept, so every pair outside
//! the near pairs has a zero spring and a clear flag.

use crate::engine::neighbor::NeighborList;
use crate::engine::state::Pos;

/// The levels are `skin · m / LEVELS`, m = 1..LEVELS − 1 (at the last the near pairs would be
/// all pairs).
pub const LEVELS: u32 = 8;

/// Stored gaps are lowered by this much [d] below the f64 gap (which is then rounded down to
/// `f32`), far above the f64 rounding of the gap and of the bound (about 10⁻¹⁶ d).
const GAP_MARGIN: f64 = 1e-6;

/// The bound is raised by this share before a level is chosen for it (the rule's own margin,
/// `engine::rebuild`, is 10⁻⁶ of the skin).
const BOUND_MARGIN: f64 = 1e-9;

/// The gap at the build of each listed pair [d], lowered by [`GAP_MARGIN`]: g₀ = |x_i − x_j −
/// shift| − R_i − R_j from the list's build positions (the radii from `pos`).
pub fn gaps(nl: &NeighborList, pos: &[Pos]) -> Vec<f32> {
    let x = nl.x_build();
    (0..nl.n_pairs())
        .map(|k| {
            let (i, j) = (nl.pair_i[k] as usize, nl.pair_j[k] as usize);
            let s = nl.shift(k);
            let d = [
                x[i][0] - x[j][0] - s[0],
                x[i][1] - x[j][1] - s[1],
                x[i][2] - x[j][2] - s[2],
            ];
            let g = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() - pos[i].r - pos[j].r;
            lower_f32(g - GAP_MARGIN)
        })
        .collect()
}

/// The largest f32 not above `g` (NaN stays NaN, and is kept by [`NearPairs::new`]).
fn lower_f32(g: f64) -> f32 {
    let r = g as f32;
    if (r as f64) > g {
        r.next_down()
    } else {
        r
    }
}

/// The level for a closing bound `bound` of a list of skin `skin`: the least `skin · m /
/// LEVELS` above the bound raised by its margin (so skin / LEVELS for a bound of 0), or None
/// where that is the skin or more (every pair is near) or the bound is not a finite
/// non-negative number.
pub fn level_for(bound: f64, skin: f64) -> Option<f64> {
    if !(bound.is_finite() && bound >= 0.0 && skin > 0.0) {
        return None;
    }
    let b = bound * (1.0 + BOUND_MARGIN) + BOUND_MARGIN * skin;
    let m = (b / skin * LEVELS as f64).floor() + 1.0;
    (m < LEVELS as f64).then(|| skin * m / LEVELS as f64)
}

/// Which list a set of near pairs was chosen from (its build count, size and storage).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct ListKey {
    builds: u64,
    n_pairs: usize,
    at: usize,
}

impl ListKey {
    fn of(nl: &NeighborList) -> ListKey {
        ListKey {
            builds: nl.builds,
            n_pairs: nl.n_pairs(),
            at: nl.pair_j.as_ptr() as usize,
        }
    }
}

/// The near pairs of a list at one level, in the list's pair order, with their own `live` flags.
#[derive(Debug)]
pub struct NearPairs {
    pub(crate) list: NearList,
    /// The near pairs' `live` flags, written by the distance pass (the list's own flags of
    /// these pairs are stale until [`NearPairs::retire`]).
    pub(crate) live: Vec<u8>,
}

/// The near pairs' own copies of the pair arrays (so the distance pass reads them in sequence).
#[derive(Debug)]
pub struct NearList {
    pub(crate) pair_i: Vec<u32>,
    pub(crate) pair_j: Vec<u32>,
    pub(crate) image: Vec<u8>,
    /// The list's pair index of each near pair (ascending).
    pub(crate) map: Vec<u32>,
    /// The near pairs of row i are `row_start[i]..row_start[i + 1]`.
    pub(crate) row_start: Vec<u32>,
    /// The level L [d]: every pair with a stored gap ≤ L is here.
    level: f64,
    key: ListKey,
}

impl NearPairs {
    /// The pairs of `nl` whose stored gap (`gaps`, from [`gaps`]) is at most `level` or whose
    /// `live` flag is set (or whose gap is NaN).
    pub fn new(nl: &NeighborList, gaps: &[f32], live: &[u8], level: f64) -> NearPairs {
        let mut p = NearPairs {
            list: NearList {
                pair_i: Vec::new(),
                pair_j: Vec::new(),
                image: Vec::new(),
                map: Vec::new(),
                row_start: Vec::new(),
                level: 0.0,
                key: ListKey::of(nl),
            },
            live: Vec::new(),
        };
        p.choose(nl, gaps, live, level);
        p
    }

    /// Choose the near pairs again, as [`NearPairs::new`] does, in the same buffers (a pass over
    /// the list's pairs at each level: every array is written at the next free slot for every
    /// pair and the slot advanced for the kept ones, without a branch per pair).
    #[allow(clippy::needless_range_loop)] // one index into seven arrays
    pub fn choose(&mut self, nl: &NeighborList, gaps: &[f32], live: &[u8], level: f64) {
        let np = nl.n_pairs();
        assert!(gaps.len() == np && live.len() == np && nl.pair_i.len() == np);
        assert!(nl.pair_j.len() == np && nl.image.len() == np);
        // the least f32 at or above the level, so that no pair of stored gap ≤ level is dropped
        let level32 = {
            let r = level as f32;
            if (r as f64) < level {
                r.next_up()
            } else {
                r
            }
        };
        let l = &mut self.list;
        // one slot more than the pairs: the last pair is written before the count is known
        for v in [&mut l.pair_i, &mut l.pair_j, &mut l.map] {
            v.resize(np + 1, 0);
        }
        l.image.resize(np + 1, 0);
        self.live.resize(np + 1, 0);
        l.row_start.clear();
        let mut c = 0usize;
        for w in nl.row_start.windows(2) {
            l.row_start.push(c as u32);
            for k in w[0] as usize..w[1] as usize {
                // a NaN gap (a non-finite build) is kept
                let g = gaps[k];
                let keep = (g <= level32) | g.is_nan() | (live[k] != 0);
                l.map[c] = k as u32;
                l.pair_i[c] = nl.pair_i[k];
                l.pair_j[c] = nl.pair_j[k];
                l.image[c] = nl.image[k];
                self.live[c] = live[k];
                c += keep as usize;
            }
        }
        l.row_start.push(c as u32);
        for v in [&mut l.pair_i, &mut l.pair_j, &mut l.map] {
            v.truncate(c);
        }
        l.image.truncate(c);
        self.live.truncate(c);
        l.level = level32 as f64;
        l.key = ListKey::of(nl);
    }

    /// Give the near pairs' `live` flags back to the list's (`live`, one per listed pair).
    pub fn retire(&self, live: &mut [u8]) {
        for (&k, &l) in self.list.map.iter().zip(&self.live) {
            live[k as usize] = l;
        }
    }
}

impl NearList {
    /// Every pair with a stored gap at most this is near [d].
    pub fn level(&self) -> f64 {
        self.level
    }

    /// The number of near pairs.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }

    /// Whether these are near pairs of this very list (same build, size and storage).
    pub fn fits(&self, nl: &NeighborList) -> bool {
        self.key == ListKey::of(nl) && self.row_start.len() == nl.row_start.len()
    }
}

/// The solver's near pairs from step to step: the gaps of the current list, the near pairs of the
/// current level (their buffers kept for the next choice), and the closing bound of the
/// positions about to be evaluated.
#[derive(Debug, Default)]
pub struct NearCache {
    gaps: Vec<f32>,
    gaps_of: Option<ListKey>,
    pairs: Option<NearPairs>,
    /// Whether `pairs` are in use (their flags are the current ones).
    active: bool,
    /// (step of the positions, closing bound b there [d]).
    bound: Option<(u64, f64)>,
}

impl NearCache {
    /// The list's closing bound for the positions of step `pos_step` (after the rebuild test of
    /// those positions, or 0 right after a build from them).
    pub fn set_bound(&mut self, pos_step: u64, bound: f64) {
        self.bound = Some((pos_step, bound));
    }

    /// Give the near pairs' flags back to `live` (the flags of `nl`'s pairs) and stop using
    /// them, before a pass over every pair. Near pairs of another list (one put in the state
    /// from outside the solver, which then brings its own flags) are only dropped.
    pub fn retire(&mut self, nl: &NeighborList, live: &mut [u8]) {
        if let Some(p) = &self.pairs {
            if self.active && p.list.fits(nl) && live.len() == nl.n_pairs() {
                p.retire(live);
            }
        }
        self.active = false;
    }

    /// Stop using the near pairs and the gaps (the list is about to be replaced; its flags are
    /// made again from the springs).
    pub fn forget(&mut self) {
        self.active = false;
        self.gaps_of = None;
        self.bound = None;
    }

    /// The near pairs for the pass over `nl` at the positions `pos` of step `step`: those of
    /// the current level if the bound there is known and below the last level (chosen again
    /// when the bound has passed their level), else None, with every flag back in `live`.
    pub fn prepare(
        &mut self,
        nl: &NeighborList,
        pos: &[Pos],
        live: &mut [u8],
        step: u64,
    ) -> Option<&mut NearPairs> {
        let level = match self.bound {
            Some((s, b)) if s == step && nl.x_build().len() == pos.len() => level_for(b, nl.skin),
            _ => None,
        };
        let Some(level) = level else {
            self.retire(nl, live);
            return None;
        };
        let current = self.active
            && self
                .pairs
                .as_ref()
                .is_some_and(|p| p.list.fits(nl) && p.list.level() >= level);
        if !current {
            self.retire(nl, live);
            let key = ListKey::of(nl);
            if self.gaps_of != Some(key) {
                self.gaps = gaps(nl, pos);
                self.gaps_of = Some(key);
            }
            match &mut self.pairs {
                Some(p) => p.choose(nl, &self.gaps, live, level),
                None => self.pairs = Some(NearPairs::new(nl, &self.gaps, live, level)),
            }
            self.active = true;
        }
        self.pairs.as_mut()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::state::{Kin, SimBox, Spheres};
    use crate::support::rng::Rng;
    use crate::support::vec3;

    /// A list over random spheres in a periodic box.
    fn random_list(rng: &mut Rng, skin: f64) -> (NeighborList, Spheres) {
        let sim_box = SimBox { lx: 8.0, lz: 7.0 };
        let mut sp = Spheres::default();
        for k in 0..700u32 {
            let r = if rng.below(3) == 0 { 0.6 } else { 0.5 };
            let x = [
                rng.range(0.0, 8.0),
                rng.range(0.0, 6.0),
                rng.range(0.0, 7.0),
            ];
            sp.pos.push(Pos { x, r });
            sp.kin.push(Kin::default());
            sp.body.push(k);
            sp.id.push(k);
        }
        let mut nl = NeighborList::new(skin);
        nl.build(&sp, &sim_box);
        (nl, sp)
    }

    /// The near pairs are, row by row and in the list's order, exactly the pairs whose gap at
    /// the build is at most the level or whose flag is set; their copies and map name the
    /// list's pairs, and `retire` gives the flags back where they came from.
    #[test]
    fn near_pairs_are_the_close_and_the_live_in_list_order() {
        let mut rng = Rng::new(11);
        let skin = 0.2;
        let (nl, sp) = random_list(&mut rng, skin);
        let np = nl.n_pairs();
        let g = gaps(&nl, &sp.pos);
        let live: Vec<u8> = (0..np).map(|_| (rng.below(10) == 0) as u8).collect();
        let level = level_for(0.06, skin).unwrap();
        assert!((level - 0.075).abs() < 1e-15);
        let near = NearPairs::new(&nl, &g, &live, level);
        let gap = |k: usize| {
            let (i, j) = (nl.pair_i[k] as usize, nl.pair_j[k] as usize);
            let d = vec3::sub(vec3::sub(sp.pos[i].x, sp.pos[j].x), nl.shift(k));
            vec3::norm(d) - sp.pos[i].r - sp.pos[j].r
        };
        // every pair of gap ≤ level (or live) is near, and none wider than the stored gaps'
        // margin above it
        let within = |slack: f64| -> Vec<u32> {
            (0..np)
                .filter(|&k| gap(k) <= level + slack || live[k] != 0)
                .map(|k| k as u32)
                .collect()
        };
        let (least, most) = (within(0.0), within(2e-6));
        assert!(
            least.len() > np / 10 && most.len() < np * 9 / 10,
            "{} of {np}",
            least.len()
        );
        let map = &near.list.map;
        assert!(map.windows(2).all(|w| w[0] < w[1]), "in the list's order");
        assert!(least.iter().all(|k| map.binary_search(k).is_ok()));
        assert!(map.iter().all(|k| most.binary_search(k).is_ok()));
        assert!(near.list.fits(&nl) && near.list.level() >= level);
        for (m, &k) in near.list.map.iter().enumerate() {
            let k = k as usize;
            assert!((g[k] as f64) <= gap(k) && gap(k) - (g[k] as f64) < 2e-6);
            assert_eq!(near.list.pair_i[m], nl.pair_i[k]);
            assert_eq!(near.list.pair_j[m], nl.pair_j[k]);
            assert_eq!(near.list.image[m], nl.image[k]);
            assert_eq!(near.live[m], live[k]);
            let i = nl.pair_i[k] as usize;
            assert!(
                near.list.row_start[i] as usize <= m && m < near.list.row_start[i + 1] as usize
            );
        }
        // flags written in the near pairs' own array go back to the list's
        let mut near = near;
        near.live.iter_mut().for_each(|l| *l ^= 1);
        let mut back = live.clone();
        let flipped: Vec<usize> = near.list.map.iter().map(|&k| k as usize).collect();
        near.retire(&mut back);
        for k in 0..np {
            assert_eq!(back[k] != live[k], flipped.contains(&k), "pair {k}");
        }
    }

    /// The cache keeps its near pairs while the bound stays below their level, chooses them
    /// again above it, takes every pair at the last level or for another step's positions, and
    /// never gives flags to another list.
    #[test]
    fn the_cache_follows_the_bound() {
        let mut rng = Rng::new(5);
        let skin = 0.2;
        let (nl, sp) = random_list(&mut rng, skin);
        let mut live = vec![0u8; nl.n_pairs()];
        let mut c = NearCache::default();
        assert!(
            c.prepare(&nl, &sp.pos, &mut live, 7).is_none(),
            "no bound yet"
        );
        c.set_bound(7, 0.01);
        let n1 = c.prepare(&nl, &sp.pos, &mut live, 7).unwrap().list.len();
        c.set_bound(8, 0.02); // the same level, 0.025
        let p = c.prepare(&nl, &sp.pos, &mut live, 8).unwrap();
        assert_eq!(p.list.len(), n1);
        p.live[0] = 1; // as a pass would write it
        let k0 = p.list.map[0] as usize;
        c.set_bound(9, 0.03);
        let n3 = c.prepare(&nl, &sp.pos, &mut live, 9).unwrap().list.len();
        assert!(n3 > n1, "{n3} {n1}");
        assert_eq!(live[k0], 1, "the flag came back before the new choice");
        assert!(
            c.prepare(&nl, &sp.pos, &mut live, 10).is_none(),
            "a bound of step 9 only"
        );
        c.set_bound(10, 0.18);
        assert!(
            c.prepare(&nl, &sp.pos, &mut live, 10).is_none(),
            "the last level"
        );
        c.set_bound(11, 0.0);
        assert!(c.prepare(&nl, &sp.pos, &mut live, 11).is_some());
        let (other, _) = random_list(&mut Rng::new(6), skin);
        let mut other_live = vec![9u8; other.n_pairs()];
        c.retire(&other, &mut other_live);
        assert!(
            other_live.iter().all(|&l| l == 9),
            "flags only to their own list"
        );
    }

    #[test]
    fn levels_cover_the_bound_and_stop_below_the_skin() {
        let skin = 0.1;
        assert_eq!(level_for(0.0, skin), Some(skin / 8.0));
        for b in [0.0, 1e-9, 0.0124, 0.0125, 0.03, 0.0874] {
            let l = level_for(b, skin).unwrap();
            assert!(l >= b && l < skin, "{b} {l}");
        }
        assert_eq!(level_for(0.0875, skin), None, "the last level is the skin");
        assert_eq!(level_for(0.2, skin), None);
        assert_eq!(level_for(f64::NAN, skin), None);
        assert_eq!(level_for(-1.0, skin), None);
        assert_eq!(
            level_for(1e300, skin),
            None,
            "no overflow of the level count"
        );
        assert_eq!(level_for(1e300, 1e-300), None);
    }

    #[test]
    fn stored_gaps_never_exceed_the_gap() {
        for g in [0.0, 1e-7, 0.012_345_678_9, 0.099_999_999, -0.003, 1.0 / 3.0] {
            let s = lower_f32(g);
            assert!((s as f64) <= g && (g - s as f64) < 1e-7, "{g} {s}");
        }
        assert!(lower_f32(f64::NAN).is_nan());
    }
}
