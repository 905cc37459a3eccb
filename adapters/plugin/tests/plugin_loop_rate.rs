//! A loop that calls `setpoint` slower than the trajectories' 1 ms period (a ros2_control
//! controller at 500 or 100 Hz while the hardware interface repeats the last command at 1 kHz):
//! every call would advance the plugin's time by several samples and the robot's grid would see
//! the command jump and stand still in turn, far beyond every derivative limit. One such call is
//! what a lost packet looks like too (libfranka reports 2–3 ms then), so the plugin counts every
//! skipped period and, after a few calls in a row that each skipped, holds and refuses to start
//! motion until the loop has run at its period again.

#[path = "../../motion/tests/common/mod.rs"]
mod common;
mod safety_common;

use adapters::{PluginConfig, PluginCore, PluginStatus};
use safety_common::*;
use weaver_limits::safety::RefusalReason;

const DELTA: [f64; 7] = [0.6, 0.4, 0.0, 0.3, 0.0, 0.0, 0.0];

/// One call of a loop whose hardware repeats each command `repeat` times on the robot's 1 ms
/// grid; the perfect robot reports what it was commanded. Returns the call's status.
fn slow_call(
    core: &mut PluginCore,
    t_ns: &mut u64,
    repeat: u64,
    grid: &mut Vec<[f64; 7]>,
) -> PluginStatus {
    let s = core.setpoint(*t_ns);
    core.report_state(&s.q_rad, &[0.0; 7], s.gripper, *t_ns);
    for _ in 0..repeat {
        grid.push(s.q_rad);
    }
    *t_ns += repeat * MS;
    s.status
}

/// A 1 kHz loop `ms` into the move by `DELTA` from rest at `HOME`.
fn moving_robot(ms: u64) -> Robot {
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    let traj = Moves::default().start_at_rest(HOME, DELTA, robot.t_ns + 2 * MS);
    robot.core.deliver(&decision(1, &traj), robot.t_ns).unwrap();
    robot.run_ms(ms);
    assert_eq!(robot.last.unwrap().status, PluginStatus::Tracking);
    robot
}

#[test]
fn a_loop_slower_than_the_period_from_the_start_never_starts_a_motion() {
    for repeat in [2u64, 10] {
        let mut robot = Robot::new(HOME);
        let mut grid = Vec::new();
        let mut t = robot.t_ns;
        for _ in 0..20 {
            slow_call(&mut robot.core, &mut t, repeat, &mut grid);
        }
        let traj = Moves::default().start_at_rest(HOME, DELTA, t + 2 * MS);
        robot.core.deliver(&decision(1, &traj), t).unwrap();
        for _ in 0..600 / repeat {
            let status = slow_call(&mut robot.core, &mut t, repeat, &mut grid);
            assert_eq!(status, PluginStatus::NoTrajectory, "{repeat} ms loop");
        }
        let mut worst = Worst::default();
        assert_eq!(first_violation(&grid, &mut worst), None, "{repeat} ms loop");
        let stats = robot.core.stats();
        assert_eq!(stats.loop_rate_faults, 1, "{repeat} ms loop: {stats:?}");
        assert!(
            stats.cycles_skipped >= (repeat - 1) * 600 / repeat,
            "{stats:?}"
        );
        assert_eq!(
            stats.refused(RefusalReason::PeriodOutOfRange),
            1,
            "{stats:?}"
        );
        assert_eq!(stats.trajectories_activated, 0);
    }
}

#[test]
fn a_loop_that_slows_down_mid_motion_holds_after_a_few_calls() {
    let mut robot = moving_robot(100);
    let mut grid = robot.commands.clone();
    let mut t = robot.t_ns;
    let mut statuses = Vec::new();
    for _ in 0..100 {
        statuses.push(slow_call(&mut robot.core, &mut t, 2, &mut grid));
    }
    // Tracking for the calls that could still be lost packets, then holding for good.
    let tracking = statuses
        .iter()
        .take_while(|s| **s == PluginStatus::Tracking)
        .count();
    assert!(tracking <= 3, "tracked {tracking} calls of a 2 ms loop");
    assert!(
        statuses[tracking..]
            .iter()
            .all(|s| *s == PluginStatus::NoTrajectory),
        "{statuses:?}"
    );
    let held = grid.last().copied().unwrap();
    assert!(
        grid[grid.len() - 150..].iter().all(|q| *q == held),
        "the command holds"
    );
    assert_eq!(robot.core.stats().loop_rate_faults, 1);
}

/// A loop calling every `interval_ns` (not a whole number of periods: 1.2, 1.5 ms) in front of
/// hardware that takes the latest command every 1 ms, for `ms` of the hardware's ticks from
/// `*t_ns` on. Returns each call's status.
fn irregular_calls(
    core: &mut PluginCore,
    t_ns: &mut u64,
    interval_ns: u64,
    ms: u64,
    grid: &mut Vec<[f64; 7]>,
) -> Vec<PluginStatus> {
    let mut statuses = Vec::new();
    let mut next_call = *t_ns;
    let mut latest = *grid.last().unwrap();
    for _ in 0..ms {
        while next_call <= *t_ns {
            let s = core.setpoint(next_call);
            core.report_state(&s.q_rad, &[0.0; 7], s.gripper, next_call);
            latest = s.q_rad;
            statuses.push(s.status);
            next_call += interval_ns;
        }
        grid.push(latest);
        *t_ns += MS;
    }
    statuses
}

/// A loop between 600 and 900 Hz skips a period every few calls, never several calls in a row,
/// so counting skips in a row never caught it and the hardware's grid saw a jump at every skip
/// (a 0.5 rad/s motion: 1000 rad/s² at each) for the whole trajectory. The leaky count takes it
/// for a slow loop (at 600–830 Hz within a few tens to about a hundred calls) and holds.
#[test]
fn a_loop_a_little_slower_than_the_period_mid_motion_is_caught_and_held() {
    for interval_ns in [1_200_000u64, 1_250_000, 1_500_000, 1_666_667] {
        let mut robot = moving_robot(100);
        let mut grid = robot.commands.clone();
        let mut t = robot.t_ns;
        let statuses = irregular_calls(&mut robot.core, &mut t, interval_ns, 500, &mut grid);
        let tracking = statuses
            .iter()
            .take_while(|s| **s == PluginStatus::Tracking)
            .count();
        let what = format!("a loop every {} µs", interval_ns / 1000);
        assert!(tracking < statuses.len(), "{what}: never held");
        assert!(tracking <= 250, "{what}: tracked {tracking} calls");
        assert!(
            statuses[tracking..]
                .iter()
                .all(|s| *s == PluginStatus::NoTrajectory),
            "{what}: {statuses:?}"
        );
        let held = *grid.last().unwrap();
        assert!(
            grid[grid.len() - 200..].iter().all(|q| *q == held),
            "{what}: the command holds"
        );
        let stats = robot.core.stats();
        assert_eq!(stats.loop_rate_faults, 1, "{what}: {stats:?}");
        println!("{what}: held after {tracking} calls");
    }
}

#[test]
fn after_the_loop_runs_at_its_period_again_motion_starts_again() {
    let mut robot = Robot::new(HOME);
    let mut grid = Vec::new();
    let mut t = robot.t_ns;
    for _ in 0..20 {
        slow_call(&mut robot.core, &mut t, 2, &mut grid);
    }
    assert_eq!(robot.core.stats().loop_rate_faults, 1);
    robot.t_ns = t;
    robot.run_ms(200);
    let traj = Moves::default().start_at_rest(HOME, DELTA, robot.t_ns + 2 * MS);
    robot.core.deliver(&decision(2, &traj), robot.t_ns).unwrap();
    robot.run_ms(50);
    assert_eq!(robot.last.unwrap().status, PluginStatus::Tracking);
    assert_eq!(robot.core.stats().trajectories_activated, 1);
}

#[test]
fn lost_packets_of_a_1_khz_loop_are_counted_not_taken_for_a_slow_loop() {
    let config = PluginConfig::default();
    let mut robot = Robot::with_config(HOME, config);
    robot.run_ms(5);
    let traj = Moves::default().start_at_rest(HOME, DELTA, robot.t_ns + 2 * MS);
    robot.core.deliver(&decision(1, &traj), robot.t_ns).unwrap();
    // Every 20th cycle's packet is lost, two in a row every 100th: the robot's clock moves on.
    for k in 0..1_000u64 {
        if k % 20 == 19 {
            robot.t_ns += MS;
        }
        if k % 100 == 99 {
            robot.t_ns += MS;
        }
        let s = robot.step();
        if (5..200).contains(&k) {
            assert_eq!(s.status, PluginStatus::Tracking, "cycle {k}");
        }
    }
    let stats = robot.core.stats();
    assert_eq!(stats.loop_rate_faults, 0, "{stats:?}");
    assert_eq!(stats.cycles_skipped, 50 + 10, "{stats:?}");
    assert_eq!(stats.trajectories_activated, 1);
}

/// Bursts of lost packets on a 1 kHz loop (every other cycle lost for a while, one in four for
/// 40 ms, one in ten for long) are not a slow loop: taken for one, the plugin would stop the
/// moving arm in one tick.
#[test]
fn bursts_of_lost_packets_of_a_1_khz_loop_are_not_taken_for_a_slow_loop() {
    let mut robot = moving_robot(20);
    // Four lost in seven cycles, then 50 clean; ten of one lost in four; one in ten for 300.
    let lost_after: Vec<bool> = (0..7)
        .map(|k| k % 2 == 0)
        .chain((0..50).map(|_| false))
        .chain((0..40).map(|k| k % 4 == 3))
        .chain((0..300).map(|k| k % 10 == 9))
        .collect();
    for (k, lost) in lost_after.iter().enumerate() {
        if *lost {
            robot.t_ns += MS;
        }
        let s = robot.step();
        // Tracking to the end of the move, never held for a slow loop.
        let want = if k < 200 {
            PluginStatus::Tracking
        } else {
            s.status
        };
        assert_eq!(s.status, want, "cycle {k}");
        assert_ne!(s.status, PluginStatus::NoTrajectory, "cycle {k}");
    }
    assert_eq!(robot.last.unwrap().status, PluginStatus::HoldingEnd);
    let stats = robot.core.stats();
    assert_eq!(stats.loop_rate_faults, 0, "{stats:?}");
    let lost = lost_after.iter().filter(|l| **l).count() as u64;
    assert_eq!(stats.cycles_skipped, lost, "{stats:?}");
}

#[test]
fn the_check_can_be_turned_off_for_a_robot_that_takes_each_command_when_given() {
    let config = PluginConfig {
        loop_rate_calls: 0,
        ..PluginConfig::default()
    };
    let mut robot = Robot::with_config(HOME, config);
    let mut grid = Vec::new();
    let mut t = robot.t_ns;
    for _ in 0..20 {
        slow_call(&mut robot.core, &mut t, 2, &mut grid);
    }
    let traj = Moves::default().start_at_rest(HOME, DELTA, t + 2 * MS);
    robot.core.deliver(&decision(1, &traj), t).unwrap();
    let statuses: Vec<_> = (0..50)
        .map(|_| slow_call(&mut robot.core, &mut t, 2, &mut grid))
        .collect();
    assert!(statuses.contains(&PluginStatus::Tracking), "{statuses:?}");
    let stats = robot.core.stats();
    assert_eq!(stats.loop_rate_faults, 0);
    assert!(stats.cycles_skipped >= 69, "{stats:?}");
}

// A 1 kHz loop that stops calling for 50 ms (a preempted controller thread while the hardware
// keeps the last command) must not command the trajectory 50 samples on in one step: the call
// after the stall holds the command of the call before it.
#[test]
fn a_stall_holds_instead_of_jumping_the_trajectory_on() {
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    let traj = Moves::default().start_at_rest(HOME, DELTA, robot.t_ns + 2 * MS);
    robot.core.deliver(&decision(1, &traj), robot.t_ns).unwrap();
    let before = robot.run_ms(100);
    assert_eq!(before.status, PluginStatus::Tracking);
    robot.t_ns += 50 * MS;
    let after = robot.step();
    assert_eq!(
        after.status,
        PluginStatus::NoTrajectory,
        "held after the stall"
    );
    assert_eq!(
        after.q_rad, before.q_rad,
        "the command of the call before the stall"
    );
    let stats = robot.core.stats();
    assert_eq!(stats.loop_rate_faults, 1, "{stats:?}");
    // A few lost packets are still followed.
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    let traj = Moves::default().start_at_rest(HOME, DELTA, robot.t_ns + 2 * MS);
    robot.core.deliver(&decision(1, &traj), robot.t_ns).unwrap();
    robot.run_ms(100);
    robot.t_ns += 5 * MS;
    assert_eq!(
        robot.step().status,
        PluginStatus::Tracking,
        "5 lost packets are followed"
    );
    assert_eq!(robot.core.stats().loop_rate_faults, 0);
}
