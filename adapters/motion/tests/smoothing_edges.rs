//! Smoothing edge cases against the limits: a target reached late does not delay the rest of the
//! chunk, the gripper ends at rest whatever its command, bad input is a typed error, and a start
//! inside the guard band moves back inside (random chunks: `smoothing_limits.rs`).

mod common;

use common::limit_checks::*;
use shm_types::limits::SETPOINT_CHANNELS;
use weaver_limits::safety::TrajectoryLimits;
use weaver_motion::command::JointTargets;
use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

/// A target the planned acceleration cannot reach by its slot is reached late, but the lateness
/// is not carried: each later segment gets only the time left to its own slot, so the chunk is
/// back on the 15 Hz grid as soon as a target is reachable in that time. (Seen in the reach
/// world's long run: one adapter prediction reversing a joint by 0.12 rad in one step at the ×4
/// clock missed its step by 0.026 rad, the next step was exact again.)
#[test]
fn a_late_target_does_not_delay_the_rest_of_the_chunk() {
    // The reach demo's clock: targets 266.7 ms apart, setpoints every 4 ms.
    let (step_ns, period_ns) = (266_666_668u64, 4_000_000u64);
    let mut gen = SetpointGenerator::new(SmoothingConfig {
        period_ns,
        control_step_ns: step_ns,
        validator: TrajectoryLimits::on_grid(period_ns),
        ..SmoothingConfig::default()
    })
    .unwrap();
    let lim = *gen.planned_limits();
    let home = [0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0];
    let start = CommandedState::at_rest(home, 0.0);
    // Joint 0 holds for three steps, then must travel 0.4 rad in one step (from rest, the planned
    // 6 rad/s² covers ~0.21 rad in 267 ms), then creeps on by 0.02 rad per step (so that a
    // delay shows as a position error at every later slot).
    let mut targets = JointTargets {
        n_targets: 9,
        ..JointTargets::default()
    };
    for k in 0..9 {
        targets.q_rad[k] = home;
        if k >= 3 {
            targets.q_rad[k][0] = 0.4 + 0.02 * (k - 3) as f64;
        }
    }
    let mut t = boxed_trajectory();
    let report = gen.generate(&start, &targets, 0, &mut t).unwrap();
    assert_eq!(report.targets_dropped, 0, "{report:?}");
    let slot = |k: usize| ((k as u64 * step_ns + period_ns / 2) / period_ns) as usize;
    let at_slot = |k: usize| t.position(slot(k))[0];
    for k in 1..=3 {
        assert_eq!(at_slot(k), 0.0, "target {k} is on time");
    }
    assert!(at_slot(4) < 0.4 - 0.05, "target 4 is late: {}", at_slot(4));
    // Targets 5 and 6 are off too (the arm arrives late at 4 with its pass velocity, overshoots
    // and comes back); from target 7 on the chunk is on the grid again (to the 4 ms rounding of
    // the slot instants).
    for k in 7..=9 {
        let due = targets.q_rad[k - 1][0];
        assert!(
            (at_slot(k) - due).abs() < 1e-6,
            "target {k} is back on time: {}",
            at_slot(k)
        );
    }
    assert!(
        (t.n_samples as usize) <= slot(9) + 1,
        "{} samples",
        t.n_samples
    );
    check_trajectory(&t, gen.guard_limits(), 1.25, "late target");
    let stream = joints(&t, 0..t.n_samples as usize);
    check_stream_at(&stream, &lim, period_ns as f64 * 1e-9, "late target");
}

/// The gripper is only rate-limited (1.25/s: a full stroke takes 800 samples at 1 kHz). A command
/// that flips late in a chunk (step >= 4 of 15) cannot complete within the 1024 samples: the
/// trajectory must still end with the gripper at rest (the plugin holds the last sample), having
/// moved at its rate towards the command until it stops, one sample before the end. A ramp that
/// fits completes, extending the trajectory past the joints' end when needed.
#[test]
fn the_gripper_ends_at_rest_even_when_its_command_flips_late() {
    let config = SmoothingConfig::default();
    let mut gen = SetpointGenerator::new(config).unwrap();
    let home = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];
    let step = config.gripper_max_rate_per_s * DT;
    let slot = |k: usize| ((k as u64 * config.control_step_ns + 500_000) / 1_000_000) as usize;
    // (targets, step at which the gripper command flips, gripper start)
    for (n_targets, flip, g0) in [
        (15, 2, 0.0),
        (15, 3, 0.0),
        (6, 2, 0.0),
        (15, 4, 0.0),
        (15, 8, 1.0),
        (15, 13, 0.0),
        (15, 14, 1.0),
        (6, 5, 0.0),
    ] {
        let what = format!("{n_targets} targets, gripper flips at step {flip} from {g0}");
        let start = CommandedState::at_rest(home, g0);
        let mut targets = JointTargets {
            n_targets,
            ..Default::default()
        };
        for k in 0..n_targets {
            targets.q_rad[k] = home;
            targets.q_rad[k][0] += 0.1 * (k + 1) as f64 / n_targets as f64;
            targets.gripper[k] = if k >= flip { 1.0 - g0 } else { g0 };
        }
        gen.reset();
        let mut t = boxed_trajectory();
        let report = gen.generate(&start, &targets, 0, &mut t).unwrap();
        assert_eq!(report.targets_dropped, 0, "{what}: {report:?}");
        let n = t.n_samples as usize;
        assert!(n <= config.max_samples, "{what}: {n}");
        check_trajectory(&t, gen.guard_limits(), config.gripper_max_rate_per_s, &what);
        assert_eq!(
            weaver_limits::safety::validate_trajectory(
                &t,
                &weaver_limits::safety::JoinState::at_rest(home),
                &config.validator
            ),
            Ok(()),
            "{what}"
        );
        let g = |k: usize| t.position(k)[7];
        let issued = slot(flip);
        assert_eq!(g(issued - 1), g0, "{what}: not before the command");
        assert!((g(issued) - g0).abs() > 0.0, "{what}: moves when commanded");
        let target = 1.0 - g0;
        // Last sample the ramp may move at (the final one holds): does the full stroke fit?
        let fits = issued + 800 < config.max_samples - 1;
        if fits {
            assert!(report.gripper_at_target, "{what}: {report:?}");
            assert_eq!(g(n - 1), target, "{what}: completes");
            // Ends at the joints' end or, if later, one sample after the gripper's.
            let settled = (issued..n).find(|&k| g(k) == target).unwrap();
            assert_eq!(
                n,
                (settled + 2).max(report.joints_at_rest_sample + 1),
                "{what}"
            );
        } else {
            assert!(!report.gripper_at_target, "{what}: {report:?}");
            assert_eq!(n, config.max_samples, "{what}: uses the capacity");
            // Moved at its full rate up to the sample before the last, which holds.
            let moved = (g(n - 1) - g0).abs();
            let expected = (n - 1 - issued) as f64 * step;
            assert!(
                (moved - expected).abs() < 1e-9,
                "{what}: {moved} vs {expected}"
            );
            assert!(moved < 1.0, "{what}");
        }
    }
}

#[test]
fn bad_input_is_a_typed_error() {
    use weaver_motion::smoothing::SmoothingError;
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let mut start = CommandedState::at_rest([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0], 0.0);
    start.dq_rad_s[2] = f64::NAN;
    let mut t = boxed_trajectory();
    let err = gen
        .generate(&start, &JointTargets::default(), 0, &mut t)
        .unwrap_err();
    assert_eq!(
        err,
        SmoothingError::NonFiniteInput {
            field: "start.dq_rad_s",
            index: 2
        }
    );
    let mut config = SmoothingConfig::default();
    config.limits.jerk_scale = 0.0;
    assert!(matches!(
        SetpointGenerator::new(config),
        Err(SmoothingError::InvalidConfig { field: "limits" })
    ));
    // Planning beyond what the validator accepts (its limits less its execution margin) would
    // have every fast enough trajectory refused by our own check: refused at start instead, for
    // the validator configured. Up to it is planned.
    let margin = weaver_limits::safety::EXECUTION_MARGIN;
    let refused = |velocity_scale: f64, execution_margin: f64| {
        let mut config = SmoothingConfig::default();
        config.limits.velocity_scale = velocity_scale;
        config.validator.execution_margin = execution_margin;
        match SetpointGenerator::new(config) {
            Ok(_) => false,
            Err(SmoothingError::InvalidConfig { field: "validator" }) => true,
            Err(e) => panic!("{e:?}"),
        }
    };
    assert!(refused(1.0, margin));
    assert!(refused(1.0 - margin / 2.0, margin));
    assert!(!refused(1.0 - margin - 1e-6, margin));
    assert!(
        !refused(1.0, 0.0),
        "a validator without the margin takes the hard limits"
    );
    assert!(
        refused(0.9, 0.15),
        "the default planning beyond a 15 % margin"
    );
    let _ = SETPOINT_CHANNELS;
}

/// A measured start between the validator's margin (0.03 rad) and the guard's (0.04 rad) from a
/// limit is accepted by the plugin, and a motion back inside must be planned from it: the guard
/// range includes the start, as the planned range does, so sample 0 is the start itself instead
/// of a clamp to the guard band (a 5 mrad jump the validator refuses on every attempt, the hold
/// included, so the arm stayed there for good).
#[test]
fn a_start_inside_the_guard_band_moves_back_inside() {
    use weaver_limits::safety::{validate_trajectory, JoinState};
    let config = SmoothingConfig::default();
    let hard = config.limits.hard;
    let mut gen = SetpointGenerator::new(config).unwrap();
    let mut q = [0.1, 0.2, 0.0, -1.9, 0.0, 1.6, 0.3];
    q[3] = hard.q_max_rad[3] - 0.035;
    let start = CommandedState::at_rest(q, 0.0);
    let mut targets = JointTargets {
        n_targets: 3,
        ..Default::default()
    };
    for k in 0..3 {
        targets.q_rad[k] = q;
        targets.q_rad[k][3] = q[3] - 0.1 * (k + 1) as f64;
    }
    let mut t = boxed_trajectory();
    let report = gen.generate(&start, &targets, 0, &mut t).unwrap();
    assert_eq!(t.position(0)[3], start.q_rad[3]);
    assert_eq!(report.targets_used, 3, "{report:?}");
    assert!(!report.braked, "{report:?}");
    validate_trajectory(&t, &JoinState::at_rest(start.q_rad), &config.validator).unwrap();
    // Never further out than it started, and inside the guard band once it has left it.
    let guard = *gen.guard_limits();
    let mut inside = false;
    for k in 0..t.n_samples as usize {
        let p = t.position(k)[3];
        assert!(p <= q[3], "sample {k}: {p}");
        inside |= p <= guard.q_max_rad[3];
        assert!(
            !inside || p <= guard.q_max_rad[3],
            "sample {k} went back out: {p}"
        );
    }
    let end = t.position(report.joints_at_rest_sample);
    assert!((end[3] - targets.q_rad[2][3]).abs() < 1e-9, "{}", end[3]);
}
