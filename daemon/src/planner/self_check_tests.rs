//! Unit tests of the self-check's join and re-plan rules.

use super::*;
use weaver_motion::command::JointTargets;
use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

const MS: u64 = 1_000_000;

fn targets(q0: &[f64; ARM_JOINTS], delta: f64, n: usize) -> JointTargets {
    let mut t = JointTargets {
        n_targets: n,
        ..Default::default()
    };
    for k in 0..n {
        t.q_rad[k] = std::array::from_fn(|j| q0[j] + delta * (k + 1) as f64 / n as f64);
    }
    t
}

#[test]
fn a_stop_one_sample_after_a_moving_switch_is_checked_against_what_the_loop_commanded() {
    // A from rest; B switches onto A mid-motion (moving at its sample 0); C stops 1 ms after
    // B's activation. C's history reaches back before B: A's positions, not B's sample 0 at
    // rest (which made this correct stop fail the check: jerk -3906 against 3750 rad/s³).
    let home = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let mut d = PlanDecision::boxed_zeroed();
    let mut check = SelfCheck::new(TrajectoryLimits::default());
    let t0 = 1_000 * MS;
    let start = CommandedState::at_rest(home, 0.0);
    gen.generate(&start, &targets(&home, 0.3, 6), t0, &mut d.trajectory)
        .unwrap();
    assert_eq!(check.check(&d.trajectory, &home), Ok(()));
    check.record_published(&d.trajectory, 1, &home);
    let act_b = t0 + 150 * MS;
    let s = gen.commanded_state_at(act_b).unwrap();
    assert!(
        s.dq_rad_s.iter().all(|v| v.abs() > 0.05),
        "B joins a moving arm"
    );
    gen.generate(&s, &targets(&s.q_rad, -0.3, 4), act_b, &mut d.trajectory)
        .unwrap();
    assert_eq!(check.check(&d.trajectory, &home), Ok(()));
    check.record_published(&d.trajectory, 2, &home);
    let act_c = act_b + MS;
    let s = gen.commanded_state_at(act_c).unwrap();
    gen.generate(&s, &JointTargets::default(), act_c, &mut d.trajectory)
        .unwrap();
    assert_eq!(check.check(&d.trajectory, &home), Ok(()));
}

/// A robot state at `q` (commanded there too), stamped `stamp_ns`, with the plugin's feedback.
fn state(
    q: [f64; ARM_JOINTS],
    stamp_ns: u64,
    active: u64,
    refused: u64,
    refusals: u64,
) -> Box<RobotState> {
    let mut r = RobotState::boxed_zeroed();
    r.header.stamp_ns = stamp_ns;
    r.q = q;
    r.commanded_q = q;
    r.active_decision_seq = active;
    r.last_refused_decision_seq = refused;
    r.refusals = refusals;
    r
}

#[test]
fn a_refusal_reported_before_our_decision_existed_is_not_a_refusal_of_it() {
    // The plugin still shows the refusal of decision 3 of the daemon's earlier session; this
    // session's decision 3 is executed, not refused: keep chaining onto it.
    let home = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let mut d = PlanDecision::boxed_zeroed();
    let mut check = SelfCheck::new(TrajectoryLimits::default());
    let t0 = 1_000 * MS;
    assert_eq!(
        check.on_robot_state(&state(home, t0 - MS, 0, 3, 1)),
        Replan::Chain
    );
    let start = CommandedState::at_rest(home, 0.0);
    gen.generate(&start, &targets(&home, 0.3, 6), t0, &mut d.trajectory)
        .unwrap();
    check.record_published(&d.trajectory, 3, &home);
    let r = state(home, t0 + 10 * MS, 3, 3, 1);
    assert_eq!(check.on_robot_state(&r), Replan::Chain);
    assert_eq!(check.base(), JoinBase::LastPublished);
    // A refusal of it after all: the count grows.
    let r = state(home, t0 + 20 * MS, 3, 3, 2);
    assert_eq!(check.on_robot_state(&r), Replan::FromMeasured);
    assert_eq!(check.base(), JoinBase::Measured);
}

#[test]
fn the_status_codes_read_are_the_plugins() {
    use adapters::PluginStatus as P;
    assert_eq!(plugin_status::NO_TRAJECTORY, P::NoTrajectory as u32);
    assert_eq!(plugin_status::HOLDING_END, P::HoldingEnd as u32);
    assert_eq!(plugin_status::HOLDING_STALE, P::HoldingStale as u32);
    assert_eq!(plugin_status::NO_STATE, P::NoState as u32);
}

#[test]
fn a_finished_trajectory_with_tracking_error_is_joined_as_the_plugin_joins_it() {
    // T ran out; the plugin holds its last sample c, the arm measures c + 3 mrad on joint 1
    // (a load). The next trajectory, planned as the outbox plans it, must pass the daemon's
    // check exactly when it passes the plugin's against the hold at c (before: planned at
    // rest from the measured q, it passed the check and the plugin refused NotAtJoinState).
    let home = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];
    let limits = TrajectoryLimits::default();
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let mut d = PlanDecision::boxed_zeroed();
    let mut check = SelfCheck::new(limits);
    let t0 = 1_000 * MS;
    check.on_robot_state(&state(home, t0 - MS, 0, 0, 0));
    let start = CommandedState::at_rest(home, 0.0);
    gen.generate(&start, &targets(&home, 0.3, 6), t0, &mut d.trajectory)
        .unwrap();
    check.record_published(&d.trajectory, 1, &home);
    let t = d.trajectory;
    let n = t.n_samples as usize;
    let end = t0 + (n as u64 - 1) * t.period_ns;
    let c: [f64; ARM_JOINTS] = std::array::from_fn(|j| t.position(n - 1)[j]);
    check.on_robot_state(&state(home, t0 + 10 * MS, 1, 0, 0));
    let mut measured = c;
    measured[0] += 3e-3;
    let mut r = state(measured, end, 0, 0, 0);
    r.plugin_status = plugin_status::HOLDING_END;
    let replan = check.on_robot_state(&r);
    let act = end + 40 * MS;
    let next_start = match replan {
        Replan::Chain => gen.commanded_state_at(act).unwrap(),
        _ => {
            gen.reset();
            let m = check.rest_state().unwrap();
            CommandedState::at_rest(std::array::from_fn(|j| m[j] as f64), m[7] as f64)
        }
    };
    gen.generate(
        &next_start,
        &targets(&next_start.q_rad, -0.2, 4),
        act,
        &mut d.trajectory,
    )
    .unwrap();
    let fallback = [0.0; ARM_JOINTS];
    let plugin = validate_trajectory(
        &d.trajectory,
        &JoinState::holding(c, t.position(n - 1)[ARM_JOINTS]),
        &limits,
    );
    assert_eq!(check.check(&d.trajectory, &fallback), plugin);
    assert_eq!(plugin, Ok(()), "{replan:?}");
    assert_eq!(replan, Replan::Chain);
}

#[test]
fn holding_a_measured_position_once_ours_should_be_active_replans_from_it() {
    // A loop restart latches the measured position (NoTrajectory), and a lockstep simulator
    // holds where its arm stopped the same way: from one period after our activation on (a
    // report reflects the command of the tick before it) that is what the next one joins.
    let home = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let mut d = PlanDecision::boxed_zeroed();
    let mut check = SelfCheck::new(TrajectoryLimits::default());
    let t0 = 1_000 * MS;
    check.on_robot_state(&state(home, t0 - MS, 0, 0, 0));
    let start = CommandedState::at_rest(home, 0.0);
    gen.generate(&start, &targets(&home, 0.3, 6), t0, &mut d.trajectory)
        .unwrap();
    check.record_published(&d.trajectory, 1, &home);
    for stamp in [t0 - MS, t0, t0 + MS - 1] {
        assert_eq!(
            check.on_robot_state(&state(home, stamp, 0, 0, 0)),
            Replan::Chain
        );
    }
    let mut r = state(home, t0 + 50 * MS, 0, 0, 0);
    r.plugin_status = plugin_status::HOLDING_END;
    assert_eq!(check.on_robot_state(&r), Replan::Chain, "holding our end");
    r.plugin_status = plugin_status::NO_TRAJECTORY;
    assert_eq!(check.on_robot_state(&r), Replan::FromMeasured);
    assert_eq!(check.base(), JoinBase::Measured);
    // A stale plugin holding its latched position (ours never reached it): the same. One
    // seen executing ours and stale at its end holds ours.
    for (seen, replan) in [(false, Replan::FromMeasured), (true, Replan::Chain)] {
        let mut check = SelfCheck::new(TrajectoryLimits::default());
        check.on_robot_state(&state(home, t0 - MS, 0, 0, 0));
        check.record_published(&d.trajectory, 1, &home);
        if seen {
            check.on_robot_state(&state(home, t0 + MS, 1, 0, 0));
        }
        r.plugin_status = plugin_status::HOLDING_STALE;
        assert_eq!(check.on_robot_state(&r), replan, "seen executing: {seen}");
    }
}

#[test]
fn a_refusal_while_the_previous_one_executes_continues_the_previous_one() {
    let home = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let mut a = PlanDecision::boxed_zeroed();
    let mut b = PlanDecision::boxed_zeroed();
    let mut check = SelfCheck::new(TrajectoryLimits::default());
    let t0 = 1_000 * MS;
    check.on_robot_state(&state(home, t0 - MS, 0, 0, 0));
    let start = CommandedState::at_rest(home, 0.0);
    gen.generate(&start, &targets(&home, 0.3, 6), t0, &mut a.trajectory)
        .unwrap();
    check.record_published(&a.trajectory, 1, &home);
    let act_b = t0 + 100 * MS;
    let s = gen.commanded_state_at(act_b).unwrap();
    gen.generate(&s, &targets(&s.q_rad, -0.3, 4), act_b, &mut b.trajectory)
        .unwrap();
    check.record_published(&b.trajectory, 2, &home);
    // B refused late; A still executes.
    let mut r = state(home, act_b + MS, 1, 2, 1);
    r.plugin_status = 1;
    assert_eq!(check.on_robot_state(&r), Replan::OntoPrevious);
    assert_eq!(check.base(), JoinBase::LastPublished);
    assert_eq!(check.last_trajectory().activation_ns, t0);
    // The generator continues A as well, and the next one passes against A's motion.
    assert!(gen.rewind(check.last_trajectory()));
    let act = act_b + 20 * MS;
    let s = gen.commanded_state_at(act).unwrap();
    assert!(s.dq_rad_s.iter().any(|v| v.abs() > 0.05), "A still moves");
    gen.generate(&s, &targets(&s.q_rad, 0.1, 3), act, &mut b.trajectory)
        .unwrap();
    let fallback = [0.0; ARM_JOINTS];
    assert_eq!(check.check(&b.trajectory, &fallback), Ok(()));
    let plugin = JoinState::continuing(&a.trajectory, &JoinState::holding(home, 0.0), act, 200);
    assert_eq!(
        validate_trajectory(&b.trajectory, &plugin, &TrajectoryLimits::default()),
        Ok(())
    );
    // Refused as well, after A ran out: the plugin holds A's end (it was seen executing A).
    check.record_published(&b.trajectory, 3, &home);
    let mut r = state(home, act + 900 * MS, 0, 3, 2);
    r.plugin_status = plugin_status::HOLDING_END;
    assert_eq!(check.on_robot_state(&r), Replan::OntoPrevious);
    assert_eq!(check.last_trajectory().activation_ns, t0);
    // And after a loop restart (a latched measured hold) nothing of ours is held.
    check.record_published(&b.trajectory, 4, &home);
    let mut r = state(home, act + 950 * MS, 0, 4, 3);
    r.plugin_status = plugin_status::NO_TRAJECTORY;
    assert_eq!(check.on_robot_state(&r), Replan::FromMeasured);
}

#[test]
fn at_rest_the_commanded_joints_are_planned_from_and_joined() {
    // A loop restart latched `hold`; the arm stands 3 mrad past it (a payload). What the plugin
    // joins is the hold: the start state and the at-rest join are the commanded joints.
    let hold = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];
    let mut measured = hold;
    measured[1] += 3e-3;
    let mut check = SelfCheck::new(TrajectoryLimits::default());
    let mut r = state(measured, 1_000 * MS, 0, 0, 0);
    r.commanded_q = hold;
    r.commanded_gripper = 0.25;
    r.plugin_status = plugin_status::NO_TRAJECTORY;
    check.on_robot_state(&r);
    assert_eq!(check.base(), JoinBase::Measured);
    let rest = check.rest_state().unwrap();
    assert_eq!(rest[..ARM_JOINTS], hold.map(|q| q as f32));
    assert_eq!(rest[ARM_JOINTS], 0.25);
    assert_eq!(rest, start_state(&r));
    let d = PlanDecision::boxed_zeroed();
    let t = &d.trajectory;
    let fallback = [0.0; ARM_JOINTS];
    assert_eq!(check.join_for(t, &fallback).q_rad, [hold; 3]);
    // Nothing to command (NaN): the measured joints.
    r.header.stamp_ns += MS;
    r.commanded_q = [f64::NAN; ARM_JOINTS];
    r.plugin_status = plugin_status::NO_STATE;
    check.on_robot_state(&r);
    assert_eq!(check.join_for(t, &fallback).q_rad, [measured; 3]);
    assert_eq!(
        check.rest_state().unwrap()[..ARM_JOINTS],
        measured.map(|q| q as f32)
    );
}
