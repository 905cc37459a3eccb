//! Smoothing + limit guard on random chunks: every emitted sample (and the finite differences of the
//! emitted position stream, which bound velocity, acceleration and jerk independently of what Ruckig
//! reports) stays inside the planned limits, trajectories end at rest, and switches are continuous.
//! The edge cases (late targets, the gripper's ramp, bad input, the guard band) are in
//! `smoothing_edges.rs`.

mod common;

use common::limit_checks::*;
use common::Rng;
use weaver_motion::adapter::ChunkView;
use weaver_motion::command::{CommandConfig, CommandModel, JointTargets};
use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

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
