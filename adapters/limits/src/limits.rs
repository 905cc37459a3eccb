//! Joint limits of the Franka Panda (FER) and the scaled limits the smoother plans with.
//!
//! Source: Franka FCI "Limits for Panda" (`control-parameters-joint-panda.csv`), the same numbers as
//! libfranka `rate_limiting.h`; see `shared/reference/mcap-ruckig.md` §6. These are *necessary*
//! conditions (strict), so we plan well inside them and check every emitted sample against them.

use shm_types::limits::ARM_JOINTS;

/// Per-joint kinematic limits of a 7-joint arm. Arrays are indexed by joint 0..7.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower position limit `[7]` [rad].
    pub q_min_rad: [f64; ARM_JOINTS],
    /// Upper position limit `[7]` [rad].
    pub q_max_rad: [f64; ARM_JOINTS],
    /// Velocity limit (symmetric) `[7]` [rad/s].
    pub dq_max_rad_s: [f64; ARM_JOINTS],
    /// Acceleration limit (symmetric) `[7]` [rad/s²].
    pub ddq_max_rad_s2: [f64; ARM_JOINTS],
    /// Jerk limit (symmetric) `[7]` [rad/s³].
    pub dddq_max_rad_s3: [f64; ARM_JOINTS],
}

impl JointLimits {
    /// The Franka Panda (FER) table. Not valid for a Franka Research 3 (different limits).
    pub const fn franka_panda() -> Self {
        Self {
            q_min_rad: [
                -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
            ],
            q_max_rad: [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
            dq_max_rad_s: [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100],
            ddq_max_rad_s2: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0],
            dddq_max_rad_s3: [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0],
        }
    }

    /// True when every limit is finite, `q_min < q_max` and the derivative limits are positive.
    pub fn is_consistent(&self) -> bool {
        (0..ARM_JOINTS).all(|j| {
            let finite = [
                self.q_min_rad[j],
                self.q_max_rad[j],
                self.dq_max_rad_s[j],
                self.ddq_max_rad_s2[j],
                self.dddq_max_rad_s3[j],
            ]
            .iter()
            .all(|v| v.is_finite());
            finite
                && self.q_min_rad[j] < self.q_max_rad[j]
                && self.dq_max_rad_s[j] > 0.0
                && self.ddq_max_rad_s2[j] > 0.0
                && self.dddq_max_rad_s3[j] > 0.0
        })
    }
}

// The daemon refuses a measured joint velocity beyond MAX_MEASURED_JOINT_VELOCITY_RAD_S: each
// Panda limit lies at most half of it, so a measurement overshooting its limit is never refused.
const _: () = {
    let dq_max = JointLimits::franka_panda().dq_max_rad_s;
    let mut j = 0;
    while j < ARM_JOINTS {
        assert!(2.0 * dq_max[j] <= shm_types::limits::MAX_MEASURED_JOINT_VELOCITY_RAD_S);
        j += 1;
    }
};

/// The hard limits plus the safety scales the smoother plans with.
///
/// Planning inside the hard limits leaves room for tracking error and lost packets (libfranka's own
/// rate limiter subtracts `3 ms · ddq_max` from the velocity limit) and keeps motion gentle: the raw
/// jerk limits (thousands of rad/s³) give harsh motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanningLimits {
    /// The robot's limits; every emitted sample is checked against the *planned* (scaled) limits,
    /// which lie inside these.
    pub hard: JointLimits,
    /// Fraction of `dq_max` used for planning, in (0, 1] (the smoother refuses a configuration that plans beyond
    /// what its validator accepts, `TrajectoryLimits::execution_margin`).
    pub velocity_scale: f64,
    /// Fraction of `ddq_max` used for planning, in (0, 1].
    pub acceleration_scale: f64,
    /// Fraction of `dddq_max` used for planning, in (0, 1].
    pub jerk_scale: f64,
    /// Distance kept from `q_min`/`q_max` for targets and planned positions [rad], ≥ 0.
    pub position_margin_rad: f64,
    /// Distance from `q_min`/`q_max` the limit guard enforces on every emitted sample [rad],
    /// `0 ≤ guard ≤ position margin`. Smaller than the planning margin because Ruckig checks
    /// position limits before stretching a profile to the discrete/minimum duration, which can
    /// overshoot a limit-touching plan by a fraction of a mrad.
    pub guard_margin_rad: f64,
}

impl Default for PlanningLimits {
    /// Franka Panda with 0.9 × velocity, 0.4 × acceleration, 0.05 × jerk, a 0.05 rad planning
    /// margin (the reference notes' practical suggestion; see `mcap-ruckig.md` §6) and a 0.04 rad
    /// guard margin.
    fn default() -> Self {
        Self {
            hard: JointLimits::franka_panda(),
            velocity_scale: 0.9,
            acceleration_scale: 0.4,
            jerk_scale: 0.05,
            position_margin_rad: 0.05,
            guard_margin_rad: 0.04,
        }
    }
}

impl PlanningLimits {
    /// The limits the smoother actually plans with (hard limits scaled, positions shrunk by the
    /// margin). `None` when a scale is outside (0, 1], the margin is negative or the margins leave
    /// an empty position range.
    pub fn planned(&self) -> Option<JointLimits> {
        let scale_ok = |s: f64| s.is_finite() && s > 0.0 && s <= 1.0;
        let valid = self.hard.is_consistent()
            && scale_ok(self.velocity_scale)
            && scale_ok(self.acceleration_scale)
            && scale_ok(self.jerk_scale)
            && self.position_margin_rad.is_finite()
            && self.position_margin_rad >= 0.0
            && self.guard_margin_rad.is_finite()
            && (0.0..=self.position_margin_rad).contains(&self.guard_margin_rad);
        if !valid {
            return None;
        }
        let mut out = self.hard;
        for j in 0..ARM_JOINTS {
            out.q_min_rad[j] += self.position_margin_rad;
            out.q_max_rad[j] -= self.position_margin_rad;
            out.dq_max_rad_s[j] *= self.velocity_scale;
            out.ddq_max_rad_s2[j] *= self.acceleration_scale;
            out.dddq_max_rad_s3[j] *= self.jerk_scale;
        }
        out.is_consistent().then_some(out)
    }

    /// What the limit guard enforces: the planned velocity, acceleration and jerk, and positions
    /// inside the hard limits by the guard margin. `None` when [`Self::planned`] is.
    pub fn guarded(&self) -> Option<JointLimits> {
        let mut out = self.planned()?;
        for j in 0..ARM_JOINTS {
            out.q_min_rad[j] = self.hard.q_min_rad[j] + self.guard_margin_rad;
            out.q_max_rad[j] = self.hard.q_max_rad[j] - self.guard_margin_rad;
        }
        Some(out)
    }
}
