//! `PluginCore::reset` (`weaver_plugin_reset`): a loop that stops and re-enters with the same
//! handle (libfranka's `control()` after a reflex and `automaticErrorRecovery()`, the arm perhaps
//! moved by hand meanwhile) gets the measured position as its first command again, and nothing
//! planned before the restart runs afterwards. A gap in the ticks (the restart's, or a loop that
//! stalls while holding) never starts a trajectory mid-motion: one whose activation fell in the
//! gap is refused late. The hold is latched only from a report inside the joint range (after
//! open or a reset). A perfect 1 kHz robot follows the core on an exact grid, as in
//! `plugin_safety`.

// One copy of the helpers (shared-folder lookup, seeded RNG), beside the motion tests.
#[path = "../../motion/tests/common/mod.rs"]
mod common;
mod safety_common;

use adapters::{PluginCore, PluginStatus};
use safety_common::*;
use weaver_limits::safety::RefusalReason;

const DELTA: [f64; 7] = [0.3, -0.2, 0.25, 0.3, -0.3, 0.2, 0.3];
/// Where the arm was moved by hand while the loop was down: neither HOME nor the trajectory's end.
const MOVED: [f64; 7] = [0.12, -0.41, 0.07, -2.2, 0.05, 1.7, 0.9];

/// The restarted loop: reports `q` (gripper `g`) once at the robot's clock, then commands.
fn restart_at(robot: &mut Robot, q: [f64; 7], g: f64) -> adapters::Setpoint {
    robot.core.report_state(&q, &[0.0; 7], g, robot.t_ns);
    robot.core.setpoint(robot.t_ns)
}

#[test]
fn after_a_reset_the_first_command_is_the_newly_measured_position() {
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    let mut moves = Moves::default();
    let traj = moves.start_at_rest(HOME, DELTA, robot.t_ns + 2 * MS);
    let last = traj.n_samples as usize - 1;
    let end: [f64; 7] = std::array::from_fn(|j| traj.position(last)[j]);
    robot.core.deliver(&decision(1, &traj), robot.t_ns).unwrap();
    let s = robot.run_ms(last as u64 + 20);
    assert_eq!((s.status, s.q_rad), (PluginStatus::HoldingEnd, end));
    robot.assert_within_limits("trajectory before the reflex");
    assert!((0..7).any(|j| (end[j] - MOVED[j]).abs() > 0.05));

    // The reflex: control() throws, the arm is moved, control() is entered again.
    robot.core.reset();
    robot.t_ns += 500 * MS;
    let s = robot.core.setpoint(robot.t_ns);
    assert_eq!(
        s.status,
        PluginStatus::NoState,
        "no command before the report"
    );
    assert!(s.q_rad.iter().all(|v| v.is_nan()) && s.gripper.is_nan());
    let s = restart_at(&mut robot, MOVED, 0.4);
    // Without reset: HoldingEnd at the old trajectory's last sample (a jump libfranka refuses).
    // The arm restarts where it was moved; the gripper keeps its last command (the reflex did
    // not move it, and an object may hold it short of the command: 0.4 measured).
    let gripper_cmd = traj.position(last)[7];
    assert_ne!(gripper_cmd, 0.4);
    assert_eq!(
        (s.status, s.q_rad, s.gripper),
        (PluginStatus::NoTrajectory, MOVED, gripper_cmd)
    );
    assert_eq!(robot.core.feedback().active_decision_seq, 0);
    let state = robot.core.robot_state(7).unwrap();
    assert_eq!(
        (state.commanded_gripper, state.plugin_status),
        (gripper_cmd, PluginStatus::NoTrajectory as u32)
    );
    // And it keeps holding the new position.
    for _ in 0..20 {
        let s = robot.step();
        assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, MOVED));
    }
}

#[test]
fn a_trajectory_delivered_before_a_reset_never_runs_after_it() {
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    let mut moves = Moves::default();
    // Decision 1 is taken by the loop (pending, activation 50 ms ahead); decision 2 is handed
    // over but not taken yet when the loop goes down.
    let first = moves.start_at_rest(HOME, DELTA, robot.t_ns + 50 * MS);
    robot
        .core
        .deliver(&decision(1, &first), robot.t_ns)
        .unwrap();
    robot.run_ms(2);
    let second = moves.start_at_rest(HOME, DELTA, robot.t_ns + 60 * MS);
    robot
        .core
        .deliver(&decision(2, &second), robot.t_ns)
        .unwrap();
    assert_eq!(robot.core.stats().trajectories_forwarded, 2);

    robot.core.reset();
    // Restarted at HOME again (not moved): both activations come and go; nothing may start.
    let s = restart_at(&mut robot, HOME, 0.0);
    assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, HOME));
    for _ in 0..200 {
        let s = robot.step();
        assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, HOME));
    }
    let stats = robot.core.stats();
    assert_eq!(stats.trajectories_activated, 0, "{stats:?}");
    // Both dropped, counted as superseded (never refused: nothing was wrong with them).
    assert_eq!(
        (stats.trajectories_superseded, stats.switches_refused),
        (2, 0),
        "{stats:?}"
    );

    // A decision after the restart, from the new hold, runs as usual.
    let third = moves.start_at_rest(HOME, DELTA, robot.t_ns + 2 * MS);
    robot
        .core
        .deliver(&decision(3, &third), robot.t_ns)
        .unwrap();
    robot.run_ms(10);
    assert_eq!(robot.core.stats().trajectories_activated, 1);
    assert_eq!(robot.core.feedback().active_decision_seq, 3);
}

#[test]
fn a_trajectory_delivered_between_reset_and_restart_never_starts_mid_motion() {
    // The loop goes down (control() threw), the daemon publishes a move 2 ms ahead meanwhile, and
    // the loop re-enters `gap` later: from 20 ms (a 0.5 mrad step) to past the whole move.
    for gap_ms in [20, 50, 300, 2_000] {
        let mut robot = Robot::new(HOME);
        robot.run_ms(5);
        robot.core.reset();
        let mut moves = Moves::default();
        let traj = moves.start_at_rest(HOME, DELTA, robot.t_ns + 2 * MS);
        robot.core.deliver(&decision(1, &traj), robot.t_ns).unwrap();
        robot.t_ns += gap_ms * MS;
        let s = restart_at(&mut robot, HOME, 0.0);
        // Without the bound: Tracking at sample gap − 2 (or HoldingEnd at its last sample).
        assert_eq!(
            (s.status, s.q_rad),
            (PluginStatus::NoTrajectory, HOME),
            "gap {gap_ms} ms"
        );
        let stats = robot.core.stats();
        assert_eq!(stats.refused(RefusalReason::Late), 1, "gap {gap_ms} ms");
        assert_eq!(stats.trajectories_activated, 0, "gap {gap_ms} ms");
        assert_eq!(
            robot.core.feedback().last_refusal,
            Some((RefusalReason::Late, 1))
        );
        for _ in 0..20 {
            let s = robot.step();
            assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, HOME));
        }
    }
}

#[test]
fn a_loop_stalled_while_holding_keeps_holding_instead_of_starting_mid_motion() {
    // The trajectory is taken (pending, 2 ms ahead), then no tick comes for `stall` (an overrun).
    // A tick exactly one period past the activation still joins: the commands skipped are the
    // hold, which sample 0 equals, so the stream is the validated one.
    for (stall_ns, joins) in [
        (2 * MS, true),
        // The loop's time counts whole periods: 1 ns over is the same tick, half a period over
        // is the next one.
        (2 * MS + 1, true),
        (2 * MS + MS / 2 + 1, false),
        (3 * MS, false),
        (50 * MS, false),
        (500 * MS, false),
    ] {
        let what = format!("stall {stall_ns} ns");
        let mut robot = Robot::new(HOME);
        robot.run_ms(5);
        let mut moves = Moves::default();
        let traj = moves.start_at_rest(HOME, DELTA, robot.t_ns + 2 * MS);
        robot.core.deliver(&decision(1, &traj), robot.t_ns).unwrap();
        let s = robot.step();
        assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, HOME));
        robot.t_ns += stall_ns;
        let s = robot.step();
        let stats = robot.core.stats();
        if joins {
            assert_eq!(s.status, PluginStatus::Tracking, "{what}");
            assert_eq!(s.q_rad[..], traj.position(1)[..7], "{what}");
            robot.run_until_holding(5);
        } else {
            // Without the bound: Tracking, `stall` − 1 samples into the move.
            assert_eq!(
                (s.status, s.q_rad),
                (PluginStatus::NoTrajectory, HOME),
                "{what}"
            );
            if stall_ns <= adapters::LOOP_STALL_PERIODS * MS {
                assert_eq!(stats.refused(RefusalReason::Late), 1, "{what}");
            } else {
                // A stall: held as a slow loop is, the pending trajectory dropped before it
                // could be refused late.
                assert_eq!(stats.loop_rate_faults, 1, "{what}");
                assert_eq!(stats.trajectories_superseded, 1, "{what}");
            }
            robot.run_ms(20);
        }
        assert_eq!(stats.trajectories_activated, u64::from(joins), "{what}");
        // The stream the robot received: holding, or the validated one (the stall moved nothing).
        robot.assert_within_limits(&what);
    }
}

#[test]
fn a_loop_between_the_samples_still_joins_within_its_first_sample_interval() {
    // Ticks at phase φ of the trajectories' 1 ms grid, the trajectory taken at the tick just after
    // its activation (φ into its first interval), or one full period after it on the grid (the
    // previous tick commanded the join point): both join, inside the limits. One nanosecond more
    // than a period is late.
    for (phase_ns, late_by_ns, joins) in [
        (100_000, 100_000, true),
        (500_000, 500_000, true),
        (900_000, 900_000, true),
        (0, MS, true),
        (0, MS + 1, false),
        (500_000, MS + 500_000, false),
    ] {
        let what = format!("phase {phase_ns} ns, taken {late_by_ns} ns after its activation");
        let mut robot = Robot::new(HOME);
        robot.t_ns += phase_ns;
        // The plugin's time base keeps the phase it started with (it follows a shift only
        // slowly): a loop at phase φ is one that starts there, after a reset.
        robot.core.reset();
        robot.core.report_state(&HOME, &[0.0; 7], 0.0, robot.t_ns);
        robot.run_ms(5);
        let act = robot.t_ns - late_by_ns;
        let mut moves = Moves::default();
        let traj = moves.start_at_rest(HOME, DELTA, act);
        robot.core.deliver(&decision(1, &traj), robot.t_ns).unwrap();
        let s = robot.step();
        let stats = robot.core.stats();
        assert_eq!(stats.trajectories_activated, u64::from(joins), "{what}");
        if joins {
            // The first command is inside the first sample interval (linear between 0 and 1).
            let frac = (late_by_ns % MS) as f64 / MS as f64;
            let k = (late_by_ns / MS) as usize;
            for j in 0..7 {
                let (a, b) = (traj.position(k)[j], traj.position(k + 1)[j]);
                let expected = a + (b - a) * frac;
                assert!((s.q_rad[j] - expected).abs() < 1e-9, "{what}: joint {j}");
            }
            robot.run_until_holding(5);
        } else {
            assert_eq!(stats.refused(RefusalReason::Late), 1, "{what}");
            assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, HOME));
        }
        robot.assert_within_limits(&what);
    }
}

#[test]
fn a_report_outside_the_joint_range_is_never_held() {
    let mut beyond = HOME;
    beyond[3] = Q_MAX[3] + 0.01;
    let mut below = HOME;
    below[5] = Q_MIN[5] - 1e-6;
    let garbage = [[1e300; 7], [-1e300; 7], beyond, below, [f64::INFINITY; 7]];
    let mut core = PluginCore::new(Default::default());
    // Just inside the range (inside the 0.03 rad margin too): where the arm is, so it is held.
    let mut near = HOME;
    near[0] = Q_MAX[0] - 0.01;
    for restart in [false, true] {
        let t0 = if restart { T0 + 100 * MS } else { T0 };
        if restart {
            core.reset();
        }
        for (i, q) in garbage.iter().enumerate() {
            core.report_state(q, &[0.0; 7], 0.0, t0 + i as u64 * MS);
            let s = core.setpoint(t0 + i as u64 * MS);
            // Without the range check: NoTrajectory, commanding the report.
            assert_eq!(s.status, PluginStatus::NoState, "{q:?} (reset {restart})");
            assert!(s.q_rad.iter().all(|v| v.is_nan()), "{:?}", s.q_rad);
            let published = core.robot_state(1).unwrap();
            assert_eq!(published.plugin_status, PluginStatus::NoState as u32);
        }
        core.report_state(&near, &[0.0; 7], 0.0, t0 + 10 * MS);
        let s = core.setpoint(t0 + 10 * MS);
        assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, near));
        // Latched: a later garbage report changes nothing.
        core.report_state(&[1e300; 7], &[0.0; 7], 0.0, t0 + 11 * MS);
        let s = core.setpoint(t0 + 11 * MS);
        assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, near));
    }
}

// The published state carries what the loop commands, not what the arm measures: the daemon plans
// from it at rest. An arm 3 mrad off its command on joint 1 (a payload): NaN with nothing to
// command, then the latched hold (also after a reset, where the arm stands 3 mrad off that hold),
// the latest command while tracking, and the trajectory's last sample once it is held.
#[test]
fn the_published_state_carries_the_commanded_position() {
    const ERR: f64 = 3e-3;
    let mut core = PluginCore::new(adapters::PluginConfig::default());
    let mut t = T0;
    let off = |q: [f64; 7]| -> [f64; 7] {
        std::array::from_fn(|j| q[j] + if j == 0 { ERR } else { 0.0 })
    };
    // A report outside the joint range latches nothing: nothing to command.
    core.report_state(&[1e300; 7], &[0.0; 7], 0.0, t);
    let state = core.robot_state(1).unwrap();
    assert_eq!(state.plugin_status, PluginStatus::NoState as u32);
    assert!(state.commanded_q.iter().all(|v| v.is_nan()));
    assert_eq!(state.commanded_joints(), None);
    // The first plausible report is latched as the hold; the arm then lags it by ERR.
    core.report_state(&HOME, &[0.0; 7], 0.0, t);
    for _ in 0..5 {
        let s = core.setpoint(t);
        core.report_state(&off(s.q_rad), &[0.0; 7], s.gripper, t);
        t += MS;
    }
    let state = core.robot_state(2).unwrap();
    assert_eq!(state.validate(), Ok(()));
    assert_eq!(state.plugin_status, PluginStatus::NoTrajectory as u32);
    assert_eq!((state.commanded_q, state.q), (HOME, off(HOME)));

    let mut moves = Moves::default();
    let traj = moves.start_at_rest(HOME, DELTA, t + 2 * MS);
    core.deliver(&decision(1, &traj), t).unwrap();
    let mut tracked = 0;
    for _ in 0..traj.n_samples + 20 {
        let s = core.setpoint(t);
        core.report_state(&off(s.q_rad), &[0.0; 7], s.gripper, t);
        let state = core.robot_state(3).unwrap();
        assert_eq!(state.commanded_q, s.q_rad, "{:?}", s.status);
        assert_eq!(state.q, off(s.q_rad));
        if state.plugin_status == PluginStatus::Tracking as u32 && s.q_rad != HOME {
            tracked += 1;
        }
        t += MS;
    }
    assert!(tracked > 100, "tracked {tracked} ticks");
    let last = traj.n_samples as usize - 1;
    let end: [f64; 7] = std::array::from_fn(|j| traj.position(last)[j]);
    let state = core.robot_state(4).unwrap();
    assert_eq!(state.plugin_status, PluginStatus::HoldingEnd as u32);
    assert_eq!(state.commanded_q, end);

    // A reset: the old command is not what the new loop holds; the newly latched position is.
    core.reset();
    t += 200 * MS;
    core.report_state(&off(end), &[0.0; 7], 0.0, t);
    let state = core.robot_state(5).unwrap();
    assert_eq!(state.plugin_status, PluginStatus::NoTrajectory as u32);
    assert_eq!(state.commanded_q, off(end));
    let s = core.setpoint(t);
    core.report_state(&off(s.q_rad), &[0.0; 7], s.gripper, t);
    let state = core.robot_state(6).unwrap();
    assert_eq!((state.commanded_q, state.q), (off(end), off(off(end))));
}

#[test]
fn a_plugin_that_never_hears_a_daemon_reports_stale() {
    // No decision since open (a wrong root or domain, no daemon, one that died before its first
    // trajectory): holding the latched position turns stale after the stale timeout, like a
    // trajectory's end does; before it, and in the published state, it is `NoTrajectory`.
    let mut robot = Robot::new(HOME);
    let timeout_ms = robot.core.config().stale_timeout_ns / MS;
    let s = robot.run_ms(timeout_ms);
    assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, HOME));
    let s = robot.run_ms(100);
    assert_eq!((s.status, s.q_rad), (PluginStatus::HoldingStale, HOME));
    let state = robot.core.robot_state(1).unwrap();
    assert_eq!(state.plugin_status, PluginStatus::HoldingStale as u32);

    // After a reset the timeout runs again from the restarted loop's first call.
    robot.core.reset();
    robot.t_ns += 500 * MS;
    let s = restart_at(&mut robot, MOVED, 0.0);
    assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, MOVED));
    robot.run_ms(timeout_ms - 10);
    assert_eq!(robot.step().status, PluginStatus::NoTrajectory);
    let s = robot.run_ms(200);
    assert_eq!((s.status, s.q_rad), (PluginStatus::HoldingStale, MOVED));

    // A decision without setpoints (a daemon alive, answering) refreshes it.
    let mut d = decision(1, &zeroed());
    d.trajectory.n_samples = 0;
    robot.core.deliver(&d, robot.t_ns).unwrap();
    assert_eq!(robot.step().status, PluginStatus::NoTrajectory);
    let s = robot.run_ms(timeout_ms + 100);
    assert_eq!(s.status, PluginStatus::HoldingStale);
}
