//! `Status`: the daemon's periodic health report.

use iceoryx2::prelude::ZeroCopySend;

use crate::error::ValidationError;
use crate::header::{MessageHeader, MessageKind};
use crate::limits::*;
use crate::wire::{PlainData, WireMessage};

/// Daemon life-cycle state, stored as `u32` in [`Status::state`].
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DaemonState {
    /// Loading weights, creating services.
    Starting = 0,
    /// Serving, but no frame (or no task) yet: batches get fallbacks.
    WaitingForContext = 1,
    /// Serving with context.
    Ready = 2,
    /// Stopping after a signal.
    ShuttingDown = 3,
}

impl DaemonState {
    /// Decodes the wire value.
    pub fn from_u32(value: u32) -> Option<Self> {
        [
            Self::Starting,
            Self::WaitingForContext,
            Self::Ready,
            Self::ShuttingDown,
        ]
        .get(value as usize)
        .copied()
    }

    /// Stable snake-case name (the log's JSON, weaver-status).
    pub fn name(self) -> &'static str {
        match self {
            Self::Starting => "starting",
            Self::WaitingForContext => "waiting_for_context",
            Self::Ready => "ready",
            Self::ShuttingDown => "shutting_down",
        }
    }
}

/// What the decision log is doing, stored as `u32` in [`Status::log_state`]. Anything but
/// `Writing` (or `Off` by configuration) means decisions are not reaching a file now; the records
/// lost meanwhile are counted in [`Status::log_records_dropped`].
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogState {
    /// Logging is not configured (no log directory).
    Off = 0,
    /// A log file is open and records reach it.
    Writing = 1,
    /// No file is open: a write failed, the disk is full, or the file's directory was removed.
    /// The logger tries to open a new file once per flush interval.
    NoFile = 2,
    /// The logger thread failed (panicked): nothing more is written until the daemon restarts.
    Failed = 3,
}

impl LogState {
    /// Decodes the wire value.
    pub fn from_u32(value: u32) -> Option<Self> {
        [Self::Off, Self::Writing, Self::NoFile, Self::Failed]
            .get(value as usize)
            .copied()
    }

    /// Stable snake-case name (the log's JSON, weaver-status).
    pub fn name(self) -> &'static str {
        match self {
            Self::Off => "off",
            Self::Writing => "writing",
            Self::NoFile => "no_file",
            Self::Failed => "failed",
        }
    }
}

/// Counters since start; published about once per second and on state changes.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("weaver.Status.v5")]
pub struct Status {
    /// Kind [`MessageKind::Status`].
    pub header: MessageHeader,
    /// [`DaemonState`] as `u32`.
    pub state: u32,
    /// [`LogState`] as `u32` (v4; explicit padding, always 0 = `Off`, before).
    pub log_state: u32,
    /// Daemon start time [ns].
    pub started_ns: u64,
    /// Frames taken from shared memory.
    pub frames_received: u64,
    /// Frames rejected by validation.
    pub frames_rejected: u64,
    /// Batches taken from shared memory.
    pub batches_received: u64,
    /// Batches rejected by validation (each got a fallback decision).
    pub batches_rejected: u64,
    /// Task embeddings accepted.
    pub tasks_received: u64,
    /// Robot states accepted.
    pub robot_states_received: u64,
    /// Robot states refused by validation (implausible, replayed, stale or future-stamped).
    pub robot_states_rejected: u64,
    /// Decisions published.
    pub decisions_published: u64,
    /// Decisions published after the deadline of a batch received at least the margin before
    /// it (should stay 0; answers to batches already past their deadline or closer to it than the
    /// margin on arrival, replays and malformed ones are counted by their rejection, not here).
    pub decisions_late: u64,
    /// Compute results that arrived after the fallback was sent (discarded).
    pub late_results: u64,
    /// Records the logger lost (all kinds: decisions, frames, tasks, robot states, statuses):
    /// refused by a full queue, or lost to an I/O failure (not written, or written into a file
    /// abandoned after a write error before a flush confirmed them). 0 with logging off.
    pub log_records_dropped: u64,
    /// Decisions per [`crate::DecisionReason`] `[REASON_COUNT]`.
    pub decisions_by_reason: [u64; REASON_COUNT],
    /// Compute time of the last full decision [ns].
    pub last_compute_ns: u64,
    /// Receive-to-publish latency of the last decision [ns].
    pub last_latency_ns: u64,
    /// Panics caught on the compute thread (each batch got `fallback_compute_fault`). After
    /// a few in a row the daemon exits non-zero so its supervisor restarts it.
    pub compute_faults: u64,
    /// When the last compute fault was caught [ns] (0: never).
    pub last_fault_ns: u64,
    /// Decisions the daemon built but refused to publish because their trajectory failed the
    /// plugin's validation (replaced by a hold, reason `fallback_compute_fault`).
    pub decisions_self_refused: u64,
    /// Decisions or status messages that could not be loaned or sent.
    pub send_failures: u64,
    /// Receive errors on the input subscribers (the sample was lost).
    pub receive_errors: u64,
    /// Task embeddings refused by validation (the previous task stays in use). v4.
    pub tasks_rejected: u64,
    /// Batch sequence numbers skipped on a publisher port: batches lost in the daemon's
    /// subscriber buffer (it fell that far behind) or never sent. None of them was answered.
    /// v4.
    pub batches_missed: u64,
    /// Times the next decision was planned at rest from the robot state (the joints and gripper
    /// the plugin commands, `RobotState.commanded_q`) instead of chained:
    /// the plugin executes nothing of the daemon's (it refused the last trajectory and does not
    /// execute, hold or await the one before it, or it holds a measured position latched
    /// without a trajectory, `NoTrajectory`, once the last should be active). A trajectory that
    /// ran out is no re-plan (the plugin holds its last sample, which the next one continues),
    /// nor is a refusal whose successor continues the trajectory the plugin executes. v4.
    pub replans: u64,
    /// Decisions published less than one loop tick before their trajectory's activation: the
    /// plugin refuses those as late. Should stay 0; the activation lead grows with the measured
    /// publication cost. v4.
    pub late_activations: u64,
    /// The deadline reserve now: its publication part (the measured build-and-send time × the
    /// safety factor) [ns]. Every fallback is planned this much before `deadline − margin`. v4.
    pub reserve_publish_ns: u64,
    /// The deadline reserve now: its wake part (how late the I/O thread woke for a deadline ×
    /// the safety factor, halving every 5 s) [ns]. v4.
    pub reserve_wake_ns: u64,
    /// Model choices whose trajectory could not be planned (the smoother refused every attempt
    /// from the start state, or kept none of the chunk's targets): published as a hold with
    /// reason `fallback_unplannable`, candidate 0, and no WM actions in the history. v4.
    pub decisions_unplannable: u64,
    /// Decisions built while the newest robot state was older than the daemon's
    /// `max_robot_state_age` (the control loop stopped publishing, or its stream broke): they
    /// carry no setpoints, and a batch that would have been planned is answered
    /// `fallback_no_context`. Nothing is planned from a state that old, nor from a frame's. v4.
    pub decisions_robot_state_too_old: u64,
    /// Published chunks the setpoint planner shortened: it dropped trailing targets so that the
    /// trajectory comes to rest within its samples (the arm executes less of the chosen chunk
    /// than the policy proposed). v5.
    pub chunks_shortened: u64,
    /// Published chunks whose rest a velocity-interface brake replaced. v5.
    pub chunks_braked: u64,
    /// How far the last published trajectory's activation was moved past the earliest one asked
    /// for [ns]: onto the plugin's sample grid, and on to where the running motion can still
    /// stop inside the limits. v5.
    pub last_activation_pushed_ns: u64,
}

crate::assert_layout!(Status, size = 376, align = 8);
// SAFETY: only fixed-width numbers and arrays of them, no padding (layout asserted above).
unsafe impl PlainData for Status {}
// SAFETY: as above; the layout tests check it against the C header.
unsafe impl WireMessage for Status {}

impl Status {
    /// Intrinsic checks: header, state and log state values.
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.header.validate(MessageKind::Status)?;
        if DaemonState::from_u32(self.state).is_none() {
            return Err(ValidationError::UnknownEnumValue {
                field: "state",
                value: self.state,
            });
        }
        if LogState::from_u32(self.log_state).is_none() {
            return Err(ValidationError::UnknownEnumValue {
                field: "log_state",
                value: self.log_state,
            });
        }
        Ok(())
    }
}
