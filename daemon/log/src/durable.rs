//! The file-system steps that publish a finished log or drop its input, in the order that
//! survives a power loss.
//!
//! A rename or an unlink is a change of the directory, which the kernel may write out before the
//! renamed file's data and independently of other directory changes: without `fsync` of the file
//! before its rename, a power loss can leave a `.mcap` (or a recovered file) that is empty or
//! lacks its summary; without `fsync` of the directory between publishing a recovered file and
//! unlinking its partial, it can leave neither. So every step goes through here:
//! [`sync_file`] before [`rename_noreplace`] / [`rename`], then [`sync_dir`], then
//! [`remove_file`]. Unit tests record the steps a thread takes ([`trace`]) to check that order.

use std::fs::File;
use std::io;
use std::path::Path;

/// `fsync` of the data and metadata of `file` (at `path`, for the trace).
pub(crate) fn sync_file(file: &File, path: &Path) -> io::Result<()> {
    trace::record(trace::Op::SyncFile, path);
    file.sync_all()
}

/// `fsync` of the directory holding `path`, so renames and unlinks in it are on the disk.
pub(crate) fn sync_dir(path: &Path) -> io::Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    trace::record(trace::Op::SyncDir, dir);
    File::open(dir)?.sync_all()
}

/// [`super::names::rename_noreplace`]: never over a finished file.
pub(crate) fn rename_noreplace(from: &Path, to: &Path) -> io::Result<()> {
    trace::record(trace::Op::Rename, to);
    super::names::rename_noreplace(from, to)
}

/// `rename(2)`, for a file only this process writes (a recovery's own temporary output).
pub(crate) fn rename(from: &Path, to: &Path) -> io::Result<()> {
    trace::record(trace::Op::Rename, to);
    std::fs::rename(from, to)
}

/// `unlink(2)`.
pub(crate) fn remove_file(path: &Path) -> io::Result<()> {
    trace::record(trace::Op::Remove, path);
    std::fs::remove_file(path)
}

/// Records of the steps above, per thread, while a unit test asks for them.
pub(crate) mod trace {
    use std::path::Path;
    #[cfg(test)]
    use std::path::PathBuf;

    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub(crate) enum Op {
        SyncFile,
        SyncDir,
        Rename,
        Remove,
    }

    #[cfg(test)]
    thread_local! {
        static STEPS: std::cell::RefCell<Option<Vec<(Op, PathBuf)>>> =
            const { std::cell::RefCell::new(None) };
    }

    #[cfg(test)]
    pub(crate) fn record(op: Op, path: &Path) {
        STEPS.with(|s| {
            if let Some(steps) = s.borrow_mut().as_mut() {
                steps.push((op, path.to_path_buf()));
            }
        });
    }

    #[cfg(not(test))]
    #[inline(always)]
    pub(crate) fn record(_: Op, _: &Path) {}

    /// Runs `f` and returns the steps this thread took in it.
    #[cfg(test)]
    pub(crate) fn steps_of(f: impl FnOnce()) -> Vec<(Op, PathBuf)> {
        STEPS.with(|s| *s.borrow_mut() = Some(Vec::new()));
        f();
        STEPS.with(|s| s.borrow_mut().take().unwrap_or_default())
    }

    /// Position of the first step `op` on `path` in `steps`, if any.
    #[cfg(test)]
    pub(crate) fn position(steps: &[(Op, PathBuf)], op: Op, path: &Path) -> Option<usize> {
        steps.iter().position(|(o, p)| *o == op && p == path)
    }
}

#[cfg(test)]
mod tests {
    use std::path::{Path, PathBuf};

    use super::trace::{position, steps_of, Op};
    use crate::writer::FileSink;
    use crate::{LogContext, LoggerConfig};

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("weaver-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// `a` happened, and before `b`.
    fn before(steps: &[(Op, PathBuf)], a: (Op, &Path), b: (Op, &Path)) -> bool {
        match (position(steps, a.0, a.1), position(steps, b.0, b.1)) {
            (Some(i), Some(j)) => i < j,
            _ => false,
        }
    }

    /// Opens and finishes one file of a new session in `dir`; returns the finished file.
    fn finished_file(dir: &Path) -> PathBuf {
        let mut config = LoggerConfig::new(dir);
        config.sync_data = false;
        let mut sink = FileSink::new(config, LogContext::default());
        sink.open().unwrap();
        sink.finish().unwrap();
        sink.finished[0].clone()
    }

    // Without `fsync` before the rename, a power loss after it can leave a `.mcap` without its
    // summary (or empty), which only a `.partial` may be: every rotation syncs its file (with
    // or without `sync_data`), then renames it, then syncs the directory.
    #[test]
    fn a_finished_file_is_synced_before_its_rename() {
        let dir = temp_dir("durable-finish");
        let mut finished = PathBuf::new();
        let steps = steps_of(|| finished = finished_file(&dir));
        let partial = PathBuf::from(format!("{}.partial", finished.display()));
        println!("{steps:?}");
        assert!(
            before(&steps, (Op::SyncFile, &partial), (Op::Rename, &finished)),
            "{steps:?}"
        );
        assert!(
            before(&steps, (Op::Rename, &finished), (Op::SyncDir, &dir)),
            "{steps:?}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    // The recovered file must be on the disk, data and name, before its partial goes: otherwise
    // a power loss in between can leave an empty recovered file and no partial.
    #[test]
    fn a_partial_is_removed_only_after_its_recovered_file_is_durable() {
        let dir = temp_dir("durable-recover");
        let bytes = std::fs::read(finished_file(&dir.join("src"))).unwrap();
        let partial = dir.join("weaver-20261225T000000Z-p1-0000.mcap.partial");
        std::fs::write(&partial, &bytes).unwrap();
        let output = dir.join("weaver-20261225T000000Z-p1-0000.recovered.mcap");
        let tmp = dir.join("weaver-20261225T000000Z-p1-0000.recovered.mcap.recovering");
        let steps = steps_of(|| {
            let report = crate::recover::recover_partial(&partial).unwrap().unwrap();
            assert!(!report.lost_data(), "{report:?}");
        });
        println!("{steps:?}");
        assert!(!partial.exists() && output.exists());
        assert!(
            before(&steps, (Op::SyncFile, &tmp), (Op::Rename, &output)),
            "{steps:?}"
        );
        assert!(
            before(&steps, (Op::Rename, &output), (Op::SyncDir, &dir)),
            "{steps:?}"
        );
        assert!(
            before(&steps, (Op::SyncDir, &dir), (Op::Remove, &partial)),
            "{steps:?}"
        );
        // And the unlink itself is made durable: a power loss must not bring the partial back
        // to be recovered into a second copy.
        let removed = position(&steps, Op::Remove, &partial).unwrap();
        assert!(
            steps[removed..]
                .iter()
                .any(|(op, p)| *op == Op::SyncDir && p == &dir),
            "{steps:?}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
