//! The one trajectory validator: what the control-loop plugin checks before a trajectory may
//! become active, and what the daemon checks on its own output before publishing it.
//!
//! A trajectory is executable when the position sequence the loop will command — the joined
//! motion's last positions, then the trajectory's samples with any small start offset blended out
//! ([`executed_position`]), then its last sample held — stays inside the limits at every sample:
//! positions inside the joint range minus a margin, and the first, second and third backward
//! finite differences (velocity, acceleration, jerk on the sample grid) inside the Franka Panda
//! limits less [`TrajectoryLimits::execution_margin`] (2 %: room for the plugin's execution on the
//! robot's grid, whose time base runs up to 1000 ppm off the period to follow the host's clock).
//! The tolerance on the finite differences is [`TrajectoryLimits::fd_tolerance`] (relative,
//! default 1e-6): round-off of differencing doubles only, never a physical allowance.
//!
//! The check is split so that the plugin can run the expensive part off the real-time thread:
//! [`validate_shape`] (everything intrinsic: period, counts, positions, finite differences inside
//! the trajectory, ending at rest) and [`validate_join`] (the first samples against the state it
//! joins, over the blend window only, and the gripper's step from the commanded gripper).
//! [`validate_trajectory`] is both. What a trajectory joins and how it is executed from there is
//! [`crate::join`] (re-exported here). Pure functions: no
//! allocation, no I/O, no plugin types.

use shm_types::limits::ARM_JOINTS;
use shm_types::SetpointTrajectory;

// The join types live in their own module; re-exported here, where every caller finds them.
pub use crate::join::{
    executed_len, executed_position, join_offset, joins_on_grid, BlendRates, JoinState, StartBlend,
};
use crate::limits::JointLimits;

/// Share of each joint velocity, acceleration and jerk limit the validator keeps free
/// ([`TrajectoryLimits::execution_margin`]): the plugin executes a trajectory on its own time
/// base, which runs up to 1000 ppm faster than the robot's ticks to follow a drifting host clock
/// (on the robot's grid: velocity × 1.001, acceleration × 1.001², jerk × 1.001³), and whose
/// phase correction adds up to about 1 % of the jerk limit at top speed (≈ 0.1 % measured). A
/// trajectory at a limit would leave it on the robot's grid; the daemon plans far inside
/// (0.9 × velocity, 0.4 × acceleration, 0.05 × jerk).
pub const EXECUTION_MARGIN: f64 = 0.02;

/// Why a trajectory (or the decision carrying it) was refused. The `u32` value is stable: it is
/// `RobotState::last_refusal_code` on the wire and indexes the plugin's per-reason counters.
/// Code 0 is reserved for "no refusal".
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RefusalReason {
    /// The decision failed its own message checks (header, counts, non-finite values).
    InvalidMessage = 1,
    /// The trajectory carries no samples ([`validate_shape`]). The plugin never refuses a valid
    /// decision for this: one without samples is the daemon's deliberate "no setpoints" (a
    /// replayed batch), a no-op for the motion.
    Empty = 2,
    /// `period_ns` outside [`TrajectoryLimits::period_min_ns`] ..= `period_max_ns`.
    PeriodOutOfRange = 3,
    /// A joint position outside the limits minus the margin, or the gripper outside [0, 1].
    PositionOutsideLimits = 4,
    /// A finite-difference velocity (or a carried velocity) beyond `dq_max`; on channel 7 the
    /// gripper's rate beyond [`TrajectoryLimits::gripper_rate_max_per_s`] (carried, between
    /// samples, or stepped from the commanded gripper at the switch).
    Velocity = 5,
    /// A finite-difference acceleration beyond `ddq_max`.
    Acceleration = 6,
    /// A finite-difference jerk beyond `dddq_max`.
    Jerk = 7,
    /// Sample 0 is farther than [`TrajectoryLimits::max_join_offset_rad`] from the joined state.
    NotAtJoinState = 8,
    /// The last sample is not at rest (a joint or the gripper): holding it would stop it dead.
    EndsMoving = 9,
    /// Switching onto a moving trajectory off its sample grid (or with another period, or
    /// before its activation: the plugin activated it in the same tick).
    OffGrid = 10,
    /// The activation had already passed when the trajectory reached the loop, or the loop would
    /// start it more than one period past its activation (its first tick after a gap: a
    /// restart, a stall). A late delivery is never joined mid-motion.
    Late = 11,
    /// The activation lies further ahead than the plugin accepts.
    TooEarly = 12,
    /// A repeated or older decision sequence (duplicate or replayed delivery).
    StaleSequence = 13,
    /// No measured state reported yet: nothing to join.
    NoMeasuredState = 14,
}

// The daemon refuses a `RobotState.last_refusal_code` at or above shm_types' count of codes.
const _: () = assert!(RefusalReason::CODES == shm_types::limits::REFUSAL_CODES as usize);

impl RefusalReason {
    /// Number of codes including the reserved 0 (sizes per-reason counter arrays).
    pub const CODES: usize = 15;

    /// Every reason, in code order.
    pub const ALL: [RefusalReason; Self::CODES - 1] = [
        Self::InvalidMessage,
        Self::Empty,
        Self::PeriodOutOfRange,
        Self::PositionOutsideLimits,
        Self::Velocity,
        Self::Acceleration,
        Self::Jerk,
        Self::NotAtJoinState,
        Self::EndsMoving,
        Self::OffGrid,
        Self::Late,
        Self::TooEarly,
        Self::StaleSequence,
        Self::NoMeasuredState,
    ];

    /// The stable wire code.
    pub fn code(self) -> u32 {
        self as u32
    }

    /// Decodes a wire code (`None` for 0 and unknown values).
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.get((code as usize).checked_sub(1)?).copied()
    }

    /// Stable snake-case name for logs and reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::InvalidMessage => "invalid_message",
            Self::Empty => "empty",
            Self::PeriodOutOfRange => "period_out_of_range",
            Self::PositionOutsideLimits => "position_outside_limits",
            Self::Velocity => "velocity",
            Self::Acceleration => "acceleration",
            Self::Jerk => "jerk",
            Self::NotAtJoinState => "not_at_join_state",
            Self::EndsMoving => "ends_moving",
            Self::OffGrid => "off_grid",
            Self::Late => "late",
            Self::TooEarly => "too_early",
            Self::StaleSequence => "stale_sequence",
            Self::NoMeasuredState => "no_measured_state",
        }
    }
}

/// A refusal with where it was found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryRefusal {
    pub reason: RefusalReason,
    /// Sample index of the executed sequence (0 = first sample; samples past the end are the
    /// held last sample); 0 where not applicable.
    pub sample: usize,
    /// Channel 0..7 (7 = gripper); 0 where not applicable.
    pub joint: usize,
    /// The offending value [rad, rad/s, rad/s², rad/s³, ns] (0 where not applicable).
    pub value: f64,
}

impl TrajectoryRefusal {
    /// A refusal without location (message-level reasons).
    pub fn new(reason: RefusalReason) -> Self {
        Self {
            reason,
            sample: 0,
            joint: 0,
            value: 0.0,
        }
    }

    fn at(reason: RefusalReason, sample: usize, joint: usize, value: f64) -> Self {
        Self {
            reason,
            sample,
            joint,
            value,
        }
    }
}

/// What an executable trajectory must satisfy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryLimits {
    /// The robot's hard limits (Franka Panda by default); finite differences are checked against
    /// these, scaled by `1 + fd_tolerance`.
    pub joints: JointLimits,
    /// Positions must stay this far inside `q_min`/`q_max` [rad] (default 0.03; the smoother
    /// guards 0.04).
    pub position_margin_rad: f64,
    /// Relative tolerance on velocity, acceleration and jerk finite differences (default 1e-6:
    /// round-off of differencing doubles, not a physical allowance).
    pub fd_tolerance: f64,
    /// Share of each joint velocity, acceleration and jerk limit kept free for the execution on
    /// the robot's grid ([`EXECUTION_MARGIN`] by default; in [0, 1)): samples are checked against
    /// `limit × (1 − execution_margin) × (1 + fd_tolerance)`.
    pub execution_margin: f64,
    /// Shortest accepted `period_ns` (default 1 ms, the daemon's).
    pub period_min_ns: u64,
    /// Longest accepted `period_ns` (default 1 ms). The finite differences are checked on the
    /// trajectory's own grid, which is the loop's only when the loop runs at this period.
    pub period_max_ns: u64,
    /// Largest distance of sample 0 from the joined position [rad] (default 2e-3: a daemon
    /// planning from the measured position of an arm holding still). The offset is blended out.
    pub max_join_offset_rad: f64,
    /// Largest carried joint velocity of the last sample [rad/s] (default 1e-6); also the largest
    /// gripper rate there [1/s], carried and as the last finite difference.
    pub rest_velocity_rad_s: f64,
    /// Samples over which a start offset is blended out (default 200 = 0.2 s at 1 kHz: a 2 mrad
    /// offset then adds ≤ 0.02 rad/s, 0.3 rad/s² and 15 rad/s³).
    pub blend_samples: u32,
    /// Largest gripper closedness rate [1/s], carried and between consecutive samples (default
    /// 1.25: a full stroke in 0.8 s, the smoother's rate limit). The gripper is first order: a
    /// rate, no acceleration limit.
    pub gripper_rate_max_per_s: f64,
}

impl Default for TrajectoryLimits {
    fn default() -> Self {
        Self {
            joints: JointLimits::franka_panda(),
            position_margin_rad: 0.03,
            fd_tolerance: 1e-6,
            execution_margin: EXECUTION_MARGIN,
            period_min_ns: 1_000_000,
            period_max_ns: 1_000_000,
            max_join_offset_rad: 2e-3,
            rest_velocity_rad_s: 1e-6,
            blend_samples: 200,
            gripper_rate_max_per_s: 1.25,
        }
    }
}

impl TrajectoryLimits {
    /// The plugin's limits for trajectories written on a `period_ns` grid: what the daemon
    /// checks its own output with (the default period range is the 1 kHz loop's only).
    pub fn on_grid(period_ns: u64) -> Self {
        Self {
            period_min_ns: period_ns,
            period_max_ns: period_ns,
            ..Self::default()
        }
    }

    /// What a joint derivative limit is multiplied by before samples are checked against it
    /// (the execution margin kept free, the round-off allowed); a margin outside [0, 1) (a
    /// broken configuration) leaves nothing, so every moving sample is refused.
    pub fn derivative_scale(&self) -> f64 {
        let m = self.execution_margin;
        if (0.0..1.0).contains(&m) {
            (1.0 - m) * (1.0 + self.fd_tolerance)
        } else {
            0.0
        }
    }
}

/// Sliding window of the last four positions of one sequence, checking each new sample's
/// backward finite differences.
struct FdCheck<'a> {
    limits: &'a TrajectoryLimits,
    dt_s: f64,
    /// Positions of the last up-to-three samples, oldest first.
    prev: [[f64; ARM_JOINTS]; 3],
    filled: usize,
}

impl<'a> FdCheck<'a> {
    fn new(limits: &'a TrajectoryLimits, period_ns: u64) -> Self {
        Self {
            limits,
            dt_s: period_ns as f64 * 1e-9,
            prev: [[0.0; ARM_JOINTS]; 3],
            filled: 0,
        }
    }

    /// Seeds the window with a position that is not itself checked (the joined history).
    fn seed(&mut self, q: &[f64; ARM_JOINTS]) {
        self.shift(q);
    }

    fn shift(&mut self, q: &[f64; ARM_JOINTS]) {
        self.prev = [self.prev[1], self.prev[2], *q];
        self.filled = (self.filled + 1).min(3);
    }

    /// Checks sample `sample` at `q` against the window, then appends it.
    fn push(&mut self, sample: usize, q: &[f64; ARM_JOINTS]) -> Result<(), TrajectoryRefusal> {
        let lim = &self.limits.joints;
        let scale = self.limits.derivative_scale();
        let dt = self.dt_s;
        let [p3, p2, p1] = self.prev;
        for j in 0..ARM_JOINTS {
            if self.filled >= 1 {
                let v = (q[j] - p1[j]) / dt;
                if !within(v, lim.dq_max_rad_s[j] * scale) {
                    return Err(TrajectoryRefusal::at(RefusalReason::Velocity, sample, j, v));
                }
            }
            if self.filled >= 2 {
                let a = (q[j] - 2.0 * p1[j] + p2[j]) / (dt * dt);
                if !within(a, lim.ddq_max_rad_s2[j] * scale) {
                    return Err(TrajectoryRefusal::at(
                        RefusalReason::Acceleration,
                        sample,
                        j,
                        a,
                    ));
                }
            }
            if self.filled >= 3 {
                let jerk = (q[j] - 3.0 * p1[j] + 3.0 * p2[j] - p3[j]) / (dt * dt * dt);
                if !within(jerk, lim.dddq_max_rad_s3[j] * scale) {
                    return Err(TrajectoryRefusal::at(RefusalReason::Jerk, sample, j, jerk));
                }
            }
        }
        self.shift(q);
        Ok(())
    }
}

/// `|x| <= limit`; false for NaN, so a NaN counts as a violation.
fn within(x: f64, limit: f64) -> bool {
    x.abs() <= limit
}

fn check_positions(
    limits: &TrajectoryLimits,
    sample: usize,
    q: &[f64; ARM_JOINTS],
) -> Result<(), TrajectoryRefusal> {
    let lim = &limits.joints;
    for j in 0..ARM_JOINTS {
        let lo = lim.q_min_rad[j] + limits.position_margin_rad;
        let hi = lim.q_max_rad[j] - limits.position_margin_rad;
        // Written so that NaN fails.
        if !(q[j] >= lo && q[j] <= hi) {
            return Err(TrajectoryRefusal::at(
                RefusalReason::PositionOutsideLimits,
                sample,
                j,
                q[j],
            ));
        }
    }
    Ok(())
}

fn joints(t: &SetpointTrajectory, k: usize) -> [f64; ARM_JOINTS] {
    let mut q = [0.0; ARM_JOINTS];
    q.copy_from_slice(&t.position(k)[..ARM_JOINTS]);
    q
}

/// Everything intrinsic to `t`: sample count, period, finite values, positions (joints inside the
/// limits with margin, gripper in [0, 1]), carried velocities, finite differences between
/// consecutive samples, and ending at rest (the last sample's joint velocity and the finite
/// differences into holding it for three more samples; the gripper's carried rate and last finite
/// difference).
pub fn validate_shape(
    t: &SetpointTrajectory,
    limits: &TrajectoryLimits,
) -> Result<(), TrajectoryRefusal> {
    t.validate()
        .map_err(|_| TrajectoryRefusal::new(RefusalReason::InvalidMessage))?;
    let n = t.n_samples as usize;
    if n == 0 {
        return Err(TrajectoryRefusal::new(RefusalReason::Empty));
    }
    if !(limits.period_min_ns..=limits.period_max_ns).contains(&t.period_ns) {
        return Err(TrajectoryRefusal::at(
            RefusalReason::PeriodOutOfRange,
            0,
            0,
            t.period_ns as f64,
        ));
    }
    let scale = limits.derivative_scale();
    let dt = t.period_ns as f64 * 1e-9;
    // The gripper's rate limit is the smoother's, not the hardware's: no execution margin.
    let g_max = limits.gripper_rate_max_per_s * (1.0 + limits.fd_tolerance);
    for k in 0..n {
        check_positions(limits, k, &joints(t, k))?;
        let g = t.position(k)[ARM_JOINTS];
        if !(0.0..=1.0).contains(&g) {
            return Err(TrajectoryRefusal::at(
                RefusalReason::PositionOutsideLimits,
                k,
                ARM_JOINTS,
                g,
            ));
        }
        let v = t.velocity(k);
        for j in 0..ARM_JOINTS {
            if !within(v[j], limits.joints.dq_max_rad_s[j] * scale) {
                return Err(TrajectoryRefusal::at(RefusalReason::Velocity, k, j, v[j]));
            }
        }
        // The gripper's rate, as stated and as stepped from the previous sample: a jump between
        // two samples is as much a limit violation as a joint's.
        let stepped = if k > 0 {
            (g - t.position(k - 1)[ARM_JOINTS]) / dt
        } else {
            0.0
        };
        for rate in [v[ARM_JOINTS], stepped] {
            if !within(rate, g_max) {
                return Err(TrajectoryRefusal::at(
                    RefusalReason::Velocity,
                    k,
                    ARM_JOINTS,
                    rate,
                ));
            }
        }
    }
    let mut fd = FdCheck::new(limits, t.period_ns);
    for k in 0..n {
        fd.push(k, &joints(t, k))?;
    }
    let v_last = t.velocity(n - 1);
    for j in 0..ARM_JOINTS {
        if !within(v_last[j], limits.rest_velocity_rad_s) {
            return Err(TrajectoryRefusal::at(
                RefusalReason::EndsMoving,
                n - 1,
                j,
                v_last[j],
            ));
        }
    }
    // The gripper too: it has no acceleration limit to bound a stop, so it must be at rest at
    // the last sample outright, by its carried rate and by its last finite difference [1/s].
    let g_last = t.position(n - 1)[ARM_JOINTS];
    let g_fd = if n >= 2 {
        (g_last - t.position(n - 2)[ARM_JOINTS]) / dt
    } else {
        0.0
    };
    for rate in [v_last[ARM_JOINTS], g_fd] {
        if !within(rate, limits.rest_velocity_rad_s) {
            return Err(TrajectoryRefusal::at(
                RefusalReason::EndsMoving,
                n - 1,
                ARM_JOINTS,
                rate,
            ));
        }
    }
    let last = joints(t, n - 1);
    for k in n..n + 3 {
        fd.push(k, &last)
            .map_err(|r| TrajectoryRefusal::at(RefusalReason::EndsMoving, k, r.joint, r.value))?;
    }
    Ok(())
}

/// The start of `t` against the motion it joins: sample 0 within `max_join_offset_rad` of the join
/// point, and the executed sequence (the joined history, then [`executed_position`]) inside the
/// position and finite-difference limits over the samples the join and the blend affect, and the
/// gripper's step onto sample 0 within its rate limit (when `join.gripper` is known). Assumes
/// [`validate_shape`] passed (the rest of the sequence is the trajectory itself).
pub fn validate_join(
    t: &SetpointTrajectory,
    join: &JoinState,
    limits: &TrajectoryLimits,
) -> Result<(), TrajectoryRefusal> {
    let blend = StartBlend::new(t, join);
    for (j, d) in blend.offset_rad.iter().enumerate() {
        if !within(*d, limits.max_join_offset_rad) {
            return Err(TrajectoryRefusal::at(
                RefusalReason::NotAtJoinState,
                0,
                j,
                *d,
            ));
        }
    }
    if let Some(g) = &join.gripper {
        check_gripper_join(t, g, limits)?;
    }
    let len = executed_len(t, &blend, limits.blend_samples);
    let blended = !blend.is_none();
    // Past the blend (and three samples of history), the sequence is the trajectory itself.
    let window = if blended {
        limits.blend_samples as usize + 3
    } else {
        3
    };
    let end = window.min(len + 3);
    let mut fd = FdCheck::new(limits, t.period_ns);
    fd.seed(&join.q_rad[0]);
    fd.seed(&join.q_rad[1]);
    let n = t.n_samples as usize;
    for k in 0..end {
        let q: [f64; ARM_JOINTS] =
            std::array::from_fn(|j| executed_position(t, &blend, limits.blend_samples, k, j));
        if blended {
            check_positions(limits, k, &q)?;
        }
        fd.push(k, &q).map_err(|r| {
            if k >= n.max(len) {
                TrajectoryRefusal::at(RefusalReason::EndsMoving, k, r.joint, r.value)
            } else {
                r
            }
        })?;
    }
    Ok(())
}

/// Absolute slack of the gripper's switch steps [closedness]: the daemon plans from the commanded
/// gripper rounded to f32 (≤ 6e-8 off in [0, 1]), so a re-plan that ramps at full rate from
/// sample 0 would otherwise miss the bound on `g1 − c2` by that rounding.
pub const GRIPPER_JOIN_SLACK: f64 = 1e-7;

/// The gripper at the switch: sample 0 replaces the commanded gripper, and the gripper has no
/// blend, so its steps are bounded by its rate limit like any step between two samples. A loop
/// ticking at phase φ of the sample grid commands `c1 + φ(c2 − c1)` just before the switch and
/// `g0 + φ(g1 − g0)` just after (linear between samples on both sides), a step of
/// `(1 − φ)(g0 − c1) + φ(g1 − c2)`: so `g0 − c1` (the joined sequence's finite difference) and
/// `g1 − c2` are bounded, and `g0 − c2` (the value it replaces). `c1`, `c2`: the gripper
/// commanded one period before and at activation. Refused with [`RefusalReason::Velocity`] on
/// channel 7 at the sample that steps.
fn check_gripper_join(
    t: &SetpointTrajectory,
    commanded: &[f64; 3],
    limits: &TrajectoryLimits,
) -> Result<(), TrajectoryRefusal> {
    let dt = t.period_ns as f64 * 1e-9;
    let g_max =
        limits.gripper_rate_max_per_s * (1.0 + limits.fd_tolerance) + GRIPPER_JOIN_SLACK / dt;
    let g0 = t.position(0)[ARM_JOINTS];
    let g1 = t.position(1.min((t.n_samples as usize).saturating_sub(1)))[ARM_JOINTS];
    for (sample, to, from) in [
        (0, g0, commanded[1]),
        (0, g0, commanded[2]),
        (1, g1, commanded[2]),
    ] {
        let rate = (to - from) / dt;
        if !within(rate, g_max) {
            return Err(TrajectoryRefusal::at(
                RefusalReason::Velocity,
                sample,
                ARM_JOINTS,
                rate,
            ));
        }
    }
    Ok(())
}

/// The whole check: [`validate_shape`] then [`validate_join`]. The daemon calls this on every
/// decision it publishes (with the state its trajectory joins); the plugin applies the same two
/// parts before a trajectory can become active.
pub fn validate_trajectory(
    t: &SetpointTrajectory,
    join: &JoinState,
    limits: &TrajectoryLimits,
) -> Result<(), TrajectoryRefusal> {
    validate_shape(t, limits)?;
    validate_join(t, join, limits)
}
