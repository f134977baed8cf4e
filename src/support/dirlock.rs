//! One granflow process per output directory (a run, a study and each of its stages, a tune, a
//! sweep): an advisory lock (`flock`) on `DIR/.granflow.lock`,
//! taken before anything in the directory is written and held until the run ends (the OS drops
//! it when the process ends, however it ends, so a crash never leaves a stale lock). A second
//! process, a `--resume` of a run still going or a second study in the same directory, is
//! refused with the holder's pid instead of interleaving its outputs with the first's.
//!
//! Written by hand on `std::fs::File::try_lock`: the few lines a crate would wrap. Within one
//! process the lock is re-entrant (a registry of the directories this process holds), so a
//! resume in the same process, as the tests do, goes on.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The lock file's name in a run or study directory (ignored where a directory must be empty).
pub const LOCK_FILE: &str = ".granflow.lock";

/// Whether a directory holds anything but a lock file (a lock file left by a process that ended
/// before writing anything is not content).
pub fn has_content(dir: &Path) -> std::io::Result<bool> {
    if !dir.exists() {
        return Ok(false);
    }
    for e in std::fs::read_dir(dir)? {
        if e?.file_name() != LOCK_FILE {
            return Ok(true);
        }
    }
    Ok(false)
}

/// The directories this process holds, with their open lock files.
static HELD: Mutex<Vec<(PathBuf, File)>> = Mutex::new(Vec::new());

/// Take the lock of the existing directory `dir` for this process, or say who holds it. A file
/// system that cannot lock (some network mounts) is warned about and not refused.
pub fn hold(dir: &Path) -> Result<(), String> {
    let key = std::fs::canonicalize(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut held = HELD.lock().unwrap_or_else(|p| p.into_inner());
    if held.iter().any(|(p, _)| *p == key) {
        return Ok(());
    }
    let path = key.join(LOCK_FILE);
    let mut f = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    match f.try_lock() {
        Ok(()) => {
            // the holder's pid, for the message of a process refused
            let _ = f
                .set_len(0)
                .and_then(|_| writeln!(f, "{}", std::process::id()));
            held.push((key, f));
            Ok(())
        }
        Err(TryLockError::WouldBlock) => {
            let pid = std::fs::read_to_string(&path).unwrap_or_default();
            let pid = pid.trim();
            Err(format!(
                "another granflow process (pid {}) is writing this directory; wait for it to end \
                 or stop it, then try again",
                if pid.is_empty() { "unknown" } else { pid }
            ))
        }
        Err(TryLockError::Error(e)) => {
            log::warn!(
                "granflow: {} cannot be locked ({e}); nothing stops a second process from \
                 writing this directory",
                path.display()
            );
            Ok(())
        }
    }
}

/// Give up this process's lock of `dir` (at the end of a run; a no-op where none is held).
pub fn release(dir: &Path) {
    let Ok(key) = std::fs::canonicalize(dir) else {
        return;
    };
    let mut held = HELD.lock().unwrap_or_else(|p| p.into_inner());
    held.retain(|(p, _)| *p != key); // dropping the file unlocks it
}

/// Gives up the lock of its directory when dropped ([`release`]).
pub struct ReleaseOnDrop<'a>(pub &'a Path);

impl Drop for ReleaseOnDrop<'_> {
    fn drop(&mut self) {
        release(self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A second open file description on the lock file (what a second process holds) cannot
    /// take it while this process holds it, and can once it is released; this process takes
    /// it again as often as it asks.
    #[test]
    fn a_held_directory_is_refused_to_another_holder() {
        let dir = tempfile::tempdir().unwrap();
        hold(dir.path()).unwrap();
        hold(dir.path()).unwrap(); // re-entrant
        let other = File::open(dir.path().join(LOCK_FILE)).unwrap();
        assert!(matches!(other.try_lock(), Err(TryLockError::WouldBlock)));
        let pid: u32 = std::fs::read_to_string(dir.path().join(LOCK_FILE))
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        assert_eq!(pid, std::process::id());
        release(dir.path());
        other.try_lock().unwrap();
    }
}
