//! The daemon's entry point: `SetpointPlanner::plan` chained over several decisions, in both
//! command modes, gives one continuous stream inside the limits, switching where it was told to
//! (or later, where the motion can still stop).

mod common;

use common::Rng;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::{CandidateBatch, SetpointTrajectory};
use weaver_limits::limits::JointLimits;
use weaver_motion::adapter::{
    ActionAdapter, AdapterBounds, AdapterMlp, AdapterOutput, ChunkView, NormStats, RawState,
};
use weaver_motion::command::{CommandConfig, CommandMode};
use weaver_motion::planner::SetpointPlanner;
use weaver_motion::smoothing::SmoothingConfig;

const DT: f64 = 1e-3;

fn check_stream(stream: &[[f64; 7]], lim: &JointLimits, what: &str) {
    let tol = |l: f64| l * 1e-6 + 1e-9;
    for n in 0..stream.len() {
        for j in 0..7 {
            let p = stream[n][j];
            assert!(
                p >= lim.q_min_rad[j] && p <= lim.q_max_rad[j],
                "{what}: sample {n} joint {j}: {p}"
            );
            if n >= 2 {
                let v = (p - stream[n - 1][j]) / DT;
                let a = (p - 2.0 * stream[n - 1][j] + stream[n - 2][j]) / (DT * DT);
                assert!(
                    v.abs() <= lim.dq_max_rad_s[j] + tol(lim.dq_max_rad_s[j]),
                    "{what}: {n}/{j} v {v}"
                );
                assert!(
                    a.abs() <= lim.ddq_max_rad_s2[j] + tol(lim.ddq_max_rad_s2[j]),
                    "{what}: {n}/{j} a {a}"
                );
            }
        }
    }
}

fn run(mode: CommandMode, seed: u64) {
    let mlp = AdapterMlp::load(&common::adapter_weights()).unwrap();
    let mut adapter =
        ActionAdapter::new(mlp, AdapterBounds::default(), NormStats::identity()).unwrap();
    let mut planner = SetpointPlanner::new(
        CommandConfig {
            mode,
            ..Default::default()
        },
        SmoothingConfig::default(),
    )
    .unwrap();
    let guard = *planner.generator().guard_limits();
    let mut batch: Box<CandidateBatch> = shm_types::wire::boxed_zeroed();
    batch.header = MessageHeader::new(MessageKind::CandidateBatch, 1, 0);
    batch.n_candidates = 4;
    batch.n_steps = 15;
    let mut rng = Rng(seed);
    let mut adapted = AdapterOutput::default();
    let mut traj: Box<SetpointTrajectory> = shm_types::wire::boxed_zeroed();
    let mut measured = RawState {
        q_rad: [0.3, -0.5, 0.2, -2.0, -0.1, 1.7, 0.4],
        gripper: 0.0,
    };
    let mut stream: Vec<[f64; 7]> = Vec::new();
    let mut stream_start_ns = 0u64;
    let mut earliest = 5_000_000_000u64;
    for decision in 0..6 {
        for v in batch.chunks.iter_mut() {
            *v = rng.uniform(-1.0, 1.0) as f32;
        }
        adapter
            .convert_batch(&batch, &measured, &mut adapted)
            .unwrap();
        let view = ChunkView::from_batch(&batch).unwrap();
        let chosen = decision % 4;
        let report = planner
            .plan(&view, &adapted, chosen, earliest, &measured, &mut traj)
            .unwrap();
        assert!(report.guard.is_clean(), "decision {decision}: {report:?}");
        assert!(traj.activation_ns >= earliest, "never earlier than allowed");
        if decision == 0 {
            assert_eq!(traj.activation_ns, earliest);
            assert_eq!(
                traj.position(0)[..7],
                measured.q_rad,
                "starts at the measured state"
            );
            stream_start_ns = traj.activation_ns;
        } else {
            // Splice: what the loop executed of the previous trajectories, then the new one.
            let keep = ((traj.activation_ns - stream_start_ns) / 1_000_000) as usize;
            assert!(keep <= stream.len() + 1024);
            let last = *stream.last().unwrap();
            while stream.len() < keep {
                stream.push(last); // the previous trajectory had ended: holding
            }
            stream.truncate(keep);
        }
        for k in 0..traj.n_samples as usize {
            let mut p = [0.0; 7];
            p.copy_from_slice(&traj.position(k)[..7]);
            stream.push(p);
        }
        // The daemon's next decision: some time into this trajectory.
        earliest = traj.activation_ns + (100 + rng.next_u64() % 500) * 1_000_000 + 300_000;
        let s = planner.commanded_state_at(earliest).unwrap();
        measured = RawState {
            q_rad: s.q_rad,
            gripper: s.gripper,
        };
    }
    check_stream(&stream, &guard, &format!("{mode:?}"));
}

#[test]
fn chained_decisions_reference_executor() {
    run(CommandMode::ReferenceExecutor, 11);
}

#[test]
fn chained_decisions_follow_adapter() {
    run(CommandMode::FollowAdapter, 12);
}

/// A chunk driving joint 2 into its upper limit, then a decision during the deceleration that
/// reverses it: the switch is where it was asked for, not once the arm has stopped at the limit
/// (`can_stop` counts the deceleration already under way), and the stream stays inside the limits.
#[test]
fn a_decision_during_an_approach_to_a_limit_activates_on_time() {
    let mut planner =
        SetpointPlanner::new(CommandConfig::default(), SmoothingConfig::default()).unwrap();
    let lim = *planner.generator().planned_limits();
    let guard = *planner.generator().guard_limits();
    let mut measured = RawState {
        q_rad: [0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0],
        gripper: 0.0,
    };
    // The reference executor's targets are the start + 0.2 rad, clamped at the limit 0.15 away.
    measured.q_rad[1] = lim.q_max_rad[1] - 0.15;
    let chunk = |dir: f32| -> Vec<f32> {
        (0..9)
            .flat_map(|_| [0.0, dir, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            .collect()
    };
    let adapted = AdapterOutput::default();
    let mut first: Box<SetpointTrajectory> = shm_types::wire::boxed_zeroed();
    let into = chunk(1.0);
    planner
        .plan(
            &ChunkView::new(&into, 1, 9, 9).unwrap(),
            &adapted,
            0,
            0,
            &measured,
            &mut first,
        )
        .unwrap();
    let n = first.n_samples as usize;
    let at_limit = (0..n)
        .find(|&k| first.position(k)[1] >= lim.q_max_rad[1] - 1e-9)
        .expect("the first chunk reaches the limit");
    // Halfway through the deceleration from the peak speed.
    let peak = (0..n)
        .max_by(|&a, &b| first.velocity(a)[1].total_cmp(&first.velocity(b)[1]))
        .unwrap();
    let earliest = ((peak + at_limit) / 2) as u64 * 1_000_000 + 300_000;
    let moving = planner.commanded_state_at(earliest).unwrap();
    assert!(
        moving.dq_rad_s[1] > 0.2 && moving.ddq_rad_s2[1] < 0.0,
        "decided while decelerating towards the limit: {moving:?}"
    );
    let mut second: Box<SetpointTrajectory> = shm_types::wire::boxed_zeroed();
    let back = chunk(-0.1);
    let report = planner
        .plan(
            &ChunkView::new(&back, 1, 9, 9).unwrap(),
            &adapted,
            0,
            earliest,
            &measured,
            &mut second,
        )
        .unwrap();
    let late_ms = (second.activation_ns - earliest) as f64 * 1e-6;
    assert!(
        late_ms < 10.0,
        "activated {late_ms} ms after it was due (the arm reaches the limit at {at_limit} ms, \
         peak speed at {peak} ms)"
    );
    assert!(report.guard.is_clean(), "{report:?}");
    assert_eq!(
        report.activation_pushed_ns,
        second.activation_ns - earliest,
        "the push is reported"
    );
    assert!(
        !report.braked && report.targets_dropped == 0,
        "{report:?} from {moving:?} at {earliest}, activation {}",
        second.activation_ns
    );
    let keep = (second.activation_ns / 1_000_000) as usize;
    let mut stream: Vec<[f64; 7]> = (0..keep)
        .map(|k| first.position(k)[..7].try_into().unwrap())
        .collect();
    stream.extend((0..second.n_samples as usize).map(|k| {
        let p: [f64; 7] = second.position(k)[..7].try_into().unwrap();
        p
    }));
    check_stream(&stream, &guard, "approach then reverse");
}

/// An earliest activation saturated at `u64::MAX` (the daemon's activation lead saturates there
/// by design) after a trajectory whose grid has no instant at or past it: the switch point
/// overflowed (a panic in a debug build, an activation wrapped into the past in release). Now
/// the hold and the plan start on the grid's last instant, far in the future, which no plugin
/// starts, and nothing panics.
#[test]
fn an_earliest_activation_at_the_end_of_time_does_not_overflow() {
    let mlp = AdapterMlp::load(&common::adapter_weights()).unwrap();
    let mut adapter =
        ActionAdapter::new(mlp, AdapterBounds::default(), NormStats::identity()).unwrap();
    let mut planner =
        SetpointPlanner::new(CommandConfig::default(), SmoothingConfig::default()).unwrap();
    let mut batch: Box<CandidateBatch> = shm_types::wire::boxed_zeroed();
    batch.header = MessageHeader::new(MessageKind::CandidateBatch, 1, 0);
    batch.n_candidates = 2;
    batch.n_steps = 15;
    batch.chunks.fill(0.3);
    let measured = RawState {
        q_rad: [0.3, -0.5, 0.2, -2.0, -0.1, 1.7, 0.4],
        gripper: 0.0,
    };
    let mut adapted = AdapterOutput::default();
    adapter
        .convert_batch(&batch, &measured, &mut adapted)
        .unwrap();
    let view = ChunkView::from_batch(&batch).unwrap();
    let mut traj: Box<SetpointTrajectory> = shm_types::wire::boxed_zeroed();
    // 1 s + 0.3 ms: u64::MAX − that is no whole number of 1 ms periods.
    let first = 1_000_300_000u64;
    planner
        .plan(&view, &adapted, 0, first, &measured, &mut traj)
        .unwrap();
    let period = traj.period_ns;
    assert_ne!((u64::MAX - first) % period, 0);
    // The grid's last instant: on the grid, and the next one would be past u64::MAX.
    let last_on_grid = planner.generator().aligned_activation(u64::MAX);
    assert_eq!((last_on_grid - first) % period, 0);
    assert!(last_on_grid.checked_add(period).is_none(), "{last_on_grid}");
    planner.hold(u64::MAX, &measured, &mut traj).unwrap();
    assert_eq!(
        traj.activation_ns, last_on_grid,
        "a hold on the grid, not wrapped"
    );
    planner
        .plan(&view, &adapted, 1, u64::MAX, &measured, &mut traj)
        .unwrap();
    assert_eq!(traj.activation_ns, last_on_grid);
}
