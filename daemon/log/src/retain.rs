//! Retention: an optional bound on what the daemon's finished logs may hold, so a long run does
//! not fill the disk (after which every record would be lost, see `LoggerStats::lost`).
//!
//! A logger's files are those named by its prefix and the name grammar
//! (`<prefix>-<UTC stamp>-p<pid>[-n]-<index>…`, see `names::log_file_kind`): its own and its
//! predecessors' (earlier runs with the same prefix), never those of another daemon sharing the
//! directory with a prefix that merely begins alike (`weaver-arm3-…` for `weaver`). Only its
//! finished files (`.mcap`, recovered ones included) are deleted, oldest first (by modification
//! time, then name; a recovered file carries its partial's time, the crash's); its `.partial`
//! (live or crashed), `.mcap.damaged` input kept by recovery and the newest finished file are
//! never deleted, but count towards the size bound.

use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use super::names::log_file_kind;

/// Deletes the oldest finished files of `prefix` in `dir` while the files of `prefix` (by its
/// name grammar, see the module doc) hold more than `max_bytes` in all, and every finished file
/// older than `max_age`; never `keep` or the newest finished file. Returns the deleted files (a file that cannot be deleted is skipped).
pub fn prune(
    dir: &Path,
    prefix: &str,
    max_bytes: Option<u64>,
    max_age: Option<Duration>,
    keep: Option<&Path>,
) -> Vec<PathBuf> {
    if max_bytes.is_none() && max_age.is_none() {
        return Vec::new();
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut total: u64 = 0;
    // (modified, path, bytes) of each finished file.
    let mut finished: Vec<(SystemTime, PathBuf, u64)> = Vec::new();
    for entry in entries.flatten() {
        let Ok(name) = entry.file_name().into_string() else {
            continue;
        };
        let Some(kind) = log_file_kind(&name, prefix) else {
            continue;
        };
        let Ok(meta) = entry.metadata() else {
            continue;
        };
        if !meta.is_file() {
            continue;
        }
        total += meta.len();
        if kind.is_finished() {
            let modified = meta.modified().unwrap_or(SystemTime::UNIX_EPOCH);
            finished.push((modified, entry.path(), meta.len()));
        }
    }
    finished.sort();
    // The newest finished file stays: the log must not be pruned to nothing.
    finished.pop();
    let now = SystemTime::now();
    let mut deleted = Vec::new();
    for (modified, path, bytes) in finished {
        if keep == Some(path.as_path()) {
            continue;
        }
        let too_big = max_bytes.is_some_and(|max| total > max);
        let too_old = max_age.is_some_and(|age| {
            now.duration_since(modified)
                .is_ok_and(|elapsed| elapsed > age)
        });
        if !(too_big || too_old) {
            continue;
        }
        match std::fs::remove_file(&path) {
            Ok(()) => {
                total = total.saturating_sub(bytes);
                deleted.push(path);
            }
            Err(e) => {
                tracing::warn!(file = %path.display(), "could not delete an old decision log: {e}")
            }
        }
    }
    deleted
}
