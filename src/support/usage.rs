//! What the process uses, for the benches: the CPU time and preemptions of the calling thread,
//! and the peak resident memory. Read from `getrusage` and `/proc/self/status` (Linux); `None`
//! elsewhere.

/// The calling thread's CPU time [s] (user + system) and its involuntary context switches
/// (times the kernel took the core from it) so far; `None` where not known (not Linux).
pub fn thread_cpu_and_preemptions() -> Option<(f64, u64)> {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: `getrusage` writes one `rusage` into the zeroed value we own.
        let ru = unsafe {
            let mut ru: libc::rusage = std::mem::zeroed();
            if libc::getrusage(libc::RUSAGE_THREAD, &mut ru) != 0 {
                return None;
            }
            ru
        };
        let secs = |t: libc::timeval| t.tv_sec as f64 + 1e-6 * t.tv_usec as f64;
        Some((secs(ru.ru_utime) + secs(ru.ru_stime), ru.ru_nivcsw as u64))
    }
    #[cfg(not(target_os = "linux"))]
    {
        None
    }
}

/// The peak resident set size of the process so far [bytes] (`VmHWM`).
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use super::*;

    #[test]
    fn a_busy_thread_counts_its_cpu_time() {
        let (t0, _) = thread_cpu_and_preemptions().unwrap();
        let start = std::time::Instant::now();
        let mut x = 0u64;
        while start.elapsed().as_secs_f64() < 0.05 {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
        let (t1, _) = thread_cpu_and_preemptions().unwrap();
        assert!(t1 - t0 > 0.01 && t1 - t0 < 1.0, "{t0} -> {t1}");
    }

    #[test]
    fn the_peak_memory_grows_by_what_is_touched() {
        // more than the peak so far, touched: the peak must pass it (other tests may have set
        // the peak before this one)
        let before = peak_rss_bytes().unwrap();
        let n = before as usize + (16 << 20);
        let v = vec![1u8; n];
        assert!(std::hint::black_box(&v)
            .iter()
            .step_by(4096)
            .all(|&b| b == 1));
        let after = peak_rss_bytes().unwrap();
        assert!(after >= n as u64, "{before} -> {after}, {n} touched");
    }
}
