//! `RobotState`: the measured joint state, published by the control-loop plugin.

use iceoryx2::prelude::ZeroCopySend;

use crate::error::{check_finite_f64, ValidationError};
use crate::header::{MessageHeader, MessageKind};
use crate::limits::*;
use crate::wire::WireMessage;

/// Measured state of the arm.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("weaver.RobotState.v1")]
pub struct RobotState {
    /// Kind [`MessageKind::RobotState`]; `stamp_ns` = measurement time [ns].
    pub header: MessageHeader,
    /// Measured joint positions `[7]` [rad].
    pub q: [f64; ARM_JOINTS],
    /// Measured joint velocities `[7]` [rad/s].
    pub dq: [f64; ARM_JOINTS],
    /// Gripper closedness [0 = open, 1 = closed].
    pub gripper: f64,
    /// Control-plugin status code (`adapters::plugin::PluginStatus` as `u32`).
    pub plugin_status: u32,
    /// Explicit padding, zero.
    pub _pad0: u32,
}

crate::assert_layout!(RobotState, size = 152, align = 8);
// SAFETY: only fixed-width numbers and arrays of them, no padding (layout asserted above).
unsafe impl WireMessage for RobotState {}

impl RobotState {
    /// Intrinsic checks: header and finite values.
    pub fn validate(&self) -> Result<(), ValidationError> {
        self.header.validate(MessageKind::RobotState)?;
        check_finite_f64("q", &self.q)?;
        check_finite_f64("dq", &self.dq)?;
        check_finite_f64("gripper", &[self.gripper])
    }
}
