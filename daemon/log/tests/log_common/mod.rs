//! Helpers shared by the decision-log tests: record builders and the independent Python reader.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use shm_types::header::{MessageHeader, MessageKind};
use shm_types::{LatentFrame, RobotState, Status, TaskEmbedding};
use weaver_log::{boxed_zeroed, DecisionRecord};

/// A fresh, empty directory under cargo's per-target temp dir.
pub fn temp_dir(name: &str) -> PathBuf {
    // Unique per call: tests of one binary run in parallel and may share a name.
    static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A decision whose every field depends on `seq`, so a mixed-up or corrupted record is noticed.
pub fn fill_decision(r: &mut DecisionRecord, seq: u64) {
    r.clear();
    r.batch_seq = seq;
    r.frame_seq = seq + 1000;
    r.received_ns = 1_000_000_000 + seq * 66_000_000;
    r.deadline_ns = r.received_ns + 50_000_000;
    r.compute_start_ns = r.received_ns + 1_000_000;
    r.compute_end_ns = r.received_ns + 20_000_000;
    r.published_ns = r.received_ns + 21_000_000;
    r.noise_seed = seq.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    r.instruction_id = 7;
    r.task_seq = 1;
    r.n_candidates = 4;
    r.evaluated_candidates = 4;
    r.chosen_index = (seq % 4) as u32;
    // Sent as built (nothing replaced it).
    r.model_chosen_index = r.chosen_index;
    r.n_memory = 6;
    r.n_history = 2;
    r.horizon_frames = 3;
    r.n_frames = 5;
    r.n_steps = 15;
    r.denoise_steps = 4;
    r.discount = 0.995;
    for i in 0..6 {
        r.memory_frame_seqs[i] = seq + i as u64;
    }
    r.history_frame_seqs[0] = seq + 6;
    r.history_frame_seqs[1] = seq + 7;
    r.model_id = [seq as u8; 32];
    for c in 0..4 {
        r.advantages[c] = seq as f32 * 0.01 + c as f32 * 0.001;
        for f in 0..5 {
            r.rewards[DecisionRecord::frame_index(c, f)] = (c * 10 + f) as f32 + seq as f32;
            r.values[DecisionRecord::frame_index(c, f)] = -((c * 10 + f) as f32) - seq as f32;
        }
    }
    for (i, x) in r.chunks.iter_mut().enumerate().take(4 * 32 * 8) {
        *x = (i as f32 + seq as f32).sin();
    }
    r.trajectory.n_samples = 100;
    r.trajectory.period_ns = 1_000_000;
    r.trajectory.activation_ns = r.published_ns;
    for k in 0..800 {
        r.trajectory.positions[k] = k as f64 * 1e-3 + seq as f64;
    }
    fill_motion(r, seq);
}

/// The v4 motion block of [`fill_decision`], every field depending on `seq`.
pub fn fill_motion(r: &mut DecisionRecord, seq: u64) {
    let m = &mut r.motion;
    m.activation_pushed_ns = seq * 1_000 + 17;
    m.kind = weaver_log::record::motion_kind::CHUNK + (seq % 2) as u32;
    m.targets_used = 15 - (seq % 4) as u32;
    m.targets_dropped = (seq % 4) as u32;
    m.segments_replanned = (seq % 3) as u32;
    m.validator_retries = (seq % 5) as u32;
    m.braked = (seq % 2) as u32;
    m.joints_at_rest_sample = 90 + (seq % 10) as u32;
    m.gripper_at_target = ((seq + 1) % 2) as u32;
    m.position_clamped = (seq % 7) as u32;
    m.velocity_clamped = (seq % 11) as u32;
    m.acceleration_flagged = (seq % 13) as u32;
    m.jerk_flagged = (seq % 17) as u32;
}

pub fn frame(seq: u64) -> Box<LatentFrame> {
    let mut f = boxed_zeroed::<LatentFrame>();
    f.header = MessageHeader::new(
        MessageKind::LatentFrame,
        seq,
        1_000_000_000 + seq * 200_000_000,
    );
    f.n_views = 2;
    f.tokens_per_view = 60;
    f.features_per_token = 256;
    for (i, x) in f.latents.iter_mut().enumerate() {
        *x = ((i as u64 + seq) % 97) as f32 * 0.01;
    }
    f
}

pub fn task(seq: u64) -> Box<TaskEmbedding> {
    let mut t = boxed_zeroed::<TaskEmbedding>();
    t.header = MessageHeader::new(MessageKind::TaskEmbedding, seq, 1_000);
    t.instruction_id = 7;
    t.embedding_len = 32;
    t.embedding[..32]
        .iter_mut()
        .enumerate()
        .for_each(|(i, x)| *x = i as f32);
    t
}

pub fn robot_state(seq: u64) -> RobotState {
    let mut s: RobotState = *boxed_zeroed::<RobotState>();
    s.header = MessageHeader::new(
        MessageKind::RobotState,
        seq,
        1_000_000_000 + seq * 1_000_000,
    );
    s.q = [0.1 * seq as f64; 7];
    // 1 mrad behind its command (RobotState v4).
    s.commanded_q = [0.1 * seq as f64 + 1e-3; 7];
    s.gripper = 0.5;
    s.commanded_gripper = 0.5;
    // RobotState v2 feedback: the plugin executes decision `seq`, refused `seq − 1` (jerk).
    s.active_decision_seq = seq;
    s.last_refused_decision_seq = seq.saturating_sub(1);
    s.last_refusal_code = 7;
    s.refusals = 2 * seq;
    s
}

pub fn status(seq: u64) -> Status {
    let mut s: Status = *boxed_zeroed::<Status>();
    s.header = MessageHeader::new(
        MessageKind::Status,
        seq,
        1_000_000_000 + seq * 1_000_000_000,
    );
    s.state = 2;
    s.decisions_published = seq * 10;
    s
}

/// The Python interpreter with PyPI `mcap` (tools/test.sh creates target/weaver-venv).
pub fn python() -> PathBuf {
    if let Ok(p) = std::env::var("WEAVER_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/weaver-venv/bin/python");
    assert!(
        venv.exists(),
        "independent MCAP reader missing: run tools/test.sh, or `python3 -m venv target/weaver-venv && \
         target/weaver-venv/bin/pip install mcap jsonschema`, or set WEAVER_PYTHON ({} not found)",
        venv.display()
    );
    venv
}

/// Reads every file with PyPI `mcap` (indexed reader with CRCs, then the linear reader),
/// decodes every message (JSON parsed and checked against its JSON Schema, raw sizes checked
/// against the schema's declared size) and returns per-topic counts summed over files, plus
/// attachments, metadata and the `batch_seq`s of `/planner/decision`.
const PY_READER: &str = r#"
import json, re, sys
from mcap.reader import make_reader, NonSeekingReader
try:
    import jsonschema
except ImportError:
    sys.exit("python package jsonschema missing: run tools/test.sh (installs tools/python/requirements.txt)")
out = {"topics": {}, "attachments": 0, "metadata": 0, "batch_seqs": [], "schema_checked": 0}
for path in sys.argv[1:]:
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None, path + ": no summary"
        n = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            n += 1
            out["topics"][channel.topic] = out["topics"].get(channel.topic, 0) + 1
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema", schema.encoding
                value = json.loads(message.data)
                jsonschema.validate(value, json.loads(schema.data))
                out["schema_checked"] += 1
                if channel.topic == "/planner/decision":
                    out["batch_seqs"].append(value["batch_seq"])
                if channel.topic == "/robot/state" and value["seq"] >= out.get("robot_state_last", {"seq": -1})["seq"]:
                    out["robot_state_last"] = value
            elif channel.message_encoding == "weaver.raw.v1":
                size = int(re.search(rb"size: (\d+) bytes", schema.data).group(1))
                assert len(message.data) == size, (channel.topic, len(message.data), size)
            else:
                raise AssertionError("unknown encoding " + channel.message_encoding)
        assert summary.statistics.message_count == n, (summary.statistics.message_count, n)
        out["attachments"] += sum(1 for _ in reader.iter_attachments())
        out["metadata"] += sum(1 for _ in reader.iter_metadata())
    with open(path, "rb") as f:
        linear = sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False))
        assert linear == n, (linear, n)
print(json.dumps(out))
"#;

/// Output of [`PY_READER`].
pub fn python_read(files: &[PathBuf]) -> serde_json::Value {
    let output = Command::new(python())
        .arg("-c")
        .arg(PY_READER)
        .args(files)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "PyPI mcap rejected {files:?}:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let value: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let json_topics = [
        "/planner/decision",
        "/robot/state",
        "/planner/status",
        "/log/stats",
    ];
    let json_messages: u64 = json_topics.iter().map(|t| py_count(&value, t)).sum();
    assert_eq!(
        value["schema_checked"].as_u64(),
        Some(json_messages),
        "every JSON message validated"
    );
    value
}

/// Python's count for `topic`.
pub fn py_count(v: &serde_json::Value, topic: &str) -> u64 {
    v["topics"][topic].as_u64().unwrap_or(0)
}
