//! "Nothing lost from the log": after a clean daemon stop, every decision record the planner
//! handed to the logger is either in the MCAP files or counted as dropped.
//!
//! The planner pushes one record per published decision and one per late compute result
//! (`DecisionInfo::late`), so the books balance when
//! `records in the files + decision records dropped = decisions published + late results`,
//! and the logger's own `written.decisions` (its last `/log/stats` record) equals the records
//! actually found in the files.

use std::path::{Path, PathBuf};

use mcap::records::Record;
use weaver_log::read::{read_log, visit_records, ReadOptions};
use weaver_log::schema::TOPIC_LOG_STATS;

use super::observe::DaemonFinal;

/// What one daemon run left in its log directory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LogCheck {
    /// Finished `.mcap` files, in name (= rotation) order.
    pub files: Vec<PathBuf>,
    /// Unfinished `.mcap.partial` files (none after a clean stop).
    pub partial_files: usize,
    /// Decision records in the files.
    pub records: u64,
    /// Of those, records of published decisions (not late results).
    pub published_records: u64,
    /// The logger's last `/log/stats`: decision records written and dropped, all records dropped.
    pub written_decisions: Option<u64>,
    pub dropped_decisions: Option<u64>,
    pub dropped_total: Option<u64>,
    /// Why a file could not be read.
    pub error: Option<String>,
}

/// The last `/log/stats` JSON message of the file `bytes`.
fn last_log_stats(bytes: &[u8]) -> Result<Option<serde_json::Value>, String> {
    let mut channel = None;
    let mut last = None;
    visit_records(bytes, true, &mut |record| {
        match record {
            Record::Channel(c) if c.topic == TOPIC_LOG_STATS => channel = Some(c.id),
            Record::Message { header, data } if Some(header.channel_id) == channel => {
                last = serde_json::from_slice::<serde_json::Value>(&data).ok();
            }
            _ => {}
        }
        Ok(())
    })
    .map_err(|e| e.to_string())?;
    Ok(last)
}

/// Reads every log file in `dir` (strictly: finished files, all CRCs checked).
pub fn check_log_dir(dir: &Path) -> LogCheck {
    let mut check = LogCheck::default();
    let mut names: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(entries) => entries.filter_map(|e| e.ok().map(|e| e.path())).collect(),
        Err(e) => {
            check.error = Some(format!("{}: {e}", dir.display()));
            return check;
        }
    };
    names.sort();
    for path in names {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if name.ends_with(".mcap.partial") {
            check.partial_files += 1;
        } else if name.ends_with(".mcap") {
            check.files.push(path);
        }
    }
    for path in &check.files {
        match read_log(path, ReadOptions::strict()) {
            Ok(file) => {
                check.records += file.decisions.len() as u64;
                check.published_records +=
                    file.decisions.iter().filter(|d| d.late == 0).count() as u64;
            }
            Err(e) => {
                check
                    .error
                    .get_or_insert(format!("{}: {e}", path.display()));
            }
        }
    }
    // The logger's counters are cumulative over rotations: the newest file's last record has them.
    if let Some(path) = check.files.last() {
        match std::fs::read(path)
            .map_err(|e| e.to_string())
            .and_then(|b| last_log_stats(&b))
        {
            Ok(Some(stats)) => {
                let n = |v: &serde_json::Value, k: &str| v.get(k).and_then(|x| x.as_u64());
                check.written_decisions = stats.get("written").and_then(|w| n(w, "decisions"));
                check.dropped_decisions = stats.get("dropped").and_then(|d| n(d, "decisions"));
                check.dropped_total = stats
                    .get("dropped")
                    .and_then(|d| d.as_object())
                    .map(|m| m.values().filter_map(|x| x.as_u64()).sum());
            }
            Ok(None) => {
                check
                    .error
                    .get_or_insert("no /log/stats record in the newest file".into());
            }
            Err(e) => {
                check.error.get_or_insert(e);
            }
        }
    }
    check
}

impl LogCheck {
    /// Balances the books against the daemon's final counters; `Err` says what does not add up.
    pub fn verdict(&self, daemon: &DaemonFinal) -> Result<(), String> {
        if let Some(e) = &self.error {
            return Err(e.clone());
        }
        if self.files.is_empty() {
            return Err("no finished log file".into());
        }
        if self.partial_files > 0 {
            return Err(format!(
                "{} unfinished .partial file(s) after a clean stop",
                self.partial_files
            ));
        }
        let (Some(written), Some(dropped)) = (self.written_decisions, self.dropped_decisions)
        else {
            return Err("the logger's stats lack decision counters".into());
        };
        if written != self.records {
            return Err(format!(
                "logger wrote {written} decision records, the files hold {}",
                self.records
            ));
        }
        let handed = daemon.decisions + daemon.late_results;
        if self.records + dropped != handed {
            return Err(format!(
                "{} records + {dropped} dropped ≠ {} published + {} late results",
                self.records, daemon.decisions, daemon.late_results
            ));
        }
        if self.published_records + dropped < daemon.decisions {
            return Err(format!(
                "{} published decisions logged + {dropped} dropped < {} published",
                self.published_records, daemon.decisions
            ));
        }
        if self.dropped_total != Some(daemon.log_dropped) {
            return Err(format!(
                "dropped in the log's stats {:?} ≠ daemon's count {}",
                self.dropped_total, daemon.log_dropped
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn balanced() -> LogCheck {
        LogCheck {
            files: vec!["a.mcap".into()],
            records: 9,
            published_records: 8,
            written_decisions: Some(9),
            dropped_decisions: Some(2),
            dropped_total: Some(5),
            ..LogCheck::default()
        }
    }

    #[test]
    fn books_balance_with_drops_and_late_results_and_not_without_them() {
        let daemon = DaemonFinal {
            decisions: 10,
            late_results: 1,
            log_dropped: 5,
            ..DaemonFinal::default()
        };
        assert_eq!(balanced().verdict(&daemon), Ok(()));
        let mut missing = balanced();
        missing.dropped_decisions = Some(1);
        assert!(missing.verdict(&daemon).is_err());
        let mut torn = balanced();
        torn.partial_files = 1;
        assert!(torn.verdict(&daemon).is_err());
        let mut short = balanced();
        short.records = 8;
        assert!(short.verdict(&daemon).is_err());
    }
}
