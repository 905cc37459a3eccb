//! Issue 12's table, rerun: hostile decisions delivered to the plugin (the Rust API the C ABI
//! wraps, clock driven explicitly) while a perfect robot follows it on an exact 1 kHz grid. Every
//! finite difference of the commanded stream stays inside the Franka Panda limits, the hostile
//! decision is refused whole with the right reason (the variant is asserted, not only a count),
//! and the arm finishes what it was doing, then holds. Plus the timing rules: late, early,
//! duplicate, off-grid, offset starts (blended, never stepped), nothing before the first report,
//! holding without extrapolation.

// One copy of the helpers (shared-folder lookup, seeded RNG), beside the motion tests.
#[path = "../../motion/tests/common/mod.rs"]
mod common;
mod safety_common;

use adapters::{PluginConfig, PluginCore, PluginStatus};
use common::Rng;
use safety_common::*;
use shm_types::SetpointTrajectory;
use weaver_limits::safety::{validate_trajectory, JoinState, RefusalReason, TrajectoryLimits};

const DELTA: [f64; 7] = [0.3, -0.2, 0.25, 0.3, -0.3, 0.2, 0.3];

/// A robot moving on a valid decision 1 for `ms` milliseconds.
fn moving(ms: u64) -> (Robot, Moves, Box<SetpointTrajectory>) {
    let mut robot = Robot::new(HOME);
    let mut moves = Moves::default();
    let v1 = moves.start_at_rest(HOME, DELTA, T0 + 2 * MS);
    robot.core.deliver(&decision(1, &v1), T0).unwrap();
    robot.run_ms(ms);
    assert_eq!(robot.last.unwrap().status, PluginStatus::Tracking);
    assert_eq!(robot.core.feedback().active_decision_seq, 1);
    (robot, moves, v1)
}

/// Delivers `hostile` as decision 2 mid-motion and checks: refused for `reason` only, the first
/// trajectory runs to its end and is held, every finite difference inside the limits.
fn refused_mid_motion(
    what: &str,
    mut robot: Robot,
    v1: &SetpointTrajectory,
    hostile: &SetpointTrajectory,
    reason: RefusalReason,
) {
    let now = robot.t_ns;
    let _ = robot.core.deliver(&decision(2, hostile), now);
    let end = robot.run_until_holding(300);
    let stats = robot.core.stats();
    assert_eq!(stats.refused(reason), 1, "{what}: {stats:?}");
    let total: u64 = stats.refusals_by_reason.iter().sum();
    assert_eq!(total, 1, "{what}: only {reason:?}: {stats:?}");
    let fb = robot.core.feedback();
    assert_eq!(fb.last_refusal, Some((reason, 2)), "{what}");
    assert_eq!((fb.refusals, fb.active_decision_seq), (1, 0), "{what}");
    assert_eq!(stats.trajectories_activated, 1, "{what}");
    assert_eq!(end.status, PluginStatus::HoldingEnd, "{what}");
    let last = v1.n_samples as usize - 1;
    assert_eq!(
        end.q_rad[..],
        v1.position(last)[..7],
        "{what}: finished, then held"
    );
    robot.assert_within_limits(what);
}

#[test]
fn step_between_two_samples_is_refused() {
    let (robot, mut moves, v1) = moving(100);
    let mut h = moves.continuation(robot.t_ns + 2 * MS, [0.1; 7]);
    for k in 50..h.n_samples as usize {
        h.positions[k * 8] += 0.3;
    }
    refused_mid_motion("0.3 rad step", robot, &v1, &h, RefusalReason::Velocity);
}

#[test]
fn microsecond_period_is_refused() {
    let (robot, mut moves, v1) = moving(100);
    let mut h = moves.continuation(robot.t_ns + 2 * MS, [0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    h.period_ns = 1_000;
    refused_mid_motion(
        "1 µs period",
        robot,
        &v1,
        &h,
        RefusalReason::PeriodOutOfRange,
    );
}

#[test]
fn ending_while_moving_is_refused() {
    let (robot, _moves, v1) = moving(100);
    // 5 rad/s² for 200 ms (1 rad/s), then 100 ms at 1 rad/s: ends still moving.
    let h = joint0_profile(HOME, robot.t_ns + 2 * MS, 300, |k| {
        if k <= 200 {
            5.0
        } else {
            0.0
        }
    });
    refused_mid_motion("ends at 1 rad/s", robot, &v1, &h, RefusalReason::EndsMoving);
}

// The gripper's rate is a limit between samples as well: a jump (a broken or hostile daemon
// commanding the gripper shut in one sample) or a stated rate beyond 1.25/s is refused, while a
// ramp at exactly the rate passes.
#[test]
fn a_gripper_jump_or_overspeed_between_samples_is_refused() {
    let (robot, _moves, v1) = moving(100);
    let limits = TrajectoryLimits::default();
    let ramp = |rate: f64| {
        let mut h = joint0_profile(HOME, robot.t_ns + 2 * MS, 300, |_| 0.0);
        for k in 0..300 {
            let g = (k as f64 * rate * 1e-3).min(0.2);
            h.positions[k * 8 + 7] = g;
            h.velocities[k * 8 + 7] = if k > 0 && g < 0.2 { rate } else { 0.0 };
        }
        h
    };
    assert_eq!(
        weaver_limits::safety::validate_shape(&ramp(1.25), &limits),
        Ok(())
    );
    let fast = ramp(1.3);
    let r = weaver_limits::safety::validate_shape(&fast, &limits).unwrap_err();
    assert_eq!(
        (r.reason, r.sample, r.joint),
        (RefusalReason::Velocity, 1, 7),
        "{r:?}"
    );
    // A jump with the stated rate left at zero: caught by the step between samples.
    let mut jump = ramp(0.0);
    for k in 150..300 {
        jump.positions[k * 8 + 7] = 0.2;
    }
    let r = weaver_limits::safety::validate_shape(&jump, &limits).unwrap_err();
    assert_eq!(
        (r.reason, r.sample, r.joint),
        (RefusalReason::Velocity, 150, 7),
        "{r:?}"
    );
    assert!((r.value - 200.0).abs() < 1e-6, "{r:?}");
    refused_mid_motion("gripper jump", robot, &v1, &jump, RefusalReason::Velocity);
}

#[test]
fn gripper_still_moving_at_the_end_is_refused() {
    // Joints at rest, the gripper closing at its 1.25/s up to the last sample: holding that
    // sample would stop the gripper dead mid-stroke (the generator's late-flip bug emitted these).
    let (robot, _moves, v1) = moving(100);
    let mut h = joint0_profile(HOME, robot.t_ns + 2 * MS, 300, |_| 0.0);
    for k in 0..300 {
        h.positions[k * 8 + 7] = (k as f64 * 1.25e-3).min(0.2);
        h.velocities[k * 8 + 7] = if k > 0 && k * 125 <= 20_000 {
            1.25
        } else {
            0.0
        };
    }
    // At rest from sample 160 on: accepted by the shape check.
    let limits = TrajectoryLimits::default();
    assert_eq!(weaver_limits::safety::validate_shape(&h, &limits), Ok(()));
    // Still moving into the last sample, by its carried rate or only by its positions.
    let mut moving_rate = h.clone();
    moving_rate.n_samples = 120;
    let mut moving_fd = moving_rate.clone();
    moving_fd.velocities[119 * 8 + 7] = 0.0;
    for (what, t) in [
        ("carried rate", &moving_rate),
        ("finite difference", &moving_fd),
    ] {
        let r = weaver_limits::safety::validate_shape(t, &limits).unwrap_err();
        assert_eq!(
            (r.reason, r.sample, r.joint),
            (RefusalReason::EndsMoving, 119, 7),
            "{what}: {r:?}"
        );
        assert!((r.value - 1.25).abs() < 1e-9, "{what}: {r:?}");
    }
    refused_mid_motion(
        "gripper ends moving",
        robot,
        &v1,
        &moving_fd,
        RefusalReason::EndsMoving,
    );
}

#[test]
fn acceleration_beyond_the_limit_is_refused() {
    let (robot, _moves, v1) = moving(100);
    // 60 rad/s² (limit 15) for 20 ms, then -60 for 20 ms: ends at rest.
    let h = joint0_profile(HOME, robot.t_ns + 2 * MS, 41, |k| {
        if k <= 20 {
            60.0
        } else {
            -60.0
        }
    });
    refused_mid_motion("60 rad/s²", robot, &v1, &h, RefusalReason::Acceleration);
}

#[test]
fn late_delivery_is_never_joined_mid_motion() {
    let (robot, mut moves, v1) = moving(200);
    // Valid in every other respect: planned from decision 1's state 120 ms ago.
    let h = moves.continuation(robot.t_ns - 120 * MS, [0.1; 7]);
    refused_mid_motion("120 ms late", robot, &v1, &h, RefusalReason::Late);
}

#[test]
fn position_beyond_a_joint_limit_is_refused() {
    let (robot, mut moves, v1) = moving(100);
    let mut h = moves.continuation(robot.t_ns + 2 * MS, [0.1; 7]);
    h.positions[20 * 8 + 3] = 0.1; // joint 4's upper limit is -0.0698
    refused_mid_motion(
        "beyond limit",
        robot,
        &v1,
        &h,
        RefusalReason::PositionOutsideLimits,
    );
}

#[test]
fn too_early_duplicate_and_off_grid_are_refused() {
    let (robot, mut moves, v1) = moving(100);
    let h = moves.continuation(robot.t_ns + 10_000 * MS, [0.1; 7]);
    refused_mid_motion("10 s ahead", robot, &v1, &h, RefusalReason::TooEarly);

    let (mut robot, mut moves, v1) = moving(100);
    // Decision 1 again (a duplicate delivery).
    assert_eq!(
        robot
            .core
            .deliver(&decision(1, &v1), robot.t_ns)
            .unwrap_err()
            .reason,
        RefusalReason::StaleSequence
    );
    robot
        .core
        .deliver(&decision(1, &v1), robot.t_ns)
        .unwrap_err();
    let stats = robot.core.stats();
    assert_eq!(stats.refused(RefusalReason::StaleSequence), 2);
    let mut h = moves.continuation(robot.t_ns + 2 * MS, [0.1; 7]);
    h.activation_ns += 400_000; // 0.4 ms off decision 1's grid while it moves
    let now = robot.t_ns;
    robot.core.deliver(&decision(3, &h), now).unwrap();
    robot.run_until_holding(100);
    let stats = robot.core.stats();
    assert_eq!(stats.refused(RefusalReason::OffGrid), 1, "{stats:?}");
    assert_eq!(stats.trajectories_activated, 1);
    robot.assert_within_limits("off grid");
}

/// Decision `seq` carrying no setpoints (`trajectory.n_samples = 0`), as the daemon sends for a
/// replayed batch (`fallback_replayed_batch`) or a fallback without a robot state.
fn without_setpoints(seq: u64) -> Box<shm_types::PlanDecision> {
    let mut d = decision(seq, &zeroed::<SetpointTrajectory>());
    d.trajectory.n_samples = 0;
    d
}

#[test]
fn a_decision_without_setpoints_is_no_refusal_and_keeps_the_motion() {
    // Decision 1 runs; decision 2 is refused; decisions 3..=5 carry no setpoints on purpose
    // (replayed batches) before the next RobotState. The daemon's self-check re-plans when
    // `last_refused_decision_seq` is the seq it chains onto (2): the empty decisions must not
    // overwrite it, count as refusals, or touch what is executed.
    let (mut robot, mut moves, v1) = moving(100);
    let mut h = moves.continuation(robot.t_ns + 2 * MS, [0.1; 7]);
    for k in 50..h.n_samples as usize {
        h.positions[k * 8] += 0.3;
    }
    let now = robot.t_ns;
    assert_eq!(
        robot
            .core
            .deliver(&decision(2, &h), now)
            .unwrap_err()
            .reason,
        RefusalReason::Velocity
    );
    let refused = robot.core.feedback();
    assert_eq!(refused.last_refusal, Some((RefusalReason::Velocity, 2)));
    assert_eq!((refused.refusals, refused.active_decision_seq), (1, 1));
    let before = robot.core.stats();
    for seq in 3..=5 {
        robot.run_ms(3);
        let now = robot.t_ns;
        assert_eq!(robot.core.deliver(&without_setpoints(seq), now), Ok(()));
        let s = robot.run_ms(2);
        assert_eq!(s.status, PluginStatus::Tracking, "decision {seq}");
        assert_eq!(robot.core.feedback(), refused, "decision {seq}");
        let stats = robot.core.stats();
        assert_eq!(
            (
                stats.refusals_by_reason,
                stats.last_refused_decision_seq,
                stats.decisions_rejected,
                stats.switches_refused,
                stats.trajectories_forwarded,
                stats.active_decision_seq,
            ),
            (
                before.refusals_by_reason,
                2,
                before.decisions_rejected,
                before.switches_refused,
                before.trajectories_forwarded,
                1
            ),
            "decision {seq}: {stats:?}"
        );
        assert_eq!(
            stats.decisions_received,
            before.decisions_received + seq - 2
        );
    }
    // Decision 1 runs to its end and is held, as if nothing had arrived.
    let end = robot.run_until_holding(50);
    assert_eq!(end.status, PluginStatus::HoldingEnd);
    assert_eq!(end.q_rad[..], v1.position(v1.n_samples as usize - 1)[..7]);
    let stats = robot.core.stats();
    assert_eq!(stats.trajectories_activated, 1);
    assert_eq!(stats.refusals_by_reason.iter().sum::<u64>(), 1);
    assert_eq!(
        robot.core.feedback().last_refusal,
        Some((RefusalReason::Velocity, 2))
    );
    robot.assert_within_limits("empty decisions mid-motion");
}

#[test]
fn a_decision_without_setpoints_leaves_a_pending_trajectory_and_shows_the_daemon_alive() {
    let (mut robot, mut moves, _v1) = moving(100);
    // Decision 2 is pending (activation 40 ms ahead) when decision 3, without setpoints,
    // arrives: 2 still activates, nothing is superseded.
    let v2 = moves.continuation(robot.t_ns + 40 * MS, [-0.1; 7]);
    robot.core.deliver(&decision(2, &v2), robot.t_ns).unwrap();
    robot.run_ms(5);
    let now = robot.t_ns;
    robot.core.deliver(&without_setpoints(3), now).unwrap();
    while robot.t_ns <= v2.activation_ns + MS {
        robot.step();
    }
    let stats = robot.core.stats();
    assert_eq!(stats.active_decision_seq, 2, "{stats:?}");
    assert_eq!(
        (stats.trajectories_activated, stats.trajectories_superseded),
        (2, 0)
    );
    assert_eq!(stats.refusals_by_reason.iter().sum::<u64>(), 0);
    let end = robot.run_until_holding(0);
    assert_eq!(end.q_rad[..], v2.position(v2.n_samples as usize - 1)[..7]);
    // Holding: a daemon answering (replayed batches) without setpoints is alive, not stale.
    let mut seq = 3;
    let until = robot.t_ns + 3_000 * MS;
    while robot.t_ns < until {
        seq += 1;
        let now = robot.t_ns;
        robot.core.deliver(&without_setpoints(seq), now).unwrap();
        let s = robot.run_ms(500);
        assert_eq!(s.status, PluginStatus::HoldingEnd, "decision {seq}");
    }
    let s = robot.run_ms(1_600);
    assert_eq!(s.status, PluginStatus::HoldingStale, "and stale without");
    assert_eq!(robot.core.stats().refusals_by_reason.iter().sum::<u64>(), 0);
    robot.assert_within_limits("pending + empty");
}

#[test]
fn a_malformed_decision_without_setpoints_is_still_refused() {
    use shm_types::header::MessageKind;
    use shm_types::limits::MAX_SETPOINT_SAMPLES;
    let (mut robot, _moves, _v1) = moving(50);
    type Spoil = fn(&mut shm_types::PlanDecision);
    let cases: [(&str, u64, Spoil, RefusalReason); 4] = [
        (
            "bad magic",
            2,
            |d| d.header.magic ^= 1,
            RefusalReason::InvalidMessage,
        ),
        (
            "wrong kind",
            3,
            |d| d.header.kind = MessageKind::RobotState as u16,
            RefusalReason::InvalidMessage,
        ),
        (
            "n_samples above the capacity",
            4,
            |d| d.trajectory.n_samples = MAX_SETPOINT_SAMPLES as u32 + 1,
            RefusalReason::InvalidMessage,
        ),
        ("repeated sequence", 1, |_| {}, RefusalReason::StaleSequence),
    ];
    for (k, (what, seq, spoil, reason)) in cases.into_iter().enumerate() {
        let mut d = without_setpoints(seq);
        spoil(&mut d);
        let now = robot.t_ns;
        assert_eq!(
            robot.core.deliver(&d, now).map_err(|r| r.reason),
            Err(reason),
            "{what}"
        );
        let fb = robot.core.feedback();
        assert_eq!(fb.last_refusal, Some((reason, seq)), "{what}");
        assert_eq!(fb.refusals, k as u64 + 1, "{what}");
        assert_eq!(fb.active_decision_seq, 1, "{what}");
        robot.run_ms(2);
    }
    let stats = robot.core.stats();
    assert_eq!(stats.decisions_rejected, 4, "{stats:?}");
    robot.run_until_holding(1);
    robot.assert_within_limits("malformed empty decisions");
}

#[test]
fn valid_switch_mid_motion_is_joined_inside_the_limits() {
    let (mut robot, mut moves, _v1) = moving(150);
    let h = moves.continuation(
        robot.t_ns + 2 * MS,
        [-0.2, 0.1, -0.3, -0.2, 0.3, -0.1, -0.2],
    );
    robot.core.deliver(&decision(2, &h), robot.t_ns).unwrap();
    robot.run_ms(10);
    assert_eq!(robot.core.feedback().active_decision_seq, 2);
    let end = robot.run_until_holding(100);
    let stats = robot.core.stats();
    assert_eq!(
        (
            stats.trajectories_activated,
            stats.refusals_by_reason.iter().sum::<u64>()
        ),
        (2, 0)
    );
    assert_eq!(end.q_rad[..], h.position(h.n_samples as usize - 1)[..7]);
    let worst = robot.assert_within_limits("valid switch");
    // The daemon's smoother plans at 0.9 / 0.4 / 0.05 of the limits; the join adds nothing.
    assert!(worst.acceleration < 0.41 && worst.jerk < 0.051, "{worst:?}");
}

#[test]
fn small_offset_from_rest_is_blended_not_stepped() {
    let mut robot = Robot::new(HOME);
    robot.run_ms(20);
    let mut moves = Moves::default();
    // Planned from a measured position 1.5 mrad away on every joint (a restarted daemon).
    let q_meas: [f64; 7] = std::array::from_fn(|j| HOME[j] + 1.5e-3);
    let h = moves.start_at_rest(q_meas, DELTA, robot.t_ns + 2 * MS);
    robot.core.deliver(&decision(1, &h), robot.t_ns).unwrap();
    robot.run_ms(2);
    let first = robot.step();
    assert_eq!(first.status, PluginStatus::Tracking);
    for j in 0..7 {
        assert!(
            (first.q_rad[j] - HOME[j]).abs() < 1e-15,
            "starts where it holds, not at the offset sample 0: {:?}",
            first.q_rad
        );
    }
    let end = robot.run_until_holding(100);
    assert_eq!(
        end.q_rad[..],
        h.position(h.n_samples as usize - 1)[..7],
        "offset gone at the end"
    );
    let worst = robot.assert_within_limits("blended start");
    // A step of 1.5 mrad would be 1.5 rad/s in one cycle and ~1500 rad/s² (100x the limit).
    assert!(worst.acceleration < 0.5, "{worst:?}");

    // Farther than the accepted offset: refused, holding unchanged.
    let mut robot = Robot::new(HOME);
    let far: [f64; 7] = std::array::from_fn(|j| HOME[j] + 5e-3);
    let h = moves.start_at_rest(far, DELTA, robot.t_ns + 2 * MS);
    robot.core.deliver(&decision(1, &h), robot.t_ns).unwrap();
    let s = robot.run_ms(500);
    assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, HOME));
    assert_eq!(
        robot.core.feedback().last_refusal,
        Some((RefusalReason::NotAtJoinState, 1))
    );
    robot.assert_within_limits("far offset");
}

#[test]
fn nothing_usable_before_the_first_report() {
    let mut core = PluginCore::new(PluginConfig::default());
    let mut moves = Moves::default();
    let h = moves.start_at_rest(HOME, DELTA, T0 + 2 * MS);
    core.deliver(&decision(1, &h), T0).unwrap();
    for k in 0..50 {
        let s = core.setpoint(T0 + k * MS);
        assert_eq!(s.status, PluginStatus::NoState);
        assert!(
            s.q_rad.iter().all(|v| v.is_nan()),
            "never zeros: {:?}",
            s.q_rad
        );
    }
    assert_eq!(
        core.feedback().last_refusal,
        Some((RefusalReason::NoMeasuredState, 1))
    );
}

#[test]
fn a_finished_trajectory_is_held_never_extrapolated() {
    let (mut robot, _moves, v1) = moving(10);
    robot.run_until_holding(0);
    let held = robot.commands.len();
    // Decision 1 arrived at T0; the stale timeout is 1.5 s.
    let s = robot.run_ms((T0 + 1_400 * MS - robot.t_ns) / MS);
    assert_eq!(s.status, PluginStatus::HoldingEnd);
    let s = robot.run_ms(200);
    assert_eq!(
        s.status,
        PluginStatus::HoldingStale,
        "no decision for 1.5 s"
    );
    let last = &v1.position(v1.n_samples as usize - 1)[..7];
    assert!(robot.commands[held - 1..].iter().all(|q| q[..] == *last));
    assert_eq!(robot.core.feedback().active_decision_seq, 0);
    robot.assert_within_limits("hold");
}

#[test]
fn the_daemons_generator_output_passes_the_shared_validator() {
    let limits = TrajectoryLimits::default();
    let mut moves = Moves::default();
    let mut rng = Rng(12);
    let mut prev = moves.start_at_rest(HOME, DELTA, T0);
    assert_eq!(
        validate_trajectory(&prev, &JoinState::at_rest(HOME), &limits),
        Ok(())
    );
    for case in 0..200 {
        let earliest = prev.activation_ns + rng.uniform(1.0, 700.0) as u64 * MS;
        let delta: [f64; 7] = std::array::from_fn(|_| rng.uniform(-0.4, 0.4));
        let (next, report) = moves.continuation_report(earliest, delta);
        let join = JoinState::from_trajectory(&prev, next.activation_ns);
        // Targets drift past the joint limits: the smoother clamps them and validates its own
        // output, so every trajectory it emits is executable (it used to emit 2 of these 200
        // with positions clamped by its guard, refused here for their acceleration).
        assert!(report.guard.is_clean(), "case {case}: {report:?}");
        assert_eq!(
            validate_trajectory(&next, &join, &limits),
            Ok(()),
            "case {case}"
        );
        prev = next;
    }
    // And the validator refuses the same trajectory joined from elsewhere.
    let off = JoinState::at_rest(std::array::from_fn(|j| HOME[j] + 0.01));
    let fresh = moves.start_at_rest(HOME, DELTA, T0);
    assert_eq!(
        validate_trajectory(&fresh, &off, &limits)
            .unwrap_err()
            .reason,
        RefusalReason::NotAtJoinState
    );
}

#[test]
fn refusal_codes_are_stable() {
    let expected = [
        (1, "invalid_message"),
        (2, "empty"),
        (3, "period_out_of_range"),
        (4, "position_outside_limits"),
        (5, "velocity"),
        (6, "acceleration"),
        (7, "jerk"),
        (8, "not_at_join_state"),
        (9, "ends_moving"),
        (10, "off_grid"),
        (11, "late"),
        (12, "too_early"),
        (13, "stale_sequence"),
        (14, "no_measured_state"),
    ];
    assert_eq!(RefusalReason::ALL.len(), expected.len());
    for (r, (code, name)) in RefusalReason::ALL.iter().zip(expected) {
        assert_eq!((r.code(), r.name()), (code, name));
        assert_eq!(RefusalReason::from_code(code), Some(*r));
    }
    assert_eq!(RefusalReason::from_code(0), None);
    assert_eq!(RefusalReason::from_code(15), None);
}
