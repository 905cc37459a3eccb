//! Values the real tiny model must never turn into a `best`: a weights file with a NaN (the
//! loader refuses it at start, and in `--check-config`, naming the tensor), finite weights whose
//! scores overflow to inf or NaN (the warm-up decision refuses them; a planner running on them
//! anyway answers with a declared non-finite fallback), and a task embedding of 1e30 (it made every
//! candidate's advantage identical in f32, the O(1) terms below the ulp of the task term, so
//! candidate 0 came out as `best`; the intake refuses it and the model only sees plausible ones).

use std::path::{Path, PathBuf};
use std::time::Duration;

use daemon::app::StartError;
use daemon::config::DaemonConfig;
use daemon::planner::backend::PlanJob;
use daemon::planner::cycle::{Planner, PlannerSettings};
use daemon::planner::handoff::ComputeHandle;
use daemon::planner::outbox::{DecisionInfo, DecisionObserver, DecisionSink, DecisionStamp};
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::services::monotonic_ns;
use shm_types::wire::WireMessage;
use shm_types::{
    CandidateBatch, DecisionReason, LatentFrame, PlanDecision, TaskEmbedding, ValidationError,
};

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/assets")
}

/// Copies the tiny model's weights with `tensor`'s first element (every element with `whole`)
/// replaced by `value`.
fn weights_with(tensor: &str, value: f32, whole: bool, out: &Path) {
    let bytes = std::fs::read(assets().join("weaver-tiny-steer/model.safetensors")).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let entry = &header[tensor];
    assert_eq!(entry["dtype"], "F32", "{tensor}");
    let start = entry["data_offsets"][0].as_u64().unwrap() as usize + 8 + n;
    let end = entry["data_offsets"][1].as_u64().unwrap() as usize + 8 + n;
    let end = if whole { end } else { start + 4 };
    let mut patched = bytes.clone();
    for at in (start..end).step_by(4) {
        patched[at..at + 4].copy_from_slice(&value.to_le_bytes());
    }
    std::fs::write(out, patched).unwrap();
}

fn tiny_config_with_weights(weights: PathBuf) -> DaemonConfig {
    let mut config = DaemonConfig::from_file(&assets().join("weaverd-tiny.toml")).unwrap();
    config.planner.max_candidates = 2;
    config.model.weights = weights;
    config
}

struct Capture(Vec<Box<PlanDecision>>);
impl DecisionSink for Capture {
    fn publish(&mut self, d: &mut PlanDecision) -> Option<u64> {
        let mut c = PlanDecision::boxed_zeroed();
        *c = *d;
        self.0.push(c);
        Some(monotonic_ns())
    }
}
struct Nothing;
impl DecisionObserver for Nothing {
    fn on_decision(&mut self, _: &DecisionInfo<'_>) {}
}

/// Two frames at home, then one batch of two candidates (`step` apart on joint 1) for
/// instruction 5: the first decision.
fn decide<E: weaver_decision::executor::ChunkExecutor>(
    planner: &mut Planner<E>,
    layout: &weaver_decision::layout::PlanLayout,
    step: f32,
) -> Box<PlanDecision> {
    let home = [0.0f32, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.0];
    for seq in 1..=2 {
        let mut f = LatentFrame::boxed_zeroed();
        f.header = MessageHeader::new(MessageKind::LatentFrame, seq, monotonic_ns());
        f.n_views = layout.views as u32;
        f.tokens_per_view = layout.tokens_per_view as u32;
        f.features_per_token = layout.features_per_token as u32;
        f.state = home;
        planner.on_frame(&f, 1, monotonic_ns()).unwrap();
    }
    let mut b = CandidateBatch::boxed_zeroed();
    let now = monotonic_ns();
    b.header = MessageHeader::new(MessageKind::CandidateBatch, 1, now);
    b.frame_seq = 2;
    b.deadline_ns = now + 60_000_000_000;
    b.instruction_id = 5;
    b.n_candidates = 2;
    b.n_steps = 15;
    for c in 0..2 {
        for k in 0..15 {
            b.step_mut(c, k)[0] = step * c as f32;
        }
    }
    let mut sink = Capture(Vec::new());
    planner
        .on_batch(&b, 1, now, &mut sink, &mut Nothing)
        .unwrap();
    for _ in 0..60_000 {
        if !sink.0.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
        planner.pump(monotonic_ns(), &mut sink, &mut Nothing);
    }
    sink.0.into_iter().next().expect("a decision")
}

#[test]
fn a_nan_in_the_weights_is_refused_at_load_naming_the_tensor() {
    let dir = std::env::temp_dir().join(format!("weaverd-nan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let weights = dir.join("model.safetensors");
    weights_with("critic.net.out_prj.c_proj.bias", f32::NAN, false, &weights);
    match daemon::app::load(tiny_config_with_weights(weights)) {
        Err(StartError::Weights { message, .. }) => assert!(
            message.contains("critic.net.out_prj.c_proj.bias") && message.contains("non-finite"),
            "{message}"
        ),
        Err(e) => panic!("expected a weights error, got {e}"),
        Ok(_) => panic!("weights with a NaN loaded"),
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

// Every weight finite, the critic's output layer at f32::MAX: its score overflows on any input,
// so only the warm-up decision (and, served anyway, each decision's own check) can catch it.
#[test]
fn finite_weights_whose_scores_overflow_are_refused_at_warm_up_and_never_produce_best() {
    let dir = std::env::temp_dir().join(format!("weaverd-overflow-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let weights = dir.join("model.safetensors");
    weights_with("critic.net.out_prj.c_proj.weight", f32::MAX, true, &weights);
    let mut loaded = daemon::app::load(tiny_config_with_weights(weights)).unwrap();
    let layout = loaded.layout;
    let err = daemon::app::warm_up(&mut loaded.backend, &layout).unwrap_err();
    assert!(err.to_string().contains("non-finite"), "{err}");

    // Served anyway (no warm-up check): the decision is a declared fallback, never `best`.
    let compute =
        ComputeHandle::spawn(loaded.backend, PlanJob::new(&layout), || Box::new(|| {})).unwrap();
    let settings = PlannerSettings {
        margin_ns: 5_000_000,
        max_frame_age_ns: 60_000_000_000,
        max_robot_state_age_ns: 60_000_000_000,
        max_deadline_ahead_ns: 120_000_000_000,
        advantage_threshold: None,
        allow_degrade: false,
        action_alignment: Default::default(),
        state_mean: loaded.state_mean,
        state_std: loaded.state_std,
        stamp: DecisionStamp {
            model_id: loaded.model.model_id(),
            base_seed: 1,
            denoise_steps: 4,
            horizon_frames: layout.horizon_frames,
            activation_delay_ns: 2_000_000,
        },
    };
    let mut planner = Planner::new(layout, settings, compute, loaded.executor, monotonic_ns());
    let mut task = TaskEmbedding::boxed_zeroed();
    task.header = MessageHeader::new(MessageKind::TaskEmbedding, 1, monotonic_ns());
    task.instruction_id = 5;
    task.embedding_len = layout.task_dim as u32;
    task.embedding[0] = 1.0;
    planner.on_task(&task, monotonic_ns()).unwrap();
    let d = decide(&mut planner, &layout, 0.1);
    let reason = d.reason().unwrap();
    assert!(
        matches!(
            reason,
            DecisionReason::FallbackNonFinite | DecisionReason::FallbackModelError
        ),
        "{reason:?}"
    );
    assert!(d.advantages.iter().all(|a| a.is_finite()));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_absurd_task_embedding_never_reaches_the_model_as_a_tie_reported_best() {
    let mut config = DaemonConfig::from_file(&assets().join("weaverd-tiny.toml")).unwrap();
    config.planner.max_candidates = 2;
    let loaded = daemon::app::load(config).unwrap();
    let layout = loaded.layout;
    let settings = loaded.planner_settings();
    let compute =
        ComputeHandle::spawn(loaded.backend, PlanJob::new(&layout), || Box::new(|| {})).unwrap();
    let mut planner = Planner::new(layout, settings, compute, loaded.executor, monotonic_ns());

    let mut task = TaskEmbedding::boxed_zeroed();
    task.header = MessageHeader::new(MessageKind::TaskEmbedding, 1, monotonic_ns());
    task.instruction_id = 5;
    task.embedding_len = layout.task_dim as u32;
    task.embedding[0] = 1e30;
    assert_eq!(
        planner.on_task(&task, monotonic_ns()),
        Err(ValidationError::OutOfRange {
            field: "embedding",
            index: 0
        })
    );
    let d = decide(&mut planner, &layout, 0.3);
    let reason = d.reason().unwrap();
    assert!(
        !(reason == DecisionReason::Best && d.advantages[0] == d.advantages[1]),
        "{reason:?} with tied advantages {:?}",
        &d.advantages[..2]
    );
    assert_ne!(
        reason,
        DecisionReason::Best,
        "the absurd task is not in use"
    );
}
