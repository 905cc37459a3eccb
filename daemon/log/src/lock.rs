//! Advisory locks that tell a live log file from one a crashed writer left behind.
//!
//! A writer holds `flock(LOCK_EX)` on its `.partial` for as long as the file is open; the kernel
//! drops the lock when the process dies, however it dies. Start-up recovery takes the same lock
//! without waiting before it touches a partial, so a second daemon logging into the same
//! directory (the systemd unit gives every `--domain` instance `/var/log/weaver`) leaves a
//! running one's file alone. `flock` locks belong to the open file description, so two loggers
//! of one process exclude each other too.

use std::fs::File;
use std::os::fd::AsRawFd;
use std::os::unix::fs::MetadataExt;
use std::path::Path;

/// Takes the exclusive lock on `file` without waiting: `Ok(false)` when another open file
/// description holds it.
pub(crate) fn try_lock_exclusive(file: &File) -> std::io::Result<bool> {
    loop {
        // SAFETY: a valid open descriptor; flock has no memory arguments.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
            return Ok(true);
        }
        let err = std::io::Error::last_os_error();
        match err.raw_os_error() {
            Some(libc::EWOULDBLOCK) => return Ok(false),
            Some(libc::EINTR) => continue,
            _ => return Err(err),
        }
    }
}

/// Drops the lock `file`'s open file description holds (any descriptor of it will do), for a
/// writer whose descriptor cannot be closed.
pub(crate) fn unlock(file: &File) {
    // SAFETY: a valid open descriptor; flock has no memory arguments. EINTR cannot leave the
    // lock half-released, and no other error is possible on a valid descriptor.
    while unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_UN) } != 0
        && std::io::Error::last_os_error().raw_os_error() == Some(libc::EINTR)
    {}
}

/// True while `path` names the file `file` has open: between listing a directory and locking a
/// file, its writer may have finished it (renamed it away) or a recovery may have removed it.
pub(crate) fn is_still_at(file: &File, path: &Path) -> bool {
    match (file.metadata(), std::fs::metadata(path)) {
        (Ok(open), Ok(named)) => open.dev() == named.dev() && open.ino() == named.ino(),
        _ => false,
    }
}

/// Creates `path` (never over an existing file) and locks it. A recovery that listed the
/// directory in the instant between the two could have taken the new, unlocked file for a
/// crashed one and removed it: then it is created again.
pub(crate) fn create_locked(path: &Path) -> std::io::Result<File> {
    for _ in 0..3 {
        let file = File::options().write(true).create_new(true).open(path)?;
        if try_lock_exclusive(&file)? && is_still_at(&file, path) {
            return Ok(file);
        }
    }
    Err(std::io::Error::other(
        "the new log file was removed while it was being created, three times",
    ))
}
