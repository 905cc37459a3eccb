//! `weaver-audit`: offline analysis of the daemon's MCAP decision logs (summary, CSV/JSON export,
//! SVG/PNG plots, HTML report, Foxglove layout, replay, recovery). The file format is defined and decoded by [`weaver_log`].

pub mod digest;
pub mod export;
pub mod foxglove;
mod pixel_text;
pub mod plot;
pub mod replay;
pub mod report;
pub mod summary;

use std::path::{Path, PathBuf};

use digest::DigestedLog;
use weaver_log::read::{read_log, LogFile, LogReadError, ReadOptions};

/// Audit failures (each maps to a clear message and a non-zero exit).
#[derive(Debug, thiserror::Error)]
pub enum AuditError {
    #[error("{path}: {source}")]
    Read { path: PathBuf, source: LogReadError },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("no log files given (or none *.mcap in the directories given)")]
    NoFiles,
    #[error("plot: {0}")]
    Plot(String),
    #[error("foxglove layout: {0}")]
    Layout(String),
    #[error("recover: {0}")]
    Recover(#[from] weaver_log::recover::RecoverError),
    #[error("replay unavailable: {0}")]
    ReplayUnavailable(String),
    #[error("{0}: the output is one of the input logs; writing it would destroy that log")]
    OutputIsInput(PathBuf),
}

/// Says on stderr that a log read leniently ended early (`tail_error`), so a command whose
/// output has no place for it (`decisions`, `plot`) does not pass a torn file off as complete.
pub fn warn_if_torn(path: &Path, tail_error: Option<&str>) {
    if let Some(why) = tail_error {
        eprintln!(
            "weaver-audit: {}: ended early ({why}); only what precedes it is used",
            path.display()
        );
    }
}

/// Refuses an output path that names one of the input logs (given, or in a directory given):
/// `decisions -o` emptied it before reading it, `plot`/`report` replaced it by their output.
pub fn check_output_is_no_input(output: &Path, inputs: &[PathBuf]) -> Result<(), AuditError> {
    use std::os::unix::fs::MetadataExt;
    let Ok(out) = std::fs::metadata(output) else {
        return Ok(());
    };
    let same =
        |p: &Path| std::fs::metadata(p).is_ok_and(|m| m.dev() == out.dev() && m.ino() == out.ino());
    for input in inputs {
        let hit = if input.is_dir() {
            std::fs::read_dir(input)
                .into_iter()
                .flatten()
                .flatten()
                .any(|e| same(&e.path()))
        } else {
            same(input)
        };
        if hit {
            return Err(AuditError::OutputIsInput(output.to_path_buf()));
        }
    }
    Ok(())
}

/// Expands directories to their `*.mcap` files (sorted, i.e. in rotation order). The unfinished
/// files a directory also holds (`*.mcap.partial` abandoned after a write error or left by a
/// crash and not recovered yet, `*.mcap.damaged` kept after a partial recovery) are left out and
/// named on stderr: an audit of the folder would otherwise cover less than it holds, silently.
pub fn expand(paths: &[PathBuf]) -> Result<Vec<PathBuf>, AuditError> {
    let mut out = Vec::new();
    let mut unfinished = Vec::new();
    for path in paths {
        if path.is_dir() {
            let entries = std::fs::read_dir(path).map_err(|source| AuditError::Io {
                path: path.clone(),
                source,
            })?;
            let mut files: Vec<PathBuf> = Vec::new();
            for p in entries.filter_map(|e| e.ok().map(|e| e.path())) {
                let name = p.to_string_lossy();
                if p.extension().is_some_and(|e| e == "mcap") {
                    files.push(p);
                } else if name.ends_with(".mcap.partial") || name.ends_with(".mcap.damaged") {
                    unfinished.push(p);
                }
            }
            files.sort();
            out.extend(files);
        } else {
            out.push(path.clone());
        }
    }
    if !unfinished.is_empty() {
        unfinished.sort();
        eprintln!(
            "{} unfinished log files left out (recover them with `weaver-audit recover FILE`, or a daemon start in their folder does):",
            unfinished.len()
        );
        for p in &unfinished {
            eprintln!("  {}", p.display());
        }
    }
    if out.is_empty() {
        return Err(AuditError::NoFiles);
    }
    Ok(out)
}

/// Reads every file (after [`expand`]) with `read`, failing on the first unreadable one.
/// Shows progress on stderr (see [`crate::progress`]) when there are many files.
pub(crate) fn load_with<T>(
    paths: &[PathBuf],
    mut read: impl FnMut(&Path) -> Result<T, LogReadError>,
) -> Result<Vec<T>, AuditError> {
    let files = expand(paths)?;
    let mut progress = crate::progress::Progress::new("weaver-audit", "files", files.len() as u64);
    let mut out = Vec::with_capacity(files.len());
    for p in &files {
        let name = p
            .file_name()
            .map_or(String::new(), |n| n.to_string_lossy().into_owned());
        progress.start(&name);
        out.push(read(p).map_err(|source| AuditError::Read {
            path: p.clone(),
            source,
        })?);
        progress.step(&name);
    }
    progress.finish();
    Ok(out)
}

/// Reads every file (after [`expand`]) whole, every decision record kept (replay).
pub fn load(paths: &[PathBuf], options: ReadOptions) -> Result<Vec<LogFile>, AuditError> {
    load_with(paths, |p| read_log(p, options))
}

/// Reads every file (after [`expand`]) for aggregation (summary, report, plot): each decision
/// record is digested as it is decoded and none is kept (see [`digest`]).
pub fn load_digests(
    paths: &[PathBuf],
    options: ReadOptions,
) -> Result<Vec<DigestedLog>, AuditError> {
    load_with(paths, |p| DigestedLog::read(p, options))
}

/// Default output of `recover`: `x.mcap.partial` / `x.mcap` → `x.recovered.mcap`.
pub fn recovered_name(input: &Path) -> PathBuf {
    let name = input.to_string_lossy();
    // A kept `.mcap.damaged` too: `X.mcap.damaged.recovered.mcap` was outside the log's name
    // grammar, so retention never counted or deleted it.
    let stem = name
        .trim_end_matches(".partial")
        .trim_end_matches(".damaged")
        .trim_end_matches(".mcap");
    PathBuf::from(format!("{stem}.recovered.mcap"))
}

#[cfg(test)]
mod tests {
    use super::recovered_name;
    use std::path::Path;

    // Every input recovers into the log's own grammar (`<stem>.recovered.mcap`), which
    // retention counts and deletes; a kept `.mcap.damaged` gave `….mcap.damaged.recovered.mcap`.
    #[test]
    fn a_recovered_file_is_named_in_the_log_grammar() {
        for input in [
            "d/weaver-20261225T000000Z-p1-0000.mcap.partial",
            "d/weaver-20261225T000000Z-p1-0000.mcap.damaged",
            "d/weaver-20261225T000000Z-p1-0000.mcap",
        ] {
            assert_eq!(
                recovered_name(Path::new(input)),
                Path::new("d/weaver-20261225T000000Z-p1-0000.recovered.mcap"),
                "{input}"
            );
        }
    }
}
