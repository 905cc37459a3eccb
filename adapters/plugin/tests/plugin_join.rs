//! The switch onto a new trajectory beyond the joints' position join: the gripper's step from the
//! commanded gripper to sample 0 (first order: bounded by its rate limit, never blended). A
//! perfect 1 kHz robot follows [`adapters::PluginCore`] on an exact grid, as in `plugin_safety`.

// One copy of the helpers (shared-folder lookup, seeded RNG), beside the motion tests.
#[path = "../../motion/tests/common/mod.rs"]
mod common;
mod safety_common;

use adapters::PluginStatus;
use safety_common::*;
use shm_types::SetpointTrajectory;
use weaver_limits::safety::{validate_join, JoinState, RefusalReason, TrajectoryLimits};
use weaver_motion::command::JointTargets;
use weaver_motion::smoothing::CommandedState;

const DELTA: [f64; 7] = [0.3, -0.2, 0.25, 0.3, -0.3, 0.2, 0.3];
/// The validator's gripper rate limit [1/s], written out (not read from the code under test).
const GRIPPER_RATE_MAX: f64 = 1.25;

/// `t` with every gripper sample moved by `dg` (its shape stays valid: the rates are unchanged).
fn gripper_shifted(t: &SetpointTrajectory, dg: f64) -> Box<SetpointTrajectory> {
    let mut out = Box::new(*t);
    for k in 0..t.n_samples as usize {
        out.positions[k * 8 + 7] += dg;
    }
    out
}

/// Steps `robot` `ms` times, returning the commanded gripper of each cycle.
fn run_gripper(robot: &mut Robot, ms: u64) -> Vec<f64> {
    (0..ms).map(|_| robot.step().gripper).collect()
}

/// The largest commanded gripper rate [1/s] of a 1 ms stream.
fn max_gripper_rate(stream: &[f64]) -> f64 {
    stream
        .windows(2)
        .map(|w| (w[1] - w[0]).abs() / 1e-3)
        .fold(0.0, f64::max)
}

#[test]
fn a_trajectory_joining_on_the_joints_but_stepping_the_gripper_is_refused() {
    // Holding at HOME, gripper 0 (the first report); decision 1 starts exactly at HOME on every
    // joint, its gripper 0.5 away at sample 0 and then constant (a valid shape on its own).
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    let mut moves = Moves::default();
    let base = moves.start_at_rest(HOME, DELTA, robot.t_ns + 2 * MS);
    let stepped = gripper_shifted(&base, 0.5);
    robot
        .core
        .deliver(&decision(1, &stepped), robot.t_ns)
        .unwrap();
    let grip = run_gripper(&mut robot, 300);
    let stats = robot.core.stats();
    assert_eq!(stats.refused(RefusalReason::Velocity), 1, "{stats:?}");
    assert_eq!(
        (stats.switches_refused, stats.trajectories_activated),
        (1, 0),
        "{stats:?}"
    );
    assert_eq!(
        robot.core.feedback().last_refusal,
        Some((RefusalReason::Velocity, 1))
    );
    let s = robot.last.unwrap();
    assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, HOME));
    assert!(grip.iter().all(|g| *g == 0.0), "the gripper never stepped");
    robot.assert_within_limits("gripper step refused");

    // The validator says where: sample 0, channel 7, 500/s.
    let limits = TrajectoryLimits::default();
    let r = validate_join(&stepped, &JoinState::holding(HOME, 0.0), &limits).unwrap_err();
    assert_eq!(
        (r.reason, r.sample, r.joint),
        (RefusalReason::Velocity, 0, 7)
    );
    assert!((r.value - 500.0).abs() < 1e-6, "{r:?}");
    // Unknown commanded gripper (the daemon joining a measured state): not checked.
    assert_eq!(
        validate_join(&stepped, &JoinState::at_rest(HOME), &limits),
        Ok(())
    );
}

#[test]
fn a_gripper_start_within_one_rate_limited_step_is_joined() {
    // 1.2e-3 from the held 0 in the 1 ms to sample 0 is 1.2/s (limit 1.25): accepted, and the
    // commanded gripper never moves faster than the limit. 1.3e-3 (1.3/s) is refused.
    let mut moves = Moves::default();
    for (dg, accepted) in [(1.2e-3, true), (1.3e-3, false)] {
        let mut robot = Robot::new(HOME);
        robot.run_ms(5);
        let base = moves.start_at_rest(HOME, DELTA, robot.t_ns + 2 * MS);
        let t = gripper_shifted(&base, dg);
        robot.core.deliver(&decision(1, &t), robot.t_ns).unwrap();
        let mut grip = vec![0.0];
        grip.extend(run_gripper(&mut robot, 600));
        let stats = robot.core.stats();
        if accepted {
            assert_eq!(stats.trajectories_activated, 1, "{dg}: {stats:?}");
            assert_eq!(stats.switches_refused, 0, "{dg}: {stats:?}");
            assert!((grip.last().unwrap() - dg).abs() < 1e-15, "{dg}");
            let rate = max_gripper_rate(&grip);
            assert!(rate <= GRIPPER_RATE_MAX * (1.0 + FD_SLACK), "{dg}: {rate}");
        } else {
            assert_eq!(stats.refused(RefusalReason::Velocity), 1, "{dg}: {stats:?}");
            assert!(grip.iter().all(|g| *g == 0.0), "{dg}");
        }
        robot.assert_within_limits("gripper within one step");
    }
    // Opening as well as closing, from a held 0.5.
    let limits = TrajectoryLimits::default();
    let base = moves.start_at_rest(HOME, DELTA, T0);
    for (dg, accepted) in [(-1.2e-3, true), (-1.3e-3, false)] {
        let t = gripper_shifted(&base, 0.5 + dg);
        let verdict = validate_join(&t, &JoinState::holding(HOME, 0.5), &limits);
        assert_eq!(verdict.is_ok(), accepted, "{dg}: {verdict:?}");
    }
}

#[test]
fn a_switch_mid_motion_must_continue_the_commanded_gripper() {
    // Decision 1 moves the joints and ramps the gripper 0 → 1 at the smoother's 1.25/s. 200 ms
    // in (gripper moving), the daemon's continuation from the commanded state joins; the same
    // continuation with its gripper 0.5 away is refused, and decision 1 runs to its end.
    let mut moves = Moves::default();
    let start = CommandedState::at_rest(HOME, 0.0);
    let mut jt = JointTargets {
        n_targets: 6,
        ..Default::default()
    };
    for k in 0..6 {
        jt.q_rad[k] = std::array::from_fn(|j| HOME[j] + DELTA[j] * (k + 1) as f64 / 6.0);
        jt.gripper[k] = 1.0;
    }
    let mut v1: Box<SetpointTrajectory> = zeroed();
    moves
        .gen
        .generate(&start, &jt, T0 + 2 * MS, &mut v1)
        .unwrap();
    for (dg, accepted) in [(0.0, true), (0.5, false)] {
        let mut robot = Robot::new(HOME);
        robot.core.deliver(&decision(1, &v1), T0).unwrap();
        let mut grip = vec![0.0];
        grip.extend(run_gripper(&mut robot, 200));
        let act = moves.gen.aligned_activation(robot.t_ns + 2 * MS);
        let s = moves.gen.commanded_state_at(act).unwrap();
        assert!(
            s.gripper > 0.1 && s.gripper < 0.9,
            "mid-ramp: {}",
            s.gripper
        );
        let next = moves.through(&s, &[HOME], act);
        let next = gripper_shifted(&next, if s.gripper + dg > 1.0 { -dg } else { dg });
        robot.core.deliver(&decision(2, &next), robot.t_ns).unwrap();
        grip.extend(run_gripper(&mut robot, 1_500));
        let stats = robot.core.stats();
        if accepted {
            assert_eq!(stats.trajectories_activated, 2, "{stats:?}");
            assert_eq!(stats.switches_refused, 0, "{stats:?}");
        } else {
            assert_eq!(stats.refused(RefusalReason::Velocity), 1, "{stats:?}");
            assert_eq!(
                (stats.trajectories_activated, stats.switches_refused),
                (1, 1),
                "{stats:?}"
            );
            let last = v1.n_samples as usize - 1;
            assert_eq!(robot.last.unwrap().q_rad[..], v1.position(last)[..7]);
        }
        let rate = max_gripper_rate(&grip);
        assert!(rate <= GRIPPER_RATE_MAX * (1.0 + FD_SLACK), "{dg}: {rate}");
        robot.assert_within_limits("gripper mid-motion switch");
    }
}
