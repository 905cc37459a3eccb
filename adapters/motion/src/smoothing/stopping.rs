//! Stopping-distance bounds used to keep every planned state brakeable inside the position limits.
//!
//! [`pass_velocity`] uses a conservative closed form for one joint with acceleration limit `a` and
//! jerk limit `j`: braking from speed `v` at zero acceleration needs at most `v·a/j + v²/(2a)` (a
//! full jerk ramp up and down around a constant-deceleration phase). [`can_stop`] uses the exact
//! time-optimal braking distance from the state under way ([`brake_excursion`]).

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

/// Position tolerance of the stop check [rad]: the one the smoother's sampled range check allows.
const STOP_TOLERANCE_RAD: f64 = 1e-9;

/// Whether every joint can still come to rest inside `lim`'s position range from `(p, v, a)`,
/// braking time-optimally as the smoother's brake does (Ruckig's velocity interface to
/// `v = a = 0`, every joint on its own): [`brake_excursion`] ahead and, for a joint whose
/// deceleration under way stops it before it can be released, back.
pub fn can_stop(
    lim: &JointLimits,
    p: &[f64; ARM_JOINTS],
    v: &[f64; ARM_JOINTS],
    a: &[f64; ARM_JOINTS],
) -> bool {
    (0..ARM_JOINTS).all(|j| {
        if !(p[j].is_finite() && v[j].is_finite() && a[j].is_finite()) {
            return false;
        }
        // Not `signum`: it is 1 for 0.0, and a joint at rest is going nowhere.
        let dir = match (v[j], a[j]) {
            (v, _) if v > 0.0 => 1.0,
            (v, _) if v < 0.0 => -1.0,
            (_, a) if a > 0.0 => 1.0,
            (_, a) if a < 0.0 => -1.0,
            _ => return true,
        };
        let (room_ahead, room_back) = if dir > 0.0 {
            (lim.q_max_rad[j] - p[j], p[j] - lim.q_min_rad[j])
        } else {
            (p[j] - lim.q_min_rad[j], lim.q_max_rad[j] - p[j])
        };
        let (ahead, back) = brake_excursion(
            v[j].abs(),
            a[j] * dir,
            lim.ddq_max_rad_s2[j],
            lim.dddq_max_rad_s3[j],
        );
        ahead <= room_ahead + STOP_TOLERANCE_RAD && back <= room_back + STOP_TOLERANCE_RAD
    })
}

/// How far a joint moving at `speed ≥ 0` with acceleration `acc` along its motion (negative:
/// already decelerating) travels ahead before it is at rest, and how far back after that, braking
/// time-optimally within `amax`/`jmax`: jerk towards the peak deceleration, hold it at `amax` if
/// needed, jerk back to zero. The deceleration under way counts, so a joint on the deceleration of
/// a time-optimal approach has exactly the room that approach leaves (the old closed form, which
/// braked from `a = 0`, was false for the whole deceleration). A deceleration so strong that the
/// joint stops before it is released reverses it: `back` is the excursion the rest of the brake
/// makes the other way. An acceleration outside `±amax` gives infinite distances (not a state of
/// ours; no stop is claimed).
pub fn brake_excursion(speed: f64, acc: f64, amax: f64, jmax: f64) -> (f64, f64) {
    if !(speed >= 0.0 && acc.abs() <= amax && amax > 0.0 && jmax > 0.0) {
        return (f64::INFINITY, f64::INFINITY);
    }
    let (v, a, j) = (speed, acc, jmax);
    if a < 0.0 && v < a * a / (2.0 * j) {
        // Releasing at once still stops it: v(t) = v + a·t + j·t²/2 reaches 0 at the first root.
        let t = (-a - (a * a - 2.0 * v * j).max(0.0).sqrt()) / j;
        let ahead = v * t + a * t * t / 2.0 + j * t * t * t / 6.0;
        // Then at rest, pushed back by what is left of the deceleration.
        let left = -(a + j * t);
        let (back, _) = brake_excursion(0.0, left.min(amax), amax, jmax);
        return (ahead.max(0.0), back);
    }
    // Peak deceleration reached by the jerk ramps alone: v + (a² − ap²)/2j − ap²/2j = 0.
    let ap = (j * v + a * a / 2.0).sqrt();
    let (ap, hold) = if ap <= amax {
        (ap, 0.0)
    } else {
        (amax, (v + a * a / (2.0 * j) - amax * amax / j) / amax)
    };
    let mut s = (0.0, v, a);
    for (jerk, t) in [(-j, (a + ap) / j), (0.0, hold), (j, ap / j)] {
        s = advance(s, jerk, t.max(0.0));
    }
    (s.0.max(0.0), 0.0)
}

/// `(p, v, a)` after `t` at constant jerk.
fn advance((p, v, a): (f64, f64, f64), jerk: f64, t: f64) -> (f64, f64, f64) {
    (
        p + v * t + a * t * t / 2.0 + jerk * t * t * t / 6.0,
        v + a * t + jerk * t * t / 2.0,
        a + jerk * t,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rsruckig::prelude::*;

    /// The furthest position ahead and back a one-joint time-optimal brake reaches (Ruckig's
    /// velocity interface to `v = a = 0`, as the smoother brakes), sampled every 10 µs.
    fn ruckig_brake(v: f64, a: f64, amax: f64, jmax: f64) -> (f64, f64) {
        let mut otg = Ruckig::<1, ThrowErrorHandler>::new(None, 1e-3);
        let mut input = InputParameter::<1>::new(None);
        input.control_interface = ControlInterface::Velocity;
        input.current_velocity = DataArrayOrVec::Stack([v]);
        input.current_acceleration = DataArrayOrVec::Stack([a]);
        input.max_velocity = DataArrayOrVec::Stack([10.0]);
        input.max_acceleration = DataArrayOrVec::Stack([amax]);
        input.max_jerk = DataArrayOrVec::Stack([jmax]);
        let mut traj = Trajectory::<1>::new(None);
        otg.calculate(&input, &mut traj).unwrap();
        let d = traj.get_duration();
        let mut p = DataArrayOrVec::Stack([0.0]);
        let (mut ahead, mut back) = (0.0f64, 0.0f64);
        let n = (d / 1e-5).ceil() as usize;
        for i in 0..=n {
            traj.at_time(
                (i as f64 * 1e-5).min(d),
                &mut Some(&mut p),
                &mut None,
                &mut None,
                &mut None,
                &mut None,
            );
            ahead = ahead.max(p[0]);
            back = back.max(ahead - p[0]);
        }
        (ahead, back)
    }

    #[test]
    fn the_brake_excursion_is_the_time_optimal_brakes() {
        // Panda joint 2 and joint 7 planned limits: 0.4 × 7.5 / 20 rad/s², 0.05 × 3750 / 7500.
        let mut seed = 0x5709_u64;
        let mut uniform = |lo: f64, hi: f64| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            lo + (hi - lo) * ((seed >> 11) as f64 / (1u64 << 53) as f64)
        };
        let mut reversing = 0;
        for case in 0..400 {
            let (amax, jmax) = if case % 2 == 0 {
                (3.0, 187.5)
            } else {
                (8.0, 375.0)
            };
            let v = if case % 10 == 0 {
                0.0
            } else {
                uniform(0.0, 2.0)
            };
            let a = uniform(-amax, amax);
            let (ahead, back) = brake_excursion(v, a, amax, jmax);
            let (r_ahead, r_back) = ruckig_brake(v, a, amax, jmax);
            if r_back > 1e-6 {
                reversing += 1;
            }
            // Exact (the sampled maximum can only be a little short of the true one), so it is
            // never below what the brake travels.
            assert!(
                (ahead - r_ahead).abs() < 1e-8 && ahead >= r_ahead - 1e-12,
                "case {case} v {v} a {a}: ahead {ahead} vs Ruckig {r_ahead}"
            );
            assert!(
                (back - r_back).abs() < 1e-8 && back >= r_back - 1e-12,
                "case {case} v {v} a {a}: back {back} vs Ruckig {r_back}"
            );
        }
        assert!(reversing > 10, "too few reversing brakes: {reversing}");
        assert_eq!(brake_excursion(1.0, 9.0, 8.0, 375.0).0, f64::INFINITY);
        assert_eq!(brake_excursion(f64::NAN, 0.0, 8.0, 375.0).0, f64::INFINITY);
    }

    #[test]
    fn a_stop_is_claimed_only_where_the_brake_stays_inside() {
        let lim = crate::smoothing::SmoothingConfig::default()
            .limits
            .planned()
            .unwrap();
        let j = 1;
        let (amax, jmax) = (lim.ddq_max_rad_s2[j], lim.dddq_max_rad_s3[j]);
        let mut claimed = 0;
        // Moving towards q_max (v > 0), decelerating or accelerating.
        for i in 1..300 {
            let v = 0.01 * i as f64;
            let a = -amax + (i % 13) as f64 / 6.0 * amax;
            let (r_ahead, r_back) = ruckig_brake(v, a, amax, jmax);
            for room in [r_ahead - 1e-6, r_ahead + 1e-6] {
                let mut p: [f64; 7] =
                    std::array::from_fn(|k| (lim.q_min_rad[k] + lim.q_max_rad[k]) / 2.0);
                p[j] = lim.q_max_rad[j] - room;
                let (mut vv, mut aa) = ([0.0; 7], [0.0; 7]);
                vv[j] = v;
                aa[j] = a;
                let ok = can_stop(&lim, &p, &vv, &aa);
                let inside = p[j] + r_ahead <= lim.q_max_rad[j] + 1e-9
                    && p[j] + r_ahead - r_back >= lim.q_min_rad[j] - 1e-9;
                assert!(
                    !ok || inside,
                    "v {v} a {a} room {room}: claimed, overshoots"
                );
                if room > r_ahead {
                    assert!(ok, "v {v} a {a}: {room} rad is enough for {r_ahead}");
                    claimed += 1;
                }
            }
        }
        assert!(claimed > 0);
        let mid: [f64; 7] = std::array::from_fn(|k| (lim.q_min_rad[k] + lim.q_max_rad[k]) / 2.0);
        let mut nan = [0.0; 7];
        nan[3] = f64::NAN;
        assert!(!can_stop(&lim, &mid, &nan, &[0.0; 7]));
        assert!(!can_stop(&lim, &mid, &[0.0; 7], &nan));
        assert!(can_stop(&lim, &mid, &[0.0; 7], &[0.0; 7]));
    }
}
