//! The limit guard: every sample the smoother emits is checked against the planned limits.
//!
//! Ruckig is not trusted for joint-limit safety (`mcap-ruckig.md` §0: the velocity interface
//! extrapolates through position limits, an unavoidable violation is an error, not a safe
//! trajectory). Positions and velocities outside the limits are clamped; accelerations and jerks
//! cannot be repaired sample-wise, so they are flagged. A non-clean report means the trajectory is
//! not what was planned and the caller should not execute it blindly.

use shm_types::limits::ARM_JOINTS;

use weaver_limits::limits::JointLimits;

/// Relative slack for floating-point round-off in Ruckig's own limit-exact profiles.
const REL_TOL: f64 = 1e-9;
/// Absolute slack (for limits near zero).
const ABS_TOL: f64 = 1e-12;
/// Position slack [rad]: Ruckig's position-limit checks accept overshoots of a few nrad when a
/// target sits exactly on the limit; such round-off is clamped without a flag.
const POSITION_TOL_RAD: f64 = 1e-8;

/// Which limit a sample broke.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitKind {
    Position,
    Velocity,
    Acceleration,
    Jerk,
}

/// The first violation found, with where and by how much.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitViolation {
    /// Sample index in the trajectory.
    pub sample: usize,
    /// Joint index 0..7.
    pub joint: usize,
    pub kind: LimitKind,
    /// The offending value [rad, rad/s, rad/s², rad/s³].
    pub value: f64,
    /// The limit it crossed (same unit; the nearer bound for positions).
    pub limit: f64,
}

/// Counts of guarded samples of one trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GuardReport {
    /// Joint positions clamped into `[q_min, q_max]`.
    pub position_clamped: u32,
    /// Joint velocities clamped to `±dq_max`.
    pub velocity_clamped: u32,
    /// Joint accelerations beyond `ddq_max` (flagged only).
    pub acceleration_flagged: u32,
    /// Joint jerks beyond `dddq_max` (flagged only).
    pub jerk_flagged: u32,
    /// The first violation of any kind.
    pub first: Option<LimitViolation>,
}

impl GuardReport {
    /// True when no sample needed clamping or flagging.
    pub fn is_clean(&self) -> bool {
        self.first.is_none()
    }

    fn record(&mut self, v: LimitViolation) {
        match v.kind {
            LimitKind::Position => self.position_clamped += 1,
            LimitKind::Velocity => self.velocity_clamped += 1,
            LimitKind::Acceleration => self.acceleration_flagged += 1,
            LimitKind::Jerk => self.jerk_flagged += 1,
        }
        self.first.get_or_insert(v);
    }
}

/// Checks (and clamps) one sample. `p`, `v` are modified in place; `a`, `j` are only checked.
pub fn guard_sample(
    limits: &JointLimits,
    sample: usize,
    p: &mut [f64; ARM_JOINTS],
    v: &mut [f64; ARM_JOINTS],
    a: &[f64; ARM_JOINTS],
    j: &[f64; ARM_JOINTS],
    report: &mut GuardReport,
) {
    let slack = |limit: f64| limit.abs() * REL_TOL + ABS_TOL;
    for joint in 0..ARM_JOINTS {
        let (lo, hi) = (limits.q_min_rad[joint], limits.q_max_rad[joint]);
        // NaN fails both comparisons, so test the in-range condition and treat NaN as a violation.
        if !(p[joint] >= lo - POSITION_TOL_RAD && p[joint] <= hi + POSITION_TOL_RAD) {
            let limit = if p[joint] < lo { lo } else { hi };
            report.record(LimitViolation {
                sample,
                joint,
                kind: LimitKind::Position,
                value: p[joint],
                limit,
            });
            if p[joint].is_nan() {
                p[joint] = lo;
            }
        }
        // Round-off inside the slack is clamped silently, so the output is never outside a limit.
        p[joint] = p[joint].clamp(lo, hi);
        let vmax = limits.dq_max_rad_s[joint];
        if !within(v[joint], vmax + slack(vmax)) {
            report.record(LimitViolation {
                sample,
                joint,
                kind: LimitKind::Velocity,
                value: v[joint],
                limit: vmax,
            });
            if v[joint].is_nan() {
                v[joint] = 0.0;
            }
        }
        v[joint] = v[joint].clamp(-vmax, vmax);
        let amax = limits.ddq_max_rad_s2[joint];
        if !within(a[joint], amax + slack(amax)) {
            report.record(LimitViolation {
                sample,
                joint,
                kind: LimitKind::Acceleration,
                value: a[joint],
                limit: amax,
            });
        }
        let jmax = limits.dddq_max_rad_s3[joint];
        if !within(j[joint], jmax + slack(jmax)) {
            report.record(LimitViolation {
                sample,
                joint,
                kind: LimitKind::Jerk,
                value: j[joint],
                limit: jmax,
            });
        }
    }
}

/// `|x| <= limit`; false for NaN, so a NaN counts as a violation.
fn within(x: f64, limit: f64) -> bool {
    x.abs() <= limit
}
