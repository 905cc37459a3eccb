//! The log file as the MCAP writer sees it: a `File`, optionally behind a simulated disk quota.
//!
//! The quota is fault injection for tests and stress runs (`LoggerConfig::simulate_disk_full_after_bytes`):
//! once the session has written that many bytes, every further write fails with `ENOSPC`, as a
//! full disk does, so the logger's write-failure path (counted loss, the file left `.partial`, the
//! planner never waiting) runs for real. It is shared by every file of the session: a full disk
//! stays full across rotations and reopen attempts. A second budget
//! (`LoggerConfig::simulate_panic_after_bytes`) makes the write that exceeds it panic instead: a
//! bug below the MCAP writer, which then unwinds through it mid-record.

use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Bytes the simulated disk still takes; shared by the files of one session.
#[derive(Debug, Clone)]
pub(crate) struct DiskQuota(Arc<AtomicU64>);

impl DiskQuota {
    pub(crate) fn new(bytes: u64) -> Self {
        Self(Arc::new(AtomicU64::new(bytes)))
    }

    /// The disk has room again (space freed by another process), for every file holding it.
    #[cfg(test)]
    pub(crate) fn refill(&self, bytes: u64) {
        self.0.store(bytes, Ordering::Relaxed);
    }

    /// Takes up to `want` bytes; returns how many were granted.
    fn take(&self, want: u64) -> u64 {
        // Only the logger thread writes: a load/store pair is enough, no CAS loop needed.
        let left = self.0.load(Ordering::Relaxed);
        let granted = left.min(want);
        self.0.store(left - granted, Ordering::Relaxed);
        granted
    }
}

/// A log file; with a quota, writes beyond it fail with `ENOSPC` (after a short write of what
/// fits); with a panic budget, the write that exceeds it panics.
pub(crate) struct LogFileWriter {
    file: File,
    quota: Option<DiskQuota>,
    panic_budget: Option<DiskQuota>,
}

impl LogFileWriter {
    pub(crate) fn new(
        file: File,
        quota: Option<DiskQuota>,
        panic_budget: Option<DiskQuota>,
    ) -> Self {
        Self {
            file,
            quota,
            panic_budget,
        }
    }
}

impl Write for LogFileWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if let Some(budget) = &self.panic_budget {
            if (budget.take(buf.len() as u64) as usize) < buf.len() {
                panic!(
                    "simulated fault below the decision log writer (simulate_panic_after_bytes)"
                );
            }
        }
        let Some(quota) = &self.quota else {
            return self.file.write(buf);
        };
        let granted = quota.take(buf.len() as u64) as usize;
        if granted == 0 && !buf.is_empty() {
            return Err(std::io::Error::from_raw_os_error(libc::ENOSPC));
        }
        let n = self.file.write(&buf[..granted])?;
        // Give back what the file did not take (a short write of the real file).
        if n < granted {
            quota.0.fetch_add((granted - n) as u64, Ordering::Relaxed);
        }
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

impl Seek for LogFileWriter {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.file.seek(pos)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_fail_with_enospc_once_the_quota_is_spent() {
        let path = std::env::temp_dir().join(format!("weaver-quota-{}", std::process::id()));
        let quota = DiskQuota::new(10);
        let mut w = LogFileWriter::new(File::create(&path).unwrap(), Some(quota.clone()), None);
        assert_eq!(w.write(b"0123456").unwrap(), 7);
        assert_eq!(w.write(b"789abc").unwrap(), 3, "a short write of what fits");
        let err = w.write(b"x").unwrap_err();
        assert_eq!(err.raw_os_error(), Some(libc::ENOSPC));
        // A second file of the same session finds the disk still full.
        let mut other = LogFileWriter::new(File::create(&path).unwrap(), Some(quota), None);
        assert!(other.write_all(b"y").is_err());
        std::fs::remove_file(&path).ok();
    }
}
