//! The decision record's motion block (v4) is written, read back and summarised, and logs of the
//! version before it still read: `assets/decision-record-v3.mcap` was written by the v3 logger
//! (commit 05fc7a3) from [`fill_decision`] of seqs 1–3, before the block existed.

mod log_common;

use std::path::PathBuf;

use log_common::*;
use weaver_log::read::{read_log, ReadOptions};
use weaver_log::record::{RecordError, DECISION_RECORD_V3_BYTES, DECISION_RECORD_VERSION_V3};
use weaver_log::{bytes_of, DecisionRecord, LogContext, Logger, LoggerConfig, MotionRecord};

fn v3_asset() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/assets/decision-record-v3.mcap")
}

/// `fill_decision(seq)` as the v3 logger wrote it: version 3, no motion block.
fn expected_v3(seq: u64) -> Box<DecisionRecord> {
    let mut r = weaver_log::boxed_zeroed::<DecisionRecord>();
    fill_decision(&mut r, seq);
    r.version = DECISION_RECORD_VERSION_V3;
    r.motion = MotionRecord::default();
    r
}

#[test]
fn a_v3_log_reads_with_its_motion_block_not_recorded() {
    let file = read_log(&v3_asset(), ReadOptions::strict()).unwrap();
    assert_eq!(file.decisions.len(), 3);
    for (d, seq) in file.decisions.iter().zip(1..) {
        assert_eq!(d.version, DECISION_RECORD_VERSION_V3);
        assert_eq!(d.motion, MotionRecord::default());
        assert!(
            bytes_of(&**d) == bytes_of(&*expected_v3(seq)),
            "decision {seq} of the v3 file differs from what was written"
        );
    }
    // The independent reader takes it as well, its summaries against the v3 schema they carry.
    let py = python_read(&[v3_asset()]);
    assert_eq!(py_count(&py, weaver_log::schema::TOPIC_DECISION_RECORD), 3);
}

#[test]
fn the_motion_block_is_written_read_back_and_summarised() {
    let dir = temp_dir("log-record-v4");
    let mut config = LoggerConfig::new(&dir);
    config.recover_on_start = false;
    config.log_frames = false;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut record = weaver_log::boxed_zeroed::<DecisionRecord>();
    for seq in 1..=4 {
        fill_decision(&mut record, seq);
        assert!(p.decisions.push(&record));
    }
    let report = logger.shutdown().unwrap();
    let file = read_log(&report.files[0], ReadOptions::strict()).unwrap();
    assert_eq!(file.decisions.len(), 4);
    for (d, seq) in file.decisions.iter().zip(1..) {
        fill_decision(&mut record, seq);
        assert_ne!(d.motion, MotionRecord::default());
        assert!(bytes_of(&**d) == bytes_of(&*record), "decision {seq}");
    }
    // Every summary validates against the schema, motion included (python_read checks), and
    // says what the block holds.
    let py = python_read(std::slice::from_ref(&report.files[0]));
    assert_eq!(py_count(&py, weaver_log::schema::TOPIC_DECISION_RECORD), 4);
    let mut json = Vec::new();
    let mut hex = String::new();
    fill_decision(&mut record, 3);
    weaver_log::schema::decision_json(&record, &mut hex, &mut json);
    let v: serde_json::Value = serde_json::from_slice(&json).unwrap();
    let m = &v["motion"];
    assert_eq!(m["kind"], "hold", "{m}");
    assert_eq!(m["targets_used"], 12);
    assert_eq!(m["targets_dropped"], 3);
    assert_eq!(m["braked"], true);
    assert_eq!(m["gripper_at_target"], false);
    assert_eq!(m["jerk_flagged"], 3);
    assert!((m["activation_pushed_ms"].as_f64().unwrap() - 3.017e-3).abs() < 1e-12);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A record whose length is v3's but whose version field says otherwise is refused, as is an
/// unknown motion kind: the reader never guesses which layout it holds.
#[test]
fn a_record_of_v3_length_claiming_v4_is_refused() {
    let mut r = weaver_log::boxed_zeroed::<DecisionRecord>();
    fill_decision(&mut r, 5);
    let bytes = bytes_of(&*r)[..DECISION_RECORD_V3_BYTES].to_vec();
    let mut out = weaver_log::boxed_zeroed::<DecisionRecord>();
    assert_eq!(
        out.copy_from_file_bytes(&bytes),
        Err(DECISION_RECORD_V3_BYTES)
    );
    let mut v3 = expected_v3(5);
    assert_eq!(
        out.copy_from_file_bytes(&bytes_of(&*v3)[..DECISION_RECORD_V3_BYTES]),
        Ok(())
    );
    assert!(out.validate().is_ok());
    // v3 with a motion block is not a v3 record.
    v3.motion.kind = 1;
    assert_eq!(v3.validate(), Err(RecordError::Version { found: 3 }));
    r.motion.kind = 9;
    assert_eq!(r.validate(), Err(RecordError::MotionKind(9)));
}
