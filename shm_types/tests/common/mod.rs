//! The Rust side of the layout tests: every field of every wire struct with its offset and size
//! from `core::mem::offset_of!`, plus the constants a C or Python peer must agree on.
//!
//! The field lists are written out by hand (Rust has no field reflection), so
//! [`check_complete`] proves each list covers its struct exactly: fields contiguous from offset 0
//! to `size_of` — a field added to a struct without being listed here fails that check.

#![allow(dead_code)] // each test binary uses a different part of this module

use std::path::PathBuf;

use iceoryx2::prelude::ZeroCopySend;
use shm_types::decision::SetpointTrajectory;
use shm_types::limits::*;
use shm_types::services::{
    EVENT_MAX_LISTENERS, EVENT_MAX_NODES, EVENT_MAX_NOTIFIERS, EVENT_NOTIFIER_DEAD,
    EVENT_SAMPLE_READY,
};
use shm_types::*;

/// One field: name as in the Rust definition, byte offset and byte size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldLayout {
    pub name: &'static str,
    pub offset: usize,
    pub size: usize,
}

/// One struct as Rust lays it out.
#[derive(Debug, Clone)]
pub struct StructLayout {
    pub name: &'static str,
    pub size: usize,
    pub align: usize,
    /// The iceoryx2 type name (`ZeroCopySend::type_name`).
    pub type_name: &'static str,
    pub fields: Vec<FieldLayout>,
}

/// Size of the field a never-called projection points at.
fn field_size<T, F>(_projection: fn(*const T) -> *const F) -> usize {
    core::mem::size_of::<F>()
}

macro_rules! layout {
    ($ty:ident { $($field:ident),* $(,)? }) => {
        StructLayout {
            name: stringify!($ty),
            size: core::mem::size_of::<$ty>(),
            align: core::mem::align_of::<$ty>(),
            // SAFETY: type_name only returns a static string.
            type_name: unsafe { <$ty as ZeroCopySend>::type_name() },
            fields: vec![$(FieldLayout {
                name: stringify!($field),
                offset: core::mem::offset_of!($ty, $field),
                // SAFETY: the projection is only used for its type, never called.
                size: field_size::<$ty, _>(|p| unsafe { core::ptr::addr_of!((*p).$field) }),
            }),*],
        }
    };
}

/// Every wire struct, nested ones (`MessageHeader`, `SetpointTrajectory`) included.
pub fn rust_layouts() -> Vec<StructLayout> {
    vec![
        layout!(MessageHeader {
            magic,
            schema_version,
            kind,
            seq,
            stamp_ns
        }),
        layout!(LatentFrame {
            header,
            trial_id,
            n_views,
            tokens_per_view,
            features_per_token,
            _pad0,
            state,
            latents
        }),
        layout!(TaskEmbedding {
            header,
            instruction_id,
            text_len,
            embedding_len,
            text,
            embedding
        }),
        layout!(CandidateBatch {
            header,
            frame_seq,
            deadline_ns,
            instruction_id,
            n_candidates,
            n_steps,
            chunks
        }),
        layout!(RobotState {
            header,
            q,
            dq,
            gripper,
            commanded_gripper,
            plugin_status,
            last_refusal_code,
            active_decision_seq,
            last_refused_decision_seq,
            refusals,
            commanded_q
        }),
        layout!(SetpointTrajectory {
            activation_ns,
            period_ns,
            n_samples,
            _pad0,
            positions,
            velocities
        }),
        layout!(PlanDecision {
            header,
            batch_seq,
            frame_seq,
            deadline_ns,
            received_ns,
            compute_start_ns,
            compute_end_ns,
            published_ns,
            noise_seed,
            chosen_index,
            reason,
            n_candidates,
            evaluated_candidates,
            denoise_steps,
            horizon_frames,
            model_id,
            advantages,
            trajectory
        }),
        layout!(Status {
            header,
            state,
            log_state,
            started_ns,
            frames_received,
            frames_rejected,
            batches_received,
            batches_rejected,
            tasks_received,
            robot_states_received,
            robot_states_rejected,
            decisions_published,
            decisions_late,
            late_results,
            log_records_dropped,
            decisions_by_reason,
            last_compute_ns,
            last_latency_ns,
            compute_faults,
            last_fault_ns,
            decisions_self_refused,
            send_failures,
            receive_errors,
            tasks_rejected,
            batches_missed,
            replans,
            late_activations,
            reserve_publish_ns,
            reserve_wake_ns,
            decisions_unplannable,
            decisions_robot_state_too_old,
            chunks_shortened,
            chunks_braked,
            last_activation_pushed_ns
        }),
    ]
}

/// Constants whose values are part of the contract, by their C/Python name.
pub fn rust_constants() -> Vec<(&'static str, u64)> {
    let mut constants = vec![
        ("MAGIC", MAGIC as u64),
        ("SCHEMA_VERSION", SCHEMA_VERSION as u64),
        ("MAX_VIEWS", MAX_VIEWS as u64),
        (
            "MAX_LATENT_ELEMENTS_PER_VIEW",
            MAX_LATENT_ELEMENTS_PER_VIEW as u64,
        ),
        ("MAX_TOKENS_PER_VIEW", MAX_TOKENS_PER_VIEW as u64),
        ("MAX_FEATURES_PER_TOKEN", MAX_FEATURES_PER_TOKEN as u64),
        ("STATE_DIM", STATE_DIM as u64),
        ("ARM_JOINTS", ARM_JOINTS as u64),
        ("ACTION_DIM", ACTION_DIM as u64),
        ("MAX_CANDIDATES", MAX_CANDIDATES as u64),
        ("MAX_CHUNK_STEPS", MAX_CHUNK_STEPS as u64),
        ("MAX_TASK_TEXT_BYTES", MAX_TASK_TEXT_BYTES as u64),
        ("MAX_TASK_EMBEDDING", MAX_TASK_EMBEDDING as u64),
        ("SETPOINT_CHANNELS", SETPOINT_CHANNELS as u64),
        ("MAX_SETPOINT_SAMPLES", MAX_SETPOINT_SAMPLES as u64),
        ("REASON_COUNT", REASON_COUNT as u64),
        ("MODEL_ID_BYTES", MODEL_ID_BYTES as u64),
        ("PLUGIN_STATUS_CODES", PLUGIN_STATUS_CODES as u64),
        ("REFUSAL_CODES", REFUSAL_CODES as u64),
        ("MAX_LATENT_ELEMENTS", MAX_LATENT_ELEMENTS as u64),
        ("MAX_CHUNK_ELEMENTS", MAX_CHUNK_ELEMENTS as u64),
        ("MAX_SETPOINT_ELEMENTS", MAX_SETPOINT_ELEMENTS as u64),
        ("EVENT_SAMPLE_READY", EVENT_SAMPLE_READY as u64),
        ("EVENT_NOTIFIER_DEAD", EVENT_NOTIFIER_DEAD as u64),
        ("MAX_STAMP_AHEAD_NS", MAX_STAMP_AHEAD_NS),
        ("EVENT_MAX_NOTIFIERS", EVENT_MAX_NOTIFIERS as u64),
        ("EVENT_MAX_LISTENERS", EVENT_MAX_LISTENERS as u64),
        ("EVENT_MAX_NODES", EVENT_MAX_NODES as u64),
    ];
    for kind in [
        MessageKind::LatentFrame,
        MessageKind::TaskEmbedding,
        MessageKind::CandidateBatch,
        MessageKind::RobotState,
        MessageKind::PlanDecision,
        MessageKind::Status,
    ] {
        constants.push((message_kind_name(kind), kind as u64));
    }
    for reason in DecisionReason::ALL {
        constants.push((decision_reason_name(reason), reason as u64));
    }
    for state in [
        DaemonState::Starting,
        DaemonState::WaitingForContext,
        DaemonState::Ready,
        DaemonState::ShuttingDown,
    ] {
        constants.push((daemon_state_name(state), state as u64));
    }
    for state in [
        LogState::Off,
        LogState::Writing,
        LogState::NoFile,
        LogState::Failed,
    ] {
        constants.push((log_state_name(state), state as u64));
    }
    constants
}

/// C name of a `MessageKind` enumerator (cbindgen prefixes the enum name).
pub fn message_kind_name(kind: MessageKind) -> &'static str {
    match kind {
        MessageKind::LatentFrame => "MessageKind_LatentFrame",
        MessageKind::TaskEmbedding => "MessageKind_TaskEmbedding",
        MessageKind::CandidateBatch => "MessageKind_CandidateBatch",
        MessageKind::RobotState => "MessageKind_RobotState",
        MessageKind::PlanDecision => "MessageKind_PlanDecision",
        MessageKind::Status => "MessageKind_Status",
    }
}

/// C name of a `DecisionReason` enumerator.
pub fn decision_reason_name(reason: DecisionReason) -> &'static str {
    match reason {
        DecisionReason::Best => "DecisionReason_Best",
        DecisionReason::FallbackDeadline => "DecisionReason_FallbackDeadline",
        DecisionReason::FallbackInvalidInput => "DecisionReason_FallbackInvalidInput",
        DecisionReason::FallbackNoContext => "DecisionReason_FallbackNoContext",
        DecisionReason::FallbackLowAdvantage => "DecisionReason_FallbackLowAdvantage",
        DecisionReason::FallbackNoTask => "DecisionReason_FallbackNoTask",
        DecisionReason::FallbackModelError => "DecisionReason_FallbackModelError",
        DecisionReason::BestDegraded => "DecisionReason_BestDegraded",
        DecisionReason::FallbackNonFinite => "DecisionReason_FallbackNonFinite",
        DecisionReason::FallbackReplayedBatch => "DecisionReason_FallbackReplayedBatch",
        DecisionReason::FallbackComputeFault => "DecisionReason_FallbackComputeFault",
        DecisionReason::FallbackShutdown => "DecisionReason_FallbackShutdown",
        DecisionReason::FallbackUnplannable => "DecisionReason_FallbackUnplannable",
    }
}

/// C name of a `LogState` enumerator.
pub fn log_state_name(state: LogState) -> &'static str {
    match state {
        LogState::Off => "LogState_Off",
        LogState::Writing => "LogState_Writing",
        LogState::NoFile => "LogState_NoFile",
        LogState::Failed => "LogState_Failed",
    }
}

/// C name of a `DaemonState` enumerator.
pub fn daemon_state_name(state: DaemonState) -> &'static str {
    match state {
        DaemonState::Starting => "DaemonState_Starting",
        DaemonState::WaitingForContext => "DaemonState_WaitingForContext",
        DaemonState::Ready => "DaemonState_Ready",
        DaemonState::ShuttingDown => "DaemonState_ShuttingDown",
    }
}

/// Panics unless `layout.fields` tile the struct: contiguous from 0 to `size` (no padding, no
/// field missing from the list).
pub fn check_complete(layout: &StructLayout) {
    let mut fields = layout.fields.clone();
    fields.sort_by_key(|f| f.offset);
    let mut end = 0;
    for f in &fields {
        assert_eq!(
            f.offset, end,
            "{}.{}: expected at offset {end} (padding, or a field missing from the list)",
            layout.name, f.name
        );
        end = f.offset + f.size;
    }
    assert_eq!(
        end, layout.size,
        "{}: listed fields end at {end}, struct is {}",
        layout.name, layout.size
    );
}

/// Compares one peer's view of a struct with Rust's, field by field, by name.
pub fn compare_struct(
    peer: &str,
    rust: &StructLayout,
    size: usize,
    align: usize,
    fields: &[FieldLayout],
) {
    assert_eq!(
        size, rust.size,
        "{peer} sizeof({}) differs from Rust",
        rust.name
    );
    assert_eq!(
        align, rust.align,
        "{peer} alignment of {} differs from Rust",
        rust.name
    );
    for f in &rust.fields {
        let other = fields
            .iter()
            .find(|o| o.name == f.name)
            .unwrap_or_else(|| panic!("{peer}: {}.{} missing", rust.name, f.name));
        assert_eq!(
            other.offset, f.offset,
            "{peer}: offset of {}.{}",
            rust.name, f.name
        );
        assert_eq!(
            other.size, f.size,
            "{peer}: size of {}.{}",
            rust.name, f.name
        );
    }
    for o in fields {
        assert!(
            rust.fields.iter().any(|f| f.name == o.name),
            "{peer}: {}.{} does not exist in Rust",
            rust.name,
            o.name
        );
    }
}

/// The workspace root (`shm_types/..`).
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The test venv's Python (with the pinned `iceoryx2` wheel): `$WEAVER_PYTHON`, else
/// `target/weaver-venv/bin/python` that `tools/test.sh` creates. Panics with instructions if
/// neither exists: the Python tests must not pass silently without Python.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("WEAVER_PYTHON") {
        let p = PathBuf::from(p);
        assert!(
            p.exists(),
            "WEAVER_PYTHON={} does not exist; run tools/test.sh",
            p.display()
        );
        return p;
    }
    let venv = workspace_root().join("target/weaver-venv/bin/python");
    assert!(
        venv.exists(),
        "no Python test environment: {} is missing and WEAVER_PYTHON is unset. \
         Run the test suite with `tools/test.sh` (it creates the venv with iceoryx2==0.10.0), \
         or set WEAVER_PYTHON to a Python that has the packages of tools/python/requirements.txt",
        venv.display()
    );
    venv
}

/// `tools/python/<file>`.
pub fn python_tool(file: &str) -> PathBuf {
    workspace_root().join("tools/python").join(file)
}
