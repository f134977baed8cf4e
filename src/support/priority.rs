//! Background threads that give way to the solver.
//!
//! The stream's consumer threads (recorder, analyses, live view) wake together at every frame.
//! Linux places a woken thread near its waker and lets it preempt the running one, so without
//! care they land on the solver's core and stall its step loop (measured on the 2-core machine:
//! the contact pass 6–8 % slower while they ran). [`yield_to_solver`] makes the calling thread
//! `SCHED_BATCH` (no wake-up preemption) with nice +[`BACKGROUND_NICE`], so it runs on the cores
//! the solver leaves free and, where there are none, after it. A consumer that falls behind
//! still never loses a message: its bounded channel fills and the solver waits.
//!
//! Written on `libc` because it is two system calls on the calling thread; elsewhere than
//! Linux it does nothing.

/// The nice value added to a background thread (the kernel caps it at 19).
pub const BACKGROUND_NICE: i32 = 5;

/// Makes the calling thread a background thread: `SCHED_BATCH`, nice +[`BACKGROUND_NICE`].
/// Returns whether both took effect; a refusal (a sandbox without the calls) changes nothing
/// else.
pub fn yield_to_solver() -> bool {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: plain system calls on the calling thread (pid 0 / its own tid) with a valid
        // `sched_param`; they touch no memory of the process.
        unsafe {
            let param = libc::sched_param { sched_priority: 0 };
            let batch = libc::sched_setscheduler(0, libc::SCHED_BATCH, &param) == 0;
            let tid = libc::gettid() as libc::id_t;
            let now = libc::getpriority(libc::PRIO_PROCESS, tid);
            let nice =
                libc::setpriority(libc::PRIO_PROCESS, tid, (now + BACKGROUND_NICE).min(19)) == 0;
            batch && nice
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        false
    }
}

/// The calling thread's scheduling policy (`libc::SCHED_*`) and nice value (Linux).
#[cfg(target_os = "linux")]
pub fn own_policy_and_nice() -> (i32, i32) {
    // SAFETY: queries of the calling thread's own scheduling.
    unsafe {
        let tid = libc::gettid() as libc::id_t;
        (
            libc::sched_getscheduler(0),
            libc::getpriority(libc::PRIO_PROCESS, tid),
        )
    }
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use super::*;

    #[test]
    fn a_background_thread_is_batch_and_nicer_and_the_caller_is_untouched() {
        let before = own_policy_and_nice();
        let (ok, after) = std::thread::spawn(|| (yield_to_solver(), own_policy_and_nice()))
            .join()
            .unwrap();
        assert!(ok);
        assert_eq!(
            after,
            (libc::SCHED_BATCH, (before.1 + BACKGROUND_NICE).min(19))
        );
        assert_eq!(own_policy_and_nice(), before, "the calling thread changed");
    }
}
