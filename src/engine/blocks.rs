//! How many blocks (team members) the contact pass runs on at each step: one, or every thread
//! of the pool, whichever has been measured faster.
//!
//! Where another job holds a core, a team waits at every step for a member the kernel has taken
//! off its core: on the 2-core machine with one core busy, the default run (800 spheres) took
//! 14 s on four threads against 2.7 s on one. And a small system gains nothing from a second
//! thread even on a quiet machine. [`BlockChooser`] times the fused pass of every step, runs a
//! short probe of [`PROBE_STEPS`] steps on the other count now and then, and keeps the faster.
//! Probes are spaced so that their extra time is at most [`PROBE_BUDGET`] of the time between
//! them: when the other count was measured `r` times slower per step, the next probe comes
//! after `PROBE_STEPS · (r − 1) / PROBE_BUDGET` steps. The trajectory does not depend on the
//! block count (the pair sums are in a fixed order for any count, `tests/determinism.rs`), so
//! the choice changes only the speed.
//!
//! The first choice follows the system's size: below [`POOL_PAYS_FROM`] spheres the pass
//! starts on one block (measured: a second thread does not pay there), above it on the pool;
//! the first probe, after [`FIRST_PROBE_AFTER`] steps, corrects a wrong start.

/// Steps of a probe on the other block count.
pub const PROBE_STEPS: u64 = 16;
/// The most a probe may add, as a share of the time between probes.
pub const PROBE_BUDGET: f64 = 0.02;
/// Probes are at least this many steps apart (the other count was within noise) ...
pub const MIN_SPACING: u64 = 512;
/// ... and at most this many (the other count was much slower), so that a change of load on
/// the machine is found within about this many steps.
pub const MAX_SPACING: u64 = 65_536;
/// Steps on the first choice before the first probe.
pub const FIRST_PROBE_AFTER: u64 = 32;
/// The other count is taken only when its seconds per step are below this share of the current
/// choice's, so that a noisy probe does not flip the choice.
pub const MARGIN: f64 = 0.9;
/// Spheres from which the first choice is the whole pool. Measured on the 2-core machine
/// (README "Threads"): at 800 spheres two threads were slower than one, at 3 200 faster.
pub const POOL_PAYS_FROM: usize = 2_000;

/// Seconds and steps timed on one block ([0]) and on the pool ([1]) since the last decision.
#[derive(Clone, Copy, Debug, Default)]
struct Tally {
    secs: [f64; 2],
    steps: [u64; 2],
}

impl Tally {
    fn per_step(&self, mode: usize) -> f64 {
        self.secs[mode] / self.steps[mode].max(1) as f64
    }
}

/// Chooses the block count of each fused step.
#[derive(Clone, Debug)]
pub struct BlockChooser {
    /// Threads of the pool.
    pool: usize,
    /// The count used outside probes: 0 for one block, 1 for the pool.
    best: usize,
    /// Steps the chooser has seen.
    steps: u64,
    /// The next probe starts at this many steps seen.
    next_probe: u64,
    tally: Tally,
    /// Alternate one block and the pool at every step instead of timing (to test that the
    /// trajectory does not depend on the count), or keep the pool always.
    mode: Mode,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Mode {
    Timed,
    Alternate,
    Pool,
}

impl BlockChooser {
    /// For a pool of `pool` threads and a system of `spheres` spheres (the first choice:
    /// [`POOL_PAYS_FROM`]).
    pub fn new(pool: usize, spheres: usize) -> BlockChooser {
        BlockChooser {
            pool: pool.max(1),
            best: usize::from(spheres >= POOL_PAYS_FROM),
            steps: 0,
            next_probe: FIRST_PROBE_AFTER,
            tally: Tally::default(),
            mode: Mode::Timed,
        }
    }

    /// A chooser that alternates one block and all `pool` at every step, timing nothing: for
    /// tests that the trajectory has the same bits whatever the count.
    pub fn alternating(pool: usize) -> BlockChooser {
        BlockChooser {
            mode: Mode::Alternate,
            ..BlockChooser::new(pool, 0)
        }
    }

    /// A chooser that runs every step on the whole pool (to measure how the pool scales).
    pub fn whole_pool(pool: usize) -> BlockChooser {
        BlockChooser {
            mode: Mode::Pool,
            ..BlockChooser::new(pool, 0)
        }
    }

    /// The pool size this chooser was made for.
    pub fn pool(&self) -> usize {
        self.pool
    }

    /// The block count of the next step.
    pub fn blocks(&self) -> usize {
        let on_pool = match self.mode {
            _ if self.pool == 1 => false,
            Mode::Pool => true,
            Mode::Alternate => self.steps % 2 == 1,
            Mode::Timed => (self.best == 1) != self.probing(),
        };
        if on_pool {
            self.pool
        } else {
            1
        }
    }

    /// Whether the next step is part of a probe.
    fn probing(&self) -> bool {
        self.steps >= self.next_probe
    }

    /// Records that the step just chosen by [`BlockChooser::blocks`] ran on `blocks` blocks in
    /// `secs` seconds (its fused pass).
    pub fn record(&mut self, blocks: usize, secs: f64) {
        let mode = usize::from(blocks > 1);
        self.tally.secs[mode] += secs;
        self.tally.steps[mode] += 1;
        self.steps += 1;
        if self.mode == Mode::Timed && self.steps >= self.next_probe + PROBE_STEPS {
            self.decide();
        }
    }

    /// At the end of a probe: keep or flip the choice, and space the next probe by the measured
    /// ratio of the two counts' seconds per step.
    fn decide(&mut self) {
        let (mine, other) = (self.best, 1 - self.best);
        let (t_mine, t_other) = (self.tally.per_step(mine), self.tally.per_step(other));
        if t_other < MARGIN * t_mine {
            self.best = other;
        }
        let (fast, slow) = if t_other < t_mine {
            (t_other, t_mine)
        } else {
            (t_mine, t_other)
        };
        let ratio = if fast > 0.0 { slow / fast } else { 1.0 };
        let spacing = (PROBE_STEPS as f64 * (ratio - 1.0) / PROBE_BUDGET) as u64;
        self.next_probe = self.steps + spacing.clamp(MIN_SPACING, MAX_SPACING);
        self.tally = Tally::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Drives a chooser through `n` steps in which one block takes `one` and the pool `all`
    /// seconds; returns the block count of each step.
    fn drive(c: &mut BlockChooser, n: usize, one: f64, all: f64) -> Vec<usize> {
        (0..n)
            .map(|_| {
                let b = c.blocks();
                c.record(b, if b == 1 { one } else { all });
                b
            })
            .collect()
    }

    /// Seconds of `seen` at these costs per step.
    fn cost(seen: &[usize], one: f64, all: f64) -> f64 {
        seen.iter().map(|&b| if b == 1 { one } else { all }).sum()
    }

    #[test]
    fn the_alternating_chooser_alternates_and_the_whole_pool_stays() {
        let mut c = BlockChooser::alternating(3);
        assert_eq!(drive(&mut c, 4, 1.0, 1.0), vec![1, 3, 1, 3]);
        let mut c = BlockChooser::whole_pool(3);
        assert!(drive(&mut c, 5000, 1.0, 9.0).iter().all(|&b| b == 3));
    }

    #[test]
    fn the_first_choice_follows_the_size() {
        assert_eq!(BlockChooser::new(2, POOL_PAYS_FROM - 1).blocks(), 1);
        assert_eq!(BlockChooser::new(2, POOL_PAYS_FROM).blocks(), 2);
    }

    #[test]
    fn a_quiet_machine_keeps_the_pool_and_probes_cost_at_most_the_budget() {
        let (one, all) = (1.0e-3, 0.6e-3);
        let mut c = BlockChooser::new(2, 10_000);
        let seen = drive(&mut c, 100_000, one, all);
        let extra = cost(&seen, one, all) / (all * seen.len() as f64) - 1.0;
        assert!(extra <= PROBE_BUDGET, "probes cost {extra}");
        assert!(seen.contains(&1), "it probes");
    }

    #[test]
    fn a_busy_machine_goes_to_one_block_within_the_budget() {
        // four threads on one free core: the pool 60 times slower per step
        let (one, all) = (50e-6, 3e-3);
        let mut c = BlockChooser::new(4, 10_000);
        let seen = drive(&mut c, 400_000, one, all);
        let ideal = one * seen.len() as f64;
        let extra = cost(&seen, one, all) / ideal - 1.0;
        assert!(extra <= 0.10, "{extra} slower than one thread");
        assert!(seen[100..].iter().filter(|&&b| b == 4).count() < seen.len() / 1000);
    }

    #[test]
    fn it_follows_the_machine_when_the_other_job_ends() {
        let mut c = BlockChooser::new(2, 10_000);
        drive(&mut c, 50_000, 1.0e-3, 3.0e-3);
        assert_eq!(c.blocks(), 1);
        let seen = drive(&mut c, 2 * MAX_SPACING as usize, 1.0e-3, 0.6e-3);
        assert_eq!(*seen.last().unwrap(), 2, "back on the pool after a probe");
    }

    #[test]
    fn a_small_gain_does_not_flip_the_choice_and_one_thread_never_changes() {
        let mut c = BlockChooser::new(2, 10_000);
        let seen = drive(&mut c, 30_000, 1.0e-3, 1.05e-3);
        let ones = seen.iter().filter(|&&b| b == 1).count();
        assert!(ones <= 30_000 / MIN_SPACING as usize * PROBE_STEPS as usize + 16);
        let mut one = BlockChooser::new(1, 10_000);
        assert!(drive(&mut one, 1000, 1.0, 2.0).iter().all(|&b| b == 1));
    }
}
