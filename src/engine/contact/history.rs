//! The one owner of tangential contact history.
//!
//! The spring s of each sphere–sphere contact is stored aligned with the current neighbour list
//! (`shear[k]` belongs to pair k, from the first sphere's side), and is keyed for everything else by
//! the stable ids of the two spheres: when the list is rebuilt or the spheres are re-sorted, the
//! springs are carried to the new list by id, and a checkpoint writes them with the list.
//! Analysis code gets `&ContactHistory` (read-only) through [`ContactHistory::active`].

use crate::engine::neighbor::NeighborList;
use crate::support::vec3::V3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Tangential springs, one per listed pair [d].
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct ContactHistory {
    pub shear: Vec<V3>,
    /// Non-zero where `shear[k]` may be non-zero (the contact loop's skip list; derived, not
    /// saved: [`ContactHistory::sync_live`] rebuilds it from the springs).
    #[serde(skip)]
    pub live: Vec<u8>,
}

/// One active contact as seen from outside the solver: the lower sphere id first, and the spring
/// seen from that sphere.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactSpring {
    pub id_a: u32,
    pub id_b: u32,
    pub shear: V3,
}

impl ContactHistory {
    /// Carry the springs of `old` (over sphere indices `old_index_of_id`) onto `new` (over the
    /// current ids `id`). Pairs without a spring start at zero.
    pub fn transfer(
        &self,
        old: &NeighborList,
        old_index_of_id: &[u32],
        new: &NeighborList,
        id: &[u32],
    ) -> ContactHistory {
        let shear = (&new.pair_i, &new.pair_j)
            .into_par_iter()
            .with_min_len(4096)
            .map(|(&i, &j)| {
                if old.row_start.is_empty() || self.shear.is_empty() {
                    return [0.0; 3];
                }
                let oi = old_index_of_id[id[i as usize] as usize] as usize;
                let oj = old_index_of_id[id[j as usize] as usize] as usize;
                let (lo, hi, sign) = if oi < oj {
                    (oi, oj, 1.0)
                } else {
                    (oj, oi, -1.0)
                };
                match old.find(lo, hi) {
                    Some(k) => {
                        let s = self.shear[k];
                        [sign * s[0], sign * s[1], sign * s[2]]
                    }
                    None => [0.0; 3],
                }
            })
            .collect();
        let mut h = ContactHistory {
            shear,
            live: Vec::new(),
        };
        h.sync_live();
        h
    }

    /// Rebuild `live` from the springs when it does not match them (after a load).
    pub fn sync_live(&mut self) {
        if self.live.len() != self.shear.len() {
            self.live = self.shear.iter().map(|s| (*s != [0.0; 3]) as u8).collect();
        }
    }

    /// Every non-zero spring, keyed by (lower id, higher id), sorted by key.
    pub fn active(&self, list: &NeighborList, id: &[u32]) -> Vec<ContactSpring> {
        let mut out: Vec<ContactSpring> = (0..list.n_pairs())
            .filter(|&k| self.shear[k] != [0.0; 3])
            .map(|k| {
                let a = id[list.pair_i[k] as usize];
                let b = id[list.pair_j[k] as usize];
                let s = self.shear[k];
                if a < b {
                    ContactSpring {
                        id_a: a,
                        id_b: b,
                        shear: s,
                    }
                } else {
                    ContactSpring {
                        id_a: b,
                        id_b: a,
                        shear: [-s[0], -s[1], -s[2]],
                    }
                }
            })
            .collect();
        out.sort_by_key(|c| (c.id_a, c.id_b));
        out
    }
}
