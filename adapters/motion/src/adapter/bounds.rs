//! The adapter's 1st/99th-percentile normalisation bounds (not stored in the weights file).

use shm_types::limits::ARM_JOINTS;

use super::error::AdapterError;

/// Percentile bounds used to map the adapter's inputs to [−1, 1] and its outputs back.
///
/// Defaults are the reference's hard-coded values (`shared/reference/weaver-inference.md` §7.1);
/// they belong to the released weights, so change them only together with retrained weights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdapterBounds {
    /// `joint_vel_01` `[7]`: 1st percentile of the policy's joint-velocity command.
    pub joint_vel_lo: [f64; ARM_JOINTS],
    /// `joint_vel_99` `[7]`.
    pub joint_vel_hi: [f64; ARM_JOINTS],
    /// `joint_delta_01` `[7]`: 1st percentile of the cumulative joint delta [rad].
    pub joint_delta_lo_rad: [f64; ARM_JOINTS],
    /// `joint_delta_99` `[7]` [rad].
    pub joint_delta_hi_rad: [f64; ARM_JOINTS],
    /// `gripper_pos_01`: 1st percentile of gripper closedness.
    pub gripper_pos_lo: f64,
    /// `gripper_pos_99`.
    pub gripper_pos_hi: f64,
    /// `gripper_delta_01`: 1st percentile of the cumulative closedness delta.
    pub gripper_delta_lo: f64,
    /// `gripper_delta_99`.
    pub gripper_delta_hi: f64,
}

impl Default for AdapterBounds {
    fn default() -> Self {
        Self {
            joint_vel_lo: [
                -0.4077107,
                -0.79047304,
                -0.47850373,
                -0.8666644,
                -0.6729502,
                -0.5602032,
                -0.692411,
            ],
            joint_vel_hi: [
                0.4900636, 0.7259861, 0.45910007, 0.79220384, 0.69864315, 0.648198, 0.810115,
            ],
            joint_delta_lo_rad: [
                -0.2801219,
                -0.397792,
                -0.22935797,
                -0.3351759,
                -0.42025003,
                -0.36825255,
                -0.450706,
            ],
            joint_delta_hi_rad: [
                0.2827909, 0.42184818, 0.33529875, 0.35958457, 0.375613, 0.44463825, 0.4697690,
            ],
            gripper_pos_lo: 0.057269,
            gripper_pos_hi: 0.995595,
            gripper_delta_lo: -0.938326,
            gripper_delta_hi: 0.938326,
        }
    }
}

/// The reference adds this to every range before dividing (`hi − lo + 1e−8`).
pub const RANGE_EPS: f64 = 1e-8;

impl AdapterBounds {
    /// Checks every pair is finite with `lo < hi`.
    pub fn validate(&self) -> Result<(), AdapterError> {
        let pairs: [(&'static str, &[f64], &[f64]); 4] = [
            ("joint_vel", &self.joint_vel_lo, &self.joint_vel_hi),
            (
                "joint_delta",
                &self.joint_delta_lo_rad,
                &self.joint_delta_hi_rad,
            ),
            (
                "gripper_pos",
                &[self.gripper_pos_lo],
                &[self.gripper_pos_hi],
            ),
            (
                "gripper_delta",
                &[self.gripper_delta_lo],
                &[self.gripper_delta_hi],
            ),
        ];
        for (field, lo, hi) in pairs {
            for (index, (l, h)) in lo.iter().zip(hi).enumerate() {
                if !(l.is_finite() && h.is_finite() && l < h) {
                    return Err(AdapterError::InvalidBounds { field, index });
                }
            }
        }
        Ok(())
    }

    /// Maps `x` from [lo, hi] to [−1, 1] the reference way.
    #[inline]
    pub fn to_unit(x: f64, lo: f64, hi: f64) -> f64 {
        2.0 * (x - lo) / (hi - lo + RANGE_EPS) - 1.0
    }

    /// Inverse of [`Self::to_unit`].
    #[inline]
    pub fn from_unit(u: f64, lo: f64, hi: f64) -> f64 {
        (u + 1.0) / 2.0 * (hi - lo + RANGE_EPS) + lo
    }
}
