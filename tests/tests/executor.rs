//! The fallback path converts only the executed candidate; it must give exactly the WM actions
//! the full-batch conversion (the compute path) gives for that candidate.

use adapters::adapter::{ActionAdapter, AdapterOutput, RawState};
use daemon::config::DaemonConfig;
use daemon::planner::executor::ChunkExecutor;
use shm_types::wire::WireMessage;
use shm_types::CandidateBatch;
use tools::sim::synth::{fill_batch, raw_state, HOME_Q_RAD};

#[test]
fn single_candidate_wm_actions_equal_the_full_batch_conversion() {
    let config = DaemonConfig::from_file(&tests::assets().join("weaverd-tiny.toml")).unwrap();
    let mut full =
        ActionAdapter::from_files(&config.adapter.weights, &config.model.norm_stats).unwrap();
    let mut loaded = daemon::app::load(config).unwrap();
    let mut batch = CandidateBatch::boxed_zeroed();
    fill_batch(&mut batch, 1, 1, 1, 6, 15, u64::MAX, 0, &HOME_Q_RAD, 3);
    let start = raw_state(&HOME_Q_RAD, 0.2);
    let mut all = AdapterOutput::default();
    full.convert_batch(
        &batch,
        &RawState {
            q_rad: HOME_Q_RAD.map(|q| q as f32 as f64),
            gripper: 0.2f32 as f64,
        },
        &mut all,
    )
    .unwrap();
    for c in 0..6 {
        let mut one = [[0.0f32; 8]; 5];
        loaded
            .executor
            .wm_actions(&batch, c, &start, &mut one)
            .unwrap();
        let expected = all.candidate_actions_norm(c);
        for f in 0..5 {
            for k in 0..8 {
                assert_eq!(
                    one[f][k].to_bits(),
                    expected[f * 8 + k].to_bits(),
                    "candidate {c} frame {f} dim {k}"
                );
            }
        }
    }
}
