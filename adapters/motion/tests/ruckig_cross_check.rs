//! rsruckig (what the smoother runs) against the official Ruckig C++ core (`ruckig` crate) on the
//! kind of inputs the smoother produces: 7-DoF position-interface segments from moving states taken
//! from our own trajectories, towards command-model targets, with the planned Panda limits.
//! Durations and sampled states must agree.

mod common;

use common::Rng;
use rsruckig::prelude as rs;
use weaver_checkpoint::compare::MaxAbsError;
use weaver_motion::adapter::ChunkView;
use weaver_motion::command::{CommandModel, JointTargets};
use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

#[test]
fn rsruckig_matches_official_ruckig_on_smoother_segments() {
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let lim = *gen.planned_limits();
    let model = CommandModel::default();
    let mut rng = Rng(0xC0FFEE);
    let mut traj: Box<shm_types::SetpointTrajectory> = unsafe { Box::new_zeroed().assume_init() };
    let mut targets = JointTargets::default();

    let mut ours = rs::Ruckig::<7, rs::ThrowErrorHandler>::new(None, 0.001);
    let mut ours_traj = rs::Trajectory::<7>::new(None);
    let mut official = ruckig::Ruckig::new_direct_and_offline(7);
    let mut official_traj = ruckig::Trajectory::new_direct(7);

    let cases = 250;
    // Not `f64::max` folds: they drop NaN, so a NaN sample would pass (non-finite → +∞ here).
    let (mut max_dt, mut max_dp, mut max_dv, mut max_da) = (
        MaxAbsError::new(),
        MaxAbsError::new(),
        MaxAbsError::new(),
        MaxAbsError::new(),
    );
    let mut moving_starts = 0;
    for case in 0..cases {
        // A realistic moving start: a sample of one of our own trajectories.
        let mut q = [0.0; 7];
        for j in 0..7 {
            q[j] = rng.uniform(lim.q_min_rad[j] + 0.3, lim.q_max_rad[j] - 0.3);
        }
        let chunk: Vec<f32> = (0..9 * 8).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        let view = ChunkView::new(&chunk, 1, 9, 9).unwrap();
        let rest = CommandedState::at_rest(q, 0.0);
        model.from_chunk(&view, 0, &rest.q_rad, &lim, &mut targets);
        gen.generate(&rest, &targets, 0, &mut traj).unwrap();
        let k = (rng.next_u64() % traj.n_samples as u64) * 1_000_000;
        let start = gen.commanded_state_at(k).unwrap();
        if start.dq_rad_s.iter().any(|v| v.abs() > 0.05) {
            moving_starts += 1;
        }
        // Target: a command-model target from the start, passing with a bounded velocity.
        let chunk2: Vec<f32> = (0..8).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        model.from_chunk(
            &ChunkView::new(&chunk2, 1, 1, 1).unwrap(),
            0,
            &start.q_rad,
            &lim,
            &mut targets,
        );
        let mut target_v = [0.0; 7];
        for j in 0..7 {
            target_v[j] = rng.uniform(-0.3, 0.3) * lim.dq_max_rad_s[j];
        }

        let mut input = rs::InputParameter::<7>::new(None);
        input.current_position = rs::DataArrayOrVec::Stack(start.q_rad);
        input.current_velocity = rs::DataArrayOrVec::Stack(start.dq_rad_s);
        input.current_acceleration = rs::DataArrayOrVec::Stack(start.ddq_rad_s2);
        input.target_position = rs::DataArrayOrVec::Stack(targets.q_rad[0]);
        input.target_velocity = rs::DataArrayOrVec::Stack(target_v);
        input.max_velocity = rs::DataArrayOrVec::Stack(lim.dq_max_rad_s);
        input.max_acceleration = rs::DataArrayOrVec::Stack(lim.ddq_max_rad_s2);
        input.max_jerk = rs::DataArrayOrVec::Stack(lim.dddq_max_rad_s3);
        let r_ours = ours.calculate(&input, &mut ours_traj).unwrap();
        assert_eq!(r_ours, rs::RuckigResult::Working, "case {case}");

        let mut oin = ruckig::InputParameter::new(7);
        oin.current_position = start.q_rad.to_vec();
        oin.current_velocity = start.dq_rad_s.to_vec();
        oin.current_acceleration = start.ddq_rad_s2.to_vec();
        oin.target_position = targets.q_rad[0].to_vec();
        oin.target_velocity = target_v.to_vec();
        oin.target_acceleration = vec![0.0; 7];
        oin.max_velocity = lim.dq_max_rad_s.to_vec();
        oin.max_acceleration = lim.ddq_max_rad_s2.to_vec();
        oin.max_jerk = lim.dddq_max_rad_s3.to_vec();
        let r_official = official.calculate(&mut oin, &mut official_traj);
        assert!(
            matches!(r_official, ruckig::Result::Working),
            "case {case}: official result"
        );

        let duration = ours_traj.get_duration();
        max_dt.add(duration, official_traj.get_duration());
        let mut p = rs::DataArrayOrVec::Stack([0.0; 7]);
        let mut v = rs::DataArrayOrVec::Stack([0.0; 7]);
        let mut a = rs::DataArrayOrVec::Stack([0.0; 7]);
        for i in 0..=50 {
            let t = duration * i as f64 / 50.0;
            ours_traj.at_time(
                t,
                &mut Some(&mut p),
                &mut Some(&mut v),
                &mut Some(&mut a),
                &mut None,
                &mut None,
            );
            let (op, ov, oa) = official_traj.at_time(t);
            for j in 0..7 {
                max_dp.add(p[j], op[j]);
                max_dv.add(v[j], ov[j]);
                max_da.add(a[j], oa[j]);
            }
        }
    }
    let (dt, dp, dv, da) = (
        max_dt.value(),
        max_dp.value(),
        max_dv.value(),
        max_da.value(),
    );
    println!("cases {cases} (moving starts {moving_starts}): max |dT| {dt:e} s, |dp| {dp:e} rad, |dv| {dv:e} rad/s, |da| {da:e} rad/s2");
    assert!(moving_starts > cases / 3, "{moving_starts}");
    // Every case and sample was compared (51 samples × 7 joints per case).
    assert_eq!(max_dt.compared(), cases);
    assert_eq!(max_dp.compared(), cases * 51 * 7);
    assert!(max_dt.within(1e-9), "duration differs by {dt}");
    assert!(
        max_dp.within(1e-8) && max_dv.within(1e-7) && max_da.within(1e-6),
        "{dp} {dv} {da}"
    );
}
