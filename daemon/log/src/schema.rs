//! Topics, encodings and schemas of the decision log, and the JSON encoders of the summary channels.
//!
//! Two kinds of channel (see the module doc of [`super`] for the file format):
//! * JSON summaries — schema encoding `jsonschema`, message encoding `json`; Foxglove shows and
//!   plots them natively and any JSON reader audits them without code generation;
//! * raw records — schema encoding and message encoding [`RAW_ENCODING`]: the message is the
//!   `repr(C)` bytes of the named struct (little-endian, this build's layout) and the schema data is
//!   a text naming the struct, its version, size and where the layout is defined.

use serde::Serialize;
use shm_types::{DaemonState, DecisionReason, LogState, RobotState, Status};

use super::record::{motion_kind, schedule, DecisionRecord, MotionRecord, DECISION_RECORD_BYTES};

/// Message (and schema) encoding of raw struct channels.
pub const RAW_ENCODING: &str = "weaver.raw.v1";

/// Topic of the JSON decision summaries.
pub const TOPIC_DECISION: &str = "/planner/decision";
/// Topic of the full raw [`DecisionRecord`]s.
pub const TOPIC_DECISION_RECORD: &str = "/planner/decision_record";
/// Topic of raw [`shm_types::LatentFrame`]s (the bulk channel).
pub const TOPIC_LATENTS: &str = "/camera/latents";
/// Topic of raw [`shm_types::TaskEmbedding`]s.
pub const TOPIC_TASK: &str = "/planner/task";
/// Topic of JSON robot states.
pub const TOPIC_ROBOT_STATE: &str = "/robot/state";
/// Topic of JSON daemon status reports.
pub const TOPIC_STATUS: &str = "/planner/status";
/// Topic of the logger's own counters (JSON), written at every flush and before each file closes.
pub const TOPIC_LOG_STATS: &str = "/log/stats";

/// A raw channel's schema: name and the text stored as schema data.
pub struct RawSchema {
    pub name: &'static str,
    pub size: usize,
    pub doc: &'static str,
}

/// Raw schema text for a struct of `size` bytes.
pub fn raw_schema_text(schema: &RawSchema) -> String {
    format!(
        "{name}\nencoding: {RAW_ENCODING} (repr(C) bytes, little-endian, no padding)\nsize: {size} bytes\n{doc}\n",
        name = schema.name,
        size = schema.size,
        doc = schema.doc
    )
}

pub const RAW_DECISION: RawSchema = RawSchema {
    name: "weaver.DecisionRecord.v4",
    size: DECISION_RECORD_BYTES,
    doc: "layout: weaver_log::record::DecisionRecord (weaver daemon crate)",
};
pub const RAW_LATENT_FRAME: RawSchema = RawSchema {
    name: "weaver.LatentFrame.v2",
    size: core::mem::size_of::<shm_types::LatentFrame>(),
    doc: "layout: shm_types::LatentFrame (weaver_shm_types.h)",
};
pub const RAW_TASK: RawSchema = RawSchema {
    name: "weaver.TaskEmbedding.v1",
    size: core::mem::size_of::<shm_types::TaskEmbedding>(),
    doc: "layout: shm_types::TaskEmbedding (weaver_shm_types.h)",
};

/// JSON Schema of `/planner/decision`.
pub const DECISION_JSON_SCHEMA: &str = r#"{
  "title": "weaver.DecisionSummary",
  "type": "object",
  "properties": {
    "batch_seq": {"type": "integer"},
    "frame_seq": {"type": "integer"},
    "deadline_ns": {"type": "integer"},
    "received_ns": {"type": "integer"},
    "compute_start_ns": {"type": "integer"},
    "compute_end_ns": {"type": "integer"},
    "published_ns": {"type": "integer"},
    "latency_ms": {"type": ["number", "null"], "description": "published - received [ms]"},
    "slack_ms": {"type": ["number", "null"], "description": "deadline - published [ms], negative = missed"},
    "compute_ms": {"type": ["number", "null"]},
    "reason": {"type": "string"},
    "reason_code": {"type": "integer"},
    "chosen_index": {"type": "integer"},
    "late": {"type": "boolean"},
    "n_candidates": {"type": "integer"},
    "evaluated_candidates": {"type": "integer"},
    "advantages": {"type": "array", "items": {"type": ["number", "null"]}},
    "chosen_advantage": {"type": ["number", "null"]},
    "advantage_margin": {"type": ["number", "null"], "description": "best - second best advantage"},
    "denoise_steps": {"type": "integer"},
    "horizon_frames": {"type": "integer"},
    "stagger_width": {"type": "integer"},
    "schedule": {"type": "string"},
    "noise_seed": {"type": "integer", "description": "a u64, mostly above 2^53: readers that parse numbers as doubles (JavaScript, Foxglove) round it, use noise_seed_str"},
    "noise_seed_str": {"type": "string", "description": "noise_seed in decimal, exact in every reader"},
    "instruction_id": {"type": "integer"},
    "trial_id": {"type": "integer", "description": "trial (episode) of the context frames, 0 = unmarked"},
    "action_alignment": {"type": "string", "description": "action-slot convention: reference | training"},
    "model_id": {"type": "string", "description": "hex SHA-256 of weights and config"},
    "setpoint_samples": {"type": "integer"},
    "motion": {
      "type": "object",
      "description": "what the setpoint planner reported for the trajectory (record v4; kind not_recorded in a v3 record or without setpoints)",
      "properties": {
        "kind": {"type": "string", "description": "not_recorded | chunk | hold"},
        "activation_pushed_ms": {"type": "number", "description": "activation moved past the earliest asked for, onto the grid and to a stoppable point [ms]"},
        "targets_used": {"type": "integer", "description": "control-step targets of the chunk executed"},
        "targets_dropped": {"type": "integer", "description": "trailing targets dropped to come to rest within the trajectory"},
        "segments_replanned": {"type": "integer"},
        "validator_retries": {"type": "integer"},
        "braked": {"type": "boolean", "description": "a velocity-interface brake replaced the rest of the targets"},
        "joints_at_rest_sample": {"type": "integer"},
        "gripper_at_target": {"type": "boolean"},
        "position_clamped": {"type": "integer"},
        "velocity_clamped": {"type": "integer"},
        "acceleration_flagged": {"type": "integer"},
        "jerk_flagged": {"type": "integer"}
      },
      "required": ["kind", "targets_used", "targets_dropped", "braked"]
    }
  },
  "required": ["batch_seq", "reason", "chosen_index", "late", "advantages"]
}"#;

/// JSON Schema of `/robot/state`.
pub const ROBOT_STATE_JSON_SCHEMA: &str = r#"{
  "title": "weaver.RobotState",
  "type": "object",
  "properties": {
    "seq": {"type": "integer"},
    "stamp_ns": {"type": "integer"},
    "q": {"type": "array", "items": {"type": ["number", "null"]}, "description": "joint positions [rad]"},
    "dq": {"type": "array", "items": {"type": ["number", "null"]}, "description": "joint velocities [rad/s]"},
    "gripper": {"type": ["number", "null"], "description": "measured closedness 0 open .. 1 closed"},
    "commanded_gripper": {"type": ["number", "null"], "description": "closedness the plugin commands, where a new trajectory starts"},
    "plugin_status": {"type": "integer", "description": "adapters::plugin::PluginStatus code"},
    "active_decision_seq": {"type": "integer", "description": "decision the plugin executes, 0 = holding"},
    "last_refused_decision_seq": {"type": "integer", "description": "most recently refused decision, 0 = none"},
    "last_refusal_code": {"type": "integer", "description": "adapters::safety::RefusalReason code of the last refusal, 0 = none"},
    "refusals": {"type": "integer", "description": "decisions the plugin refused since it opened"},
    "commanded_q": {"type": "array", "items": {"type": ["number", "null"]}, "description": "joint positions the plugin commands [rad], where a trajectory planned at rest starts; null (NaN) while it has nothing to command"}
  },
  "required": ["seq", "stamp_ns", "q", "dq", "gripper", "commanded_gripper", "plugin_status", "active_decision_seq", "last_refused_decision_seq", "last_refusal_code", "refusals", "commanded_q"]
}"#;

/// JSON Schema of `/planner/status`.
pub const STATUS_JSON_SCHEMA: &str = r#"{
  "title": "weaver.Status",
  "type": "object",
  "properties": {
    "seq": {"type": "integer"},
    "stamp_ns": {"type": "integer"},
    "state": {"type": "string"},
    "started_ns": {"type": "integer"},
    "frames_received": {"type": "integer"},
    "frames_rejected": {"type": "integer"},
    "batches_received": {"type": "integer"},
    "batches_rejected": {"type": "integer"},
    "tasks_received": {"type": "integer"},
    "robot_states_received": {"type": "integer"},
    "robot_states_rejected": {"type": "integer"},
    "decisions_published": {"type": "integer"},
    "decisions_late": {"type": "integer"},
    "late_results": {"type": "integer"},
    "log_records_dropped": {"type": "integer"},
    "log_state": {"type": "string"},
    "decisions_by_reason": {"type": "object", "additionalProperties": {"type": "integer"}},
    "last_compute_ms": {"type": "number"},
    "last_latency_ms": {"type": "number"},
    "compute_faults": {"type": "integer"},
    "decisions_self_refused": {"type": "integer"},
    "send_failures": {"type": "integer"},
    "receive_errors": {"type": "integer"},
    "tasks_rejected": {"type": "integer"},
    "batches_missed": {"type": "integer"},
    "replans": {"type": "integer"},
    "late_activations": {"type": "integer"},
    "reserve_publish_ms": {"type": "number"},
    "reserve_wake_ms": {"type": "number"},
    "decisions_unplannable": {"type": "integer"},
    "decisions_robot_state_too_old": {"type": "integer"},
    "chunks_shortened": {"type": "integer", "description": "published chunks with trailing targets dropped to come to rest"},
    "chunks_braked": {"type": "integer", "description": "published chunks a velocity-interface brake ended"},
    "last_activation_pushed_ms": {"type": "number", "description": "last activation moved past the earliest asked for [ms]"}
  },
  "required": ["seq", "stamp_ns", "state"]
}"#;

/// JSON Schema of `/log/stats`.
pub const LOG_STATS_JSON_SCHEMA: &str = r#"{
  "title": "weaver.LogStats",
  "type": "object",
  "properties": {
    "file_index": {"type": "integer"},
    "written": {"type": "object", "additionalProperties": {"type": "integer"}},
    "dropped": {"type": "object", "additionalProperties": {"type": "integer"}},
    "flushed": {"type": "object", "additionalProperties": {"type": "integer"}},
    "lost": {"type": "object", "additionalProperties": {"type": "integer"}},
    "abandoned": {"type": "object", "additionalProperties": {"type": "integer"}},
    "lost_io": {"type": "integer"},
    "write_errors": {"type": "integer"},
    "files_lost": {"type": "integer"}
  },
  "required": ["file_index", "written", "dropped"]
}"#;

fn ms(ns: u64) -> f64 {
    ns as f64 * 1e-6
}

#[derive(Serialize)]
struct DecisionJson<'a> {
    batch_seq: u64,
    frame_seq: u64,
    deadline_ns: u64,
    received_ns: u64,
    compute_start_ns: u64,
    compute_end_ns: u64,
    published_ns: u64,
    latency_ms: Option<f64>,
    slack_ms: Option<f64>,
    compute_ms: Option<f64>,
    reason: &'static str,
    reason_code: u32,
    chosen_index: u32,
    late: bool,
    n_candidates: u32,
    evaluated_candidates: u32,
    advantages: &'a [f32],
    chosen_advantage: Option<f32>,
    advantage_margin: Option<f32>,
    denoise_steps: u32,
    horizon_frames: u32,
    stagger_width: u32,
    schedule: &'static str,
    noise_seed: u64,
    #[serde(serialize_with = "decimal_string")]
    noise_seed_str: u64,
    instruction_id: u64,
    trial_id: u64,
    action_alignment: &'static str,
    model_id: &'a str,
    setpoint_samples: u32,
    motion: MotionJson,
}

/// `value` as a JSON string of its decimal digits, written straight into the output (no
/// allocation per decision).
fn decimal_string<S: serde::Serializer>(value: &u64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(value)
}

/// Lower-case hex of `bytes` into `out` (reused buffer).
pub fn hex_into(bytes: &[u8], out: &mut String) {
    use std::fmt::Write;
    out.clear();
    for b in bytes {
        let _ = write!(out, "{b:02x}");
    }
}

#[derive(Serialize)]
struct MotionJson {
    kind: &'static str,
    activation_pushed_ms: f64,
    targets_used: u32,
    targets_dropped: u32,
    segments_replanned: u32,
    validator_retries: u32,
    braked: bool,
    joints_at_rest_sample: u32,
    gripper_at_target: bool,
    position_clamped: u32,
    velocity_clamped: u32,
    acceleration_flagged: u32,
    jerk_flagged: u32,
}

impl MotionJson {
    fn of(m: &MotionRecord) -> Self {
        Self {
            kind: motion_kind::name(m.kind),
            activation_pushed_ms: ms(m.activation_pushed_ns),
            targets_used: m.targets_used,
            targets_dropped: m.targets_dropped,
            segments_replanned: m.segments_replanned,
            validator_retries: m.validator_retries,
            braked: m.braked != 0,
            joints_at_rest_sample: m.joints_at_rest_sample,
            gripper_at_target: m.gripper_at_target != 0,
            position_clamped: m.position_clamped,
            velocity_clamped: m.velocity_clamped,
            acceleration_flagged: m.acceleration_flagged,
            jerk_flagged: m.jerk_flagged,
        }
    }
}

/// Encodes the JSON summary of `record` into `out` (cleared first).
pub fn decision_json(record: &DecisionRecord, hex: &mut String, out: &mut Vec<u8>) {
    hex_into(&record.model_id, hex);
    let advantages = record.advantages();
    let computed = record.compute_end_ns != 0 && record.compute_start_ns != 0;
    let value = DecisionJson {
        batch_seq: record.batch_seq,
        frame_seq: record.frame_seq,
        deadline_ns: record.deadline_ns,
        received_ns: record.received_ns,
        compute_start_ns: record.compute_start_ns,
        compute_end_ns: record.compute_end_ns,
        published_ns: record.published_ns,
        latency_ms: record.latency_ns().map(ms),
        slack_ms: record.slack_ns().map(|s| s as f64 * 1e-6),
        compute_ms: computed.then(|| {
            ms(record
                .compute_end_ns
                .saturating_sub(record.compute_start_ns))
        }),
        reason: record.reason().map_or("unknown", DecisionReason::name),
        reason_code: record.reason,
        chosen_index: record.chosen_index,
        late: record.late != 0,
        n_candidates: record.n_candidates,
        evaluated_candidates: record.evaluated_candidates,
        advantages,
        chosen_advantage: advantages.get(record.chosen_index as usize).copied(),
        advantage_margin: record.advantage_margin(),
        denoise_steps: record.denoise_steps,
        horizon_frames: record.horizon_frames,
        stagger_width: record.stagger_width,
        schedule: schedule::name(record.schedule),
        noise_seed: record.noise_seed,
        noise_seed_str: record.noise_seed,
        instruction_id: record.instruction_id,
        trial_id: record.trial_id,
        action_alignment: super::record::alignment::name(record.action_alignment),
        model_id: hex,
        setpoint_samples: record.trajectory.n_samples,
        motion: MotionJson::of(&record.motion),
    };
    out.clear();
    // Serialising plain numbers and strings into a Vec cannot fail.
    let _ = serde_json::to_writer(&mut *out, &value);
}

#[derive(Serialize)]
struct RobotStateJson<'a> {
    seq: u64,
    stamp_ns: u64,
    q: &'a [f64],
    dq: &'a [f64],
    gripper: f64,
    commanded_gripper: f64,
    plugin_status: u32,
    active_decision_seq: u64,
    last_refused_decision_seq: u64,
    last_refusal_code: u32,
    refusals: u64,
    commanded_q: &'a [f64],
}

/// Encodes `state` as JSON into `out` (cleared first).
pub fn robot_state_json(state: &RobotState, out: &mut Vec<u8>) {
    let value = RobotStateJson {
        seq: state.header.seq,
        stamp_ns: state.header.stamp_ns,
        q: &state.q,
        dq: &state.dq,
        gripper: state.gripper,
        commanded_gripper: state.commanded_gripper,
        plugin_status: state.plugin_status,
        active_decision_seq: state.active_decision_seq,
        last_refused_decision_seq: state.last_refused_decision_seq,
        last_refusal_code: state.last_refusal_code,
        refusals: state.refusals,
        commanded_q: &state.commanded_q,
    };
    out.clear();
    let _ = serde_json::to_writer(&mut *out, &value);
}

#[derive(Serialize)]
struct StatusJson<'a> {
    seq: u64,
    stamp_ns: u64,
    state: &'static str,
    started_ns: u64,
    frames_received: u64,
    frames_rejected: u64,
    batches_received: u64,
    batches_rejected: u64,
    tasks_received: u64,
    robot_states_received: u64,
    robot_states_rejected: u64,
    decisions_published: u64,
    decisions_late: u64,
    late_results: u64,
    log_records_dropped: u64,
    log_state: &'static str,
    decisions_by_reason: std::collections::BTreeMap<&'a str, u64>,
    last_compute_ms: f64,
    last_latency_ms: f64,
    compute_faults: u64,
    decisions_self_refused: u64,
    send_failures: u64,
    receive_errors: u64,
    tasks_rejected: u64,
    batches_missed: u64,
    replans: u64,
    late_activations: u64,
    reserve_publish_ms: f64,
    reserve_wake_ms: f64,
    decisions_unplannable: u64,
    decisions_robot_state_too_old: u64,
    chunks_shortened: u64,
    chunks_braked: u64,
    last_activation_pushed_ms: f64,
}

fn state_name(code: u32) -> &'static str {
    DaemonState::from_u32(code).map_or("unknown", DaemonState::name)
}

fn log_state_name(code: u32) -> &'static str {
    LogState::from_u32(code).map_or("unknown", LogState::name)
}

/// Encodes `status` as JSON into `out` (cleared first).
pub fn status_json(status: &Status, out: &mut Vec<u8>) {
    let value = StatusJson {
        seq: status.header.seq,
        stamp_ns: status.header.stamp_ns,
        state: state_name(status.state),
        started_ns: status.started_ns,
        frames_received: status.frames_received,
        frames_rejected: status.frames_rejected,
        batches_received: status.batches_received,
        batches_rejected: status.batches_rejected,
        tasks_received: status.tasks_received,
        robot_states_received: status.robot_states_received,
        robot_states_rejected: status.robot_states_rejected,
        decisions_published: status.decisions_published,
        decisions_late: status.decisions_late,
        late_results: status.late_results,
        log_records_dropped: status.log_records_dropped,
        log_state: log_state_name(status.log_state),
        decisions_by_reason: DecisionReason::ALL
            .iter()
            .map(|r| (r.name(), status.decisions_by_reason[*r as usize]))
            .collect(),
        last_compute_ms: ms(status.last_compute_ns),
        last_latency_ms: ms(status.last_latency_ns),
        compute_faults: status.compute_faults,
        decisions_self_refused: status.decisions_self_refused,
        send_failures: status.send_failures,
        receive_errors: status.receive_errors,
        tasks_rejected: status.tasks_rejected,
        batches_missed: status.batches_missed,
        replans: status.replans,
        late_activations: status.late_activations,
        reserve_publish_ms: ms(status.reserve_publish_ns),
        reserve_wake_ms: ms(status.reserve_wake_ns),
        decisions_unplannable: status.decisions_unplannable,
        decisions_robot_state_too_old: status.decisions_robot_state_too_old,
        chunks_shortened: status.chunks_shortened,
        chunks_braked: status.chunks_braked,
        last_activation_pushed_ms: ms(status.last_activation_pushed_ns),
    };
    out.clear();
    let _ = serde_json::to_writer(&mut *out, &value);
}
