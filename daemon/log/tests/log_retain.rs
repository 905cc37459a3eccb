//! Retention: with `retain_bytes`, a logger rotating fast keeps its directory within the bound
//! (oldest finished files deleted first, the newest kept); other files in the directory (another
//! prefix, even one that begins with this one, a name outside the grammar, a damaged input kept
//! by recovery) are never touched, and another prefix's do not count. Off by default.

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

/// Writes `bytes` bytes at `dir/name` with modification time `age_s` seconds before now.
fn aged_file(dir: &Path, name: &str, bytes: usize, age_s: u64) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, vec![0u8; bytes]).unwrap();
    let file = std::fs::File::options().write(true).open(&path).unwrap();
    file.set_modified(std::time::SystemTime::now() - Duration::from_secs(age_s))
        .unwrap();
    path
}

// Daemons of several `--domain`s share /var/log/weaver, each with its own prefix (`weaver`,
// `weaver-arm3`). A prefix is only the start of a name: `weaver-` also starts every file of
// `weaver-arm3`, whose finished files the `weaver` logger deleted (oldest first, they were) and
// whose `.partial` and `.damaged` counted towards its bound. Only names of the full grammar
// `<prefix>-<UTC stamp>-p<pid>[-n]-<index>…` are a logger's own; an earlier run of the same
// prefix (another pid) is its predecessor and is pruned with it.
#[test]
fn retention_takes_only_files_of_its_own_prefix_and_name_grammar() {
    const MIB: usize = 1 << 20;
    let dir = temp_dir("log-retain-prefix");
    let arm3_old = aged_file(
        &dir,
        "weaver-arm3-20261225T080000Z-p300-0000.mcap",
        MIB,
        900,
    );
    let arm3_new = aged_file(
        &dir,
        "weaver-arm3-20261225T080000Z-p300-0001.recovered.mcap",
        MIB,
        850,
    );
    let arm3_partial = aged_file(
        &dir,
        "weaver-arm3-20261225T080000Z-p300-0002.mcap.partial",
        4 * MIB,
        800,
    );
    let arm3_damaged = aged_file(
        &dir,
        "weaver-arm3-20261225T080000Z-p300-0003.mcap.damaged",
        4 * MIB,
        800,
    );
    // Not of the grammar: never this logger's, whatever it starts with.
    let stray = aged_file(&dir, "weaver-notes.mcap", MIB, 990);
    let predecessor = aged_file(
        &dir,
        "weaver-20261225T090000Z-p99-0000.recovered-1.mcap",
        MIB,
        700,
    );
    let ours_old = aged_file(&dir, "weaver-20261225T100000Z-p100-1-0000.mcap", MIB, 600);
    let ours_mid = aged_file(&dir, "weaver-20261225T100000Z-p100-1-0001.mcap", MIB, 500);
    let ours_new = aged_file(&dir, "weaver-20261225T110000Z-p200-0000.mcap", MIB, 400);
    let foreign = [&arm3_old, &arm3_new, &arm3_partial, &arm3_damaged, &stray];

    // Within the bound by its own files (4 MiB): the 10 MiB of `weaver-arm3` and the stray file
    // do not count.
    let deleted = weaver_log::retain::prune(&dir, "weaver", Some(4 * MIB as u64), None, None);
    assert!(deleted.is_empty(), "deleted {deleted:?}");

    // Over it: its oldest first (the predecessor of another pid included), never another prefix.
    let deleted = weaver_log::retain::prune(&dir, "weaver", Some(2 * MIB as u64), None, None);
    assert_eq!(deleted, [predecessor, ours_old]);
    assert!(ours_mid.exists() && ours_new.exists());
    assert!(
        foreign.iter().all(|p| p.exists()),
        "another prefix lost a file"
    );

    // By age: the same, every file is older than a second.
    let deleted =
        weaver_log::retain::prune(&dir, "weaver", None, Some(Duration::from_secs(1)), None);
    assert_eq!(deleted, [ours_mid]);
    assert!(
        foreign.iter().all(|p| p.exists()),
        "another prefix lost a file"
    );

    // And the other way round: `weaver-arm3` leaves `weaver` alone; its own partial and damaged
    // input stay, counted.
    let deleted = weaver_log::retain::prune(&dir, "weaver-arm3", Some(0), None, None);
    assert_eq!(deleted, [arm3_old]);
    assert!(arm3_new.exists() && arm3_partial.exists() && arm3_damaged.exists());
    assert!(ours_new.exists() && stray.exists());
    let _ = std::fs::remove_dir_all(&dir);
}
