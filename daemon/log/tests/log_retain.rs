//! Retention: with `retain_bytes`, a logger rotating fast keeps its directory within the bound
//! (oldest finished files deleted first, the newest kept); other files in the directory (another
//! prefix, a damaged input kept by recovery) are never touched. Off by default.

mod log_common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use log_common::*;
use weaver_log::{LogContext, Logger, LoggerConfig};

const RETAIN_BYTES: u64 = 256 * 1024;

fn files(dir: &Path) -> Vec<(PathBuf, u64)> {
    let mut out: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (e.path(), e.metadata().unwrap().len())
        })
        .collect();
    out.sort();
    out
}

/// Logs decisions for `run_for` with a file every 20 ms; returns the finished files, oldest first.
fn log_fast(dir: &Path, retain_bytes: Option<u64>, run_for: Duration) -> Vec<PathBuf> {
    let mut config = LoggerConfig::new(dir);
    config.flush_interval = Duration::from_millis(5);
    config.rotate_interval = Duration::from_millis(20);
    config.log_frames = false;
    config.retain_bytes = retain_bytes;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    let end = Instant::now() + run_for;
    let mut seq = 0;
    while Instant::now() < end {
        seq += 1;
        fill_decision(&mut record, seq);
        let _ = p.decisions.push(&record);
        std::thread::sleep(Duration::from_millis(2));
    }
    logger.shutdown().unwrap().files
}

#[test]
fn a_size_bound_keeps_the_newest_files_within_it() {
    let dir = temp_dir("log-retain");
    let other = dir.join("other-20261224T000000Z-p1-0000.mcap");
    let damaged = dir.join("weaver-20261224T000000Z-p1-0000.mcap.damaged");
    std::fs::write(&other, vec![1u8; 64 * 1024]).unwrap();
    std::fs::write(&damaged, vec![2u8; 16 * 1024]).unwrap();

    let finished = log_fast(&dir, Some(RETAIN_BYTES), Duration::from_secs(1));
    let left = files(&dir);
    println!(
        "{} files finished, {} left: {left:?}",
        finished.len(),
        left.len()
    );
    assert!(finished.len() >= 10, "{} rotations", finished.len());
    let ours: u64 = left
        .iter()
        .filter(|(p, _)| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("weaver-")
        })
        .map(|(_, n)| n)
        .sum();
    assert!(
        ours <= RETAIN_BYTES,
        "{ours} bytes kept, bound {RETAIN_BYTES}"
    );
    // What is left is the newest files, the newest of all among them.
    let kept: Vec<&PathBuf> = finished.iter().filter(|p| p.exists()).collect();
    assert!(!kept.is_empty() && kept.len() < finished.len(), "{kept:?}");
    assert!(finished.last().unwrap().exists());
    let first_kept = finished.iter().position(|p| p.exists()).unwrap();
    assert!(finished[first_kept..].iter().all(|p| p.exists()), "a gap");
    // Never touched: another prefix, a damaged input.
    assert_eq!(std::fs::read(&other).unwrap().len(), 64 * 1024);
    assert_eq!(std::fs::read(&damaged).unwrap().len(), 16 * 1024);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn without_a_bound_nothing_is_deleted() {
    let dir = temp_dir("log-retain-off");
    let finished = log_fast(&dir, None, Duration::from_millis(300));
    assert!(finished.iter().all(|p| p.exists()));
    assert_eq!(files(&dir).len(), finished.len());
    let _ = std::fs::remove_dir_all(&dir);
}
