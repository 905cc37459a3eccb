//! Damaged files give typed errors, never a panic: flipped bytes anywhere, truncation at any
//! length, a record of the wrong size, garbage.

mod log_common;

use std::time::Duration;

use log_common::*;
use weaver_log::read::{read_log_bytes, LogFile, LogReadError, ReadOptions};
use weaver_log::recover::recover_bytes;
use weaver_log::{LogContext, Logger, LoggerConfig};

fn small_log() -> Vec<u8> {
    let mut config = LoggerConfig::new(temp_dir("log-corrupt"));
    config.chunk_bytes = 16 * 1024;
    config.flush_interval = Duration::from_millis(20);
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    for seq in 1..=6 {
        fill_decision(&mut record, seq);
        while !p.decisions.push(&record) {
            std::thread::sleep(Duration::from_millis(1));
        }
        p.robot_states.push(&robot_state(seq));
    }
    let report = logger.shutdown().unwrap();
    std::fs::read(&report.files[0]).unwrap()
}

fn strict() -> ReadOptions {
    ReadOptions {
        strict: true,
        frames: true,
        tasks: true,
    }
}

#[test]
fn intact_file_reads_and_garbage_is_refused() {
    let bytes = small_log();
    assert_eq!(read_log_bytes(&bytes, strict()).unwrap().decisions.len(), 6);
    assert!(read_log_bytes(b"definitely not an mcap file", strict()).is_err());
    assert!(read_log_bytes(&[], strict()).is_err());
    assert!(recover_bytes(b"garbage garbage garbage", std::io::Cursor::new(Vec::new())).is_err());
}

/// What a read returned, as comparable data: a successful read of a damaged file must give
/// exactly what the intact file holds (a flip the CRCs miss must not change content).
fn content(f: &LogFile) -> impl PartialEq + std::fmt::Debug {
    (
        f.decisions
            .iter()
            .map(|d| weaver_log::bytes_of(&**d).to_vec())
            .collect::<Vec<_>>(),
        f.frames
            .iter()
            .map(|f| {
                (
                    f.decisions_before,
                    weaver_log::bytes_of(&*f.record).to_vec(),
                )
            })
            .collect::<Vec<_>>(),
        f.tasks
            .iter()
            .map(|t| {
                (
                    t.decisions_before,
                    weaver_log::bytes_of(&*t.record).to_vec(),
                )
            })
            .collect::<Vec<_>>(),
        f.topic_counts.clone(),
        f.metadata.clone(),
        f.attachments.clone(),
        f.last_log_stats.clone(),
        f.last_status.clone(),
        f.tail_error.clone(),
    )
}

#[test]
fn flipped_bytes_give_errors_not_panics() {
    let bytes = small_log();
    let intact = content(&read_log_bytes(&bytes, strict()).unwrap());
    let mut accepted = 0;
    let mut errors = 0;
    let mut crc_errors = 0;
    // Every byte of the first KiB (magic, header, metadata, schemas), then a stride over the rest.
    let positions = (0..1024.min(bytes.len())).chain((1024..bytes.len()).step_by(101));
    for pos in positions {
        let mut damaged = bytes.clone();
        damaged[pos] ^= 0x5A;
        match read_log_bytes(&damaged, strict()) {
            Ok(read) => {
                accepted += 1;
                assert!(
                    content(&read) == intact,
                    "a flip at {pos} was read without error but changed the content"
                );
            }
            Err(LogReadError::ParserPanic) => panic!("parser panicked on a flip at {pos}"),
            Err(LogReadError::Mcap(
                mcap::McapError::BadChunkCrc { .. } | mcap::McapError::BadDataCrc { .. },
            )) => {
                crc_errors += 1;
                errors += 1;
            }
            Err(_) => errors += 1,
        }
        // Recovery of damaged input may keep less, but must not panic either.
        let _ = recover_bytes(&damaged, std::io::Cursor::new(Vec::new()));
    }
    assert!(
        errors > 0 && crc_errors > 0,
        "compressed chunk damage must be caught by the CRCs"
    );
    println!("flips: {errors} refused ({crc_errors} by CRC), {accepted} read identical");
}

#[test]
fn truncation_is_unfinished_in_strict_mode_and_a_prefix_in_lenient_mode() {
    let bytes = small_log();
    let full = read_log_bytes(&bytes, strict()).unwrap();
    let mut last = 0;
    for len in (0..bytes.len()).step_by(97) {
        let cut = &bytes[..len];
        assert!(
            read_log_bytes(cut, strict()).is_err(),
            "truncated at {len} must not pass strict reading"
        );
        let lenient = ReadOptions {
            strict: false,
            ..strict()
        };
        if let Ok(prefix) = read_log_bytes(cut, lenient) {
            assert!(
                prefix.decisions.len() >= last,
                "a longer prefix never yields fewer records"
            );
            assert!(prefix.decisions.len() <= full.decisions.len());
            last = prefix.decisions.len();
        }
    }
}

#[test]
fn a_record_of_the_wrong_size_is_a_typed_error() {
    use mcap::records::MessageHeader;
    let mut out = std::io::Cursor::new(Vec::new());
    {
        let mut w = mcap::Writer::new(&mut out).unwrap();
        let schema = w
            .add_schema("weaver.DecisionRecord.v1", "weaver.raw.v1", b"x")
            .unwrap();
        let ch = w
            .add_channel(
                schema,
                weaver_log::schema::TOPIC_DECISION_RECORD,
                "weaver.raw.v1",
                &Default::default(),
            )
            .unwrap();
        let header = MessageHeader {
            channel_id: ch,
            sequence: 1,
            log_time: 1,
            publish_time: 1,
        };
        w.write_to_known_channel(&header, &[0u8; 100]).unwrap();
        w.finish().unwrap();
    }
    let err = read_log_bytes(out.get_ref(), strict()).unwrap_err();
    assert!(
        matches!(err, LogReadError::RecordSize { found: 100, .. }),
        "{err}"
    );
}

// A record's stamps come from a file, which may be crafted: the derived timings saturate
// instead of overflowing (which panicked in checked builds and wrapped in release ones).
#[test]
fn extreme_stamps_give_saturated_timings_not_an_overflow() {
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    fill_decision(&mut record, 1);
    for (deadline, published, slack) in [
        (1u64 << 63, 1u64, i64::MAX),
        (0, u64::MAX, i64::MIN),
        (u64::MAX, 1, i64::MAX),
        (5_000, 2_000, 3_000),
        (2_000, 5_000, -3_000),
    ] {
        record.deadline_ns = deadline;
        record.published_ns = published;
        assert_eq!(
            record.slack_ns(),
            Some(slack),
            "deadline {deadline}, published {published}"
        );
    }
    record.published_ns = 0;
    assert_eq!(record.slack_ns(), None, "never published");
}
