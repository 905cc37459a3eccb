//! The smoother's value types: configuration, start state, report and error.

use shm_types::limits::{ARM_JOINTS, MAX_SETPOINT_SAMPLES};

use super::guard::GuardReport;
use weaver_limits::limits::PlanningLimits;
use weaver_limits::safety::{RefusalReason, TrajectoryLimits};

/// Parameters of the smoother.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothingConfig {
    /// Robot limits and safety scales.
    pub limits: PlanningLimits,
    /// Setpoint period [ns] (1 kHz control loop: 1 000 000).
    pub period_ns: u64,
    /// Target spacing [ns] (15 Hz policy: 66 666 667).
    pub control_step_ns: u64,
    /// Largest gripper closedness rate [1/s] (full stroke in 0.8 s at 1.25). The gripper channel
    /// is first order (rate-limited, no acceleration limit: libfranka drives the gripper through
    /// its own API) and, like the joints, ends every trajectory at rest.
    pub gripper_max_rate_per_s: f64,
    /// Samples per trajectory, 2 ..= [`MAX_SETPOINT_SAMPLES`].
    pub max_samples: usize,
    /// What every emitted trajectory must pass ([`weaver_limits::safety::validate_trajectory`], the
    /// plugin's check). The planned limits must lie inside it (checked by
    /// [`super::SetpointGenerator::new`]).
    pub validator: TrajectoryLimits,
}

impl Default for SmoothingConfig {
    fn default() -> Self {
        Self {
            limits: PlanningLimits::default(),
            period_ns: 1_000_000,
            control_step_ns: 66_666_667,
            gripper_max_rate_per_s: 1.25,
            max_samples: MAX_SETPOINT_SAMPLES,
            validator: TrajectoryLimits::default(),
        }
    }
}

/// Commanded kinematic state of the arm at one instant (the start of a trajectory).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CommandedState {
    /// `[7]` [rad].
    pub q_rad: [f64; ARM_JOINTS],
    /// `[7]` [rad/s].
    pub dq_rad_s: [f64; ARM_JOINTS],
    /// `[7]` [rad/s²].
    pub ddq_rad_s2: [f64; ARM_JOINTS],
    /// Gripper closedness [0, 1].
    pub gripper: f64,
}

impl CommandedState {
    /// At rest at `q_rad` (e.g. the measured state before the first trajectory).
    pub fn at_rest(q_rad: [f64; ARM_JOINTS], gripper: f64) -> Self {
        Self {
            q_rad,
            gripper,
            ..Self::default()
        }
    }
}

/// Why no trajectory was produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SmoothingError {
    /// A configuration value is unusable (limits inconsistent, scale outside (0, 1], zero period,
    /// `max_samples` outside 2..=1024).
    #[error("smoothing config: {field} invalid")]
    InvalidConfig { field: &'static str },
    /// The start state or a target holds NaN/inf.
    #[error("smoothing input: {field}[{index}] is not finite")]
    NonFiniteInput { field: &'static str, index: usize },
    /// More targets than the capacity.
    #[error("smoothing input: {n_targets} targets exceed capacity {capacity}")]
    TooManyTargets { n_targets: usize, capacity: usize },
    /// Not even a stop from the start state fits in `max_samples` (start far outside the limits).
    #[error("no trajectory from the start state comes to rest within {max_samples} samples")]
    NoFeasibleTrajectory { max_samples: usize },
    /// Every attempt (down to a plain stop) failed the validator: the start state cannot be
    /// brought to rest inside the limits (e.g. moving fast towards a position limit). Nothing is
    /// emitted (`out.n_samples = 0`).
    #[error("no trajectory from the start state passes the validator (last: {} at sample {sample}, joint {joint})", reason.name())]
    Refused {
        reason: RefusalReason,
        sample: usize,
        joint: usize,
    },
}

/// What the smoother did for one trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SmoothingReport {
    /// Samples written (≥ 1).
    pub n_samples: usize,
    /// Targets in the trajectory.
    pub targets_used: usize,
    /// Trailing targets dropped so that the trajectory comes to rest within `max_samples`.
    pub targets_dropped: usize,
    /// Segments re-planned with zero target velocity after the first plan failed.
    pub segments_replanned: usize,
    /// Whether a velocity-interface brake replaced the rest of the targets.
    pub braked: bool,
    /// Sample index at which the joints reached rest (the gripper may still move after it).
    pub joints_at_rest_sample: usize,
    /// Whether the gripper reached its last commanded closedness inside the trajectory. False
    /// when its rate-limited ramp did not fit in `max_samples`: it then stops short of it, at rest
    /// from the sample before the last (a next trajectory continues it).
    pub gripper_at_target: bool,
    /// Limit-guard findings; see [`GuardReport::is_clean`].
    pub guard: GuardReport,
    /// Attempts the validator refused before this one (each retried with fewer targets).
    pub validator_retries: usize,
    /// How far [`crate::planner::SetpointPlanner`] moved the activation past the earliest one
    /// asked for [ns]: onto the previous trajectory's sample grid (under one period), and on to
    /// where that motion can still stop inside the limits. 0 from the generator itself.
    pub activation_pushed_ns: u64,
}
