//! rsruckig (what the smoother runs) against the official Ruckig implementation.
//!
//! `rsruckig_matches_official_ruckig_on_smoother_segments`: the C++ core (`ruckig` crate) on the
//! kind of inputs the smoother produces: 7-DoF position-interface segments from moving states taken
//! from our own trajectories, towards command-model targets, with the planned Panda limits.
//! Durations and sampled states must agree.
//!
//! `segments_as_the_smoother_plans_them`: every setting the smoother uses, which the `ruckig`
//! crate does not expose (minimum duration, discrete durations, unsynchronised joints, the
//! velocity-interface brake), through the official Python wheel (`tests/ruckig_oracle.py`, run
//! with the test venv's Python). The inputs are the smoother's own, recorded with
//! [`SetpointGenerator::observe_plans`] on chunks from rest, switches mid-motion, chunks into a
//! limit and holds from a moving state. Compared: success, durations and per-joint minimum
//! durations, positions/velocities/accelerations on the sample grid; checked on the official
//! result: limits, final state, minimum and discrete durations, and that an unsynchronised joint
//! is at rest from its own minimum duration on. The smoother gives Ruckig no position limits (it
//! checks the sampled positions itself), so that rsruckig-only code is not on this path.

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
    let mut traj: Box<shm_types::SetpointTrajectory> = shm_types::wire::boxed_zeroed();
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

/// One Ruckig plan the smoother made (through [`SetpointGenerator::observe_plans`]).
struct Plan {
    input: rs::InputParameter<7>,
    ok: bool,
    traj: rs::Trajectory<7>,
    dt: f64,
}

/// Which of the smoother's plans it is (smoothing/mod.rs `attempt`): a segment passing through
/// an intermediate target, one ending at rest (the last target, or the first fallback), the
/// unsynchronised fallback (every joint at rest as fast as it can) and the velocity-interface brake.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Kind {
    Passing,
    AtRest,
    Unsynchronised,
    Brake,
}

const KINDS: [Kind; 4] = [
    Kind::Passing,
    Kind::AtRest,
    Kind::Unsynchronised,
    Kind::Brake,
];

fn kind(i: &rs::InputParameter<7>) -> Kind {
    match (i.control_interface, i.synchronization) {
        (rs::ControlInterface::Velocity, _) => Kind::Brake,
        (_, rs::Synchronization::None) => Kind::Unsynchronised,
        _ if i.target_velocity.iter().all(|v| *v == 0.0) => Kind::AtRest,
        _ => Kind::Passing,
    }
}

/// The smoother's plans on chunks from rest, switches mid-motion, chunks driving into a limit and
/// holds from a moving state (brakes).
fn smoother_plans() -> Vec<Plan> {
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let lim = *gen.planned_limits();
    let plans = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let sink = plans.clone();
    gen.observe_plans(Some(Box::new(move |s| {
        sink.lock().unwrap().push(Plan {
            input: s.input.clone(),
            ok: matches!(
                s.result,
                Some(rs::RuckigResult::Working | rs::RuckigResult::Finished)
            ),
            traj: s.trajectory.clone(),
            dt: s.delta_time_s,
        })
    })));
    let model = CommandModel::default();
    let mut rng = Rng(0x0AC1E);
    let mut traj: Box<shm_types::SetpointTrajectory> = shm_types::wire::boxed_zeroed();
    let mut targets = JointTargets::default();
    let chunk_targets =
        |rng: &mut Rng, from: &[f64; 7], push: Option<(usize, f32)>, t: &mut JointTargets| {
            let chunk: Vec<f32> = (0..9 * 8)
                .map(|i| match push {
                    Some((j, dir)) if i % 8 == j => dir,
                    _ => rng.uniform(-1.0, 1.0) as f32,
                })
                .collect();
            model.from_chunk(&ChunkView::new(&chunk, 1, 9, 9).unwrap(), 0, from, &lim, t);
        };
    for case in 0..120 {
        let mut q = [0.0; 7];
        for j in 0..7 {
            q[j] = rng.uniform(lim.q_min_rad[j] + 0.2, lim.q_max_rad[j] - 0.2);
        }
        let rest = CommandedState::at_rest(q, 0.0);
        match case % 3 {
            // From rest, then a switch where the first motion can still stop (as the planner does).
            0 => {
                chunk_targets(&mut rng, &q, None, &mut targets);
                gen.generate(&rest, &targets, 0, &mut traj).unwrap();
                let mut t = (rng.next_u64() % traj.n_samples as u64) * 1_000_000;
                let mut s = gen.commanded_state_at(t).unwrap();
                while !gen.can_stop(&s.q_rad, &s.dq_rad_s, &s.ddq_rad_s2) {
                    t += 1_000_000;
                    s = gen.commanded_state_at(t).unwrap();
                }
                chunk_targets(&mut rng, &s.q_rad, None, &mut targets);
                gen.generate(&s, &targets, t, &mut traj).unwrap();
            }
            // Moving fast towards a limit that is near, commanded further into it: the fallbacks.
            1 => {
                let j = (rng.next_u64() % 7) as usize;
                let dir = if rng.next_u64().is_multiple_of(2) {
                    1.0
                } else {
                    -1.0
                };
                let mut s = rest;
                let room = rng.uniform(0.05, 0.6);
                s.q_rad[j] = if dir > 0.0 {
                    lim.q_max_rad[j] - room
                } else {
                    lim.q_min_rad[j] + room
                };
                s.dq_rad_s[j] = dir * rng.uniform(0.3, 1.0) * lim.dq_max_rad_s[j];
                s.ddq_rad_s2[j] = dir * rng.uniform(0.0, 0.5) * lim.ddq_max_rad_s2[j];
                chunk_targets(&mut rng, &s.q_rad, Some((j, dir as f32)), &mut targets);
                gen.reset();
                // Refused when not even the brake stays inside: the plans were made all the same.
                let _ = gen.generate(&s, &targets, 0, &mut traj);
            }
            // A hold from a moving state: the brake.
            _ => {
                let mut s = rest;
                for j in 0..7 {
                    s.dq_rad_s[j] = rng.uniform(-0.3, 0.3) * lim.dq_max_rad_s[j];
                    s.ddq_rad_s2[j] = rng.uniform(-0.3, 0.3) * lim.ddq_max_rad_s2[j];
                }
                gen.reset();
                let _ = gen.generate(&s, &JointTargets::default(), 0, &mut traj);
            }
        }
    }
    gen.observe_plans(None);
    drop(gen);
    std::sync::Arc::try_unwrap(plans)
        .ok()
        .unwrap()
        .into_inner()
        .unwrap()
}

/// Grid instants of `plan` compared (the smoother samples on the grid), and its end.
fn sample_times(plan: &Plan) -> Vec<f64> {
    let d = plan.traj.get_duration();
    let n = (d / plan.dt).round() as usize;
    let mut times: Vec<f64> = (0..=20)
        .map(|i| ((i * n) as f64 / 20.0).round() * plan.dt)
        .filter(|t| *t <= d)
        .collect();
    times.push(d);
    times.dedup();
    times
}

fn name(i: &rs::InputParameter<7>) -> (&'static str, &'static str, &'static str) {
    let interface = match i.control_interface {
        rs::ControlInterface::Position => "position",
        rs::ControlInterface::Velocity => "velocity",
        other => panic!("the smoother plans with {other:?}: add it to the oracle"),
    };
    let sync = match i.synchronization {
        rs::Synchronization::Time => "time",
        rs::Synchronization::None => "none",
        other => panic!("the smoother plans with {other:?}: add it to the oracle"),
    };
    let discretization = match i.duration_discretization {
        rs::DurationDiscretization::Continuous => "continuous",
        rs::DurationDiscretization::Discrete => "discrete",
    };
    (interface, sync, discretization)
}

/// The input fields the oracle does not pass on are at their defaults: a setting the smoother
/// starts to use fails here until the oracle covers it.
fn assert_only_oracle_fields(i: &rs::InputParameter<7>) {
    assert!(i.min_velocity.is_none() && i.min_acceleration.is_none());
    assert!(i.min_position.is_none() && i.max_position.is_none());
    assert!(i.intermediate_positions.is_empty());
    assert!(i.per_section_max_velocity.is_none() && i.per_section_minimum_duration.is_none());
    assert!(i.per_dof_control_interface.is_none() && i.per_dof_synchronization.is_none());
    assert!(i.enabled.iter().all(|e| *e));
    assert!(i.interrupt_calculation_duration.is_none());
}

fn official_ruckig(plans: &[&Plan], dt: f64) -> Vec<serde_json::Value> {
    use std::io::Write;
    let segments: Vec<serde_json::Value> = plans
        .iter()
        .map(|p| {
            let i = &p.input;
            assert_only_oracle_fields(i);
            let (interface, sync, discretization) = name(i);
            serde_json::json!({
                "interface": interface,
                "synchronization": sync,
                "discretization": discretization,
                "minimum_duration": i.minimum_duration,
                "current_position": v7(&i.current_position),
                "current_velocity": v7(&i.current_velocity),
                "current_acceleration": v7(&i.current_acceleration),
                "target_position": v7(&i.target_position),
                "target_velocity": v7(&i.target_velocity),
                "target_acceleration": v7(&i.target_acceleration),
                "max_velocity": v7(&i.max_velocity),
                "max_acceleration": v7(&i.max_acceleration),
                "max_jerk": v7(&i.max_jerk),
                "times": sample_times(p),
            })
        })
        .collect();
    let request = serde_json::json!({ "delta_time_s": dt, "segments": segments });
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/ruckig_oracle.py");
    let mut child = std::process::Command::new(common::python())
        .arg(&script)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("start the Python oracle");
    let body = serde_json::to_vec(&request).unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || stdin.write_all(&body).unwrap());
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap();
    assert!(out.status.success(), "oracle failed: {:?}", out.status);
    serde_json::from_slice(&out.stdout).expect("oracle output is JSON")
}

fn v7(x: &rs::DataArrayOrVec<f64, 7>) -> Vec<f64> {
    x.iter().copied().collect()
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap_or(f64::NAN))
        .collect()
}

#[test]
fn segments_as_the_smoother_plans_them() {
    let plans = smoother_plans();
    let dt = plans[0].dt;
    assert!(plans.iter().all(|p| p.dt == dt));
    // Up to 150 plans of each kind, spread over the run.
    let mut chosen: Vec<&Plan> = Vec::new();
    let mut counts = [0usize; 4];
    for (k, want) in KINDS.iter().enumerate() {
        let of_kind: Vec<&Plan> = plans.iter().filter(|p| kind(&p.input) == *want).collect();
        let step = of_kind.len().div_ceil(150).max(1);
        counts[k] = of_kind.len();
        chosen.extend(of_kind.into_iter().step_by(step));
    }
    println!(
        "plans by kind {KINDS:?}: {counts:?}, compared {}",
        chosen.len()
    );
    for (k, c) in counts.iter().enumerate() {
        assert!(*c >= 20, "too few {:?} plans: {c}", KINDS[k]);
    }
    let official = official_ruckig(&chosen, dt);
    assert_eq!(official.len(), chosen.len());

    let (mut dt_err, mut dp, mut dv, mut da) = (
        MaxAbsError::new(),
        MaxAbsError::new(),
        MaxAbsError::new(),
        MaxAbsError::new(),
    );
    for (n, (plan, off)) in chosen.iter().zip(&official).enumerate() {
        let i = &plan.input;
        let what = format!("plan {n} ({:?}, {:?})", kind(i), name(i));
        assert_eq!(
            plan.ok,
            off["ok"].as_bool().unwrap(),
            "{what}: rsruckig and official Ruckig disagree on success: {off}"
        );
        if !plan.ok {
            continue;
        }
        let d = plan.traj.get_duration();
        dt_err.add(d, off["duration"].as_f64().unwrap());
        let tmin_off = floats(&off["tmin"]);
        for j in 0..7 {
            dt_err.add(plan.traj.independent_min_durations[j], tmin_off[j]);
        }
        if let Some(min) = i.minimum_duration {
            assert!(d >= min - 1e-12, "{what}: {d} s shorter than {min} s");
        }
        if kind(i) == Kind::Passing || kind(i) == Kind::AtRest {
            let cycles = d / dt;
            assert!(
                (cycles - cycles.round()).abs() < 1e-6,
                "{what}: discrete duration {d} s is not on the {dt} s grid"
            );
        }
        let times = sample_times(plan);
        let (op, ov, oa) = (
            off["p"].as_array().unwrap(),
            off["v"].as_array().unwrap(),
            off["a"].as_array().unwrap(),
        );
        assert_eq!(op.len(), times.len());
        let mut p = rs::DataArrayOrVec::Stack([0.0; 7]);
        let mut v = rs::DataArrayOrVec::Stack([0.0; 7]);
        let mut a = rs::DataArrayOrVec::Stack([0.0; 7]);
        let mut jerk = rs::DataArrayOrVec::Stack([0.0; 7]);
        for (s, t) in times.iter().enumerate() {
            plan.traj.at_time(
                *t,
                &mut Some(&mut p),
                &mut Some(&mut v),
                &mut Some(&mut a),
                &mut Some(&mut jerk),
                &mut None,
            );
            let (pp, vv, aa) = (floats(&op[s]), floats(&ov[s]), floats(&oa[s]));
            for j in 0..7 {
                dp.add(p[j], pp[j]);
                dv.add(v[j], vv[j]);
                da.add(a[j], aa[j]);
                // Limit compliance (a start beyond a limit is brought back; never further out).
                let v_lim = i.max_velocity[j].max(i.current_velocity[j].abs()) + 1e-9;
                let a_lim = i.max_acceleration[j].max(i.current_acceleration[j].abs()) + 1e-9;
                assert!(vv[j].abs() <= v_lim, "{what} t={t} joint {j}: v {}", vv[j]);
                assert!(aa[j].abs() <= a_lim, "{what} t={t} joint {j}: a {}", aa[j]);
                assert!(
                    jerk[j].abs() <= i.max_jerk[j] * (1.0 + 1e-12),
                    "{what} t={t} joint {j}: jerk {}",
                    jerk[j]
                );
            }
        }
        // The final state (the last time is the duration), on both sides.
        let last = times.len() - 1;
        let (pf, vf, af) = (floats(&op[last]), floats(&ov[last]), floats(&oa[last]));
        for j in 0..7 {
            if i.control_interface == rs::ControlInterface::Position {
                assert!(
                    (pf[j] - i.target_position[j]).abs() < 1e-8,
                    "{what}: joint {j} ends at {} not {}",
                    pf[j],
                    i.target_position[j]
                );
                assert!(
                    (vf[j] - i.target_velocity[j]).abs() < 1e-8,
                    "{what}: {vf:?}"
                );
            } else {
                assert!(vf[j].abs() < 1e-8, "{what}: brake ends moving {vf:?}");
            }
            assert!(af[j].abs() < 1e-7, "{what}: ends accelerating {af:?}");
        }
        // Unsynchronised, each joint is what the smoother relies on: at rest (at its target,
        // for a position plan) from its own minimum duration on, not stretched by the slowest.
        if i.synchronization == rs::Synchronization::None {
            let (tp, tv) = (floats(&off["at_tmin_p"]), floats(&off["at_tmin_v"]));
            for j in 0..7 {
                if i.control_interface == rs::ControlInterface::Position {
                    assert!(
                        (tp[j] - i.target_position[j]).abs() < 1e-8,
                        "{what}: joint {j} at its minimum duration {} s is at {}, target {} \
                         (stretched to the {d} s of the slowest joint)",
                        tmin_off[j],
                        tp[j],
                        i.target_position[j]
                    );
                }
                assert!(
                    tv[j].abs() < 1e-8,
                    "{what}: joint {j} still moves at {} rad/s at its minimum duration {} s \
                     (stretched to the {d} s of the slowest joint)",
                    tv[j],
                    tmin_off[j]
                );
            }
        }
    }
    let (t, p, v, a) = (dt_err.value(), dp.value(), dv.value(), da.value());
    println!("max |dT| {t:e} s, |dp| {p:e} rad, |dv| {v:e} rad/s, |da| {a:e} rad/s2");
    assert!(dt_err.within(1e-9), "durations differ by {t}");
    assert!(
        dp.within(1e-8) && dv.within(1e-7) && da.within(1e-6),
        "{p} {v} {a}"
    );
}
