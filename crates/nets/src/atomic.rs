//! The one output writer of the project: every file `cppo` writes (checkpoints, model files,
//! curves, tables, plots, replays) goes through [`write_atomic_with`].
//!
//! - A missing or regular target is replaced atomically: the bytes go to a temporary file
//!   `.<name>.tmp-<pid>-<n>` in the same folder, which is flushed and `fsync`ed, renamed over
//!   the target, and the folder is `fsync`ed, so a reader (or a crash) sees the old file or the
//!   new one, never a mix. On every error path the temporary file is removed.
//! - A FIFO or a character device (a pipe, `/dev/stdout`, `/dev/null`) is written through:
//!   the bytes are streamed into it and it is never replaced.
//! - A symlink is followed: the rules above apply to its target; the link itself stays.
//! - A folder, block device or socket is refused; so is a dangling symlink.
//!
//! Errors name the file and the operating-system error as such ("No space left on device").
//! A process killed between create and rename leaves its temporary file behind;
//! [`remove_stale_temps`] removes those of processes that no longer run.

use std::ffi::OsStr;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Writing an output file failed: which file, what was being done, and the OS error.
#[derive(Debug, thiserror::Error)]
#[error("cannot {action} {}: {source}", path.display())]
pub struct WriteError {
    /// The file concerned (the target, or the temporary file beside it).
    pub path: PathBuf,
    /// What failed: "write", "replace", "create a temporary file for" ….
    pub action: &'static str,
    /// The operating-system error (its message says "No space left on device", …).
    pub source: io::Error,
}

fn err(path: &Path, action: &'static str, source: io::Error) -> WriteError {
    WriteError {
        path: path.to_path_buf(),
        action,
        source,
    }
}

fn refuse(path: &Path, what: &str) -> WriteError {
    err(
        path,
        "write",
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("it is {what}; refusing to replace it"),
        ),
    )
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// The marker between a file's name and the writer's PID in temporary names.
const TMP_MARK: &str = ".tmp-";

/// Writes `bytes` to `path` (see the module documentation for what happens to the target).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Writes what `fill` writes to `path` (see the module documentation). `fill` streams into a
/// buffered writer; an error it returns (a serialiser's I/O error, say) aborts the write and
/// leaves the target untouched.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<(), WriteError> {
    let meta = match fs::symlink_metadata(path) {
        Ok(m) => Some(m),
        Err(e) if e.kind() == io::ErrorKind::NotFound => None,
        Err(e) => return Err(err(path, "inspect", e)),
    };
    let Some(meta) = meta else {
        return replace(path, fill);
    };
    let ft = meta.file_type();
    if ft.is_symlink() {
        return match fs::canonicalize(path) {
            Ok(target) => write_atomic_with(&target, fill),
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                Err(refuse(path, "a symlink to a missing file"))
            }
            Err(e) => Err(err(path, "follow the symlink", e)),
        };
    }
    if ft.is_file() {
        return replace(path, fill);
    }
    if ft.is_dir() {
        return Err(refuse(path, "a folder"));
    }
    if is_stream(&ft) {
        return write_through(path, fill);
    }
    Err(refuse(
        path,
        "neither a regular file, a FIFO nor a character device",
    ))
}

#[cfg(unix)]
fn is_stream(ft: &fs::FileType) -> bool {
    use std::os::unix::fs::FileTypeExt;
    ft.is_fifo() || ft.is_char_device()
}

#[cfg(not(unix))]
fn is_stream(_: &fs::FileType) -> bool {
    false
}

/// Streams into a FIFO or device: opened for writing, never created, truncated or renamed.
fn write_through(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<(), WriteError> {
    let file = OpenOptions::new()
        .write(true)
        .open(path)
        .map_err(|e| err(path, "open", e))?;
    let mut w = BufWriter::new(file);
    fill(&mut w).map_err(|e| err(path, "write", e))?;
    w.flush().map_err(|e| err(path, "write", e))
}

fn folder_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Temporary file, fsync, rename, fsync of the folder.
fn replace(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<(), WriteError> {
    let name = path
        .file_name()
        .ok_or_else(|| refuse(path, "a path without a file name"))?;
    let dir = folder_of(path);
    let tmp = dir.join(format!(
        ".{}{TMP_MARK}{}-{}",
        name.to_string_lossy(),
        std::process::id(),
        TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        .map_err(|e| err(path, "write", e))?;
    let written = (|| {
        let mut w = BufWriter::new(file);
        fill(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()
    })();
    if let Err(e) = written {
        let _ = fs::remove_file(&tmp);
        return Err(err(path, "write", e));
    }
    if let Err(e) = fs::rename(&tmp, path) {
        let _ = fs::remove_file(&tmp);
        return Err(err(path, "replace", e));
    }
    sync_folder(&dir).map_err(|e| err(&dir, "flush the folder of", e))
}

/// `fsync` of a folder, so that a rename in it survives a power cut.
pub fn sync_folder(dir: &Path) -> io::Result<()> {
    #[cfg(unix)]
    {
        File::open(dir)?.sync_all()
    }
    #[cfg(not(unix))]
    {
        let _ = dir;
        Ok(())
    }
}

/// The PID in a temporary name written by [`write_atomic_with`] (`.<name>.tmp-<pid>-<n>`),
/// or by older builds (`.<name>.tmp<pid>`, `.<name>.tmp-<pid>`).
fn temp_owner(name: &OsStr) -> Option<u32> {
    let name = name.to_str()?;
    if !name.starts_with('.') {
        return None;
    }
    let at = name.rfind(".tmp")?;
    let rest = name[at + 4..].strip_prefix('-').unwrap_or(&name[at + 4..]);
    let pid = rest.split('-').next()?;
    let n_ok = rest
        .split('-')
        .skip(1)
        .all(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()));
    if pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) || !n_ok {
        return None;
    }
    pid.parse().ok()
}

/// Whether process `pid` runs (`None`: cannot tell on this system).
fn process_alive(pid: u32) -> Option<bool> {
    let proc = Path::new("/proc");
    if !proc.join("self").exists() {
        return None;
    }
    Some(proc.join(pid.to_string()).exists())
}

/// Removes the temporary files in `dir` left by writers that were killed (their PID no longer
/// runs); returns the paths removed. A system without `/proc` removes nothing.
pub fn remove_stale_temps(dir: &Path) -> io::Result<Vec<PathBuf>> {
    let mut removed = Vec::new();
    let entries = match fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(removed),
        Err(e) => return Err(e),
    };
    let mut names: Vec<PathBuf> = Vec::new();
    for entry in entries {
        let entry = entry?;
        if let Some(pid) = temp_owner(&entry.file_name()) {
            let is_file = entry.file_type().is_ok_and(|t| t.is_file());
            if is_file && pid != std::process::id() && process_alive(pid) == Some(false) {
                names.push(entry.path());
            }
        }
    }
    names.sort();
    for p in names {
        match fs::remove_file(&p) {
            Ok(()) => removed.push(p),
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_names_parse_to_their_pid() {
        assert_eq!(temp_owner(OsStr::new(".curve.csv.tmp-123-4")), Some(123));
        assert_eq!(
            temp_owner(OsStr::new(".checkpoint.json.tmp-77-0")),
            Some(77)
        );
        assert_eq!(temp_owner(OsStr::new(".config.toml.tmp99")), Some(99));
        assert_eq!(temp_owner(OsStr::new("curve.csv.tmp-1-2")), None);
        assert_eq!(temp_owner(OsStr::new(".x.tmp-")), None);
        assert_eq!(temp_owner(OsStr::new(".x.tmp-1-a")), None);
        assert_eq!(temp_owner(OsStr::new(".tmp-note")), None);
    }

    #[test]
    fn replaces_a_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        fs::write(&p, "old").unwrap();
        write_atomic(&p, b"new").unwrap();
        assert_eq!(fs::read_to_string(&p).unwrap(), "new");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_failing_writer_keeps_the_old_file_and_removes_its_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        fs::write(&p, "old").unwrap();
        let e = write_atomic_with(&p, |w| {
            w.write_all(b"half")?;
            Err(io::Error::new(
                io::ErrorKind::StorageFull,
                "simulated full disk",
            ))
        })
        .unwrap_err();
        assert!(e.to_string().contains("simulated full disk"), "{e}");
        assert!(e.to_string().contains("a.txt"), "{e}");
        assert_eq!(fs::read_to_string(&p).unwrap(), "old");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn folders_and_dangling_links_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let e = write_atomic(dir.path(), b"x").unwrap_err();
        assert!(e.to_string().contains("folder"), "{e}");
        #[cfg(unix)]
        {
            let link = dir.path().join("link");
            std::os::unix::fs::symlink(dir.path().join("missing"), &link).unwrap();
            let e = write_atomic(&link, b"x").unwrap_err();
            assert!(e.to_string().contains("missing file"), "{e}");
            assert!(fs::symlink_metadata(&link)
                .unwrap()
                .file_type()
                .is_symlink());
        }
    }

    #[cfg(unix)]
    #[test]
    fn a_symlink_is_followed_and_kept() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("target.txt");
        fs::write(&target, "old").unwrap();
        let link = dir.path().join("link.txt");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        write_atomic(&link, b"new").unwrap();
        assert!(fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(fs::read_to_string(&target).unwrap(), "new");
    }

    #[test]
    fn stale_temporaries_of_dead_processes_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        // 4294967295 is above Linux's largest PID (2^22); our own PID is alive.
        let dead = dir.path().join(".checkpoint.json.tmp-4294967295-3");
        let mine = dir
            .path()
            .join(format!(".curve.csv.tmp-{}-0", std::process::id()));
        let other = dir.path().join("notes.tmp-1-1");
        for p in [&dead, &mine, &other] {
            fs::write(p, "x").unwrap();
        }
        let removed = remove_stale_temps(dir.path()).unwrap();
        assert_eq!(removed, vec![dead.clone()]);
        assert!(!dead.exists());
        assert!(mine.exists() && other.exists());
    }
}
