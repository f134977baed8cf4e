//! A fixed team of worker threads for the passes that run at every time step.
//!
//! A rayon pool puts idle threads to sleep, and waking them costs tens of microseconds: at a few
//! hundred microseconds per step that is a large share of the step. The team's helpers instead
//! wait for the next job by spinning for a short while, then yielding, then parking, so a job that
//! follows the previous one closely starts at once. Member i always runs part i of a job, so the
//! same core finds the same block of particles in its cache at every step.
//!
//! [`Team::run`] hands `f(i)` to member i (member 0 is the caller) and returns when all are done;
//! inside a job, [`Team::barrier`] holds every member until all have reached it (all members run
//! concurrently, so a spinning barrier is safe).

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Spins before a waiting thread starts to yield, and how long it yields before it parks.
const SPINS: u32 = 2000;
const YIELD_FOR: Duration = Duration::from_micros(2000);

type Job = *const (dyn Fn(usize) + Sync);

struct Inner {
    size: usize,
    /// Incremented for every job (and once more to stop).
    epoch: AtomicU64,
    /// Helpers still running the current job.
    pending: AtomicUsize,
    /// The current job; written by the caller before `epoch` is released.
    job: UnsafeCell<Option<Job>>,
    quit: AtomicBool,
    /// A member of the running job panicked (members waiting at a barrier then panic too).
    panicked: AtomicBool,
    /// A job is running (`run` is not reentrant and not for concurrent callers).
    running: AtomicBool,
    /// Set by [`Team::rest`]: idle helpers park at once instead of spinning and yielding.
    rest: AtomicBool,
    /// Times an idle helper woke from its park with no new job (spurious wake-ups only).
    idle_wakeups: AtomicU64,
    /// Barrier: arrivals, and the generation that releases them.
    arrived: AtomicUsize,
    generation: AtomicU64,
}

// SAFETY: `job` is written only by the caller of `run` while no helper reads it (before the
// epoch is released, after every helper has finished), and read by helpers between the two.
unsafe impl Sync for Inner {}
// SAFETY: as for `Sync`: the job pointer is only dereferenced under the epoch protocol.
unsafe impl Send for Inner {}

/// A team of `size` members: the calling thread and `size − 1` helper threads.
pub struct Team {
    inner: Arc<Inner>,
    helpers: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for Team {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Team({})", self.inner.size)
    }
}

/// Wait until `cond` holds: spin, then yield, then park in short naps.
#[inline]
fn wait_until(cond: impl Fn() -> bool) {
    if !wait_briefly(&cond) {
        while !cond() {
            std::thread::park_timeout(Duration::from_micros(200));
        }
    }
}

/// Spin, then yield for up to [`YIELD_FOR`], until `cond` holds; whether it did.
#[inline]
fn wait_briefly(cond: impl Fn() -> bool) -> bool {
    for _ in 0..SPINS {
        if cond() {
            return true;
        }
        std::hint::spin_loop();
    }
    let t0 = Instant::now();
    while t0.elapsed() < YIELD_FOR {
        if cond() {
            return true;
        }
        std::thread::yield_now();
    }
    cond()
}

impl Team {
    /// A team of `size` members (at least 1).
    pub fn new(size: usize) -> Team {
        let size = size.max(1);
        let inner = Arc::new(Inner {
            size,
            epoch: AtomicU64::new(0),
            pending: AtomicUsize::new(0),
            job: UnsafeCell::new(None),
            quit: AtomicBool::new(false),
            panicked: AtomicBool::new(false),
            running: AtomicBool::new(false),
            rest: AtomicBool::new(false),
            idle_wakeups: AtomicU64::new(0),
            arrived: AtomicUsize::new(0),
            generation: AtomicU64::new(0),
        });
        let helpers = (1..size)
            .map(|index| {
                let inner = Arc::clone(&inner);
                std::thread::Builder::new()
                    .name(format!("granflow-team-{index}"))
                    .spawn(move || helper(&inner, index))
                    .expect("spawning a team thread")
            })
            .collect();
        Team { inner, helpers }
    }

    /// Let the idle helpers sleep until the next job instead of spinning and yielding, so they
    /// leave the cores to other parallel work (the rayon passes of a neighbour rebuild). The
    /// next [`Team::run`] wakes them (a few microseconds more for that one job).
    pub fn rest(&self) {
        self.inner.rest.store(true, Ordering::Release);
    }

    /// The number of members.
    pub fn size(&self) -> usize {
        self.inner.size
    }

    /// Times the idle helpers woke with no job to run (they should sleep until the next job).
    pub fn idle_wakeups(&self) -> u64 {
        self.inner.idle_wakeups.load(Ordering::Relaxed)
    }

    /// Run `f(i)` on member i for every i in 0..size (member 0 is the caller); return when all
    /// are done. A panic in any member is raised again here (members waiting at a barrier give
    /// up). Calling `run` while a job runs (from inside a job, or from two threads) panics.
    pub fn run<F: Fn(usize) + Sync>(&self, f: &F) {
        let inner = &*self.inner;
        if inner.size == 1 {
            f(0);
            return;
        }
        assert!(
            !inner.running.swap(true, Ordering::AcqRel),
            "Team::run called while a job is running"
        );
        let job: &(dyn Fn(usize) + Sync) = f;
        // SAFETY: the pointer is cleared before `run` returns, and `run` returns only after
        // every helper has finished with it, so it never outlives `f`.
        let job: Job = unsafe { std::mem::transmute::<&(dyn Fn(usize) + Sync), Job>(job) };
        // SAFETY: no helper reads `job` now: the last run ended with `pending` at zero and the
        // epoch is not yet released.
        unsafe { *inner.job.get() = Some(job) };
        inner.pending.store(inner.size - 1, Ordering::Relaxed);
        inner.rest.store(false, Ordering::Release);
        inner.epoch.fetch_add(1, Ordering::Release);
        for h in &self.helpers {
            h.thread().unpark();
        }
        let mine = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(0)));
        if mine.is_err() {
            inner.panicked.store(true, Ordering::Release);
        }
        wait_until(|| inner.pending.load(Ordering::Acquire) == 0);
        // SAFETY: `pending` is zero: every helper is done with the job.
        unsafe { *inner.job.get() = None };
        let panicked = inner.panicked.swap(false, Ordering::AcqRel);
        if panicked {
            // a barrier may have been left half full
            inner.arrived.store(0, Ordering::Release);
        }
        inner.running.store(false, Ordering::Release);
        if let Err(e) = mine {
            std::panic::resume_unwind(e);
        }
        if panicked {
            panic!("a team thread panicked");
        }
    }

    /// Hold the calling member until `ready()` holds (a condition that other members of the
    /// running job establish, e.g. by a release store); panics if a member panicked first.
    pub fn wait_for(&self, ready: impl Fn() -> bool) {
        let inner = &*self.inner;
        wait_until(|| ready() || inner.panicked.load(Ordering::Acquire));
        if !ready() {
            panic!("another team member panicked before it was ready");
        }
    }

    /// Hold the calling member until every member of the running job has called `barrier`.
    /// Call it from inside a job only, the same number of times on every member.
    pub fn barrier(&self) {
        let inner = &*self.inner;
        if inner.size == 1 {
            return;
        }
        let gen = inner.generation.load(Ordering::Acquire);
        if inner.arrived.fetch_add(1, Ordering::AcqRel) + 1 == inner.size {
            inner.arrived.store(0, Ordering::Relaxed);
            inner.generation.fetch_add(1, Ordering::Release);
        } else {
            wait_until(|| {
                inner.generation.load(Ordering::Acquire) != gen
                    || inner.panicked.load(Ordering::Acquire)
            });
            if inner.generation.load(Ordering::Acquire) == gen {
                panic!("another team member panicked before the barrier");
            }
        }
    }
}

fn helper(inner: &Inner, index: usize) {
    let mut seen = 0u64;
    loop {
        // idle: spin and yield for a while, then park until `run` (or drop) unparks it; told
        // to rest (other parallel work comes, or the pass runs on one block), park at once.
        // The park has no timeout: a helper woken every few hundred microseconds takes the
        // core from the solver's thread on a busy machine (measured: a 2-thread bench 7 %
        // slower than 1 thread with one core busy). `unpark` before `park` is not lost.
        wait_briefly(|| {
            inner.epoch.load(Ordering::Acquire) != seen || inner.rest.load(Ordering::Acquire)
        });
        while inner.epoch.load(Ordering::Acquire) == seen {
            std::thread::park();
            if inner.epoch.load(Ordering::Acquire) == seen {
                inner.idle_wakeups.fetch_add(1, Ordering::Relaxed);
            }
        }
        seen = inner.epoch.load(Ordering::Acquire);
        if inner.quit.load(Ordering::Acquire) {
            return;
        }
        // SAFETY: the caller wrote the job before releasing the epoch and keeps it alive until
        // `pending` reaches zero.
        if let Some(job) = unsafe { *inner.job.get() } {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                // SAFETY: as above: the job outlives this call.
                unsafe { (*job)(index) }
            }));
            if r.is_err() {
                inner.panicked.store(true, Ordering::Release);
            }
        }
        inner.pending.fetch_sub(1, Ordering::AcqRel);
    }
}

impl Drop for Team {
    fn drop(&mut self) {
        self.inner.quit.store(true, Ordering::Release);
        self.inner.epoch.fetch_add(1, Ordering::Release);
        for h in self.helpers.drain(..) {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[test]
    fn every_member_runs_its_part_and_the_barrier_orders_phases() {
        let team = Team::new(3);
        for round in 0..200u64 {
            let first: Vec<AtomicU64> = (0..3).map(|_| AtomicU64::new(0)).collect();
            let seen = Mutex::new(Vec::new());
            team.run(&|i| {
                first[i].store(round + 1, Ordering::Release);
                team.barrier();
                // after the barrier every member sees every other member's first phase
                let all: Vec<u64> = first.iter().map(|a| a.load(Ordering::Acquire)).collect();
                seen.lock().unwrap().push((i, all));
            });
            let mut s = seen.into_inner().unwrap();
            s.sort();
            assert_eq!(s.len(), 3);
            for (k, (i, all)) in s.iter().enumerate() {
                assert_eq!(*i, k);
                assert!(all.iter().all(|&v| v == round + 1));
            }
        }
    }

    /// Resting helpers (parked at once) still take the next job, and a member waiting with
    /// `wait_for` sees what another member published.
    #[test]
    fn rested_helpers_wake_for_the_next_job() {
        use std::sync::atomic::AtomicUsize;
        let team = Team::new(3);
        for round in 0..50 {
            team.rest();
            if round % 10 == 0 {
                std::thread::sleep(Duration::from_millis(3)); // let them reach the park
            }
            let done = AtomicUsize::new(0);
            let flag = AtomicBool::new(false);
            team.run(&|b| {
                if b == 2 {
                    flag.store(true, Ordering::Release);
                }
                if b == 0 {
                    team.wait_for(|| flag.load(Ordering::Acquire));
                }
                done.fetch_add(1, Ordering::Relaxed);
            });
            assert_eq!(done.load(Ordering::Relaxed), 3, "round {round}");
        }
    }

    /// Resting helpers sleep until the next job: they do not wake every few hundred
    /// microseconds (which takes the core from the solver's thread on a busy machine).
    #[test]
    fn resting_helpers_sleep_until_the_next_job() {
        let team = Team::new(3);
        team.run(&|_| {});
        team.rest();
        std::thread::sleep(Duration::from_millis(20)); // let them park
        let before = team.idle_wakeups();
        std::thread::sleep(Duration::from_millis(100));
        let woke = team.idle_wakeups() - before;
        // one spurious wake-up each at most (the unpark token of the last job)
        assert!(woke <= 2, "{woke} idle wake-ups in 100 ms");
        let n = AtomicUsize::new(0);
        team.run(&|_| {
            n.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(
            n.load(Ordering::Relaxed),
            3,
            "and they still take the next job"
        );
    }

    #[test]
    fn a_panic_before_a_barrier_does_not_hang_the_others() {
        let team = Team::new(3);
        for who in 0..3 {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                team.run(&|i| {
                    if i == who {
                        panic!("boom");
                    }
                    team.barrier();
                })
            }));
            assert!(r.is_err(), "member {who}");
        }
        // and the barrier works again afterwards
        let n = AtomicUsize::new(0);
        team.run(&|_| {
            team.barrier();
            n.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(n.load(Ordering::Relaxed), 3);
    }

    #[test]
    fn a_panic_in_a_helper_reaches_the_caller() {
        let team = Team::new(2);
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            team.run(&|i| {
                if i == 1 {
                    panic!("boom");
                }
            })
        }));
        assert!(r.is_err());
        // the team still works afterwards
        let n = AtomicUsize::new(0);
        team.run(&|_| {
            n.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(n.load(Ordering::Relaxed), 2);
    }
}
