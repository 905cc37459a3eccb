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
