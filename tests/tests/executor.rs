//! The fallback path converts only the executed candidate; it must give exactly the WM actions
//! the full-batch conversion (the compute path) gives for that candidate.

use daemon::config::DaemonConfig;
use shm_types::wire::WireMessage;
use shm_types::CandidateBatch;
use tools::sim::synth::{fill_batch, raw_state, HOME_Q_RAD};
use weaver_decision::executor::ChunkExecutor;
use weaver_motion::adapter::{ActionAdapter, AdapterOutput, RawState};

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

/// Anchored on the reference's numbers: the fallback path's WM actions for every case of the
/// adapter fixture (`shared/fixtures/adapter`, same norm stats as the daemon's) equal the fixture's
/// `wm_actions_norm` within its tolerance.
#[test]
fn single_candidate_wm_actions_match_the_adapter_fixture() {
    use weaver_motion::golden::NORMALISED_TOLERANCE;
    let fixture = tests::repo_root().join("../shared/fixtures/adapter");
    let config = DaemonConfig::from_file(&tests::assets().join("weaverd-tiny.toml")).unwrap();
    assert!(
        std::fs::read(&config.model.norm_stats).unwrap()
            == std::fs::read(fixture.join("norm_stats_relabel.json")).unwrap(),
        "the daemon's norm stats are not the adapter fixture's"
    );
    let mut loaded = daemon::app::load(config).unwrap();
    let bytes = std::fs::read(fixture.join("adapter_golden.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let read = |name: &str| -> Vec<f32> {
        let t = st.tensor(name).unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}");
        t.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    };
    let (q0, g0, chunks, want) = (
        read("q0"),
        read("g0"),
        read("chunks"),
        read("wm_actions_norm"),
    );
    let cases = g0.len();
    assert!((1..=shm_types::limits::MAX_CANDIDATES).contains(&cases));
    let steps = chunks.len() / (cases * 8);
    let mut batch = CandidateBatch::boxed_zeroed();
    batch.n_candidates = cases as u32;
    batch.n_steps = steps as u32;
    for c in 0..cases {
        for k in 0..steps {
            let at = (c * steps + k) * 8;
            batch.step_mut(c, k).copy_from_slice(&chunks[at..at + 8]);
        }
    }
    let mut worst = weaver_checkpoint::compare::MaxAbsError::new();
    for c in 0..cases {
        let mut start = [0.0f32; 8];
        start[..7].copy_from_slice(&q0[c * 7..(c + 1) * 7]);
        start[7] = g0[c];
        let mut one = [[0.0f32; 8]; 5];
        loaded
            .executor
            .wm_actions(&batch, c, &start, &mut one)
            .unwrap();
        worst.add_slices(one.as_flattened(), &want[c * 40..(c + 1) * 40]);
    }
    println!("max |Δ| vs the fixture: {:e}", worst.value());
    assert_eq!(worst.compared(), cases * 40);
    assert!(
        worst.within(NORMALISED_TOLERANCE),
        "WM actions differ from the reference by {}",
        worst.value()
    );
}

/// The trajectory plans from the chosen candidate alone (one view, as `wm_actions`): in both
/// command modes it must equal the trajectory of a batch holding only that candidate, and a
/// candidate index or count no validated batch has (a broken peer, a bug upstream) is clamped
/// to the batch and the wire's capacity instead of reading past them.
#[test]
fn the_trajectory_of_a_chosen_candidate_is_that_candidate_alone_and_indices_are_clamped() {
    for mode in ["reference-executor", "adapter-positions"] {
        let mut config =
            DaemonConfig::from_file(&tests::assets().join("weaverd-tiny.toml")).unwrap();
        config.adapter.command_mode = mode.into();
        let mut loaded = daemon::app::load(config).unwrap();
        let ex = &mut loaded.executor;
        let mut batch = CandidateBatch::boxed_zeroed();
        fill_batch(&mut batch, 1, 1, 1, 6, 15, u64::MAX, 0, &HOME_Q_RAD, 3);
        let start = raw_state(&HOME_Q_RAD, 0.2);
        let mut plan = |b: &CandidateBatch, c: usize| {
            let mut t = shm_types::wire::boxed_zeroed::<shm_types::SetpointTrajectory>();
            ex.forget_previous();
            ex.trajectory(b, c, &start, 1_000_000, &mut t).unwrap();
            assert!(t.n_samples > 0, "{mode}: candidate {c}");
            let n = t.n_samples as usize;
            (0..n)
                .flat_map(|k| t.position(k).to_vec())
                .map(f64::to_bits)
                .collect::<Vec<u64>>()
        };
        let mut alone = CandidateBatch::boxed_zeroed();
        let mut trajectories = Vec::new();
        for c in 0..6 {
            *alone = *batch;
            alone.n_candidates = 1;
            for k in 0..15 {
                let step = batch.step_mut(c, k).to_vec();
                alone.step_mut(0, k).copy_from_slice(&step);
            }
            let got = plan(&batch, c);
            assert_eq!(got, plan(&alone, 0), "{mode}: candidate {c}");
            trajectories.push(got);
        }
        assert_ne!(
            trajectories[0], trajectories[1],
            "{mode}: the candidates differ"
        );
        // An index past the batch is its last candidate.
        assert_eq!(plan(&batch, 99), trajectories[5], "{mode}");
        // A count past the wire's 16 slots is clamped to them: slot 15 is empty (zeros), and
        // the index never reaches beyond it.
        let mut wide = CandidateBatch::boxed_zeroed();
        *wide = *batch;
        wide.n_candidates = 200;
        let mut sixteen = CandidateBatch::boxed_zeroed();
        *sixteen = *batch;
        sixteen.n_candidates = shm_types::limits::MAX_CANDIDATES as u32;
        assert_eq!(plan(&wide, 1_000), plan(&sixteen, 15), "{mode}");
        let mut wm = [[0.0f32; 8]; 5];
        ex.wm_actions(&wide, 1_000, &start, &mut wm).unwrap();
        assert!(wm.iter().flatten().all(|v| v.is_finite()));
    }
}

/// `[adapter] executed_steps` is what the executor executes of each chunk (and reports to the
/// history): 6 control steps for a 2-frame horizon, the default 9 for the reference's 3.
#[test]
fn the_executor_executes_the_configured_control_steps() {
    for (steps, horizon) in [(9, 3), (6, 2)] {
        let mut config =
            DaemonConfig::from_file(&tests::assets().join("weaverd-tiny.toml")).unwrap();
        config.adapter.executed_steps = steps;
        config.planner.horizon_frames = horizon;
        let mut loaded = daemon::app::load(config).unwrap();
        let ex = &mut loaded.executor;
        let mut batch = CandidateBatch::boxed_zeroed();
        fill_batch(&mut batch, 1, 1, 1, 2, 15, u64::MAX, 0, &HOME_Q_RAD, 3);
        // Slow commands: the smoother keeps every target from rest.
        batch.chunks.iter_mut().for_each(|c| *c *= 0.05);
        let start = raw_state(&HOME_Q_RAD, 0.2);
        let mut t = shm_types::wire::boxed_zeroed::<shm_types::SetpointTrajectory>();
        let executed = ex.trajectory(&batch, 0, &start, 1_000_000, &mut t).unwrap();
        assert_eq!(executed, steps);
    }
}
