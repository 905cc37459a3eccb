//! A newer trajectory arriving while another is pending: refused at arrival (late, too early) it
//! leaves the pending one to activate as planned (a refused decision leaves the arm doing what it
//! did). One activating before the trajectory activated in the same tick is off that one's grid.
//! A perfect 1 kHz robot follows the core on an exact grid, as in `plugin_safety`.

// One copy of the helpers (shared-folder lookup, seeded RNG), beside the motion tests.
#[path = "../../motion/tests/common/mod.rs"]
mod common;
mod safety_common;

use adapters::PluginStatus;
use safety_common::*;
use weaver_limits::safety::RefusalReason;

const DELTA: [f64; 7] = [0.3, -0.2, 0.25, 0.3, -0.3, 0.2, 0.3];

#[test]
fn a_newer_decision_refused_at_arrival_keeps_the_pending_trajectory() {
    for (what, lead_ns, reason) in [
        ("3 s ahead", 3_000 * MS, RefusalReason::TooEarly),
        ("in the past", 0, RefusalReason::Late),
    ] {
        let mut robot = Robot::new(HOME);
        robot.run_ms(5);
        let mut moves = Moves::default();
        let act1 = robot.t_ns + 50 * MS;
        let p1 = moves.start_at_rest(HOME, DELTA, act1);
        robot.core.deliver(&decision(1, &p1), robot.t_ns).unwrap();
        robot.run_ms(2);
        // Decision 2 is valid in shape; only its activation is refused by the loop.
        let act2 = if lead_ns == 0 {
            robot.t_ns - 20 * MS
        } else {
            robot.t_ns + lead_ns
        };
        let p2 = moves.start_at_rest(HOME, DELTA, act2);
        robot.core.deliver(&decision(2, &p2), robot.t_ns).unwrap();
        robot.step();
        let fb = robot.core.feedback();
        assert_eq!(fb.last_refusal, Some((reason, 2)), "{what}");

        // Decision 1 still starts at its activation and runs to its end.
        while robot.t_ns < act1 {
            let s = robot.step();
            assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, HOME));
        }
        let s = robot.step();
        // Without keeping it: NoTrajectory (decision 1 dropped, counted superseded).
        assert_eq!(s.status, PluginStatus::Tracking, "{what}");
        assert_eq!(robot.core.feedback().active_decision_seq, 1, "{what}");
        let end = robot.run_until_holding(5);
        let last = p1.n_samples as usize - 1;
        assert_eq!(end.q_rad[..], p1.position(last)[..7], "{what}");
        let stats = robot.core.stats();
        assert_eq!(
            (
                stats.trajectories_forwarded,
                stats.trajectories_activated,
                stats.switches_refused,
                stats.trajectories_superseded
            ),
            (2, 1, 1, 0),
            "{what}: {stats:?}"
        );
        robot.assert_within_limits(what);
    }
}

#[test]
fn a_newer_decision_accepted_at_arrival_still_supersedes_the_pending_one() {
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    let mut moves = Moves::default();
    let p1 = moves.start_at_rest(HOME, DELTA, robot.t_ns + 50 * MS);
    robot.core.deliver(&decision(1, &p1), robot.t_ns).unwrap();
    robot.run_ms(2);
    let p2 = moves.start_at_rest(HOME, [0.1; 7], robot.t_ns + 30 * MS);
    robot.core.deliver(&decision(2, &p2), robot.t_ns).unwrap();
    robot.run_ms(40);
    let stats = robot.core.stats();
    assert_eq!(
        (stats.trajectories_activated, stats.trajectories_superseded),
        (1, 1),
        "{stats:?}"
    );
    assert_eq!(robot.core.feedback().active_decision_seq, 2);
    robot.run_until_holding(100);
    assert_eq!(
        robot.core.stats().trajectories_activated,
        1,
        "decision 1 never runs"
    );
}

#[test]
fn a_newer_trajectory_activating_before_the_one_activated_in_the_same_tick_is_off_grid() {
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    let mut moves = Moves::default();
    // The tick at L takes decision 1 (activation L + 0.9 ms); decision 2 (activation L + 0.1 ms)
    // arrives before the tick at L + 1 ms, which activates 1 first and then takes 2: not late
    // (after the last command, within one period), but before 1's first sample.
    let l = robot.t_ns;
    let p1 = moves.start_at_rest(HOME, DELTA, l + 900_000);
    robot.core.deliver(&decision(1, &p1), l).unwrap();
    robot.step();
    let p2 = moves.start_at_rest(HOME, [0.1; 7], l + 100_000);
    robot.core.deliver(&decision(2, &p2), robot.t_ns).unwrap();
    let s = robot.step();
    assert_eq!(s.status, PluginStatus::Tracking);
    // Without the check: decision 2 joined 1's clamped history and became active.
    let fb = robot.core.feedback();
    assert_eq!(
        (fb.active_decision_seq, fb.last_refusal),
        (1, Some((RefusalReason::OffGrid, 2)))
    );
    let end = robot.run_until_holding(5);
    let last = p1.n_samples as usize - 1;
    assert_eq!(end.q_rad[..], p1.position(last)[..7], "decision 1 ran");
    assert_eq!(robot.core.stats().trajectories_activated, 1);
    robot.assert_within_limits("decision 1 between its samples");
}
