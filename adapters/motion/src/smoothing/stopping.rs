//! Stopping-distance bounds used to keep every planned state brakeable inside the position limits.
//!
//! Both are conservative closed forms for one joint with acceleration limit `a` and jerk limit `j`:
//! braking from speed `v` at zero acceleration needs at most `v·a/j + v²/(2a)` (a full jerk ramp
//! up and down around a constant-deceleration phase).

use shm_types::limits::ARM_JOINTS;

use weaver_limits::limits::JointLimits;

/// Velocity to pass through `here` (between `prev` and `next` on the 15 Hz grid, `step_s` apart):
/// the central difference, zero at a reversal, capped by the velocity limit and by the speed from
/// which the joint can still stop before the limit ahead.
pub fn pass_velocity(
    lim: &JointLimits,
    prev: &[f64; ARM_JOINTS],
    here: &[f64; ARM_JOINTS],
    next: &[f64; ARM_JOINTS],
    step_s: f64,
) -> [f64; ARM_JOINTS] {
    let mut out = [0.0; ARM_JOINTS];
    for j in 0..ARM_JOINTS {
        if (here[j] - prev[j]) * (next[j] - here[j]) <= 0.0 {
            continue;
        }
        let v = (next[j] - prev[j]) / (2.0 * step_s);
        let room = if v > 0.0 {
            lim.q_max_rad[j] - here[j]
        } else {
            here[j] - lim.q_min_rad[j]
        };
        let (amax, jmax) = (lim.ddq_max_rad_s2[j], lim.dddq_max_rad_s3[j]);
        // Largest v with v²/(2a) + v·a/j ≤ room.
        let ramp = amax / jmax;
        let v_stop = amax * (-ramp + (ramp * ramp + 2.0 * room.max(0.0) / amax).sqrt());
        out[j] = v
            .clamp(-v_stop, v_stop)
            .clamp(-lim.dq_max_rad_s[j], lim.dq_max_rad_s[j]);
    }
    out
}

/// Whether every joint can still come to rest inside `lim`'s position range from `(p, v, a)`:
/// first an acceleration pushing towards the limit is released (the speed grows by a²/2j
/// meanwhile), then the joint brakes from the peak speed.
pub fn can_stop(
    lim: &JointLimits,
    p: &[f64; ARM_JOINTS],
    v: &[f64; ARM_JOINTS],
    a: &[f64; ARM_JOINTS],
) -> bool {
    (0..ARM_JOINTS).all(|j| {
        let dir = if v[j] != 0.0 {
            v[j].signum()
        } else {
            a[j].signum()
        };
        if dir == 0.0 {
            return true;
        }
        let room = if dir > 0.0 {
            lim.q_max_rad[j] - p[j]
        } else {
            p[j] - lim.q_min_rad[j]
        };
        let (amax, jmax) = (lim.ddq_max_rad_s2[j], lim.dddq_max_rad_s3[j]);
        let push = (a[j] * dir).max(0.0);
        let t_release = push / jmax;
        let v_peak = v[j].abs() + push * push / (2.0 * jmax);
        let d = v_peak * t_release + v_peak * amax / jmax + v_peak * v_peak / (2.0 * amax);
        d <= room
    })
}
