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
    let mut batch: Box<CandidateBatch> = unsafe { Box::new_zeroed().assume_init() };
    batch.header = MessageHeader::new(MessageKind::CandidateBatch, 1, 0);
    batch.n_candidates = 4;
    batch.n_steps = 15;
    let mut rng = Rng(seed);
    let mut adapted = AdapterOutput::default();
    let mut traj: Box<SetpointTrajectory> = unsafe { Box::new_zeroed().assume_init() };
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
