//! Start-up recovery of a crashed `.partial` with damage in the middle (a chunk failing its CRC,
//! as after a torn page): the chunks after the damage are recovered too, the damaged input is kept
//! beside the recovered file (never deleted), and the report says what was lost.

mod log_common;

use std::time::{Duration, Instant};

use log_common::*;
use weaver_log::read::{read_log, read_log_bytes, ReadOptions};
use weaver_log::recover::recover_partials;
use weaver_log::{LogContext, Logger, LoggerConfig};

const PUSHED: u64 = 12;

/// A finished log whose decisions each sit in their own chunk (one flush per decision).
fn chunked_log(dir: &std::path::Path) -> std::path::PathBuf {
    let mut config = LoggerConfig::new(dir);
    config.flush_interval = Duration::from_millis(2);
    config.recover_on_start = false;
    config.log_frames = false;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    for seq in 1..=PUSHED {
        fill_decision(&mut record, seq);
        assert!(p.decisions.push(&record));
        // Bounded wait for the flush that closes this decision's chunk (a hang becomes a failure).
        let end = Instant::now() + Duration::from_secs(30);
        while logger.stats().flushed[0] < seq {
            assert!(Instant::now() < end, "timed out waiting for flush {seq}");
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let report = logger.shutdown().unwrap();
    report.files[0].clone()
}

/// (offset, length, message start time) of every top-level chunk record of an MCAP file.
fn chunks(bytes: &[u8]) -> Vec<(usize, usize, u64)> {
    let mut out = Vec::new();
    let mut pos = mcap::MAGIC.len();
    while pos + 9 <= bytes.len() {
        let opcode = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if opcode == mcap::records::op::DATA_END {
            break;
        }
        if opcode == mcap::records::op::CHUNK {
            let start = u64::from_le_bytes(bytes[pos + 9..pos + 17].try_into().unwrap());
            out.push((pos, 9 + len, start));
        }
        pos += 9 + len;
    }
    out
}

/// The chunk that holds decision `seq` (its first message is the decision, logged at
/// `published_ns`; the logger's own stats are stamped later, with the machine's clock).
fn chunk_of(bytes: &[u8], seq: u64) -> (usize, usize) {
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    fill_decision(&mut record, seq);
    let (at, len, _) = chunks(bytes)
        .into_iter()
        .find(|c| c.2 == record.published_ns)
        .expect("a chunk starts with the decision");
    (at, len)
}

#[test]
fn a_chunk_damaged_mid_file_loses_only_itself_and_the_input_is_kept() {
    let dir = temp_dir("log-recover-damage");
    let finished = chunked_log(&dir.join("src"));
    let mut bytes = std::fs::read(&finished).unwrap();
    // A chunk in the middle: flip a byte in its compressed data (its CRC no longer matches).
    let (at, len) = chunk_of(&bytes, PUSHED / 2);
    bytes[at + len / 2] ^= 0x5A;
    let crash = dir.join("crash");
    std::fs::create_dir_all(&crash).unwrap();
    let partial = crash.join("weaver-20261224T000000Z-0000.mcap.partial");
    std::fs::write(&partial, &bytes).unwrap();

    let results = recover_partials(&crash, "weaver");
    assert_eq!(results.len(), 1);
    let report = results[0].1.as_ref().expect("recovered");
    println!("{report:?}");
    let recovered = read_log(
        &crash.join("weaver-20261224T000000Z-0000.recovered.mcap"),
        ReadOptions::strict(),
    )
    .unwrap();
    let seqs: Vec<u64> = recovered.decisions.iter().map(|d| d.batch_seq).collect();
    // Everything after the damaged chunk is there: only that chunk's records are missing.
    assert!(
        seqs.contains(&PUSHED),
        "the last decision is lost: {seqs:?}"
    );
    let expected: Vec<u64> = (1..=PUSHED).filter(|&s| s != PUSHED / 2).collect();
    assert_eq!(seqs, expected);
    assert!(
        report.lost_data() && report.skipped_records == 1,
        "{report:?}"
    );
    assert_eq!(report.read_bytes, report.input_bytes);

    // The damaged input is kept, byte for byte, and not taken for a new crash at the next start.
    let kept = report
        .kept_input
        .as_ref()
        .expect("the damaged input is kept");
    assert!(!partial.exists());
    assert_eq!(std::fs::read(kept).unwrap(), bytes);
    assert!(recover_partials(&crash, "weaver").is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Damages the framing at the chunk of decision `PUSHED / 2` with `damage(bytes, chunk_at)`,
/// recovers the file as a crashed partial and checks what recovery must do then: stop at the
/// damage and say so, recover every decision before it, keep the input byte for byte.
fn recovery_stops_at_framing_damage(label: &str, damage: impl FnOnce(&mut Vec<u8>, usize)) {
    let dir = temp_dir(label);
    let finished = chunked_log(&dir.join("src"));
    let mut bytes = std::fs::read(&finished).unwrap();
    let (at, _) = chunk_of(&bytes, PUSHED / 2);
    damage(&mut bytes, at);
    let crash = dir.join("crash");
    std::fs::create_dir_all(&crash).unwrap();
    let partial = crash.join("weaver-20261224T000000Z-0000.mcap.partial");
    std::fs::write(&partial, &bytes).unwrap();

    let results = recover_partials(&crash, "weaver");
    let report = results[0].1.as_ref().expect("recovered");
    println!("{report:?}");
    assert!(report.stopped_at_damage && report.lost_data(), "{report:?}");
    assert_eq!(report.read_bytes, at as u64, "stopped at the damage");
    let recovered = read_log(
        &crash.join("weaver-20261224T000000Z-0000.recovered.mcap"),
        ReadOptions::strict(),
    )
    .unwrap();
    let seqs: Vec<u64> = recovered.decisions.iter().map(|d| d.batch_seq).collect();
    assert_eq!(seqs, (1..PUSHED / 2).collect::<Vec<_>>());
    let kept = report
        .kept_input
        .as_ref()
        .expect("the damaged input is kept");
    assert_eq!(std::fs::read(kept).unwrap(), bytes);
    assert!(!partial.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_zeroed_page_mid_file_keeps_the_input_and_reports_where_recovery_stopped() {
    // Zero from a middle chunk's head on: its framing is gone, so the walk cannot go past it.
    recovery_stops_at_framing_damage("log-recover-zeroed", |bytes, at| {
        let end = (at + 4096).min(bytes.len());
        bytes[at..end].fill(0);
    });
}

/// A chunk in the middle whose length field was damaged to point just past the end of the file
/// (below the record length limit) was taken for the crash's torn tail: the report said nothing
/// was lost and the partial, with every decision after that chunk, was deleted. A finished
/// chunk's real length past the end is damage: reported, and the input kept.
#[test]
fn a_chunk_length_damaged_to_run_past_the_end_keeps_the_input() {
    recovery_stops_at_framing_damage("log-recover-length", |bytes, at| {
        let past_end = (bytes.len() - at) as u64;
        bytes[at + 1..at + 9].copy_from_slice(&past_end.to_le_bytes());
    });
}

#[test]
fn a_lenient_read_of_a_damaged_chunk_returns_no_record_of_it() {
    let dir = temp_dir("log-lenient-damage");
    let finished = chunked_log(&dir.join("src"));
    let mut bytes = std::fs::read(&finished).unwrap();
    let (at, len) = chunk_of(&bytes, PUSHED / 2);
    bytes[at + len / 2] ^= 0x5A;
    let lenient = ReadOptions {
        strict: false,
        frames: false,
        tasks: false,
    };
    let read = read_log_bytes(&bytes, lenient).unwrap();
    assert!(read.tail_error.is_some(), "the damage is reported");
    // Only the records before the damaged chunk, each intact: none of the damaged chunk's.
    let seqs: Vec<u64> = read.decisions.iter().map(|d| d.batch_seq).collect();
    assert_eq!(seqs, (1..PUSHED / 2).collect::<Vec<_>>());
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    for d in &read.decisions {
        fill_decision(&mut record, d.batch_seq);
        assert!(weaver_log::bytes_of(&**d) == weaver_log::bytes_of(&*record));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

// Retention deletes the oldest files first by modification time: a recovered file stamped with
// the time of its recovery sorted after every file written since the crash, and was kept while
// newer logs went. It carries its partial's time, the time of the crash.
#[test]
fn a_recovered_file_keeps_the_time_of_its_partial() {
    let dir = temp_dir("log-recover-mtime");
    let finished = chunked_log(&dir.join("src"));
    let crash = dir.join("crash");
    std::fs::create_dir_all(&crash).unwrap();
    let partial = crash.join("weaver-20261224T000000Z-p7-0000.mcap.partial");
    std::fs::copy(&finished, &partial).unwrap();
    let crashed_at = std::time::SystemTime::UNIX_EPOCH + Duration::from_secs(1_766_534_400);
    std::fs::File::options()
        .write(true)
        .open(&partial)
        .unwrap()
        .set_modified(crashed_at)
        .unwrap();

    let results = recover_partials(&crash, "weaver");
    assert!(results[0].1.is_ok(), "{results:?}");
    let recovered = crash.join("weaver-20261224T000000Z-p7-0000.recovered.mcap");
    let modified = std::fs::metadata(&recovered).unwrap().modified().unwrap();
    assert_eq!(modified, crashed_at);
    let _ = std::fs::remove_dir_all(&dir);
}
