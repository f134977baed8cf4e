//! Streaming mean-square-displacement (MSD) estimator and the self-diffusivity from it.
//!
//! The paper computes the self-diffusivities `D^A`, `D^B` in the y direction "as half the slope
//! of the fitted lines to the mean square displacement versus time plots":
//!
//! `MSD(τ) = ⟨(y_i(t₀ + τ) − y_i(t₀))²⟩`, averaged over particles `i` of a group and time origins
//! `t₀`, and `D = ½ dMSD/dτ` fitted over a window of lag times.
//!
//! [`MsdEstimator`] is independent of any frame type: it receives one coordinate per particle per
//! sample ([`MsdEstimator::push`]), which must be **unwrapped** (no periodic jumps). A time origin
//! is taken every `origin_every` pushes; only the origins still within `max_lag` pushes of the
//! latest sample are kept (a ring of `⌈max_lag/origin_every⌉` coordinate snapshots), so memory
//! is bounded and a push costs `O(n · active origins)`. Each particle is attributed to the group
//! (species) it had and to the slab it was in **at the time origin**. Sums are accumulated per
//! (origin, lag) in a fixed particle order and added to compensated (Neumaier) sums, so results
//! are deterministic.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use super::fit::{linear_fit, FitError, LinearFit};

/// Slabs `[y0 + k dy, y0 + (k+1) dy)`, `k = 0..nslabs`, used to resolve the MSD by height.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SlabSpec {
    /// Lower edge of slab 0.
    pub y0: f64,
    /// Slab thickness (must be `> 0` for any slab to exist).
    pub dy: f64,
    /// Number of slabs.
    pub nslabs: usize,
}

impl SlabSpec {
    /// Slabs of thickness `dy` starting at `y0`.
    pub fn new(y0: f64, dy: f64, nslabs: usize) -> Self {
        Self { y0, dy, nslabs }
    }

    /// No slabs (only the whole-group MSD is accumulated).
    pub fn none() -> Self {
        Self {
            y0: 0.0,
            dy: 1.0,
            nslabs: 0,
        }
    }

    /// The slab containing `y`, or `None` outside `[y0, y0 + nslabs·dy)` (or for non-finite `y`).
    pub fn slab_of(&self, y: f64) -> Option<usize> {
        if self.dy.is_nan() || self.dy <= 0.0 || !y.is_finite() {
            return None;
        }
        let k = ((y - self.y0) / self.dy).floor();
        if k >= 0.0 && k < self.nslabs as f64 {
            Some(k as usize)
        } else {
            None
        }
    }

    /// Centre of slab `k`.
    pub fn center(&self, k: usize) -> f64 {
        self.y0 + (k as f64 + 0.5) * self.dy
    }
}

/// Compensated (Neumaier) sum.
#[derive(Debug, Clone, Copy, Default)]
struct KSum {
    sum: f64,
    comp: f64,
}

impl KSum {
    fn add(&mut self, x: f64) {
        let t = self.sum + x;
        if self.sum.abs() >= x.abs() {
            self.comp += (self.sum - t) + x;
        } else {
            self.comp += (x - t) + self.sum;
        }
        self.sum = t;
    }

    fn value(&self) -> f64 {
        self.sum + self.comp
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct Cell {
    sum: KSum,
    count: u64,
}

/// Slab index stored for a particle that is in no slab.
const NO_SLAB: u32 = u32::MAX;

#[derive(Debug, Clone)]
struct Origin {
    push_index: u64,
    t: f64,
    coord: Vec<f64>,
    group: Vec<u32>,
    slab: Vec<u32>,
}

/// Add each particle's squared displacement `(x − x₀)²` since origin `o` (finite ones only) to
/// `sum`/`cnt` at `g·ns1` (its group at the origin) and at `g·ns1 + 1 + s` (its slab there, if
/// any), in particle order.
#[inline]
fn sum_squared_displacements(
    o: &Origin,
    coord: &[f64],
    ns1: usize,
    sum: &mut [f64],
    cnt: &mut [u64],
) {
    for ((&x, &x0), (&g, &s)) in coord.iter().zip(&o.coord).zip(o.group.iter().zip(&o.slab)) {
        let d = x - x0;
        if !d.is_finite() {
            continue;
        }
        let d2 = d * d;
        let base = g as usize * ns1;
        sum[base] += d2;
        cnt[base] += 1;
        if s != NO_SLAB {
            sum[base + 1 + s as usize] += d2;
            cnt[base + 1 + s as usize] += 1;
        }
    }
}

/// Streaming MSD estimator; see the [module documentation](self).
#[derive(Debug, Clone)]
pub struct MsdEstimator {
    n: usize,
    max_lag: usize,
    origin_every: usize,
    slabs: SlabSpec,
    origins: VecDeque<Origin>,
    spare: Option<Origin>,
    pushes: u64,
    /// New time origins are taken (false once [`MsdEstimator::close_origins`] is called).
    taking_origins: bool,
    /// Per lag: summed lag time over (origin, sample) pairs and number of pairs.
    lag_time: Vec<KSum>,
    lag_pairs: Vec<u64>,
    /// Per group: cells indexed `lag * (nslabs + 1) + (0 | 1 + slab)`.
    groups: Vec<Vec<Cell>>,
    scratch_sum: Vec<f64>,
    scratch_cnt: Vec<u64>,
}

/// Diffusivity from a linear fit of the MSD against lag time.
#[derive(Debug, Clone, Serialize)]
pub struct Diffusivity {
    /// `D = ½ × slope` of `MSD(τ)` (one Cartesian component).
    pub d: f64,
    /// `½ × ` the standard error of the slope. The MSD points are correlated, so this regression
    /// error underestimates the true statistical uncertainty; use block averages for that.
    pub d_err: f64,
    /// The underlying straight-line fit `MSD = slope · τ + intercept`.
    pub fit: LinearFit,
    /// The lag-time window `[t_min, t_max]` used.
    pub lag_window: (f64, f64),
    /// Number of lags in the window.
    pub n_lags: usize,
    /// Total number of squared displacements behind the fitted points.
    pub samples: u64,
}

impl MsdEstimator {
    /// `n` particles, a time origin every `origin_every` pushes, lags up to `max_lag` pushes, slab
    /// assignment by position at the time origin.
    ///
    /// # Panics
    /// If `max_lag == 0` or `origin_every == 0`.
    pub fn new(n: usize, max_lag: usize, origin_every: usize, slabs: SlabSpec) -> Self {
        assert!(max_lag >= 1, "MsdEstimator: max_lag must be at least 1");
        assert!(
            origin_every >= 1,
            "MsdEstimator: origin_every must be at least 1"
        );
        let cap = max_lag.div_ceil(origin_every);
        Self {
            n,
            max_lag,
            origin_every,
            slabs,
            origins: VecDeque::with_capacity(cap + 1),
            spare: None,
            pushes: 0,
            taking_origins: true,
            lag_time: vec![KSum::default(); max_lag + 1],
            lag_pairs: vec![0; max_lag + 1],
            groups: Vec::new(),
            scratch_sum: Vec::new(),
            scratch_cnt: Vec::new(),
        }
    }

    /// Number of particles.
    pub fn n_particles(&self) -> usize {
        self.n
    }

    /// Largest lag, in pushes.
    pub fn max_lag(&self) -> usize {
        self.max_lag
    }

    /// Takes no more time origins: the held ones finish their lags, then the estimator is done
    /// ([`MsdEstimator::is_done`]) and its sums stay as they are.
    pub fn close_origins(&mut self) {
        self.taking_origins = false;
    }

    /// Closed and with no origin left: further pushes change nothing.
    pub fn is_done(&self) -> bool {
        !self.taking_origins && self.origins.is_empty()
    }

    /// Pushes between time origins.
    pub fn origin_every(&self) -> usize {
        self.origin_every
    }

    /// The slab layout.
    pub fn slabs(&self) -> SlabSpec {
        self.slabs
    }

    /// Number of samples pushed so far.
    pub fn n_pushes(&self) -> u64 {
        self.pushes
    }

    /// One more than the largest group index seen so far.
    pub fn n_groups(&self) -> usize {
        self.groups.len()
    }

    /// Number of time origins currently held (at most `⌈max_lag/origin_every⌉`).
    pub fn n_active_origins(&self) -> usize {
        self.origins.len()
    }

    /// Push the (unwrapped) coordinate of every particle at one sample time `t`; `group[i]` is the
    /// particle's species index. Slabs are assigned from `coord` itself (use
    /// [`push_with_slab_coord`](Self::push_with_slab_coord) to bin by another coordinate).
    ///
    /// # Panics
    /// If `coord` or `group` does not have `n` entries.
    pub fn push(&mut self, t: f64, coord: &[f64], group: &[u32]) {
        self.push_with_slab_coord(t, coord, coord, group);
    }

    /// As [`push`](Self::push), but the slab of a particle at a time origin is taken from
    /// `slab_coord` (for instance the height `y` when the MSD is of `z`). Displacements that are
    /// not finite are skipped (not counted).
    ///
    /// # Panics
    /// If `coord`, `slab_coord` or `group` does not have `n` entries.
    pub fn push_with_slab_coord(
        &mut self,
        t: f64,
        coord: &[f64],
        slab_coord: &[f64],
        group: &[u32],
    ) {
        assert_eq!(coord.len(), self.n, "MsdEstimator::push: coord length");
        assert_eq!(
            slab_coord.len(),
            self.n,
            "MsdEstimator::push: slab_coord length"
        );
        assert_eq!(group.len(), self.n, "MsdEstimator::push: group length");
        let k = self.pushes;
        self.grow_groups(group);
        self.accumulate_lags(k, t, coord);
        self.retire_origins(k);
        if self.taking_origins && k.is_multiple_of(self.origin_every as u64) {
            self.take_origin(k, t, coord, slab_coord, group);
        }
        self.pushes += 1;
    }

    /// Cells for every group index up to the largest in `group`, and scratch sums for them all.
    fn grow_groups(&mut self, group: &[u32]) {
        let ns1 = self.slabs.nslabs + 1;
        if let Some(&gmax) = group.iter().max() {
            let need = gmax as usize + 1;
            while self.groups.len() < need {
                self.groups
                    .push(vec![Cell::default(); (self.max_lag + 1) * ns1]);
            }
        }
        let ng = self.groups.len();
        self.scratch_sum.resize(ng * ns1, 0.0);
        self.scratch_cnt.resize(ng * ns1, 0);
    }

    /// For each held origin, at the lag `k − k₀` of push `k` (time `t`): the lag time `t − t₀`,
    /// and the squared displacements `(x − x₀)²` summed per (group, slab) at the origin, then
    /// added to the compensated sums of the cells.
    fn accumulate_lags(&mut self, k: u64, t: f64, coord: &[f64]) {
        let ns1 = self.slabs.nslabs + 1;
        for o in self.origins.iter() {
            let lag = (k - o.push_index) as usize;
            self.lag_time[lag].add(t - o.t);
            self.lag_pairs[lag] += 1;
            self.scratch_sum.iter_mut().for_each(|v| *v = 0.0);
            self.scratch_cnt.iter_mut().for_each(|v| *v = 0);
            sum_squared_displacements(o, coord, ns1, &mut self.scratch_sum, &mut self.scratch_cnt);
            for (g, cells) in self.groups.iter_mut().enumerate() {
                for s in 0..ns1 {
                    let c = self.scratch_cnt[g * ns1 + s];
                    if c > 0 {
                        let cell = &mut cells[lag * ns1 + s];
                        cell.sum.add(self.scratch_sum[g * ns1 + s]);
                        cell.count += c;
                    }
                }
            }
        }
    }

    /// Drop origins that no future push can use (their next lag would exceed max_lag), keeping
    /// the last one dropped for reuse while origins are still taken; the ring then holds at
    /// most ⌈max_lag/origin_every⌉ origins.
    fn retire_origins(&mut self, k: u64) {
        while let Some(front) = self.origins.front() {
            if k + 1 - front.push_index > self.max_lag as u64 {
                self.spare = self.origins.pop_front();
            } else {
                break;
            }
        }
        if !self.taking_origins {
            self.spare = None;
        }
    }

    /// A new time origin at push `k` (time `t`): the coordinates, groups and slabs (from
    /// `slab_coord`) of every particle, in a reused buffer when there is one.
    fn take_origin(&mut self, k: u64, t: f64, coord: &[f64], slab_coord: &[f64], group: &[u32]) {
        let mut o = self.spare.take().unwrap_or_else(|| Origin {
            push_index: 0,
            t: 0.0,
            coord: Vec::with_capacity(self.n),
            group: Vec::with_capacity(self.n),
            slab: Vec::with_capacity(self.n),
        });
        o.push_index = k;
        o.t = t;
        o.coord.clear();
        o.coord.extend_from_slice(coord);
        o.group.clear();
        o.group.extend_from_slice(group);
        o.slab.clear();
        let slabs = self.slabs;
        o.slab.extend(
            slab_coord
                .iter()
                .map(|&y| slabs.slab_of(y).map_or(NO_SLAB, |s| s as u32)),
        );
        self.origins.push_back(o);
    }

    /// `MSD(lag)` of `group`, over all its particles (`slab = None`) or those in slab `s` at the
    /// time origin (`Some(s)`), averaged over all origins and particles: one
    /// `(mean lag time, MSD, number of squared displacements)` per lag `1..=max_lag` that has data.
    /// Empty for an unknown group or slab.
    pub fn msd(&self, group: u32, slab: Option<usize>) -> Vec<(f64, f64, u64)> {
        let ns1 = self.slabs.nslabs + 1;
        let s = match slab {
            None => 0,
            Some(s) if s < self.slabs.nslabs => s + 1,
            Some(_) => return Vec::new(),
        };
        let Some(cells) = self.groups.get(group as usize) else {
            return Vec::new();
        };
        (1..=self.max_lag)
            .filter_map(|lag| {
                let c = &cells[lag * ns1 + s];
                if c.count == 0 || self.lag_pairs[lag] == 0 {
                    return None;
                }
                let tl = self.lag_time[lag].value() / self.lag_pairs[lag] as f64;
                Some((tl, c.sum.value() / c.count as f64, c.count))
            })
            .collect()
    }

    /// `D = ½ × slope` of an unweighted straight-line fit of `MSD` against lag time over the lags
    /// whose mean lag time lies in `lag_window = (t_min, t_max)` (inclusive). Needs at least 3
    /// such lags ([`FitError::TooFewPoints`] otherwise).
    pub fn diffusivity(
        &self,
        group: u32,
        slab: Option<usize>,
        lag_window: (f64, f64),
    ) -> Result<Diffusivity, FitError> {
        let (t_min, t_max) = lag_window;
        if t_min.is_nan() || t_max.is_nan() {
            return Err(FitError::NonFinite {
                what: "lag window".into(),
            });
        }
        if t_min > t_max {
            return Err(FitError::InvalidInput(format!(
                "lag window [{t_min}, {t_max}] is empty"
            )));
        }
        let pts: Vec<(f64, f64, u64)> = self
            .msd(group, slab)
            .into_iter()
            .filter(|&(tl, _, _)| tl >= t_min && tl <= t_max)
            .collect();
        let x: Vec<f64> = pts.iter().map(|p| p.0).collect();
        let y: Vec<f64> = pts.iter().map(|p| p.1).collect();
        let fit = linear_fit(&x, &y)?;
        Ok(Diffusivity {
            d: 0.5 * fit.slope,
            d_err: 0.5 * fit.slope_err,
            fit,
            lag_window,
            n_lags: pts.len(),
            samples: pts.iter().map(|p| p.2).sum(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::analysis::testutil::Rng;

    #[test]
    fn slab_assignment() {
        let s = SlabSpec::new(-1.0, 0.5, 4);
        assert_eq!(s.slab_of(-1.0), Some(0));
        assert_eq!(s.slab_of(-0.51), Some(0));
        assert_eq!(s.slab_of(-0.5), Some(1));
        assert_eq!(s.slab_of(0.99), Some(3));
        assert_eq!(s.slab_of(1.0), None);
        assert_eq!(s.slab_of(-1.01), None);
        assert_eq!(s.slab_of(f64::NAN), None);
        assert_eq!(SlabSpec::none().slab_of(0.5), None);
        assert!((s.center(2) - 0.25).abs() < 1e-15);
    }

    #[test]
    fn exact_ballistic_motion_counts_and_ring_bound() {
        // Particle 0 moves as x = 3t, particle 1 as x = −t (group 1); samples every 0.5.
        let (max_lag, every) = (4, 2);
        let mut m = MsdEstimator::new(2, max_lag, every, SlabSpec::new(-100.0, 100.0, 2));
        let pushes = 20;
        for k in 0..pushes {
            let t = 0.5 * k as f64;
            m.push(t, &[3.0 * t, -t], &[0, 1]);
            assert!(m.n_active_origins() <= max_lag.div_ceil(every));
        }
        assert_eq!(m.n_pushes(), pushes as u64);
        assert_eq!(m.n_groups(), 2);
        let v0 = m.msd(0, None);
        assert_eq!(v0.len(), max_lag);
        for (lag, &(tl, msd, count)) in (1..=max_lag).zip(&v0) {
            assert!((tl - 0.5 * lag as f64).abs() < 1e-12);
            assert!((msd - (1.5 * lag as f64).powi(2)).abs() < 1e-9);
            // Origins at pushes 0, 2, …, 18 that have push index + lag < 20.
            let want = (0..pushes)
                .step_by(every)
                .filter(|&o| o + lag < pushes)
                .count();
            assert_eq!(count, want as u64, "lag {lag}");
        }
        let v1 = m.msd(1, Some(1));
        assert!((v1[3].1 - 4.0).abs() < 1e-12);
        // Particle 1 starts in slab 1 (x ≥ 0 at t = 0 only); later origins put it in slab 0.
        assert!(m.msd(1, Some(0)).iter().all(|p| p.2 > 0));
        assert!(m.msd(0, Some(5)).is_empty());
        assert!(m.msd(7, None).is_empty());
        // Ballistic MSD = (1.5 lag)² = 9 τ²; a fit over τ ∈ [0.5, 2] has slope 9·2.5 = 22.5.
        let d = m.diffusivity(0, None, (0.5, 2.0)).unwrap();
        assert!((d.d - 11.25).abs() < 1e-9 && d.n_lags == 4);
        assert!(matches!(
            m.diffusivity(0, None, (0.5, 1.0)),
            Err(FitError::TooFewPoints { needed: 3, got: 2 })
        ));
        assert!(matches!(
            m.diffusivity(0, None, (2.0, 1.0)),
            Err(FitError::InvalidInput(_))
        ));
    }

    #[test]
    fn non_finite_displacements_are_skipped() {
        let mut m = MsdEstimator::new(2, 2, 1, SlabSpec::none());
        m.push(0.0, &[0.0, 0.0], &[0, 0]);
        m.push(1.0, &[1.0, f64::NAN], &[0, 0]);
        let v = m.msd(0, None);
        assert_eq!(v, vec![(1.0, 1.0, 1)]);
    }

    #[test]
    fn random_walks_recover_diffusivity_per_group_and_slab() {
        let n = 2000;
        let dt = 0.01;
        let d_true = [1.0f64, 0.25];
        let slabs = SlabSpec::new(-10.0, 5.0, 4);
        let (max_lag, every, pushes) = (20, 5, 4000);
        let mut rng = Rng(2024);
        let group: Vec<u32> = (0..n).map(|i| (i % 2) as u32).collect();
        let mut y: Vec<f64> = (0..n).map(|_| -10.0 + 20.0 * rng.uniform()).collect();
        let sd: Vec<f64> = group
            .iter()
            .map(|&g| (2.0 * d_true[g as usize] * dt).sqrt())
            .collect();
        let mut m = MsdEstimator::new(n, max_lag, every, slabs);
        for k in 0..pushes {
            if k > 0 {
                for (yi, &s) in y.iter_mut().zip(&sd) {
                    *yi += s * rng.normal();
                }
            }
            m.push(k as f64 * dt, &y, &group);
        }
        assert!(m.n_active_origins() <= 4);
        let window = (2.0 * dt, max_lag as f64 * dt + 1e-9);
        for (g, &dg) in d_true.iter().enumerate() {
            let est = m.diffusivity(g as u32, None, window).unwrap();
            assert!((est.d / dg - 1.0).abs() < 0.03, "group {g}: {est:?}");
            for s in 0..slabs.nslabs {
                let e = m.diffusivity(g as u32, Some(s), window).unwrap();
                assert!(
                    (e.d / dg - 1.0).abs() < 0.03,
                    "group {g} slab {s}: D = {} vs {dg}",
                    e.d
                );
                assert!(e.samples > 0 && e.samples < est.samples);
            }
        }
        // Determinism: the same input gives bit-identical output.
        let a = m.msd(1, Some(2));
        let b = m.clone().msd(1, Some(2));
        assert_eq!(a, b);
    }
}
