//! How a command ends: exit codes, the graceful stop on Ctrl-C / SIGTERM, run-folder locks,
//! the memory check before large allocations, and values cut short in messages.
//!
//! Exit codes: 0 success (also when stdout is closed early, like `head` does to other tools),
//! 1 an error (one `error:` line), 2 a usage error (a missing or contradictory flag, as clap's
//! own), 130 stopped by Ctrl-C or SIGTERM after the graceful stop (the checkpoint is saved).

use anyhow::{bail, Result};
use std::fmt;
use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

/// A usage error: exits with code 2.
#[derive(Debug)]
pub struct UsageError(pub String);

impl fmt::Display for UsageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// The command was stopped by Ctrl-C or SIGTERM after saving its state: exits with code 130.
#[derive(Debug)]
pub struct Interrupted(pub String);

impl fmt::Display for Interrupted {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Interrupted {}

/// Exit code of the graceful stop (128 + SIGINT, what shells report for Ctrl-C).
pub const EXIT_INTERRUPTED: u8 = 130;
/// Exit code of a usage error.
pub const EXIT_USAGE: u8 = 2;

/// The process's exit code and message for an error.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    if e.downcast_ref::<Interrupted>().is_some() {
        EXIT_INTERRUPTED
    } else if e.downcast_ref::<UsageError>().is_some() {
        EXIT_USAGE
    } else {
        1
    }
}

/// Whether the error is a closed stdout (the reader went away: not worth a message).
pub fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<io::Error>()
            .is_some_and(|io| io.kind() == io::ErrorKind::BrokenPipe)
    })
}

/// The process-wide stop flag, set by the first Ctrl-C, SIGTERM or SIGHUP; a second one exits
/// at once with code 130. Installed once; later calls share the flag.
pub fn stop_flag() -> Arc<AtomicBool> {
    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
    FLAG.get_or_init(|| {
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        // Failing to install the handler only loses the graceful stop (the default action
        // still ends the process).
        let _ = ctrlc::set_handler(move || {
            if s.swap(true, Ordering::SeqCst) {
                std::process::exit(i32::from(EXIT_INTERRUPTED));
            }
            let _ = writeln!(
                io::stderr(),
                "stopping after the current epoch (again to quit at once)"
            );
        });
        stop
    })
    .clone()
}

/// `s` cut to about 80 characters for an error message (a 50 MB value stays a short line).
pub fn cut(s: &str) -> String {
    const MAX: usize = 80;
    if s.chars().count() <= MAX {
        return s.to_string();
    }
    let head: String = s.chars().take(MAX).collect();
    format!("{head}… ({} bytes in all)", s.len())
}

/// An error line with every word longer than about 80 characters cut (see [`cut`]) and the
/// whole line capped, so that unbounded input never makes an unbounded message.
pub fn shorten_message(msg: &str) -> String {
    let words: Vec<String> = msg.split(' ').map(cut).collect();
    let line = words.join(" ").replace('\n', " ");
    if line.chars().count() > 1000 {
        let head: String = line.chars().take(1000).collect();
        format!("{head}… (message cut)")
    } else {
        line
    }
}

/// Bytes of memory this machine has (`MemTotal` of `/proc/meminfo`), if known.
pub fn machine_memory() -> Option<u64> {
    let text = fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// A byte count for people: "132 TB", "1.5 GiB".
pub fn human_bytes(b: f64) -> String {
    let units = ["B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut v = b;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < units.len() {
        v /= 1024.0;
        u += 1;
    }
    if v >= 1024.0 {
        return format!("{b:.3e} B");
    }
    format!("{v:.1} {}", units[u])
}

/// Refuses a job whose buffers need more than the machine's memory (or more than the address
/// space): `what` names the settings, `bytes` is the estimate.
pub fn check_memory(what: &str, bytes: f64) -> Result<()> {
    let have = machine_memory().map(|m| m as f64);
    let limit = have
        .unwrap_or(f64::from(u32::MAX) * 16.0)
        .min(isize::MAX as f64);
    if !(bytes.is_finite() && bytes <= limit) {
        let have = have.map_or("an unknown amount".to_string(), human_bytes);
        bail!(
            "{what} needs about {} of memory; this machine has {have}",
            human_bytes(bytes)
        );
    }
    Ok(())
}

/// Name of the lock file in a run or output folder.
pub const LOCK_FILE: &str = ".cppo.lock";

/// An exclusive claim on an output folder for the life of a command: the file `.cppo.lock`
/// holding the owner's PID, removed on drop. A lock whose PID no longer runs (a `kill -9`) is
/// taken over.
#[derive(Debug)]
pub struct FolderLock {
    path: PathBuf,
}

impl FolderLock {
    /// Claims `dir` (which must exist).
    pub fn acquire(dir: &Path) -> Result<FolderLock> {
        let path = dir.join(LOCK_FILE);
        for _ in 0..2 {
            match fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    writeln!(f, "{}", std::process::id()).map_err(|e| {
                        anyhow::anyhow!("cannot write the lock {}: {e}", path.display())
                    })?;
                    return Ok(FolderLock { path });
                }
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
                    let text = fs::read_to_string(&path).unwrap_or_default();
                    let pid: Option<u32> = text.trim().parse().ok();
                    let alive =
                        pid.is_some_and(|p| Path::new("/proc").join(p.to_string()).exists());
                    if let (Some(pid), true) = (pid, alive) {
                        bail!(
                            "{} is in use by another cppo (PID {pid}); wait for it to finish or \
                             stop it (if no such process runs, delete {})",
                            dir.display(),
                            path.display()
                        );
                    }
                    // A dead owner: take the lock over.
                    let _ = fs::remove_file(&path);
                }
                Err(e) => bail!("cannot lock {}: {e}", dir.display()),
            }
        }
        bail!(
            "cannot lock {}: another process keeps claiming it",
            dir.display()
        )
    }
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        let _ = fs::remove_file(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_values_are_cut() {
        let long = "x".repeat(10_000);
        let c = cut(&long);
        assert!(c.len() < 120, "{c}");
        assert!(c.contains("10000 bytes"));
        assert_eq!(cut("short"), "short");
    }

    #[test]
    fn a_second_lock_names_the_holder_and_a_dead_one_is_taken_over() {
        let dir = tempfile::tempdir().unwrap();
        let lock = FolderLock::acquire(dir.path()).unwrap();
        let e = FolderLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(e.contains(&format!("PID {}", std::process::id())), "{e}");
        drop(lock);
        assert!(!dir.path().join(LOCK_FILE).exists());
        fs::write(dir.path().join(LOCK_FILE), "4294967295\n").unwrap();
        let _again = FolderLock::acquire(dir.path()).unwrap();
    }

    #[test]
    fn memory_estimates_beyond_the_machine_are_refused() {
        let e = check_memory("train.steps_per_epoch = 1e12", 1.3e14)
            .unwrap_err()
            .to_string();
        assert!(e.contains("TiB") && e.contains("this machine has"), "{e}");
        check_memory("small", 1e6).unwrap();
    }
}
