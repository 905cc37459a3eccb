//! `RobotState`: the measured joint state, published by the control-loop plugin, with what the
//! plugin commands, what it is executing and what it last refused (so the daemon re-plans from
//! the plugin's command instead of chaining onto a trajectory that never ran).

use iceoryx2::prelude::ZeroCopySend;

use crate::error::{check_finite_f64, ValidationError};
use crate::header::{MessageHeader, MessageKind};
use crate::limits::*;
use crate::wire::{PlainData, WireMessage};

/// Measured state of the arm.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("weaver.RobotState.v4")]
pub struct RobotState {
    /// Kind [`MessageKind::RobotState`]; `stamp_ns` = measurement time [ns], later than the last
    /// state the daemon accepted and at most `MAX_STAMP_AHEAD_NS` (1 ms) ahead of its clock;
    /// `seq` rises per publisher port.
    pub header: MessageHeader,
    /// Measured joint positions `[7]` [rad].
    pub q: [f64; ARM_JOINTS],
    /// Measured joint velocities `[7]` [rad/s], each within ±[`MAX_MEASURED_JOINT_VELOCITY_RAD_S`].
    pub dq: [f64; ARM_JOINTS],
    /// Measured gripper closedness [0 = open, 1 = closed].
    pub gripper: f64,
    /// Gripper closedness the plugin commands now [0 = open, 1 = closed]: where the next
    /// trajectory's gripper must start. It differs from `gripper` whenever the gripper cannot
    /// follow its command (an object in the grasp stops it short), and planning from the measured
    /// value would step the command, opening the grasp, which the plugin refuses. A publisher
    /// without its own command (a simulator that tracks exactly) reports `gripper`.
    pub commanded_gripper: f64,
    /// Control-plugin status code (`adapters::PluginStatus` as `u32`; in C the
    /// `WEAVER_PLUGIN_*` codes of `weaver_plugin.h`), below [`PLUGIN_STATUS_CODES`].
    pub plugin_status: u32,
    /// Reason of the most recent refusal (`weaver_limits::safety::RefusalReason` as `u32`; 0 = none
    /// since the plugin opened), below [`REFUSAL_CODES`].
    pub last_refusal_code: u32,
    /// `header.seq` of the decision whose trajectory the plugin is executing; 0 while it holds
    /// (nothing received yet, or the last trajectory ran out).
    pub active_decision_seq: u64,
    /// `header.seq` of the most recently refused decision (0 = none).
    pub last_refused_decision_seq: u64,
    /// Decisions refused since the plugin opened (every reason).
    pub refusals: u64,
    /// Joint positions the loop commanded at its latest setpoint, or the hold it will command
    /// (latched from a report, when no setpoint was given since it opened or restarted) `[7]`
    /// [rad]: what the next trajectory joins when the plugin executes nothing of ours, so the
    /// daemon plans from it at rest. It differs from `q` by the arm's tracking error (a payload,
    /// a contact), which may exceed the plugin's join offset for good. NaN only while the plugin
    /// has nothing to command ([`PLUGIN_STATUS_NO_STATE`]); finite and within
    /// [`MAX_MEASURED_JOINT_RAD`] otherwise. A publisher without its own command (a simulator
    /// that tracks exactly) reports `q`.
    pub commanded_q: [f64; ARM_JOINTS],
}

crate::assert_layout!(RobotState, size = 240, align = 8);
// SAFETY: only fixed-width numbers and arrays of them, no padding (layout asserted above).
unsafe impl PlainData for RobotState {}
// SAFETY: as above; the layout tests check it against the C header.
unsafe impl WireMessage for RobotState {}

impl RobotState {
    /// Intrinsic checks: header, finite values, measured velocities of a plausible magnitude, and
    /// status and refusal codes that have a meaning (an unknown one would be written raw into the
    /// log and the re-plan message).
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.header.validate(MessageKind::RobotState)?;
        for (field, value, codes) in [
            ("plugin_status", self.plugin_status, PLUGIN_STATUS_CODES),
            ("last_refusal_code", self.last_refusal_code, REFUSAL_CODES),
        ] {
            if value >= codes {
                return Err(ValidationError::UnknownEnumValue { field, value });
            }
        }
        check_finite_f64("q", &self.q)?;
        check_finite_f64("dq", &self.dq)?;
        if let Some(index) = self
            .dq
            .iter()
            .position(|v| v.abs() > MAX_MEASURED_JOINT_VELOCITY_RAD_S)
        {
            return Err(ValidationError::OutOfRange { field: "dq", index });
        }
        check_finite_f64("gripper", &[self.gripper])?;
        check_finite_f64("commanded_gripper", &[self.commanded_gripper])?;
        self.check_commanded_q_finite()
    }

    /// `commanded_q` is finite, or NaN (never ±inf) while the plugin has nothing to command.
    fn check_commanded_q_finite(&self) -> Result<(), ValidationError> {
        if self.plugin_status != PLUGIN_STATUS_NO_STATE {
            return check_finite_f64("commanded_q", &self.commanded_q);
        }
        match self.commanded_q.iter().position(|v| v.is_infinite()) {
            Some(index) => Err(ValidationError::NonFinite {
                field: "commanded_q",
                index,
            }),
            None => Ok(()),
        }
    }

    /// What the plugin commands `[7]` [rad], `None` while it has nothing to command
    /// ([`PLUGIN_STATUS_NO_STATE`]). Only meaningful for a validated state.
    pub fn commanded_joints(&self) -> Option<&[f64; ARM_JOINTS]> {
        (self.plugin_status != PLUGIN_STATUS_NO_STATE).then_some(&self.commanded_q)
    }
}
