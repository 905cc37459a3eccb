//! The switch onto a new trajectory beyond the joints' position join: the gripper's step from the
//! commanded gripper to sample 0 (first order: bounded by its rate limit, never blended). A
//! perfect 1 kHz robot follows [`adapters::PluginCore`] on an exact grid, as in `plugin_safety`.

// One copy of the helpers (shared-folder lookup, seeded RNG), beside the motion tests.
#[path = "../../motion/tests/common/mod.rs"]
mod common;
mod safety_common;

use adapters::{PluginCore, PluginStatus};
use safety_common::*;
use shm_types::SetpointTrajectory;
use weaver_limits::safety::{
    validate_join, validate_trajectory, BlendRates, JoinState, RefusalReason, TrajectoryLimits,
};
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

/// Index of the command given at `t_ns` in [`Robot::commands`] (one per ms from `T0`).
fn at(t_ns: u64) -> usize {
    ((t_ns - T0) / MS) as usize
}

// A daemon restarted against a holding arm plans from the measured position, 1 mrad off the held
// one on every joint; the plugin blends that offset out over 200 ms (quintic, 9.4 mrad/s at its
// steepest, 100 ms in). The daemon's next decisions chain onto its own commanded states, which do
// not contain the blend. Switching onto one restarted the blend at rest: a 9.4 mrad/s velocity
// step in one sample is 9.4 rad/s² (joint 1's limit is 7.5), so the plugin refused the daemon's
// valid decision. The switch now carries the blend's slope and curvature on.
/// Decision 1 from a measured position 1 mrad off the held HOME on every joint; decision 2 the
/// daemon's continuation 102 ms into decision 1's blend (near its steepest); decision 3 another,
/// 50 ms into decision 2's (continued) blend. Run until holding.
fn switches_during_the_blend() -> (Robot, [Box<SetpointTrajectory>; 3]) {
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    let mut moves = Moves::default();
    let q_meas: [f64; 7] = std::array::from_fn(|j| HOME[j] + 1e-3);
    let v1 = moves.start_at_rest(q_meas, DELTA, robot.t_ns + 2 * MS);
    robot.core.deliver(&decision(1, &v1), robot.t_ns).unwrap();
    robot.run_ms(100);
    let v2 = moves.continuation(robot.t_ns, [-0.2, 0.1, -0.3, -0.2, 0.3, -0.1, -0.2]);
    robot.core.deliver(&decision(2, &v2), robot.t_ns).unwrap();
    robot.run_ms(50);
    let v3 = moves.continuation(robot.t_ns, [0.1, 0.15, 0.1, 0.1, -0.1, 0.1, 0.1]);
    robot.core.deliver(&decision(3, &v3), robot.t_ns).unwrap();
    robot.run_until_holding(100);
    (robot, [v1, v2, v3])
}

// A daemon restarted against a holding arm plans from the measured position, 1 mrad off the held
// one on every joint; the plugin blends that offset out over 200 ms (quintic, 9.4 mrad/s at its
// steepest, 100 ms in). The daemon's next decisions chain onto its own commanded states, which do
// not contain the blend. Switching onto one restarted the blend at rest: a 9.4 mrad/s velocity
// step in one sample, 9400 rad/s³ of jerk (joint 1's limit is 3750), so the plugin refused the
// daemon's valid decision (and the next, chained onto it). The switch now continues the blend.
#[test]
fn a_switch_during_the_start_offset_blend_is_joined_inside_the_limits() {
    let (robot, [v1, v2, v3]) = switches_during_the_blend();
    let stats = robot.core.stats();
    assert_eq!(
        (
            stats.trajectories_activated,
            stats.switches_refused,
            stats.refusals_by_reason.iter().sum::<u64>()
        ),
        (3, 0, 0),
        "{stats:?}"
    );
    // It started where it held, and ends at the last decision's end: the offset is gone.
    assert_eq!(robot.commands[at(v1.activation_ns)], HOME);
    let end = robot.last.unwrap();
    assert_eq!(end.q_rad[..], v3.position(v3.n_samples as usize - 1)[..7]);
    // Every finite difference of what the loop commanded, across both switches, is inside the
    // limits; the smoother plans at 0.4 × the acceleration and 0.05 × the jerk limits, and the
    // blend adds at most ~0.15 rad/s² and ~8 rad/s³ to it.
    let worst = robot.assert_within_limits("switches during the blend");
    println!("worst finite difference / limit across the switches: {worst:?}");
    assert!(worst.acceleration < 0.45 && worst.jerk < 0.06, "{worst:?}");
    // The switches happened while the blend still held the command off the samples.
    for (t, name) in [(&v2, "v2"), (&v3, "v3")] {
        let c = robot.commands[at(t.activation_ns)];
        let off = (0..7).map(|j| (c[j] - t.position(0)[j]).abs());
        let off = off.fold(0.0, f64::max);
        assert!(off > 1e-4, "{name} joins mid-blend: {off}");
    }
}

// `JoinState::continuing` (what the daemon's self-check joins a chained decision to), given the
// state the plugin joined decision 1 to, is the loop's commanded history exactly, the carried
// blend included, and the validator passes both switches against it. Restarting the blend at rest
// (the old plugin) refuses the same switch for its jerk.
#[test]
fn the_daemons_join_model_is_the_commanded_history_across_switches_during_the_blend() {
    let (robot, [v1, v2, v3]) = switches_during_the_blend();
    let limits = TrajectoryLimits::default();
    let n = limits.blend_samples;
    let join1 = JoinState::at_rest(HOME);
    let join2 = JoinState::continuing(&v1, &join1, v2.activation_ns, n);
    let join3 = JoinState::continuing(&v2, &join2, v3.activation_ns, n);
    for (t, join, name) in [(&v2, &join2, "v2"), (&v3, &join3, "v3")] {
        let k = at(t.activation_ns);
        let commanded = [
            robot.commands[k - 2],
            robot.commands[k - 1],
            robot.commands[k],
        ];
        assert_eq!(join.q_rad, commanded, "{name}");
        assert_eq!(validate_trajectory(t, join, &limits), Ok(()), "{name}");
        assert!(join.blend.slope.iter().all(|v| *v != 0.0), "{name}");
    }
    let restarted = JoinState {
        blend: BlendRates::default(),
        ..join2
    };
    let r = validate_trajectory(&v2, &restarted, &limits).unwrap_err();
    assert_eq!((r.reason, r.sample), (RefusalReason::Jerk, 1), "{r:?}");
}

// The daemon's model of the gripper it chains onto is known however soon after the last
// activation the next one comes: within two periods the history reaches back before the last
// trajectory, to the measured state it joined (gripper unknown there), and the last trajectory's
// own sample 0 stands in. Left unknown, the daemon's check of a gripper step depended on timing
// (its intake test failed under load only).
#[test]
fn the_chained_gripper_history_is_known_however_close_to_the_last_activation() {
    let limits = TrajectoryLimits::default();
    let mut moves = Moves::default();
    let v1 = gripper_shifted(&moves.start_at_rest(HOME, DELTA, T0), 0.3);
    for after_ms in [0, 1, 2, 50] {
        let act = T0 + after_ms * MS;
        let join = JoinState::continuing(&v1, &JoinState::at_rest(HOME), act, 200);
        assert_eq!(join.gripper, Some([0.3; 3]), "{after_ms} ms");
        // A next trajectory starting the gripper at 0 is refused at every one of them.
        let mut next = gripper_shifted(&v1, -0.3);
        next.activation_ns = act;
        let q: [f64; 7] = std::array::from_fn(|j| join.position()[j]);
        for k in 0..next.n_samples as usize {
            next.positions[k * 8..k * 8 + 7].copy_from_slice(&q);
        }
        let r = validate_join(&next, &join, &limits).unwrap_err();
        assert_eq!(
            (r.reason, r.joint),
            (RefusalReason::Velocity, 7),
            "{after_ms} ms"
        );
    }
}

/// The object in the grasp stops the gripper at this closedness.
const BLOCKED_AT: f64 = 0.4;

/// A plugin holding at `HOME` that executed `close` to its end while the gripper, blocked by an
/// object, reported at most [`BLOCKED_AT`] (the joints track exactly); and the time after it.
fn closed_on_an_object(close: &SetpointTrajectory) -> (PluginCore, u64) {
    let mut robot = Robot::new(HOME);
    robot.core.deliver(&decision(1, close), T0).unwrap();
    let mut t = T0;
    for _ in 0..close.n_samples as u64 + 20 {
        let s = robot.core.setpoint(t);
        robot
            .core
            .report_state(&s.q_rad, &[0.0; 7], s.gripper.min(BLOCKED_AT), t);
        t += MS;
    }
    (robot.core, t)
}

// A gripper stopped short of its command (an object in the grasp) reports less closedness than
// the plugin commands. The plugin reports both, and only a trajectory planned from the commanded
// gripper joins: one planned from the measured gripper would step the command open at the switch
// (refused). The daemon plans from `RobotState::commanded_gripper` (daemon `intake_safety`).
#[test]
fn the_published_state_carries_the_commanded_gripper_a_replan_must_start_from() {
    let mut moves = Moves::default();
    let mut jt = JointTargets {
        n_targets: 3,
        ..Default::default()
    };
    for k in 0..3 {
        jt.q_rad[k] = HOME;
        jt.gripper[k] = 1.0;
    }
    let mut close: Box<SetpointTrajectory> = zeroed();
    moves
        .gen
        .generate(
            &CommandedState::at_rest(HOME, 0.0),
            &jt,
            T0 + 2 * MS,
            &mut close,
        )
        .unwrap();
    let last = close.n_samples as usize - 1;
    assert_eq!(
        close.position(last)[7],
        1.0,
        "the close command ends closed"
    );

    let (core, _) = closed_on_an_object(&close);
    let state = core.robot_state(1).expect("a report was made");
    assert_eq!(state.gripper, BLOCKED_AT);
    assert_eq!(state.commanded_gripper, 1.0);
    assert_eq!(state.active_decision_seq, 0, "holding after the close");

    // The daemon re-plans at rest from the published state: from the commanded gripper the new
    // trajectory joins; from the measured one it would open the command by 0.6 at once.
    for (gripper, joins) in [(state.commanded_gripper, true), (state.gripper, false)] {
        let (mut core, mut t) = closed_on_an_object(&close);
        let replan = moves.through(&CommandedState::at_rest(HOME, gripper), &[HOME], t + 2 * MS);
        core.deliver(&decision(2, &replan), t).unwrap();
        for _ in 0..10 {
            let _ = core.setpoint(t);
            t += MS;
        }
        let stats = core.stats();
        assert_eq!(
            stats.trajectories_activated,
            if joins { 2 } else { 1 },
            "gripper {gripper}: {stats:?}"
        );
        if !joins {
            assert_eq!(
                core.feedback().last_refusal,
                Some((RefusalReason::Velocity, 2))
            );
        }
    }
}

// A loop that ticks between the samples' instants (phase φ of the 1 ms grid) interpolates on
// both sides of a switch: it steps the gripper by (1 − φ)(g0 − c1) + φ(g1 − c2). A trajectory
// whose sample 0 and every later step are within the rate limit, but whose sample 1 is two
// steps from the gripper held at the switch, therefore commands nearly twice the rate just after
// the switch on a loop at φ = 0.9; it is refused at sample 1.
#[test]
fn the_gripper_step_just_after_the_switch_is_bounded_for_a_loop_between_samples() {
    let mut moves = Moves::default();
    let act = T0 + 2 * MS;
    let mut ramp = moves.through(&CommandedState::at_rest(HOME, 0.0), &[HOME], act);
    let n = ramp.n_samples as usize;
    for k in 0..n {
        let g = (k as f64 + 1.0).min(50.0) * 1.2e-3;
        ramp.positions[k * 8 + 7] = g;
        ramp.velocities[k * 8 + 7] = if k < 49 { 1.2 } else { 0.0 };
    }
    let limits = TrajectoryLimits::default();
    let r = validate_trajectory(&ramp, &JoinState::holding(HOME, 0.0), &limits).unwrap_err();
    assert_eq!(
        (r.reason, r.sample, r.joint),
        (RefusalReason::Velocity, 1, 7),
        "{r:?}"
    );

    // The loop at φ = 0.9 keeps holding: the gripper never steps.
    let mut core = PluginCore::new(Default::default());
    core.report_state(&HOME, &[0.0; 7], 0.0, T0);
    core.deliver(&decision(1, &ramp), T0).unwrap();
    let mut grip = Vec::new();
    for k in 0..200 {
        let t = T0 + k * MS + 900_000;
        let s = core.setpoint(t);
        core.report_state(&s.q_rad, &[0.0; 7], s.gripper, t);
        grip.push(s.gripper);
    }
    assert_eq!(core.stats().trajectories_activated, 0);
    assert!(max_gripper_rate(&grip) <= GRIPPER_RATE_MAX * (1.0 + FD_SLACK));
}
