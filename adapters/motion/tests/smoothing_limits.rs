//! Smoothing + limit guard on random chunks: every emitted sample (and the finite differences of the
//! emitted position stream, which bound velocity, acceleration and jerk independently of what Ruckig
//! reports) stays inside the planned limits, trajectories end at rest, and switches are continuous.

mod common;

use common::Rng;
use shm_types::limits::{ARM_JOINTS, SETPOINT_CHANNELS};
use shm_types::SetpointTrajectory;
use weaver_limits::limits::JointLimits;
use weaver_limits::safety::TrajectoryLimits;
use weaver_motion::adapter::ChunkView;
use weaver_motion::command::{CommandConfig, CommandModel, JointTargets};
use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

const DT: f64 = 1e-3;

fn boxed_trajectory() -> Box<SetpointTrajectory> {
    // 128 KiB: build on the heap, not the test thread's stack.
    let mut t: Box<SetpointTrajectory> = shm_types::wire::boxed_zeroed();
    t.n_samples = 0;
    t
}

fn random_chunk(rng: &mut Rng, steps: usize) -> Vec<f32> {
    // Mix of smooth, saturated and sign-flipping commands; gripper around the threshold.
    let style = rng.next_u64() % 3;
    let base: Vec<f64> = (0..7).map(|_| rng.uniform(-1.5, 1.5)).collect();
    let mut out = Vec::with_capacity(steps * 8);
    for k in 0..steps {
        for j in 0..7 {
            let v = match style {
                0 => base[j],
                1 => rng.uniform(-1.2, 1.2),
                _ => {
                    if k % 2 == 0 {
                        base[j]
                    } else {
                        -base[j]
                    }
                }
            };
            out.push(v as f32);
        }
        out.push(rng.uniform(0.0, 1.0) as f32);
    }
    out
}

fn random_rest_state(rng: &mut Rng, lim: &JointLimits) -> CommandedState {
    let mut q = [0.0; 7];
    for j in 0..7 {
        q[j] = rng.uniform(lim.q_min_rad[j], lim.q_max_rad[j]);
    }
    CommandedState::at_rest(q, rng.uniform(0.0, 1.0))
}

/// Checks one emitted stream of positions `[n][7]` at 1 kHz (possibly spanning a switch).
fn check_stream(stream: &[[f64; 7]], lim: &JointLimits, what: &str) {
    check_stream_at(stream, lim, DT, what)
}

/// [`check_stream`] for samples `dt` [s] apart.
fn check_stream_at(stream: &[[f64; 7]], lim: &JointLimits, dt: f64, what: &str) {
    let slack = |l: f64| l * 1e-6 + 1e-9;
    for (n, p) in stream.iter().enumerate() {
        for j in 0..7 {
            assert!(
                p[j] >= lim.q_min_rad[j] - 1e-12 && p[j] <= lim.q_max_rad[j] + 1e-12,
                "{what}: sample {n} joint {j} position {} outside [{}, {}]",
                p[j],
                lim.q_min_rad[j],
                lim.q_max_rad[j]
            );
            if n >= 1 {
                let v = (p[j] - stream[n - 1][j]) / dt;
                assert!(
                    v.abs() <= lim.dq_max_rad_s[j] + slack(lim.dq_max_rad_s[j]),
                    "{what}: sample {n} joint {j} fd velocity {v}"
                );
            }
            if n >= 2 {
                let a = (p[j] - 2.0 * stream[n - 1][j] + stream[n - 2][j]) / (dt * dt);
                assert!(
                    a.abs() <= lim.ddq_max_rad_s2[j] + slack(lim.ddq_max_rad_s2[j]),
                    "{what}: sample {n} joint {j} fd acceleration {a}"
                );
            }
            if n >= 3 {
                let jerk = (p[j] - 3.0 * stream[n - 1][j] + 3.0 * stream[n - 2][j]
                    - stream[n - 3][j])
                    / (dt * dt * dt);
                assert!(
                    jerk.abs() <= lim.dddq_max_rad_s3[j] * 1.001 + 1e-3,
                    "{what}: sample {n} joint {j} fd jerk {jerk}"
                );
            }
        }
    }
}

fn joints(t: &SetpointTrajectory, range: std::ops::Range<usize>) -> Vec<[f64; 7]> {
    range
        .map(|k| {
            let mut p = [0.0; 7];
            p.copy_from_slice(&t.position(k)[..ARM_JOINTS]);
            p
        })
        .collect()
}

fn check_trajectory(t: &SetpointTrajectory, lim: &JointLimits, gripper_rate: f64, what: &str) {
    let n = t.n_samples as usize;
    assert!(n >= 1);
    for k in 0..n {
        let v = &t.velocity(k);
        for j in 0..7 {
            assert!(
                v[j].abs() <= lim.dq_max_rad_s[j] * (1.0 + 1e-9),
                "{what}: sample {k} joint {j} velocity {}",
                v[j]
            );
        }
        let g = t.position(k)[7];
        assert!((0.0..=1.0).contains(&g), "{what}: gripper {g}");
        if k > 0 {
            let dg = (g - t.position(k - 1)[7]).abs() / DT;
            assert!(
                dg <= gripper_rate * (1.0 + 1e-9),
                "{what}: gripper rate {dg}"
            );
        }
    }
    let end = t.velocity(n - 1);
    assert!(
        end[..7].iter().all(|v| *v == 0.0),
        "{what}: does not end at rest: {:?}",
        &end[..7]
    );
    // The gripper too: the plugin holds the last sample, so a gripper still moving there would
    // stop dead mid-stroke.
    assert_eq!(end[7], 0.0, "{what}: the gripper still moves at the end");
    if n >= 2 {
        assert_eq!(
            t.position(n - 1)[7],
            t.position(n - 2)[7],
            "{what}: the gripper moves into the last sample"
        );
    }
}

#[test]
fn random_chunks_never_leave_the_limits_and_switches_are_continuous() {
    let config = SmoothingConfig::default();
    let mut gen = SetpointGenerator::new(config).unwrap();
    let lim = *gen.planned_limits();
    // Emitted samples are promised inside the guard limits (positions a little wider than planned).
    let guard = *gen.guard_limits();
    let hard = config.limits.hard;
    let model = CommandModel::new(CommandConfig::default());
    let mut rng = Rng(0x5EED_0001);
    let mut first = boxed_trajectory();
    let mut second = boxed_trajectory();
    let mut targets = JointTargets::default();
    // WEAVER_SMOOTHING_CASES raises the count for a soak run; the default keeps `cargo test` quick.
    let cases: usize = std::env::var("WEAVER_SMOOTHING_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(600);
    let mut switched_moving = 0;
    for case in 0..cases {
        let start = random_rest_state(&mut rng, &lim);
        let steps = 1 + (rng.next_u64() % 15) as usize;
        let chunk = random_chunk(&mut rng, steps);
        let view = ChunkView::new(&chunk, 1, steps, steps).unwrap();
        model.from_chunk(&view, 0, &start.q_rad, &lim, &mut targets);
        let r1 = gen
            .generate(&start, &targets, 1_000_000_000, &mut first)
            .unwrap();
        assert!(r1.guard.is_clean(), "case {case}: {r1:?} start {start:?}");
        assert_eq!(
            first.position(0)[..7],
            start.q_rad,
            "case {case}: sample 0 is the start"
        );
        check_trajectory(
            &first,
            &guard,
            config.gripper_max_rate_per_s,
            &format!("case {case} first"),
        );
        check_stream(
            &joints(&first, 0..first.n_samples as usize),
            &guard,
            &format!("case {case} first"),
        );
        check_stream(
            &joints(&first, 0..first.n_samples as usize),
            &hard,
            &format!("case {case} first (hard)"),
        );

        // Switch mid-motion to a new chunk at a random sample of the first trajectory.
        // Like `SetpointPlanner::plan`, switch only where the first motion could still stop.
        let mut k = (rng.next_u64() % first.n_samples as u64) as usize;
        let early = if k > 0 { 400_000 } else { 0 };
        let mut activation = gen.aligned_activation(1_000_000_000 + k as u64 * 1_000_000 - early);
        assert_eq!(activation, 1_000_000_000 + k as u64 * 1_000_000);
        let mut switch_state = gen.commanded_state_at(activation).unwrap();
        while k + 1 < first.n_samples as usize
            && !gen.can_stop(
                &switch_state.q_rad,
                &switch_state.dq_rad_s,
                &switch_state.ddq_rad_s2,
            )
        {
            k += 1;
            activation += 1_000_000;
            switch_state = gen.commanded_state_at(activation).unwrap();
        }
        if switch_state.dq_rad_s.iter().any(|v| v.abs() > 0.1) {
            switched_moving += 1;
        }
        let steps2 = 1 + (rng.next_u64() % 15) as usize;
        let chunk2 = random_chunk(&mut rng, steps2);
        let view2 = ChunkView::new(&chunk2, 1, steps2, steps2).unwrap();
        model.from_chunk(&view2, 0, &switch_state.q_rad, &lim, &mut targets);
        let r2 = gen
            .generate(&switch_state, &targets, activation, &mut second)
            .unwrap();
        assert!(r2.guard.is_clean(), "case {case} second: {r2:?}");
        // Continuity at the switch: p and v of sample 0 equal the first trajectory's sample k.
        assert_eq!(
            second.position(0)[..7],
            first.position(k)[..7],
            "case {case}: p jump"
        );
        assert_eq!(
            second.velocity(0)[..7],
            first.velocity(k)[..7],
            "case {case}: v jump"
        );
        check_trajectory(
            &second,
            &guard,
            config.gripper_max_rate_per_s,
            &format!("case {case} second"),
        );
        // The stream the robot sees: first[..k] then second[..]; its finite differences bound
        // velocity, acceleration and jerk across the switch.
        let mut stream = joints(&first, 0..k);
        stream.extend(joints(&second, 0..second.n_samples as usize));
        check_stream(&stream, &guard, &format!("case {case} switch at {k}"));
    }
    assert!(
        switched_moving > cases / 4,
        "too few switches while moving: {switched_moving}"
    );
}

#[test]
fn acceleration_is_continuous_across_a_switch() {
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let lim = *gen.planned_limits();
    let start = CommandedState::at_rest([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0], 0.0);
    let mut targets = JointTargets::default();
    let chunk: Vec<f32> = (0..9)
        .flat_map(|_| [1.0f32, -1.0, 0.5, 1.0, -0.5, 1.0, 1.0, 1.0])
        .collect();
    CommandModel::default().from_chunk(
        &ChunkView::new(&chunk, 1, 9, 9).unwrap(),
        0,
        &start.q_rad,
        &lim,
        &mut targets,
    );
    let mut t1 = boxed_trajectory();
    gen.generate(&start, &targets, 0, &mut t1).unwrap();
    // Mid-acceleration: 40 ms in.
    let s = gen.commanded_state_at(40_000_000).unwrap();
    assert!(
        s.ddq_rad_s2.iter().any(|a| a.abs() > 0.5),
        "{:?}",
        s.ddq_rad_s2
    );
    let mut t2 = boxed_trajectory();
    let mut targets2 = JointTargets::default();
    CommandModel::default().from_chunk(
        &ChunkView::new(&chunk, 1, 9, 9).unwrap(),
        0,
        &s.q_rad,
        &lim,
        &mut targets2,
    );
    gen.generate(&s, &targets2, 40_000_000, &mut t2).unwrap();
    let s2 = gen.commanded_state_at(40_000_000).unwrap();
    assert_eq!(
        s2.ddq_rad_s2, s.ddq_rad_s2,
        "new trajectory starts with the old acceleration"
    );
    let mut stream = joints(&t1, 0..40);
    stream.extend(joints(&t2, 0..t2.n_samples as usize));
    check_stream(&stream, gen.guard_limits(), "accelerating switch");
}

#[test]
fn unavoidable_limit_crossing_is_refused_and_nothing_is_emitted() {
    use weaver_motion::smoothing::SmoothingError;
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let lim = *gen.planned_limits();
    // Joint 4 close to its upper limit and moving towards it too fast to stop in time: every
    // plan, down to the brake, passes the limit (the guard would clamp it: a finite-difference
    // spike the plugin refuses), so the generator refuses instead of emitting it.
    let mut start =
        CommandedState::at_rest([0.0, 0.0, 0.0, lim.q_max_rad[3] - 0.05, 0.0, 1.5, 0.0], 0.0);
    start.dq_rad_s[3] = 1.9;
    let mut targets = JointTargets {
        n_targets: 3,
        ..Default::default()
    };
    for k in 0..3 {
        targets.q_rad[k] = start.q_rad;
        targets.q_rad[k][3] = lim.q_max_rad[3];
    }
    let mut t = boxed_trajectory();
    t.n_samples = 5;
    let err = gen.generate(&start, &targets, 0, &mut t).unwrap_err();
    assert!(
        matches!(err, SmoothingError::Refused { joint: 3, .. }),
        "{err}"
    );
    assert_eq!(t.n_samples, 0, "nothing emitted");
    assert!(gen.commanded_state_at(0).is_none(), "nothing remembered");

    // With room to stop, the same speed brakes, and then the position holds: no
    // constant-velocity extrapolation.
    start.q_rad[3] = lim.q_max_rad[3] - 0.6;
    let report = gen
        .generate(&start, &JointTargets::default(), 0, &mut t)
        .unwrap();
    assert!(report.guard.is_clean(), "{report:?}");
    let n = t.n_samples as usize;
    let end = report.joints_at_rest_sample;
    assert!(end < 1000, "brake should be short: {end}");
    assert!(
        t.position(end)[3] > start.q_rad[3] + 0.1,
        "it moved on while braking"
    );
    for k in end..n {
        assert_eq!(t.position(k)[..7], t.position(end)[..7]);
    }
    assert!(t.velocity(n - 1)[..7].iter().all(|v| *v == 0.0));
    check_stream(&joints(&t, 0..n), gen.guard_limits(), "brake");
}

#[test]
fn a_start_just_outside_the_planned_range_still_moves_back_inside() {
    // The daemon plans from its measured state in f32: a joint the last trajectory left at the
    // planned upper limit comes back 1e-7 rad beyond it. The next trajectory must still reach
    // targets inside instead of braking and holding there for good.
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let lim = *gen.planned_limits();
    let mut q = [0.1, 0.8, 0.3, -1.9, 0.25, lim.q_max_rad[5], -1.0];
    q[5] = q[5] as f32 as f64;
    assert!(q[5] > lim.q_max_rad[5], "f32 rounds this limit up");
    let start = CommandedState::at_rest(q, 0.0);
    let mut targets = JointTargets {
        n_targets: 3,
        ..Default::default()
    };
    for k in 0..3 {
        targets.q_rad[k] = q;
        targets.q_rad[k][5] = lim.q_max_rad[5] - 0.02 * (k + 1) as f64;
        targets.q_rad[k][0] = 0.1 + 0.01 * (k + 1) as f64;
    }
    let mut t = boxed_trajectory();
    let report = gen.generate(&start, &targets, 0, &mut t).unwrap();
    assert!(!report.braked, "{report:?}");
    assert_eq!(report.targets_used, 3, "{report:?}");
    let end = t.position(report.joints_at_rest_sample);
    assert!((end[5] - targets.q_rad[2][5]).abs() < 1e-9, "{}", end[5]);
    assert!((end[0] - 0.13).abs() < 1e-9, "{}", end[0]);
    // Never further out than it started.
    for k in 0..t.n_samples as usize {
        assert!(t.position(k)[5] <= q[5], "sample {k}: {}", t.position(k)[5]);
    }
}

#[test]
fn long_motions_drop_trailing_targets_to_end_at_rest_in_capacity() {
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let lim = *gen.planned_limits();
    let start = CommandedState::at_rest([-2.0, -1.0, -2.0, -2.5, -2.0, 0.5, -2.0], 0.0);
    let chunk: Vec<f32> = (0..15)
        .flat_map(|_| [1.0f32, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0])
        .collect();
    let model = CommandModel::new(CommandConfig {
        max_steps: 15,
        ..Default::default()
    });
    let mut targets = JointTargets::default();
    model.from_chunk(
        &ChunkView::new(&chunk, 1, 15, 15).unwrap(),
        0,
        &start.q_rad,
        &lim,
        &mut targets,
    );
    let mut t = boxed_trajectory();
    let report = gen.generate(&start, &targets, 0, &mut t).unwrap();
    assert!(report.targets_dropped > 0, "{report:?}");
    assert!(t.n_samples as usize <= 1024);
    check_trajectory(&t, gen.guard_limits(), 1.25, "long");
    check_stream(
        &joints(&t, 0..t.n_samples as usize),
        gen.guard_limits(),
        "long",
    );
}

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
