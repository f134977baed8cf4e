//! How many blocks (team members) the contact pass runs on: every thread of the pool, unless
//! one block has been measured faster.
//!
//! Where another job holds a core, a team of two waits at every step for a member the kernel
//! has taken off its core: measured on the 2-core machine with one core busy, the default run
//! took 7.98 s on two threads against 2.42 s on one. [`BlockChooser`] times the steps between
//! neighbour rebuilds, now and then runs one such interval on the other count (a probe), and
//! keeps the faster. The trajectory does not depend on the block count (the pair sums are in
//! a fixed order for any count, `tests/determinism.rs`), so the choice changes only the speed.

use std::time::Instant;

/// One interval in this many runs on the other block count (at most 1/64 of the intervals on
/// the slower count).
pub const PROBE_EVERY: u64 = 64;
/// One block is chosen only when its seconds per step are below this share of the pool's: a
/// noisy interval does not flip the choice.
pub const MARGIN: f64 = 0.9;
/// Intervals shorter than this many steps are not timed (too noisy).
pub const MIN_STEPS: u64 = 20;

/// Chooses the block count of each interval between neighbour rebuilds.
#[derive(Clone, Debug)]
pub struct BlockChooser {
    /// Threads of the pool.
    pool: usize,
    /// Blocks of the current interval (1 or `pool`).
    current: usize,
    /// Wall clock and step at the start of the current interval.
    start: Option<(Instant, u64)>,
    /// The latest seconds per step measured on one block and on `pool` blocks (NaN: none yet).
    secs_per_step: [f64; 2],
    /// Intervals begun.
    intervals: u64,
    /// Alternate one block and the pool at every interval instead of timing (to test that the
    /// trajectory does not depend on the count).
    alternate: bool,
}

impl BlockChooser {
    /// For a pool of `pool` threads; the first interval runs on all of them.
    pub fn new(pool: usize) -> BlockChooser {
        BlockChooser {
            pool: pool.max(1),
            current: pool.max(1),
            start: None,
            secs_per_step: [f64::NAN; 2],
            intervals: 0,
            alternate: false,
        }
    }

    /// A chooser that alternates one block and all `pool` at every interval, timing nothing:
    /// for tests that the trajectory has the same bits whatever the count.
    pub fn alternating(pool: usize) -> BlockChooser {
        BlockChooser {
            alternate: true,
            ..BlockChooser::new(pool)
        }
    }

    /// The block count of the current interval.
    pub fn blocks(&self) -> usize {
        self.current
    }

    /// The pool size this chooser was made for.
    pub fn pool(&self) -> usize {
        self.pool
    }

    /// Ends the current interval at `step` (a neighbour rebuild is about to start).
    pub fn end_interval(&mut self, step: u64, now: Instant) {
        if let Some((t0, s0)) = self.start.take() {
            if step >= s0 + MIN_STEPS {
                let per_step = now.duration_since(t0).as_secs_f64() / (step - s0) as f64;
                self.secs_per_step[self.mode()] = per_step;
            }
        }
    }

    /// Begins the next interval at `step` (the rebuild is done) and chooses its block count.
    pub fn begin_interval(&mut self, step: u64, now: Instant) {
        self.intervals += 1;
        self.current = self.choose();
        self.start = Some((now, step));
    }

    /// 0 for one block, 1 for the pool.
    fn mode(&self) -> usize {
        usize::from(self.current > 1)
    }

    fn choose(&self) -> usize {
        if self.pool == 1 {
            return 1;
        }
        if self.alternate {
            return if self.intervals % 2 == 1 {
                1
            } else {
                self.pool
            };
        }
        let [one, all] = self.secs_per_step;
        let best_is_one = one < MARGIN * all; // false while either is NaN
                                              // probes at intervals 3, 3 + PROBE_EVERY, ...: the first after the pool was timed
        let probe = self.intervals % PROBE_EVERY == 3;
        if best_is_one != probe {
            1
        } else {
            self.pool
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    /// Drives a chooser through `n` intervals of 100 steps in which one block takes `one` and
    /// the pool `all` seconds per step; returns the block count of each interval.
    fn drive(c: &mut BlockChooser, n: usize, one: f64, all: f64) -> Vec<usize> {
        let mut now = Instant::now();
        let mut step = 0;
        let mut seen = vec![];
        for _ in 0..n {
            c.begin_interval(step, now);
            seen.push(c.blocks());
            let per = if c.blocks() == 1 { one } else { all };
            step += 100;
            now += Duration::from_secs_f64(100.0 * per);
            c.end_interval(step, now);
        }
        seen
    }

    #[test]
    fn the_alternating_chooser_alternates() {
        let mut c = BlockChooser::alternating(3);
        assert_eq!(drive(&mut c, 4, 1.0, 1.0), vec![1, 3, 1, 3]);
    }

    #[test]
    fn a_quiet_machine_keeps_the_pool_but_for_rare_probes() {
        let mut c = BlockChooser::new(2);
        let seen = drive(&mut c, 640, 1.0e-3, 0.6e-3);
        let ones = seen.iter().filter(|&&b| b == 1).count();
        assert_eq!(seen[0], 2);
        assert!(
            ones >= 1 && ones <= 640 / PROBE_EVERY as usize + 1,
            "{ones} intervals on one block"
        );
    }

    #[test]
    fn a_busy_machine_goes_to_one_block_and_probes_back_rarely() {
        let mut c = BlockChooser::new(2);
        let seen = drive(&mut c, 640, 1.0e-3, 3.0e-3);
        let pools = seen.iter().filter(|&&b| b == 2).count();
        assert!(
            pools <= 640 / PROBE_EVERY as usize + 4,
            "{pools} intervals on the pool"
        );
        assert!(seen[10..].iter().filter(|&&b| b == 2).count() <= 640 / PROBE_EVERY as usize);
    }

    #[test]
    fn it_follows_the_machine_when_the_other_job_ends() {
        let mut c = BlockChooser::new(2);
        drive(&mut c, 200, 1.0e-3, 3.0e-3);
        assert_eq!(c.blocks(), 1);
        let seen = drive(&mut c, 200, 1.0e-3, 0.6e-3);
        assert_eq!(
            *seen.last().unwrap(),
            2,
            "back on the pool once a probe saw it faster"
        );
    }

    #[test]
    fn a_small_gain_does_not_flip_the_choice_and_one_thread_never_changes() {
        let mut c = BlockChooser::new(2);
        let seen = drive(&mut c, 300, 1.0e-3, 1.05e-3);
        assert!(seen.iter().filter(|&&b| b == 1).count() <= 300 / PROBE_EVERY as usize + 1);
        let mut one = BlockChooser::new(1);
        assert!(drive(&mut one, 100, 1.0, 2.0).iter().all(|&b| b == 1));
    }
}
