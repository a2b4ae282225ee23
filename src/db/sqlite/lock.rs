//! One process per SQLite file.
//!
//! The single writer commits for its whole process; a second process on
//! the same file would be a second writer, its groups waiting on SQLite's
//! busy lock and its readers' caches (the token rows, the sessions' fixed
//! part) not seeing the other's writes. So the adapter takes an exclusive
//! `flock(2)` on `<database>.lock` beside the file before opening it, and
//! holds it until [`FileLock::release`] (at close) or the process's end:
//! the kernel drops the lock of a process that dies, kill -9 included, so
//! a stale lock file never keeps a restart out. The file holds the pid of
//! the process that took it, for the refusal's message.
//!
//! The lock is advisory: it keeps out other recal processes (and anything
//! else that asks for it), not a program that opens the database itself.

use std::fs::File;
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use crate::db::OpenError;

/// The lock on a database file, held while it is `Some`.
#[derive(Debug)]
pub(super) struct FileLock {
    file: Mutex<Option<File>>,
}

/// The lock file of the database at `db`: `<db>.lock`.
pub(super) fn lock_path(db: &Path) -> PathBuf {
    let mut p = db.as_os_str().to_owned();
    p.push(".lock");
    PathBuf::from(p)
}

impl FileLock {
    /// Takes the lock of the database at `db`, or says which process holds
    /// it.
    pub(super) fn acquire(db: &Path) -> Result<FileLock, OpenError> {
        let path = lock_path(db);
        let cannot = |e: std::io::Error| {
            OpenError::Database(sqlx::Error::Io(std::io::Error::new(
                e.kind(),
                format!("lock file {}: {e}", path.display()),
            )))
        };
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(cannot)?;
        if let Err(e) = try_lock_exclusive(&file) {
            if e.kind() != std::io::ErrorKind::WouldBlock {
                return Err(cannot(e));
            }
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            let holder = holder.trim();
            let by = if holder.is_empty() {
                "another process".to_string()
            } else {
                format!("another process (pid {holder})")
            };
            return Err(OpenError::InUse(format!(
                "the SQLite database {} is already served by {by}: one SQLite file serves one recal process \
                 (its single writer). Stop that one, give this one another --database, or run several \
                 instances on one PostgreSQL database (--database postgres://…)",
                db.display()
            )));
        }
        // Ours: say who holds it.
        let _ = file.set_len(0);
        let _ = file.rewind();
        let _ = writeln!(file, "{}", std::process::id());
        let _ = file.flush();
        Ok(FileLock {
            file: Mutex::new(Some(file)),
        })
    }

    /// Lets another process take the lock (closing the file drops it).
    pub(super) fn release(&self) {
        if let Ok(mut f) = self.file.lock() {
            if let Some(file) = f.take() {
                let _ = file.set_len(0);
                drop(file);
            }
        }
    }
}

#[cfg(unix)]
fn try_lock_exclusive(file: &File) -> std::io::Result<()> {
    use std::os::unix::io::AsRawFd;
    // SAFETY: flock on a file descriptor this `File` owns and keeps open.
    let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if rc == 0 {
        Ok(())
    } else {
        let e = std::io::Error::last_os_error();
        // EWOULDBLOCK is EAGAIN on Linux: WouldBlock either way.
        Err(e)
    }
}

#[cfg(not(unix))]
fn try_lock_exclusive(_file: &File) -> std::io::Result<()> {
    // No advisory lock here: one process per file is the operator's to
    // keep.
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_on_the_same_file_is_refused_until_released() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("t.db");
        let first = FileLock::acquire(&db).unwrap();
        let msg = match FileLock::acquire(&db) {
            Err(OpenError::InUse(m)) => m,
            other => panic!("{other:?}"),
        };
        assert!(
            msg.contains(&format!("pid {}", std::process::id())),
            "{msg}"
        );
        assert!(msg.contains("t.db"), "{msg}");
        first.release();
        let again = FileLock::acquire(&db).unwrap();
        drop(again);
        // Dropped (as when the process ends): free again.
        FileLock::acquire(&db).unwrap();
    }
}
