//! The plugin's own time base against a real loop's clock: the robot consumes one command per
//! cycle on its exact 1 ms grid, while the callback's clock reading (`now_ns`) jitters, drifts
//! against the robot's clock, skips lost ticks, runs backwards or glitches. Every stream is
//! checked with the independent finite-difference checker on the robot's grid.

// One copy of the helpers (shared-folder lookup, seeded RNG), beside the motion tests.
#[path = "../../motion/tests/common/mod.rs"]
mod common;
mod safety_common;

use adapters::{PluginConfig, PluginCore, PluginStatus, Setpoint};
use common::Rng;
use safety_common::*;
use shm_types::limits::SETPOINT_CHANNELS;
use shm_types::SetpointTrajectory;
use weaver_limits::safety::{validate_shape, TrajectoryLimits, EXECUTION_MARGIN};

/// A move on several joints (~0.45 rad/s).
const DELTA: [f64; 7] = [0.6, 0.4, 0.0, 0.3, 0.0, 0.0, 0.0];
/// Joint 0 only, increasing: its command must never decrease.
const UP: [f64; 7] = [0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
/// Long enough for the planned top speed on joint 0 (1.96 rad/s); ~0.8 rad/s on joint 1 (its range).
const FAST_0: [f64; 7] = [2.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
const FAST_1: [f64; 7] = [0.0, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0];
const US: f64 = 1_000.0;

/// One cycle of the robot's exact grid (`robot.t_ns`) whose callback read the clock as `read_ns`;
/// the perfect robot reports what it was commanded.
fn cycle(robot: &mut Robot, read_ns: u64) -> Setpoint {
    let s = robot.core.setpoint(read_ns);
    assert_ne!(s.status, PluginStatus::NoState);
    robot
        .core
        .report_state(&s.q_rad, &[0.0; 7], s.gripper, read_ns);
    robot.commands.push(s.q_rad);
    robot.last = Some(s);
    robot.t_ns += MS;
    s
}

/// A callback's clock read: ±5 µs of jitter, and single late spikes of 10–50 µs (one in ~100).
struct Jitter(Rng);

impl Jitter {
    fn read(&mut self, tick_ns: u64) -> u64 {
        let mut d = self.0.uniform(-5.0 * US, 5.0 * US);
        if self.0.uniform(0.0, 1.0) < 0.01 {
            d += self.0.uniform(10.0 * US, 50.0 * US);
        }
        (tick_ns as f64 + d) as u64
    }
}

/// The move from rest at `HOME` by `delta`, delivered at `robot`'s time, activating 2 ms later.
fn start(
    robot: &mut Robot,
    moves: &mut Moves,
    seq: u64,
    delta: [f64; 7],
) -> Box<SetpointTrajectory> {
    let traj = moves.start_at_rest(HOME, delta, robot.t_ns + 2 * MS);
    robot
        .core
        .deliver(&decision(seq, &traj), robot.t_ns)
        .unwrap();
    traj
}

/// The exact-clock run of `delta` for `cycles` (the reference every clock is compared with).
fn exact_run(delta: [f64; 7], cycles: usize) -> Vec<[f64; 7]> {
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    start(&mut robot, &mut Moves::default(), 1, delta);
    robot.run_ms(cycles as u64);
    robot.commands
}

/// Worst finite difference of `a − b` (what the clock induced) relative to each joint's limit.
fn induced(a: &[[f64; 7]], b: &[[f64; 7]]) -> Worst {
    let diff: Vec<[f64; 7]> = a
        .iter()
        .zip(b)
        .map(|(x, y)| std::array::from_fn(|j| x[j] - y[j] + HOME[j]))
        .collect();
    let mut worst = Worst::default();
    assert!(first_violation(&diff, &mut worst).is_none());
    worst
}

/// Panics at the first command where `got` and `want` differ (or their lengths do).
fn assert_same(got: &[[f64; 7]], want: &[[f64; 7]], what: &str) {
    if let Some(k) = (0..got.len().max(want.len())).find(|&k| got.get(k) != want.get(k)) {
        panic!(
            "{what}: command {k}: {:?} against {:?}",
            got.get(k),
            want.get(k)
        );
    }
}

fn max_speed(stream: &[[f64; 7]], joint: usize) -> f64 {
    stream
        .windows(2)
        .map(|w| ((w[1][joint] - w[0][joint]) / 1e-3).abs())
        .fold(0.0, f64::max)
}

#[test]
fn a_jittered_clock_keeps_the_setpoints_inside_the_limits() {
    let cycles = 1_500;
    // Joint 0 at the planned top speed (0.9 × 2.175 rad/s); joint 1, the smallest jerk limit.
    for (joint, delta, speed) in [(0, FAST_0, 1.9), (1, FAST_1, 0.8)] {
        let exact = exact_run(delta, cycles);
        let mut robot = Robot::new(HOME);
        let mut jitter = Jitter(Rng(7));
        for _ in 0..5 {
            let read = jitter.read(robot.t_ns);
            cycle(&mut robot, read);
        }
        start(&mut robot, &mut Moves::default(), 1, delta);
        for _ in 0..cycles {
            let read = jitter.read(robot.t_ns);
            cycle(&mut robot, read);
        }
        let worst = robot.assert_within_limits(&format!("joint {joint}: ±5 µs, 10–50 µs spikes"));
        assert_eq!(robot.last.unwrap().status, PluginStatus::HoldingEnd);
        assert_eq!(robot.core.stats().trajectories_activated, 1);
        let top = max_speed(&robot.commands, joint);
        assert!(top > speed, "joint {joint}: {top} rad/s");
        // What the clock added on top of the exact run: a negligible fraction of the limits.
        let added = induced(&robot.commands, &exact);
        println!(
            "joint {joint} at {top:.3} rad/s: worst {worst:?}; induced by the clock {added:?}"
        );
        assert!(added.jerk < 0.01 && added.acceleration < 1e-3, "{added:?}");
        assert_eq!(robot.core.stats().clock_glitches, 0);
    }
}

#[test]
fn a_clock_drifting_against_the_robot_is_followed_for_many_seconds() {
    for drift_ppm in [200.0, -200.0] {
        let mut robot = Robot::new(HOME);
        let mut jitter = Jitter(Rng(11));
        let mut moves = Moves::default();
        // The host's clock at the robot's tick k (what the daemon plans and delivers in).
        let host = |k: u64| T0 + (k as f64 * MS as f64 * (1.0 + drift_ppm * 1e-6)) as u64;
        let mut seq = 0;
        let mut sign = 1.0;
        for k in 0..20_000u64 {
            let now = host(k);
            if k % 250 == 5 {
                // A continuation every 250 ms, planned on the host's clock 2 ms ahead.
                seq += 1;
                sign = -sign;
                let delta = [0.15 * sign, -0.1 * sign, 0.1 * sign, 0.0, 0.0, 0.0, 0.0];
                let traj = if seq == 1 {
                    moves.start_at_rest(HOME, delta, now + 2 * MS)
                } else {
                    moves.continuation(now + 2 * MS, delta)
                };
                robot.core.deliver(&decision(seq, &traj), now).unwrap();
            }
            let read = jitter.read(now);
            cycle(&mut robot, read);
        }
        let worst = robot.assert_within_limits(&format!("{drift_ppm} ppm"));
        let stats = robot.core.stats();
        println!("{drift_ppm} ppm: {worst:?}");
        // Every one joined on time: the plugin's time stayed on the host's clock (refused late
        // or early otherwise: 20 s × 200 ppm = 4 ms, twice the lead).
        assert_eq!(
            (stats.trajectories_activated, stats.switches_refused),
            (seq, 0),
            "{drift_ppm} ppm: {stats:?}"
        );
        assert_eq!((stats.clock_glitches, stats.clock_resyncs), (0, 0));
    }
}

#[test]
fn lost_ticks_advance_the_time_by_the_periods_that_elapsed() {
    let cycles = 1_500;
    // Ticks the loop never saw (libfranka: the next duration is 2 or 3 ms).
    let lost = |k: u64| k % 37 == 36 || k % 101 == 99 || k % 101 == 100;
    for jittered in [false, true] {
        let mut robot = Robot::new(HOME);
        robot.run_ms(5);
        start(&mut robot, &mut Moves::default(), 1, DELTA);
        let mut jitter = Jitter(Rng(3));
        let (mut seen, mut segment, mut segments) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..cycles as u64 {
            if lost(k) {
                robot.t_ns += MS;
                segments.push(std::mem::take(&mut segment));
                continue;
            }
            let read = if jittered {
                jitter.read(robot.t_ns)
            } else {
                robot.t_ns
            };
            let s = cycle(&mut robot, read);
            seen.push((k as usize + 5, s.q_rad));
            segment.push(s.q_rad);
        }
        segments.push(segment);
        let exact = exact_run(DELTA, cycles);
        if !jittered {
            // Exactly the command of the tick (not of the call count).
            for (k, q) in &seen {
                assert_eq!(*q, exact[*k], "tick {k}");
            }
        }
        // Between losses the robot sees a stream on its grid: inside the limits.
        for (i, s) in segments.iter().enumerate() {
            let mut worst = Worst::default();
            if let Some(v) = first_violation(s, &mut worst) {
                panic!("jittered {jittered}, segment {i}: {v}");
            }
        }
        assert_eq!(robot.core.stats().clock_glitches, 0);
    }
}

#[test]
fn time_going_backwards_never_moves_the_command_back() {
    let cycles = 600;
    let exact = exact_run(UP, cycles);
    assert!(
        exact.windows(2).all(|w| w[1][0] >= w[0][0]),
        "the move only goes up"
    );
    // One reading 1 ms behind the previous one, mid-move: the time runs on by one period.
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    start(&mut robot, &mut Moves::default(), 1, UP);
    let mut previous = robot.t_ns;
    for k in 0..cycles {
        let read = if k == 200 { previous - MS } else { robot.t_ns };
        previous = read;
        cycle(&mut robot, read);
    }
    assert_same(&robot.commands, &exact, "the exact run, as if read on time");
    assert_eq!(robot.core.stats().clock_glitches, 1);

    // The caller's clock steps back 20 ms for good (a clock replaced): after two ignored
    // readings the time base restarts on it and the move goes on, on the new time, as on time.
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    start(&mut robot, &mut Moves::default(), 1, UP);
    for k in 0..cycles {
        let read = if k >= 200 {
            robot.t_ns - 20 * MS
        } else {
            robot.t_ns
        };
        cycle(&mut robot, read);
    }
    let c = &robot.commands;
    assert!(c.windows(2).all(|w| w[1][0] >= w[0][0]), "never back");
    assert_same(c, &exact, "the exact run, as if read on time");
    robot.assert_within_limits("through the step back");
    let stats = robot.core.stats();
    assert_eq!((stats.clock_glitches, stats.clock_resyncs), (2, 1));
    let held = *c.last().unwrap();

    // A trajectory on the new clock joins the end: nothing is late for the old time's sake.
    let read = robot.t_ns - 20 * MS;
    let mut moves = Moves::default();
    let next = moves.start_at_rest(held, [-0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], read + 2 * MS);
    robot.core.deliver(&decision(2, &next), read).unwrap();
    for _ in 0..10 {
        let read = robot.t_ns - 20 * MS;
        cycle(&mut robot, read);
    }
    assert_eq!(robot.core.stats().trajectories_activated, 2);
    assert_eq!(robot.core.feedback().active_decision_seq, 2);
}

#[test]
fn a_glitched_reading_changes_nothing_and_locks_nothing_out() {
    let cycles = 600;
    let exact = exact_run(DELTA, cycles);
    // u64::MAX mid-move (an error value, an uninitialised variable): ignored.
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    start(&mut robot, &mut Moves::default(), 1, DELTA);
    for k in 0..cycles {
        let read = if k == 100 { u64::MAX } else { robot.t_ns };
        cycle(&mut robot, read);
    }
    assert_same(
        &robot.commands,
        &exact,
        "the glitch left the stream untouched",
    );
    assert_eq!(robot.core.stats().clock_glitches, 1);

    // While holding, then a valid trajectory 2 ms ahead: it still activates.
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    cycle(&mut robot, u64::MAX);
    robot.run_ms(5);
    start(&mut robot, &mut Moves::default(), 1, DELTA);
    let s = robot.run_ms(10);
    let stats = robot.core.stats();
    assert_eq!(s.status, PluginStatus::Tracking, "{stats:?}");
    assert_eq!(
        (stats.trajectories_activated, stats.switches_refused),
        (1, 0)
    );
    assert_eq!(stats.clock_glitches, 1);
    robot.assert_within_limits("after the glitch");
}

// The caller's clock jumps 5 s ahead mid-move (a reading of another clock, a stepped system time)
// while the loop keeps calling every period: the far reading never commands the trajectory's
// end, and after the restart of the time base the move goes on exactly as on time: holding the
// latest command there stopped the arm in one tick (≈ 0.4 rad/s to 0: far beyond the
// acceleration limit). The pending trajectory, planned on the old clock, is dropped.
#[test]
fn a_clock_jump_beyond_the_bound_continues_the_move_on_the_new_time() {
    let cycles = 600;
    let exact = exact_run(DELTA, cycles);
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    let first = start(&mut robot, &mut Moves::default(), 1, DELTA);
    robot.run_ms(200);
    assert_eq!(robot.last.unwrap().status, PluginStatus::Tracking);
    // A second move waits, activating later on the old clock.
    let mut pending = first.clone();
    pending.activation_ns = robot.t_ns + 50 * MS;
    robot
        .core
        .deliver(&decision(2, &pending), robot.t_ns)
        .unwrap();
    let jump = 5_000 * MS;
    for _ in 200..cycles {
        let read = robot.t_ns + jump;
        cycle(&mut robot, read);
    }
    assert_same(&robot.commands, &exact, "the exact run, as if read on time");
    robot.assert_within_limits("through the jump");
    let stats = robot.core.stats();
    assert_eq!((stats.clock_glitches, stats.clock_resyncs), (2, 1));
    assert_eq!(
        stats.trajectories_superseded, 1,
        "the pending move is dropped: {stats:?}"
    );
    assert_eq!(stats.trajectories_activated, 1, "{stats:?}");
    assert_eq!(robot.last.unwrap().status, PluginStatus::HoldingEnd);

    // And the next trajectory, on the jumped clock, joins the end.
    let now = robot.t_ns + jump;
    let held = *robot.commands.last().unwrap();
    assert_eq!(held, *exact.last().unwrap());
    let mut moves = Moves::default();
    let next = moves.start_at_rest(held, [-0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], now + 2 * MS);
    robot.core.deliver(&decision(3, &next), now).unwrap();
    for _ in 0..10 {
        let read = robot.t_ns + jump;
        cycle(&mut robot, read);
    }
    assert_eq!(robot.core.feedback().active_decision_seq, 3);
    robot.assert_within_limits("into the next move");
}

#[test]
fn a_reset_restarts_the_time_base_at_the_next_reading() {
    let mut robot = Robot::new(HOME);
    robot.run_ms(5);
    start(&mut robot, &mut Moves::default(), 1, DELTA);
    robot.run_ms(50);
    robot.core.reset();
    // The loop re-enters 10 s later (recovery took long): not a glitch, a new start.
    robot.t_ns += 10_000 * MS;
    robot.core.report_state(&HOME, &[0.0; 7], 0.0, robot.t_ns);
    let s = robot.run_ms(3);
    assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, HOME));
    start(&mut robot, &mut Moves::default(), 2, DELTA);
    robot.run_ms(10);
    let stats = robot.core.stats();
    assert_eq!(robot.core.feedback().active_decision_seq, 2, "{stats:?}");
    assert_eq!((stats.clock_glitches, stats.clock_resyncs), (0, 0));

    // A loop re-entering on a clock 20 s behind (another clock source): nothing is late for
    // the old clock's sake.
    robot.run_until_holding(5);
    robot.core.reset();
    robot.t_ns -= 20_000 * MS;
    let held = robot.last.unwrap().q_rad;
    robot.core.report_state(&held, &[0.0; 7], 0.0, robot.t_ns);
    robot.run_ms(3);
    let mut moves = Moves::default();
    let back = moves.start_at_rest(
        held,
        [-0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        robot.t_ns + 2 * MS,
    );
    robot.core.deliver(&decision(3, &back), robot.t_ns).unwrap();
    robot.run_ms(10);
    let stats = robot.core.stats();
    assert_eq!(robot.core.feedback().active_decision_seq, 3, "{stats:?}");
    assert_eq!((stats.switches_refused, stats.clock_glitches), (0, 0));
}

#[test]
fn a_loop_between_the_samples_gets_the_interpolated_command() {
    // The loop's ticks fall half-way between the trajectory's samples.
    let t0 = T0 + MS / 2;
    let mut core = PluginCore::new(PluginConfig::default());
    assert_eq!(core.setpoint(t0).status, PluginStatus::NoState);
    core.report_state(&HOME, &[0.0; 7], 0.0, t0);
    let traj = Moves::default().start_at_rest(HOME, DELTA, T0 + 2 * MS);
    core.deliver(&decision(1, &traj), t0).unwrap();
    for k in 0..300u64 {
        let s = core.setpoint(t0 + k * MS);
        // At T0 + (k + 0.5) ms: half-way between samples k − 2 and k − 1.
        let expected: [f64; 7] = if k < 2 {
            HOME
        } else {
            let (a, b) = (traj.position(k as usize - 2), traj.position(k as usize - 1));
            std::array::from_fn(|j| 0.5 * (a[j] + b[j]))
        };
        for j in 0..7 {
            assert!(
                (s.q_rad[j] - expected[j]).abs() < 1e-12,
                "tick {k} joint {j}"
            );
        }
    }
    assert_eq!(core.stats().trajectories_activated, 1);
}

/// `base` (from rest at `HOME`) with every joint's displacement from `HOME` scaled by `s`: its
/// velocity, acceleration and jerk scale by `s` too.
fn scaled(base: &SetpointTrajectory, s: f64) -> Box<SetpointTrajectory> {
    let mut t = Box::new(*base);
    for k in 0..t.n_samples as usize {
        for j in 0..7 {
            let i = k * SETPOINT_CHANNELS + j;
            t.positions[i] = HOME[j] + s * (base.positions[i] - HOME[j]);
            t.velocities[i] = s * base.velocities[i];
        }
    }
    t
}

/// The fastest version of the FAST_0 move that the validator with `limits` accepts, run by a
/// plugin with those limits on a host clock 200 ppm fast against the robot (the plugin's time
/// base follows it): the command stream on the robot's grid, and the move's top speed there.
fn fastest_accepted_on_a_drifting_clock(limits: TrajectoryLimits) -> (Robot, f64) {
    let drift = 200e-6;
    let host = |k: u64| T0 + (k as f64 * MS as f64 * (1.0 + drift)) as u64;
    let base = Moves::default().start_at_rest(HOME, FAST_0, host(3_000) + 2 * MS);
    let (mut lo, mut hi) = (1.0, 1.5);
    assert!(validate_shape(&scaled(&base, lo), &limits).is_ok());
    assert!(validate_shape(&scaled(&base, hi), &limits).is_err());
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if validate_shape(&scaled(&base, mid), &limits).is_ok() {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let config = PluginConfig {
        trajectory: limits,
        ..PluginConfig::default()
    };
    let mut robot = Robot::with_config(HOME, config);
    // Three seconds at rest: the time base has learned the drift before the move.
    for k in 0..3_000 {
        cycle(&mut robot, host(k));
    }
    robot
        .core
        .deliver(&decision(1, &scaled(&base, lo)), host(3_000))
        .unwrap();
    for k in 3_000..6_000 {
        cycle(&mut robot, host(k));
    }
    assert_eq!(robot.core.stats().trajectories_activated, 1);
    // Finished (no decision since: stale as well by now).
    assert_eq!(robot.last.unwrap().status, PluginStatus::HoldingStale);
    let top = max_speed(&robot.commands, 0);
    (robot, top)
}

/// The plugin executes on its own time base, which runs up to 1000 ppm off the period to follow
/// the host's clock, so a trajectory at a limit leaves it on the robot's grid. The validator keeps
/// `EXECUTION_MARGIN` of every derivative limit free: the fastest trajectory it accepts stays
/// inside the limits on a clock 200 ppm fast. Without the margin (the validator before), the
/// same construction commands 1.0002 × the velocity limit.
#[test]
fn the_fastest_accepted_trajectory_stays_inside_the_limits_on_a_drifting_clock() {
    let (robot, top) = fastest_accepted_on_a_drifting_clock(TrajectoryLimits::default());
    robot.assert_within_limits("the fastest accepted move, 200 ppm");
    let planned_top = DQ_MAX[0] * (1.0 - EXECUTION_MARGIN);
    assert!(top > 0.999 * planned_top, "at the edge: {top} rad/s");
    println!(
        "with the margin: {top} rad/s on the robot's grid (limit {})",
        DQ_MAX[0]
    );

    let no_margin = TrajectoryLimits {
        execution_margin: 0.0,
        ..TrajectoryLimits::default()
    };
    let (robot, top) = fastest_accepted_on_a_drifting_clock(no_margin);
    let mut worst = Worst::default();
    let violation = first_violation(&robot.commands, &mut worst);
    assert!(
        violation.is_some() && top > DQ_MAX[0],
        "at the limit exactly, the drift takes it over: {top} rad/s, {worst:?}"
    );
    println!("without: {top} rad/s, {}", violation.unwrap());
}
