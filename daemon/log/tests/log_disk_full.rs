//! The logger's write-failure path, on a disk that fills up mid-session (simulated quota: writes
//! fail with ENOSPC): every record is written or counted as lost, the producer never waits (the
//! logger keeps consuming, so the planner's pushes keep succeeding), the abandoned file stays
//! `.partial` and recovers to exactly the records that were flushed, and no empty `.partial` is
//! left behind by the reopen attempts on the still-full disk.

mod log_common;

use std::time::{Duration, Instant};

use log_common::*;
use weaver_log::read::{read_log_bytes, ReadOptions};
use weaver_log::recover::recover_bytes;
use weaver_log::{bytes_of, LogCompression, LogContext, Logger, LoggerConfig};

/// Decisions pushed in all.
const PUSHED: u64 = 24;

/// Waits (bounded) until `done` holds; behaviour, not a timing assertion: the bound only turns a
/// hang into a failure.
fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
    let end = Instant::now() + Duration::from_secs(30);
    while !done() {
        assert!(Instant::now() < end, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn a_full_disk_is_counted_loss_with_a_recoverable_partial_and_the_producer_never_waits() {
    let dir = temp_dir("log-disk-full");
    let mut config = LoggerConfig::new(&dir);
    // Uncompressed, so the quota maps to a known number of records (~160 KiB each).
    config.compression = LogCompression::None;
    config.chunk_bytes = 16 * 1024;
    config.flush_interval = Duration::from_millis(5);
    config.recover_on_start = false;
    config.simulate_disk_full_after_bytes = Some(1 << 20);
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();

    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    for seq in 1..=PUSHED {
        fill_decision(&mut record, seq);
        // One at a time: a refused push here would be the logger backing up on the failed disk.
        assert!(p.decisions.push(&record), "push {seq} refused");
        wait_until("the logger to take the record", || {
            let s = logger.stats();
            s.written[0] + s.lost_io >= seq
        });
    }
    // A few flush intervals on the full disk: reopen attempts fail and must not leave files.
    let retries = logger.stats().write_errors;
    wait_until("reopen attempts", || {
        logger.stats().write_errors >= retries + 3
    });
    assert_eq!(p.decisions.dropped(), 0);
    let report = logger
        .shutdown()
        .expect("a full disk is not a logger failure");
    let s = report.stats;
    println!("{s:?}");

    // Counted loss: every decision was written or lost, and the failure is visible.
    assert!(s.write_errors >= 1, "{s:?}");
    assert!(s.lost_io >= 1, "{s:?}");
    assert_eq!(s.written[0] + s.lost_io, PUSHED, "{s:?}");
    assert_eq!(report.dropped[0], 0);
    assert!(report.files.is_empty(), "no file could be finished");
    assert!(
        s.written[0] >= 1 && s.flushed[0] >= 1,
        "the disk held some records: {s:?}"
    );

    // Exactly one file: the abandoned `.partial`.
    let files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    assert!(files[0].to_string_lossy().ends_with(".mcap.partial"));

    // It recovers to the records that were flushed before the disk filled, intact and in order.
    let bytes = std::fs::read(&files[0]).unwrap();
    let mut out = std::io::Cursor::new(Vec::new());
    recover_bytes(&bytes, &mut out).unwrap();
    let recovered = read_log_bytes(out.get_ref(), ReadOptions::strict()).unwrap();
    let n = recovered.decisions.len() as u64;
    assert!(
        n >= s.flushed[0] && n <= s.written[0],
        "recovered {n}, flushed {}, written {}",
        s.flushed[0],
        s.written[0]
    );
    for (i, d) in recovered.decisions.iter().enumerate() {
        fill_decision(&mut record, i as u64 + 1);
        assert!(
            bytes_of(&**d) == bytes_of(&*record),
            "recovered decision {i} differs"
        );
    }

    // Nothing goes uncounted: every decision is on disk or counted lost. The abandoned file's
    // records written after its last flush count as lost (some may still be in the partial).
    assert!(
        n + s.lost[0] >= PUSHED,
        "recovered {n} + lost {} < pushed {PUSHED}: {s:?}",
        s.lost[0]
    );
    assert_eq!(s.lost[0], s.lost_io + s.abandoned[0], "{s:?}");
    assert_eq!(s.written[0] - s.abandoned[0], s.flushed[0], "{s:?}");
    // The daemon's view (Status::log_records_dropped) and the shutdown report agree.
    assert_eq!(p.lost_records(), report.lost_records());
    assert_eq!(report.lost_records(), s.lost[0]);
    // The log itself says what it lost, per kind.
    let stats = recovered
        .last_log_stats
        .as_ref()
        .expect("a /log/stats record");
    for key in ["lost", "abandoned", "flushed", "written", "dropped"] {
        assert!(stats[key]["decisions"].is_u64(), "{key} missing in {stats}");
    }
    assert!(stats["lost_io"].is_u64(), "{stats}");
    let _ = std::fs::remove_dir_all(&dir);
}

// A daemon restarted while the log disk is still full must serve (its supervisor would
// otherwise restart it in a loop, with no planner): the logger starts without a file, counts the
// failure and every record as lost, leaves no header-less `.partial` per retry, and still
// refuses a directory it cannot create.
#[test]
fn a_disk_already_full_at_start_is_counted_loss_not_a_start_failure() {
    let dir = temp_dir("log-disk-full-at-start");
    let mut config = LoggerConfig::new(&dir);
    config.flush_interval = Duration::from_millis(5);
    config.recover_on_start = false;
    config.simulate_disk_full_after_bytes = Some(0);
    let (logger, mut p) =
        Logger::start(config, LogContext::default()).expect("a full disk does not stop the start");
    assert!(
        logger.stats().write_errors >= 1,
        "the failed open is counted"
    );
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    for seq in 1..=5 {
        fill_decision(&mut record, seq);
        assert!(p.decisions.push(&record), "push {seq} refused");
    }
    wait_until("the logger to account for every record", || {
        logger.stats().lost_io >= 5
    });
    let report = logger
        .shutdown()
        .expect("a full disk is not a logger failure");
    assert_eq!(report.stats.written[0], 0);
    assert_eq!(report.stats.lost[0], 5);
    assert_eq!(p.lost_records(), 5, "visible to the daemon");
    assert!(report.files.is_empty());
    let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
    assert!(left.is_empty(), "no file is left behind: {left:?}");
    let _ = std::fs::remove_dir_all(&dir);

    // Not a full disk: a log directory under a regular file cannot be created, and that is still
    // a start error.
    let file = temp_dir("log-not-a-dir").join("plain-file");
    std::fs::create_dir_all(file.parent().unwrap()).unwrap();
    std::fs::write(&file, b"x").unwrap();
    let bad = LoggerConfig::new(file.join("logs"));
    assert!(Logger::start(bad, LogContext::default()).is_err());
}
