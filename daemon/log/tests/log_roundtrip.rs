//! Decision log round trip: what the logger is given is what the files hold, read back by our
//! reader bit-for-bit and by the independent PyPI `mcap` reader message by message.

mod log_common;

use std::collections::BTreeMap;
use std::process::Command;
use std::time::Duration;

use log_common::*;
use weaver_log::read::{read_log, ReadOptions};
use weaver_log::schema::*;
use weaver_log::{
    bytes_of, LogAttachment, LogCompression, LogContext, Logger, LoggerConfig, RecordSink,
};

/// Pushes until accepted; the logger drains concurrently, so only a burst can fill a queue.
fn push_retry<T: weaver_log::PlainData>(sink: &mut RecordSink<T>, value: &T) {
    while !sink.push(value) {
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn context() -> LogContext {
    let mut metadata = BTreeMap::new();
    metadata.insert("git_sha".to_string(), "test".to_string());
    LogContext {
        metadata,
        attachments: vec![
            LogAttachment {
                name: weaver_log::attachment_names::MODEL_CONFIG.into(),
                media_type: "application/yaml".into(),
                data: b"model:\n  width: 64\n".to_vec(),
            },
            LogAttachment {
                name: weaver_log::attachment_names::NORM_STATS.into(),
                media_type: "application/json".into(),
                data: b"{\"state_mean\": [0]}".to_vec(),
            },
        ],
    }
}

struct Sent {
    decisions: u64,
    frames: u64,
    tasks: u64,
    robot_states: u64,
    statuses: u64,
}

fn write_session(config: LoggerConfig, n_decisions: u64) -> (weaver_log::LogReport, Sent) {
    let (logger, mut p) = Logger::start(config, context()).unwrap();
    push_retry(&mut p.tasks, &task(1));
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    let mut robot_states = 0;
    for seq in 1..=n_decisions {
        push_retry(&mut p.frames, &frame(seq));
        fill_decision(&mut record, seq);
        push_retry(&mut p.decisions, &record);
        for _ in 0..5 {
            robot_states += 1;
            push_retry(&mut p.robot_states, &robot_state(robot_states));
        }
        if seq % 10 == 0 {
            push_retry(&mut p.statuses, &status(seq / 10));
        }
    }
    let sent = Sent {
        decisions: n_decisions,
        frames: n_decisions,
        tasks: 1,
        robot_states,
        statuses: n_decisions / 10,
    };
    let report = logger.shutdown().unwrap();
    (report, sent)
}

#[test]
fn every_record_is_read_back_by_both_readers() {
    let dir = temp_dir("log-roundtrip");
    let mut config = LoggerConfig::new(&dir);
    config.chunk_bytes = 64 * 1024;
    config.flush_interval = Duration::from_millis(50);
    let (report, sent) = write_session(config, 60);
    assert_eq!(report.files.len(), 1);
    assert!(
        report.files[0].extension().unwrap() == "mcap",
        "finished file keeps no .partial suffix"
    );
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().to_string_lossy().ends_with(".partial"))
        .collect();
    assert!(
        leftovers.is_empty(),
        "clean shutdown leaves no partial file"
    );

    let file = read_log(
        &report.files[0],
        ReadOptions {
            strict: true,
            frames: true,
            tasks: true,
        },
    )
    .unwrap();
    assert_eq!(file.count(TOPIC_DECISION), sent.decisions);
    assert_eq!(file.count(TOPIC_DECISION_RECORD), sent.decisions);
    assert_eq!(file.count(TOPIC_LATENTS), sent.frames);
    assert_eq!(file.count(TOPIC_TASK), sent.tasks);
    assert_eq!(file.count(TOPIC_ROBOT_STATE), sent.robot_states);
    assert_eq!(file.count(TOPIC_STATUS), sent.statuses);
    assert!(file.count(TOPIC_LOG_STATS) >= 1);
    // Bit-exact: every decision and frame is the one that was pushed, in order.
    let mut expected = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    for (i, got) in file.decisions.iter().enumerate() {
        fill_decision(&mut expected, i as u64 + 1);
        assert!(
            bytes_of(&**got) == bytes_of(&*expected),
            "decision {} differs",
            i + 1
        );
    }
    for seq in 1..=sent.frames {
        assert!(
            bytes_of(file.frame(seq).unwrap()) == bytes_of(&*frame(seq)),
            "frame {seq}"
        );
    }
    assert_eq!(bytes_of(&*file.tasks[0].record), bytes_of(&*task(1)));
    assert_eq!(
        file.attachment(weaver_log::attachment_names::MODEL_CONFIG),
        Some(&b"model:\n  width: 64\n"[..])
    );
    assert!(file
        .metadata
        .iter()
        .any(|(n, m)| n == "weaver.context" && m["git_sha"] == "test"));
    assert_eq!(
        report.stats.written,
        [
            sent.decisions,
            sent.frames,
            sent.tasks,
            sent.robot_states,
            sent.statuses
        ]
    );

    let py = python_read(&report.files);
    assert_eq!(py_count(&py, TOPIC_DECISION), sent.decisions);
    assert_eq!(py_count(&py, TOPIC_DECISION_RECORD), sent.decisions);
    assert_eq!(py_count(&py, TOPIC_LATENTS), sent.frames);
    assert_eq!(py_count(&py, TOPIC_TASK), sent.tasks);
    assert_eq!(py_count(&py, TOPIC_ROBOT_STATE), sent.robot_states);
    // The plugin's feedback fields (RobotState v2) are in the log, under the schema's names.
    let last = &py["robot_state_last"];
    let n = sent.robot_states;
    assert_eq!(last["seq"], n);
    assert_eq!(last["active_decision_seq"], n);
    assert_eq!(last["last_refused_decision_seq"], n - 1);
    assert_eq!(last["last_refusal_code"], 7);
    assert_eq!(last["refusals"], 2 * n);
    assert_eq!(last["commanded_q"][6], 0.1 * n as f64 + 1e-3);
    assert_eq!(py_count(&py, TOPIC_STATUS), sent.statuses);
    assert_eq!(py_count(&py, TOPIC_LOG_STATS), file.count(TOPIC_LOG_STATS));
    assert_eq!(py["attachments"].as_u64(), Some(2));
    assert_eq!(py["metadata"].as_u64(), Some(2));
    let seqs: Vec<u64> = py["batch_seqs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(seqs, (1..=sent.decisions).collect::<Vec<_>>());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn rotation_splits_the_session_into_self_contained_files() {
    let dir = temp_dir("log-rotate");
    let mut config = LoggerConfig::new(&dir);
    config.compression = LogCompression::Zstd;
    config.chunk_bytes = 64 * 1024;
    config.flush_interval = Duration::from_millis(10);
    // Far below one second of data: the size check at each flush must rotate several times.
    config.rotate_bytes = 200 * 1024;
    config.log_frames = false;
    let (logger, mut p) = Logger::start(config, context()).unwrap();
    // One instruction for the whole session: its task message arrives once, before any file
    // rotates, and every file must still carry it (a file is replayable on its own).
    push_retry(&mut p.tasks, &task(1));
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    let n = 80;
    for seq in 1..=n {
        fill_decision(&mut record, seq);
        push_retry(&mut p.decisions, &record);
        push_retry(&mut p.frames, &frame(seq));
        std::thread::sleep(Duration::from_millis(3));
    }
    let report = logger.shutdown().unwrap();
    assert!(
        report.files.len() >= 2,
        "expected rotation, got {:?}",
        report.files
    );
    let mut total = 0;
    let mut seqs = Vec::new();
    for path in &report.files {
        let file = read_log(path, ReadOptions::strict()).unwrap();
        assert_eq!(
            file.count(TOPIC_LATENTS),
            0,
            "log_frames = false logs no frames"
        );
        assert_eq!(
            file.attachments.len(),
            2,
            "every file repeats the attachments"
        );
        assert_eq!(
            file.count(TOPIC_TASK),
            1,
            "every file carries the session's task: {}",
            path.display()
        );
        total += file.count(TOPIC_DECISION_RECORD);
        seqs.extend(file.decisions.iter().map(|d| d.batch_seq));
    }
    assert_eq!(total, n);
    assert_eq!(seqs, (1..=n).collect::<Vec<_>>());
    let py = python_read(&report.files);
    assert_eq!(py_count(&py, TOPIC_DECISION_RECORD), n);
    assert_eq!(py_count(&py, TOPIC_DECISION), n);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_burst_beyond_the_queue_is_counted_not_blocked() {
    let dir = temp_dir("log-burst");
    let mut config = LoggerConfig::new(&dir);
    config.queues.decisions = 2;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    let attempts = 300;
    let mut refused = 0;
    for seq in 1..=attempts {
        fill_decision(&mut record, seq);
        if !p.decisions.push(&record) {
            refused += 1;
        }
    }
    eprintln!("refused {refused} of {attempts}");
    assert_eq!(p.decisions.dropped(), refused);
    assert_eq!(p.dropped(), refused);
    let report = logger.shutdown().unwrap();
    assert_eq!(report.dropped[0], refused);
    let file = read_log(&report.files[0], ReadOptions::strict()).unwrap();
    // Every accepted record is in the file, every refused one is counted: nothing vanishes.
    assert_eq!(file.count(TOPIC_DECISION_RECORD) + refused, attempts);
    // The file itself says how many were dropped (last /log/stats, written at close).
    let stats = file.last_log_stats.as_ref().expect("a /log/stats message");
    assert_eq!(stats["dropped"]["decisions"].as_u64(), Some(refused));
    assert_eq!(
        stats["written"]["decisions"].as_u64(),
        Some(attempts - refused)
    );
    let seqs: Vec<u64> = file.decisions.iter().map(|d| d.batch_seq).collect();
    assert!(
        seqs.windows(2).all(|w| w[0] < w[1]),
        "accepted records keep their order"
    );
}

#[test]
fn bad_config_is_a_typed_error() {
    let mut config = LoggerConfig::new(temp_dir("log-badcfg"));
    config.queues.frames = 0;
    assert!(matches!(
        Logger::start(config, LogContext::default()),
        Err(weaver_log::LogError::Config(_))
    ));
    let blocked = temp_dir("log-badcfg-file").join("not-a-dir");
    std::fs::write(&blocked, b"x").unwrap();
    let config = LoggerConfig::new(blocked.join("sub"));
    assert!(matches!(
        Logger::start(config, LogContext::default()),
        Err(weaver_log::LogError::Io { .. })
    ));
}

/// Reads `/planner/decision` with PyPI `mcap` and a JSON parser that keeps numbers in doubles,
/// as JavaScript (Foxglove) does: per decision, `noise_seed` as such a reader sees it and the
/// decimal string beside it.
const PY_SEEDS: &str = r#"
import json, sys
from mcap.reader import make_reader
out = []
with open(sys.argv[1], "rb") as f:
    for _, channel, message in make_reader(f).iter_messages(topics=["/planner/decision"]):
        value = json.loads(message.data, parse_int=float)
        out.append({"seed": "%d" % value["noise_seed"], "seed_str": value.get("noise_seed_str")})
print(json.dumps(out))
"#;

// A seed is a u64, mostly above 2^53: a JSON reader that parses numbers as doubles (Foxglove,
// any JavaScript) showed another seed than the one replay uses. The summary carries it as a
// decimal string too, declared in its JSON Schema, exact in any reader.
#[test]
fn the_noise_seed_survives_a_json_reader_with_doubles() {
    let schema: serde_json::Value = serde_json::from_str(DECISION_JSON_SCHEMA).unwrap();
    assert_eq!(
        schema["properties"]["noise_seed_str"]["type"], "string",
        "declared in the schema"
    );
    let dir = temp_dir("log-seed-json");
    let (report, _) = write_session(LoggerConfig::new(&dir), 8);
    let out = Command::new(python())
        .arg("-c")
        .arg(PY_SEEDS)
        .arg(&report.files[0])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let seen: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(seen.len(), 8);
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    let mut rounded = 0;
    for (i, s) in seen.iter().enumerate() {
        fill_decision(&mut record, i as u64 + 1);
        let exact = record.noise_seed.to_string();
        assert_eq!(
            s["seed_str"].as_str(),
            Some(exact.as_str()),
            "decision {}",
            i + 1
        );
        rounded += usize::from(s["seed"].as_str() != Some(exact.as_str()));
    }
    // What the string is for: the number itself arrives rounded in such a reader.
    assert!(rounded > 0, "{seen:?}");
    python_read(&report.files);
    let _ = std::fs::remove_dir_all(&dir);
}
