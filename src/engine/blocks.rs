//! How many blocks (team members) the contact pass runs on at each step: one, or every thread
//! of the pool, whichever has been measured faster.
//!
//! Where another job holds a core, a team waits at every step for a member the kernel has taken
//! off its core: on the 2-core machine with one core busy, the default run (800 spheres) took
//! 14 s on four threads against 2.7 s on one. And a small system gains nothing from a second
//! thread even on a quiet machine. [`BlockChooser`] times the fused pass of every step, runs a
//! short probe of n ≥ [`PROBE_STEPS`] steps (and ≥ [`PROBE_SECS`]; a slow probe ends at
//! [`PROBE_SECS`]) on the other count now and then, and keeps the faster by the medians of the
//! probe's steps and of the latest max(n, [`PROBE_STEPS`]) steps before it (a median, because a step on which the kernel
//! took a thread off its core is far slower). The first step after a switch and the first
//! quarter of a probe are not timed (waking the team's helpers and their cores, making the
//! block plan: on the 2-core VM a pool probe right after steps on one block was measured
//! slower than the pool runs, and a 457-sphere system stayed on one block at 14.4 M
//! body-steps/s where the pool gave 23.7 M). Probes are spaced so that their extra time is at most
//! [`PROBE_BUDGET`] of the time between them: when the other count was measured `r` times
//! slower per step, the next probe comes after `m · (r − 1) / PROBE_BUDGET` steps (m: the probe's
//! steps, its warm-up included), but at most twice as long after the last one as the one
//! before, and at least the steps seen up to [`MIN_SPACING`] (the start is probed at about
//! twice its steps each time: its steps are not what the counts cost later). A flip is checked
//! by a probe [`CONFIRM_AFTER`] steps later and undone unless the new count is still the
//! faster, so that one probe the kernel made unrepresentative costs few steps on the slower
//! count. The
//! trajectory does not depend on the
//! block count (the pair sums are in a fixed order for any count, `tests/determinism.rs`), so
//! the choice changes only the speed.
//!
//! The first choice follows the system's size: below [`POOL_PAYS_FROM`] spheres the pass
//! starts on one block (measured: a second thread does not pay there), above it on the pool;
//! the first probe, after [`FIRST_PROBE_AFTER`] steps (or [`PROBE_SECS`] of them, at least
//! [`PROBE_STEPS_MIN`]), corrects a wrong start.

/// Timed steps of a probe on the other block count, at least ...
pub const PROBE_STEPS: u64 = 16;
/// ... and enough for about this many seconds (small systems: 16 steps of 50 µs are too few
/// to time), but at most [`PROBE_STEPS_MAX`].
pub const PROBE_SECS: f64 = 2e-3;
pub const PROBE_STEPS_MAX: u64 = 128;
/// A probe whose steps are slow (the other count on a busy machine) ends after
/// [`PROBE_SECS`] once it has this many timed steps.
pub const PROBE_STEPS_MIN: u64 = 4;
/// The most a probe may add, as a share of the time between probes.
pub const PROBE_BUDGET: f64 = 0.02;
/// Probes are at least this many steps apart (the other count was within noise) ...
pub const MIN_SPACING: u64 = 512;
/// ... and at most this many (the other count was much slower), so that a change of load on
/// the machine is found within about this many steps.
pub const MAX_SPACING: u64 = 131_072;
/// Steps on the first choice before the first probe.
pub const FIRST_PROBE_AFTER: u64 = 32;
/// Steps after a flip before the probe that checks it: a flip on a probe that the kernel made
/// unrepresentative (a few steps while another job was off its core) costs at most these.
/// Measured (2-core VM, a shell loop on one core, `bench --deck spheres --steps 2000
/// --threads 3`): the pool and one block traded places within a few hundred steps in 2 of 60
/// runs, and a flip kept until the next regular probe put 294 and 533 steps on the slower count.
pub const CONFIRM_AFTER: u64 = 32;
/// The other count is taken only when its seconds per step are below this share of the current
/// choice's, so that a noisy probe does not flip the choice.
pub const MARGIN: f64 = 0.9;
/// Spheres (the base's included) from which the first choice is the whole pool. Measured on
/// the 2-core machine (`tools/threads_bench.sh`, README "Threads"), two threads on every step
/// against one: 233 spheres −1 % and +36 % in two sittings, 457 spheres +17 % and +19 %.
pub const POOL_PAYS_FROM: usize = 300;

/// The latest timed steps of one block count [s], at most [`PROBE_STEPS_MAX`] (a ring).
#[derive(Clone, Debug, Default)]
struct Recent {
    secs: Vec<f64>,
    /// Where the next time goes once the ring is full.
    at: usize,
}

impl Recent {
    fn push(&mut self, t: f64) {
        if self.secs.len() < PROBE_STEPS_MAX as usize {
            self.secs.push(t);
        } else {
            self.secs[self.at] = t;
            self.at = (self.at + 1) % self.secs.len();
        }
    }

    /// The median of the latest `n` times (NaN when there are none): robust against a step on
    /// which the kernel took a thread off its core.
    fn median_of_latest(&self, n: usize) -> f64 {
        let len = self.secs.len();
        let n = n.min(len);
        if n == 0 {
            return f64::NAN;
        }
        // the ring's newest entry is just before `at` once full, else the last pushed
        let newest = if len < PROBE_STEPS_MAX as usize {
            len
        } else {
            self.at + len
        };
        let mut v: Vec<f64> = (1..=n).map(|k| self.secs[(newest - k) % len]).collect();
        v.sort_by(f64::total_cmp);
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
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
    /// The next probe starts at this many steps seen, and times this many steps (fewer when
    /// they take [`PROBE_SECS`] first).
    next_probe: u64,
    probe_len: u64,
    /// Steps from the end of the last probe to the next.
    spacing: u64,
    /// Timed steps and seconds of the current probe.
    probed: (u64, f64),
    /// The latest timed steps of one block ([0]) and of the pool ([1]).
    recent: [Recent; 2],
    /// Whether the next probe checks a flip (see [`BlockChooser::decide`]).
    checking: bool,
    /// The block mode (0, 1) of the last step seen: the first step after a switch is not timed.
    last_mode: Option<usize>,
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
            probe_len: PROBE_STEPS,
            spacing: FIRST_PROBE_AFTER / 2,
            probed: (0, 0.0),
            recent: Default::default(),
            checking: false,
            last_mode: None,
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
        let probe = self.probing();
        // the first quarter of a probe warms up (an idle core of a VM wakes slowly)
        let warming = probe && self.steps - self.next_probe < (self.probe_len / 4).max(1);
        if self.last_mode == Some(mode) && !warming {
            self.recent[mode].push(secs);
            if probe {
                self.probed = (self.probed.0 + 1, self.probed.1 + secs);
            }
        }
        self.last_mode = Some(mode);
        self.steps += 1;
        if self.mode != Mode::Timed {
            return;
        }
        let first = self.next_probe == FIRST_PROBE_AFTER && self.steps < FIRST_PROBE_AFTER;
        let timed = &self.recent[self.best].secs;
        if first && timed.len() as u64 >= PROBE_STEPS_MIN && timed.iter().sum::<f64>() >= PROBE_SECS
        {
            self.next_probe = self.steps; // a slow start: probe now
        }
        if self.steps == self.next_probe {
            self.probe_len = self.probe_length();
            self.probed = (0, 0.0);
        }
        let (n, t) = self.probed;
        let enough = n >= self.probe_len || (n >= PROBE_STEPS_MIN && t >= PROBE_SECS);
        if probe && enough {
            self.decide();
        }
    }

    /// Timed steps of the probe about to start: enough of the other count for [`PROBE_SECS`]
    /// by its latest seconds per step (by the current count's before the first probe).
    fn probe_length(&self) -> u64 {
        let other = self.recent[1 - self.best].median_of_latest(PROBE_STEPS as usize);
        let per_step = if other.is_finite() {
            other
        } else {
            self.recent[self.best].median_of_latest(PROBE_STEPS as usize)
        };
        let len = (PROBE_SECS / per_step).ceil();
        if len.is_finite() {
            (len as u64).clamp(PROBE_STEPS, PROBE_STEPS_MAX)
        } else {
            PROBE_STEPS
        }
    }

    /// At the end of a probe of n steps: keep or flip the choice by the median of the probe's
    /// steps against that of the latest ≥ [`PROBE_STEPS`] steps of the current count, and space
    /// the next probe by their ratio. A flip is checked [`CONFIRM_AFTER`] steps later, and
    /// undone there unless the new count is still the faster (no [`MARGIN`] in its favour).
    fn decide(&mut self) {
        let (mine, other) = (self.best, 1 - self.best);
        let n = self.probed.0 as usize;
        let t_other = self.recent[other].median_of_latest(n);
        let t_mine = self.recent[mine].median_of_latest(n.max(PROBE_STEPS as usize));
        let checked = std::mem::take(&mut self.checking);
        let flip = t_other < if checked { t_mine } else { MARGIN * t_mine };
        if flip {
            self.best = other;
        }
        self.checking = flip && !checked;
        self.spacing = if self.checking {
            CONFIRM_AFTER
        } else {
            let ratio = t_other.max(t_mine) / t_other.min(t_mine);
            let ratio = if ratio.is_finite() { ratio } else { 1.0 };
            let probe_steps = self.steps - self.next_probe; // the warm-up's included
            let budget = (probe_steps as f64 * (ratio - 1.0) / PROBE_BUDGET) as u64;
            budget
                .min(2 * self.spacing)
                .clamp(self.least_spacing(), MAX_SPACING)
        };
        self.next_probe = self.steps + self.spacing;
    }

    /// The least spacing of probes: the steps seen (at least [`FIRST_PROBE_AFTER`]) up to
    /// [`MIN_SPACING`]. The first steps of a run are not what the counts cost later (threads
    /// just spawned, the kernel placing them beside another job), so the start is probed at
    /// about twice its steps each time, and a choice made on it is soon checked again.
    fn least_spacing(&self) -> u64 {
        MIN_SPACING.min(self.steps.max(FIRST_PROBE_AFTER))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Drives a chooser through `n` steps in which one block takes `one` and the pool `all`
    /// seconds; returns the block count of each step.
    fn drive(c: &mut BlockChooser, n: usize, one: f64, all: f64) -> Vec<usize> {
        drive_by(c, n, |_, b| if b == 1 { one } else { all })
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
        assert_eq!(BlockChooser::new(1, POOL_PAYS_FROM).blocks(), 1);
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

    /// The first step after a switch (waking the helpers, making the block plan) is not what a
    /// count costs per step: a small system whose pool is faster finds the pool although that
    /// step is 30 times slower.
    #[test]
    fn the_first_step_after_a_switch_is_not_timed() {
        let (one, all) = (60e-6, 45e-6);
        let mut c = BlockChooser::new(2, 800);
        let mut last = 1;
        let seen: Vec<usize> = (0..20_000)
            .map(|_| {
                let b = c.blocks();
                let t = if b == 1 { one } else { all };
                c.record(b, if b != last { 30.0 * t } else { t });
                last = b;
                b
            })
            .collect();
        let on_pool = seen[10_000..].iter().filter(|&&b| b == 2).count();
        assert!(
            on_pool > 9_000,
            "{on_pool} of the last 10 000 steps on the pool"
        );
    }

    /// A pool step now and then far slower (the kernel took a helper off its core) does not
    /// send a quiet machine's faster pool to one block: the medians decide, not the means.
    /// Where the first choice is very slow (the pool on a busy machine), the first probe comes
    /// after PROBE_SECS, not after FIRST_PROBE_AFTER slow steps.
    #[test]
    fn a_slow_start_probes_early() {
        let mut c = BlockChooser::new(4, 10_000);
        let seen = drive(&mut c, 100, 50e-6, 1e-3);
        let first = seen.iter().take_while(|&&b| b == 4).count() as u64;
        assert!(
            first <= PROBE_STEPS_MIN + 2,
            "{first} steps on the pool first"
        );
        assert_eq!(seen[99], 1);
    }

    /// A start that misjudged (the pool's first steps slow while its threads are spawned) is
    /// corrected within a few thousand steps, not after the longest spacing.
    #[test]
    fn a_misjudged_start_is_corrected_soon() {
        let mut c = BlockChooser::new(2, 10_000);
        let mut k = 0;
        let seen: Vec<usize> = (0..5_000)
            .map(|_| {
                let b = c.blocks();
                k += 1;
                c.record(
                    b,
                    if b == 1 {
                        60e-6
                    } else if k < 40 {
                        2e-3
                    } else {
                        40e-6
                    },
                );
                b
            })
            .collect();
        assert_eq!(seen[40], 1, "one block after the slow start");
        let late = seen[2_500..].iter().filter(|&&b| b == 2).count();
        assert!(late > 2_300, "{late} of the last 2 500 steps on the pool");
    }

    /// Drives a chooser through `n` steps whose seconds `cost(k, blocks)` gives for step k;
    /// returns the block count of each step.
    fn drive_by(
        c: &mut BlockChooser,
        n: usize,
        mut cost: impl FnMut(usize, usize) -> f64,
    ) -> Vec<usize> {
        (0..n)
            .map(|k| {
                let b = c.blocks();
                c.record(b, cost(k, b));
                b
            })
            .collect()
    }

    /// A choice made on steps that are not what the counts cost later is checked again soon:
    /// the pool faster for the first 60 steps only (threads just placed beside another job),
    /// and later one probe of the pool that the kernel made fast (16 steps while the other job
    /// was off its core); then such a probe where the pool is only 5 % slower, within the
    /// margin. Measured, probes included: 97, 72 and 56 slow pool steps; without the start's
    /// short spacings and the check after a flip, 481 and 536; with a check that keeps a flip
    /// within the margin, 2 548 of 3 000 in the third.
    #[test]
    fn a_choice_made_on_unrepresentative_steps_is_checked_soon() {
        let mut c = BlockChooser::new(2, 10_000);
        let seen = drive_by(&mut c, 2_000, |k, b| match b {
            1 => 1e-3,
            _ if k < 60 => 0.7e-3,
            _ => 2e-3,
        });
        let slow = seen[60..].iter().filter(|&&b| b == 2).count();
        assert!(
            slow <= 128,
            "{slow} steps on the pool after it became slower"
        );
        assert_eq!(seen[1_999], 1);
        let (seen, slow) = after_a_fast_probe(&mut c, 2e-3);
        assert!(
            slow <= 128,
            "{slow} slow steps on the pool after a fast probe"
        );
        assert_eq!(seen[2_999], 1);
        // a flip checked where the new count is slower, if within the margin, is undone
        let (_, slow) = after_a_fast_probe(&mut c, 1.05e-3);
        assert!(
            slow <= 128,
            "{slow} steps on a pool 5 % slower after a fast probe"
        );
    }

    /// 3 000 steps of 1 ms on one block, where the pool's first 16 steps take 0.5 ms and the
    /// rest `pool` seconds; returns the block counts and the pool's steps after the fast ones.
    fn after_a_fast_probe(c: &mut BlockChooser, pool: f64) -> (Vec<usize>, usize) {
        let mut fast = 0;
        let seen = drive_by(c, 3_000, |_, b| match b {
            1 => 1e-3,
            _ if fast < 16 => {
                fast += 1;
                0.5e-3
            }
            _ => pool,
        });
        let slow = seen.iter().filter(|&&b| b == 2).count() - fast;
        (seen, slow)
    }

    #[test]
    fn rare_slow_steps_do_not_flip_the_choice() {
        let mut c = BlockChooser::new(2, 10_000);
        let mut k = 0;
        let seen: Vec<usize> = (0..50_000)
            .map(|_| {
                let b = c.blocks();
                k += 1;
                let t = match b {
                    1 => 1.0e-3,
                    _ if k % 7 == 0 => 20e-3,
                    _ => 0.7e-3,
                };
                c.record(b, t);
                b
            })
            .collect();
        let on_pool = seen.iter().filter(|&&b| b == 2).count();
        assert!(on_pool > 45_000, "{on_pool} of 50 000 steps on the pool");
    }

    #[test]
    fn it_follows_the_machine_when_the_other_job_ends() {
        let mut c = BlockChooser::new(2, 10_000);
        drive(&mut c, 50_000, 1.0e-3, 3.0e-3);
        assert_eq!(c.blocks(), 1);
        let seen = drive(&mut c, 2 * MAX_SPACING as usize, 1.0e-3, 0.6e-3);
        let late = &seen[seen.len() - 10_000..];
        let on_pool = late.iter().filter(|&&b| b == 2).count();
        assert!(on_pool > 9_000, "back on the pool after a probe: {on_pool}");
    }

    #[test]
    fn a_small_gain_does_not_flip_the_choice_and_one_thread_never_changes() {
        let mut c = BlockChooser::new(2, 10_000);
        let seen = drive(&mut c, 30_000, 1.0e-3, 1.05e-3);
        let ones = seen.iter().filter(|&&b| b == 1).count();
        let probe = PROBE_STEPS as usize + 1; // the first step after a switch is not timed
        assert!(ones <= 30_000 / MIN_SPACING as usize * probe + probe);
        let mut one = BlockChooser::new(1, 10_000);
        assert!(drive(&mut one, 1000, 1.0, 2.0).iter().all(|&b| b == 1));
    }
}
