//! When the Verlet list must be rebuilt: the displacement rule of LAMMPS (`neigh_modify check
//! yes`), or the flow rule, which measures each sphere's displacement against the mean flow.
//!
//! **Why.** On a chute the layer slides as a whole: its top moves at 5–8 √(gd) while the spheres
//! move only a little against their neighbours. The displacement rule rebuilds whenever the
//! fastest sphere has moved skin/2, every ~150 steps at full depth (skin 0.2 d, dt 10⁻⁴). What
//! can close the skin is the motion of a pair against each other, which the mean flow u(y) x̂
//! does only through its shear.
//!
//! **The bound.** At the build, u(y) is a continuous, piecewise-linear profile of the spheres'
//! mean v_x with height, Lipschitz with constant G = max |du/dy|. Sphere k's deviation from the
//! flow after a time τ is e_k = x_k(τ) − x_k(0) − u(y_k(0)) τ x̂. For a pair with the fixed image
//! shift of the list, r_ij(τ) = r_ij(0) + e_i − e_j + (u(y_i(0)) − u(y_j(0))) τ x̂, and
//! |u(y_i) − u(y_j)| ≤ G |y_i − y_j| ≤ G |r_ij(0)|, so
//!
//!   |r_ij(τ)| ≥ |r_ij(0)| (1 − G τ) − 2 e_max,
//!
//! increasing in |r_ij(0)| while G τ < 1. A pair left out of the list had |r_ij(0)| ≥
//! R_i + R_j + s, so it cannot touch (|r_ij| < R_i + R_j) while 2 e_max + (2 R_max + s) G τ < s.
//! The list is rebuilt before that fails. With u ≡ 0 and G = 0 this is the displacement rule.
//! The identity for r_ij(τ) is algebraic: it holds for any τ ≥ 0 used alike in the deviations
//! and the shear term, and the bound is tightest when τ is the time since the build.
//!
//! Frozen (base) spheres do not move, so their deviation is |u(y_b)| τ exactly: the largest of
//! them is kept from the build ([`BuildDrift::frozen_speed`]), and their entries of `u` are 0, so
//! that the passes that measure displacements find 0 for them as before. The plate candidates
//! need |Δy_k| < s/2, which |Δy_k| ≤ |e_k| ≤ e_max < s/2 gives. The list and the trajectory are
//! exact under either rule: the rule only decides when the list is rebuilt (and so, through the
//! wrap and the periodic sort of the bodies, the order of the sums: the bits differ between
//! rules, never between thread counts, CPUs or runs).

use crate::config::RebuildRule;
use serde::{Deserialize, Serialize};

/// Height bins of the flow profile [d].
const BIN: f64 = 1.0;
/// A bin with fewer spheres takes the profile value of the bin below (a few saltating spheres
/// above the surface would make a steep, meaningless slope).
const MIN_PER_BIN: usize = 10;
/// The rebuild comes this fraction of the skin early, far above the round-off of the bound.
const MARGIN: f64 = 1e-6;

/// The reference of the last build: the rule, each sphere's reference velocity u(y_k(0)) and the
/// profile's Lipschitz bound. Saved in checkpoints (format 3); a list without one (a checkpoint
/// of format 2, written before the flow rule) continues under the displacement rule, which is
/// what wrote it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BuildDrift {
    pub rule: RebuildRule,
    /// u(y) at each sphere's height at the build [√(gd)]; 0 for frozen spheres and under the
    /// displacement rule.
    pub u: Vec<f64>,
    /// G ≥ |du/dy| everywhere [√(g/d)].
    pub shear_bound: f64,
    /// The largest |u(y_b)| over the frozen spheres [√(gd)].
    pub frozen_speed: f64,
    /// 2 R_max + skin, the reach of the bound [d].
    pub reach: f64,
    /// The step whose positions the list was built from (τ counts from it; the bound holds for
    /// any origin used alike in the deviations and the shear term).
    pub step: u64,
}

impl BuildDrift {
    /// The reference of a build from `step`'s positions under `rule`: `spheres` gives each
    /// sphere's (height y [d], v_x [√(gd)], frozen). Deterministic: the bins are summed in sphere
    /// order.
    pub fn measure(
        rule: RebuildRule,
        spheres: impl Iterator<Item = (f64, f64, bool)> + Clone,
        r_max: f64,
        skin: f64,
        step: u64,
    ) -> BuildDrift {
        let n = spheres.clone().count();
        let reach = 2.0 * r_max + skin;
        if rule == RebuildRule::Displacement {
            return BuildDrift {
                reach,
                step,
                ..BuildDrift::displacement(n)
            };
        }
        let profile = Profile::of(spheres.clone());
        let mut frozen_speed = 0.0f64;
        let u = spheres
            .map(|(y, _, frozen)| {
                let u = profile.at(y);
                if frozen {
                    frozen_speed = frozen_speed.max(u.abs());
                    0.0
                } else {
                    u
                }
            })
            .collect();
        BuildDrift {
            rule,
            u,
            shear_bound: profile.lipschitz(),
            frozen_speed,
            reach,
            step,
        }
    }

    /// The displacement rule's reference for `n` spheres (a list read from a checkpoint of
    /// format 2 and lists built outside a solver).
    pub fn displacement(n: usize) -> BuildDrift {
        BuildDrift {
            rule: RebuildRule::Displacement,
            u: vec![0.0; n],
            ..Default::default()
        }
    }

    /// Whether the values can be a measured reference for a state at step `state_step`: finite,
    /// non-negative bounds, finite u, a build no later than the next step (a checkpoint's
    /// reference is checked with it: a NaN bound would never fire).
    pub fn is_sound(&self, state_step: u64) -> bool {
        let ok = |x: f64| x.is_finite() && x >= 0.0;
        ok(self.shear_bound)
            && ok(self.frozen_speed)
            && ok(self.reach)
            && self.step <= state_step.saturating_add(1)
            && self.u.iter().all(|u| u.is_finite())
    }

    /// τ, the time from the build to the positions of step `pos_step` [√(d/g)] (0 under the
    /// displacement rule, which measures from the build positions themselves).
    pub fn tau(&self, pos_step: u64, dt: f64) -> f64 {
        match self.rule {
            RebuildRule::Displacement => 0.0,
            RebuildRule::Flow => pos_step.saturating_sub(self.step) as f64 * dt,
        }
    }

    /// Whether the list must be rebuilt before the positions of step `pos_step` are used, where
    /// `e2max` is the largest squared deviation of a mobile sphere from its reference
    /// x_build + u τ x̂ [d²] (the plain squared displacement under the displacement rule).
    pub fn needs_rebuild(&self, e2max: f64, skin: f64, pos_step: u64, dt: f64) -> bool {
        match self.rule {
            // LAMMPS's test, as before the flow rule (the same bits)
            RebuildRule::Displacement => e2max > 0.25 * skin * skin,
            RebuildRule::Flow => self.closing_bound(e2max, pos_step, dt) >= skin * (1.0 - MARGIN),
        }
    }

    /// The most any listed gap can have closed since the build, at the positions of step
    /// `pos_step` [d]: b = 2e + (2 R_max + skin) G τ under the flow rule, 2e under the
    /// displacement rule (`e2max` as for [`BuildDrift::needs_rebuild`]). A listed pair whose gap
    /// at the build exceeds b does not touch (`engine::contact::near`).
    pub fn closing_bound(&self, e2max: f64, pos_step: u64, dt: f64) -> f64 {
        match self.rule {
            RebuildRule::Displacement => 2.0 * e2max.sqrt(),
            RebuildRule::Flow => {
                let tau = self.tau(pos_step, dt);
                let e = e2max.sqrt().max(self.frozen_speed * tau);
                2.0 * e + self.reach * self.shear_bound * tau
            }
        }
    }
}

/// The piecewise-linear profile u(y) through the bin means of v_x at the bin centres, constant
/// below the first centre and above the last.
struct Profile {
    /// u at the centre of bin b, (b + ½) BIN.
    centre: Vec<f64>,
}

impl Profile {
    fn of(spheres: impl Iterator<Item = (f64, f64, bool)>) -> Profile {
        let mut sum: Vec<f64> = Vec::new();
        let mut count: Vec<usize> = Vec::new();
        for (y, vx, _) in spheres {
            if !(y.is_finite() && vx.is_finite()) {
                continue; // a non-finite state stops the run before the list is used
            }
            let b = (y.max(0.0) / BIN) as usize;
            if b >= sum.len() {
                sum.resize(b + 1, 0.0);
                count.resize(b + 1, 0);
            }
            sum[b] += vx;
            count[b] += 1;
        }
        let mut last = 0.0;
        let centre = sum
            .iter()
            .zip(&count)
            .map(|(&s, &c)| {
                if c >= MIN_PER_BIN {
                    last = s / c as f64;
                }
                last
            })
            .collect();
        Profile { centre }
    }

    fn at(&self, y: f64) -> f64 {
        let c = &self.centre;
        let f = y / BIN - 0.5;
        if c.is_empty() || !f.is_finite() {
            return 0.0;
        }
        if f <= 0.0 {
            return c[0];
        }
        let b = f.floor() as usize;
        if b + 1 >= c.len() {
            return c[c.len() - 1];
        }
        let a = f - b as f64;
        c[b] * (1.0 - a) + c[b + 1] * a
    }

    /// max |du/dy| of the piecewise-linear profile [√(g/d)].
    fn lipschitz(&self) -> f64 {
        self.centre
            .windows(2)
            .map(|w| (w[1] - w[0]).abs() / BIN)
            .fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A linear shear u = γ̇ y: the profile follows it within the bins' offset (their means lie
    /// 0.025 d below the centres here), and G is γ̇.
    #[test]
    fn a_linear_shear_is_measured_exactly() {
        let gd = 0.4;
        let sph: Vec<(f64, f64, bool)> = (0..2000)
            .map(|k| {
                let y = 0.25 + (k % 200) as f64 * 0.05; // 0.25 .. 10.2, 20 per bin
                (y, gd * y, false)
            })
            .collect();
        let d = BuildDrift::measure(RebuildRule::Flow, sph.iter().copied(), 0.5, 0.1, 7);
        assert!((d.shear_bound - gd).abs() < 1e-9, "G = {}", d.shear_bound);
        for (k, &(y, _, _)) in sph.iter().enumerate() {
            if (1.5..9.5).contains(&y) {
                assert!((d.u[k] - gd * y).abs() < 0.03, "y {y}: u {}", d.u[k]);
            }
        }
        assert_eq!(d.step, 7);
        assert!((d.reach - 1.1).abs() < 1e-12);
    }

    /// Frozen spheres get u = 0 in the array and their |u| in `frozen_speed`; sparse bins take
    /// the value below.
    #[test]
    fn frozen_spheres_and_sparse_bins() {
        let mut sph: Vec<(f64, f64, bool)> = (0..50).map(|_| (0.5, 0.0, true)).collect();
        sph.extend((0..50).map(|_| (1.5, 1.0, false)));
        sph.extend((0..3).map(|_| (5.5, 40.0, false))); // three saltating spheres
        let d = BuildDrift::measure(RebuildRule::Flow, sph.iter().copied(), 0.5, 0.1, 0);
        assert!(d.u[..50].iter().all(|&u| u == 0.0));
        // bin 0 holds frozen (v 0), bin 1 mobile at 1: G = 1; the sparse bin 5 takes 1
        assert!((d.shear_bound - 1.0).abs() < 1e-12, "G = {}", d.shear_bound);
        assert!(d.frozen_speed.abs() < 1e-12);
        assert!((d.u[100] - 1.0).abs() < 1e-12);
    }

    /// The displacement rule is LAMMPS's test whatever τ; the flow rule fires when the bound
    /// reaches the skin, from the deviation, the shear or the frozen spheres.
    #[test]
    fn the_rules_fire_where_the_bound_says() {
        let s = 0.1;
        let disp = BuildDrift::displacement(4);
        assert!(!disp.needs_rebuild(0.0025, s, 1_000_000, 1e-4));
        assert!(disp.needs_rebuild(0.002501, s, 0, 1e-4));
        let flow = BuildDrift {
            rule: RebuildRule::Flow,
            u: vec![0.0; 4],
            shear_bound: 0.5,
            frozen_speed: 0.0,
            reach: 1.1,
            step: 100,
        };
        // no deviation: the shear term alone, 1.1 · 0.5 · τ ≥ 0.1 from τ = 0.1818
        assert!(!flow.needs_rebuild(0.0, s, 100 + 1800, 1e-4));
        assert!(flow.needs_rebuild(0.0, s, 100 + 1820, 1e-4));
        // a deviation of 0.03 at τ = 0.01: 0.06 + 0.0055 < 0.1; 0.048 fires
        assert!(!flow.needs_rebuild(0.03f64.powi(2), s, 200, 1e-4));
        assert!(flow.needs_rebuild(0.048f64.powi(2), s, 200, 1e-4));
        // the frozen spheres' drift: with G = 0, 2 · 0.02 τ ≥ 0.1 from τ = 2.5
        let still = BuildDrift {
            shear_bound: 0.0,
            frozen_speed: 0.02,
            ..flow.clone()
        };
        assert!(!still.needs_rebuild(0.0, s, 100 + 24_900, 1e-4));
        assert!(still.needs_rebuild(0.0, s, 100 + 25_000, 1e-4));
        assert_eq!(flow.tau(50, 1e-4), 0.0);
        assert_eq!(disp.tau(500, 1e-4), 0.0);
    }
}
