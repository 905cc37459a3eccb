//! Log file names: the session id (UTC start second, pid, a suffix while the id is in use) and
//! the rename that never replaces a finished file.

use std::path::Path;

/// UTC `YYYYmmddTHHMMSSZ` of a Unix time, for file names (no calendar crate for one format).
pub(crate) fn utc_stamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

/// A session id no file in `dir` uses yet and this process has not handed out before:
/// `<UTC start second>-p<pid>`, then `-1`, `-2`, … The second alone repeats (two runs in one
/// second, a clock stepped back, two loggers in one process), and a repeated id would overwrite
/// the earlier run's files.
pub(crate) fn unique_session(dir: &Path, prefix: &str, unix_s: u64, pid: u32) -> String {
    // Loggers of one process may start side by side in one directory, before either has a file.
    static HANDED_OUT: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());
    let mut handed_out = HANDED_OUT.lock().unwrap_or_else(|e| e.into_inner());
    let session = free_session(dir, prefix, unix_s, pid, &handed_out);
    handed_out.push(session.clone());
    session
}

fn free_session(dir: &Path, prefix: &str, unix_s: u64, pid: u32, taken: &[String]) -> String {
    let names: Vec<String> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok()?.file_name().into_string().ok())
                .collect()
        })
        .unwrap_or_default();
    let used = |session: &str| {
        let head = format!("{prefix}-{session}-");
        taken.iter().any(|t| t == session) || names.iter().any(|n| n.starts_with(&head))
    };
    let base = format!("{}-p{pid}", utc_stamp(unix_s));
    if !used(&base) {
        return base;
    }
    (1u64..)
        .map(|n| format!("{base}-{n}"))
        .find(|s| !used(s))
        .expect("a free suffix")
}

/// What a file of a logger's name grammar is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum LogFileKind {
    /// `<stem>.mcap`: finished by its writer.
    Finished,
    /// `<stem>.recovered.mcap`, `<stem>.recovered-<n>.mcap`: written by recovery.
    Recovered,
    /// `<stem>.mcap.partial`: being written, or left by a crash.
    Partial,
    /// `<stem>.mcap.damaged`: a partial recovery could not read in full, kept.
    Damaged,
    /// `<stem>.recovered[-<n>].mcap.recovering`: a recovery's output being written.
    Recovering,
}

impl LogFileKind {
    /// A file its writer or recovery finished: retention may delete it.
    pub(crate) fn is_finished(self) -> bool {
        matches!(self, Self::Finished | Self::Recovered)
    }
}

/// The kind of `name` if it is a file of the logger with `prefix`:
/// `<prefix>-<YYYYmmddTHHMMSSZ>-p<pid>[-<n>]-<index>` (the stem; `<index>` 4 digits or more, all
/// numbers decimal) and a suffix of [`LogFileKind`]. Sessions written before the pid was part of
/// the name (`<prefix>-<YYYYmmddTHHMMSSZ>-<index>`) count too, so an upgraded daemon still
/// prunes and recovers them.
///
/// Several daemons share a directory (one per `--domain`) with prefixes that may begin alike
/// (`weaver`, `weaver-arm3`): the stamp right after `<prefix>-` is what tells `weaver`'s files
/// from `weaver-arm3`'s, and no file of another program matches.
pub(crate) fn log_file_kind(name: &str, prefix: &str) -> Option<LogFileKind> {
    let rest = name.strip_prefix(prefix)?.strip_prefix('-')?;
    let (stamp, rest) = rest.split_at_checked(16)?;
    let b = stamp.as_bytes();
    let stamp_ok =
        b[8] == b'T' && b[15] == b'Z' && b[..8].iter().chain(&b[9..15]).all(u8::is_ascii_digit);
    if !stamp_ok {
        return None;
    }
    let (stem, suffix) = rest.split_at(rest.find('.')?);
    let mut groups = stem.strip_prefix('-')?.split('-');
    let (pid, numbers): (Option<&str>, Vec<&str>) = match groups.next()? {
        first if first.starts_with('p') => (Some(&first[1..]), groups.collect()),
        first => (None, std::iter::once(first).chain(groups).collect()),
    };
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|c| c.is_ascii_digit());
    let index = match (pid, numbers.as_slice()) {
        (Some(pid), [index]) | (Some(pid), [_, index]) if digits(pid) => index,
        (None, [index]) => index,
        _ => return None,
    };
    if !numbers.iter().all(|n| digits(n)) || index.len() < 4 {
        return None;
    }
    let recovered = |s: &str| {
        let s = s.strip_prefix(".recovered")?;
        let n = s.strip_suffix(".mcap")?;
        (n.is_empty() || n.strip_prefix('-').is_some_and(digits)).then_some(())
    };
    match suffix {
        ".mcap" => Some(LogFileKind::Finished),
        ".mcap.partial" => Some(LogFileKind::Partial),
        ".mcap.damaged" => Some(LogFileKind::Damaged),
        s => match s.strip_suffix(".recovering") {
            Some(s) => recovered(s).map(|()| LogFileKind::Recovering),
            None => recovered(s).map(|()| LogFileKind::Recovered),
        },
    }
}

/// Renames `from` to `to` unless `to` exists (atomically where the filesystem supports it): a
/// finished log is never replaced.
pub(crate) fn rename_noreplace(from: &Path, to: &Path) -> std::io::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    let c = |p: &Path| {
        std::ffi::CString::new(p.as_os_str().as_bytes())
            .map_err(|_| std::io::Error::from(std::io::ErrorKind::InvalidInput))
    };
    let (a, b) = (c(from)?, c(to)?);
    // SAFETY: two valid NUL-terminated paths, relative to the working directory.
    let rc = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            a.as_ptr(),
            libc::AT_FDCWD,
            b.as_ptr(),
            libc::RENAME_NOREPLACE,
        )
    };
    if rc == 0 {
        return Ok(());
    }
    let err = std::io::Error::last_os_error();
    match err.raw_os_error() {
        // A filesystem (or kernel) without RENAME_NOREPLACE: check, then rename.
        Some(libc::EINVAL | libc::ENOSYS) => {
            if to.exists() {
                return Err(std::io::Error::from(std::io::ErrorKind::AlreadyExists));
            }
            std::fs::rename(from, to)
        }
        _ => Err(err),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn utc_stamp_matches_known_dates() {
        assert_eq!(super::utc_stamp(0), "19700101T000000Z");
        // 2000-02-29 12:34:56 UTC (a leap day) = 951827696.
        assert_eq!(super::utc_stamp(951_827_696), "20000229T123456Z");
    }

    #[test]
    fn a_session_id_in_use_in_the_directory_gets_a_suffix() {
        let dir = std::env::temp_dir().join(format!("weaver-session-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let id = |dir: &std::path::Path| super::free_session(dir, "weaver", 0, 42, &[]);
        assert_eq!(id(&dir), "19700101T000000Z-p42");
        std::fs::write(
            dir.join("weaver-19700101T000000Z-p42-0000.mcap.partial"),
            b"",
        )
        .unwrap();
        assert_eq!(id(&dir), "19700101T000000Z-p42-1");
        std::fs::write(dir.join("weaver-19700101T000000Z-p42-1-0003.mcap"), b"").unwrap();
        assert_eq!(id(&dir), "19700101T000000Z-p42-2");
        // Another prefix or pid does not count; an id handed out in this process does.
        assert_eq!(
            super::free_session(&dir, "other", 0, 42, &[]),
            "19700101T000000Z-p42"
        );
        assert_eq!(
            super::free_session(&dir, "weaver", 0, 4, &[]),
            "19700101T000000Z-p4"
        );
        let taken = ["19700101T000000Z-p4".to_string()];
        assert_eq!(
            super::free_session(&dir, "weaver", 0, 4, &taken),
            "19700101T000000Z-p4-1"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn only_names_of_the_grammar_and_the_prefix_are_a_loggers_files() {
        use super::{log_file_kind, LogFileKind as K};
        let kind = |name: &str| log_file_kind(name, "weaver");
        let stem = "weaver-20261225T080000Z-p42";
        assert_eq!(kind(&format!("{stem}-0000.mcap")), Some(K::Finished));
        assert_eq!(kind(&format!("{stem}-3-12345.mcap")), Some(K::Finished));
        assert_eq!(kind(&format!("{stem}-0001.mcap.partial")), Some(K::Partial));
        assert_eq!(kind(&format!("{stem}-0001.mcap.damaged")), Some(K::Damaged));
        assert_eq!(
            kind(&format!("{stem}-0001.recovered.mcap")),
            Some(K::Recovered)
        );
        assert_eq!(
            kind(&format!("{stem}-1-0001.recovered-2.mcap")),
            Some(K::Recovered)
        );
        assert_eq!(
            kind(&format!("{stem}-0001.recovered-2.mcap.recovering")),
            Some(K::Recovering)
        );
        // Before the pid was in the name.
        assert_eq!(
            kind("weaver-20261224T000000Z-0000.mcap.partial"),
            Some(K::Partial)
        );
        for other in [
            "weaver-arm3-20261225T080000Z-p42-0000.mcap",
            "weaver-20261225T080000Z-p42-000.mcap",
            "weaver-20261225T080000Z-p-0000.mcap",
            "weaver-20261225T080000Z-px-0000.mcap",
            "weaver-20261225T080000Z-p42-1-2-0000.mcap",
            "weaver-20261225T080000Z-1-0000.mcap",
            "weaver-2026122XT080000Z-p42-0000.mcap",
            "weaver-20261225T080000Z-p42-0000.mcap.bak",
            "weaver-20261225T080000Z-p42-0000.recovered-.mcap",
            "weaver-20261225T080000Z-p42-0000",
            "weaverx-20261225T080000Z-p42-0000.mcap",
            "weaver-.mcap.partial",
            "x.mcap.partial",
            "weaver-é",
        ] {
            assert_eq!(kind(other), None, "{other}");
        }
        assert_eq!(
            log_file_kind("weaver-arm3-20261225T080000Z-p42-0000.mcap", "weaver-arm3"),
            Some(K::Finished)
        );
        assert_eq!(
            log_file_kind("weaver-20261225T080000Z-p42-0000.mcap", "weaver-arm3"),
            None
        );
    }

    #[test]
    fn a_finished_file_is_never_replaced() {
        let dir = std::env::temp_dir().join(format!("weaver-noreplace-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let (a, b) = (dir.join("a"), dir.join("b"));
        std::fs::write(&a, b"new").unwrap();
        std::fs::write(&b, b"old").unwrap();
        assert!(super::rename_noreplace(&a, &b).is_err());
        assert_eq!(std::fs::read(&b).unwrap(), b"old");
        std::fs::remove_file(&b).unwrap();
        super::rename_noreplace(&a, &b).unwrap();
        assert_eq!(std::fs::read(&b).unwrap(), b"new");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
