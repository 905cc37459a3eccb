//! With the real tiny model: a task embedding of 1e30 made every candidate's advantage identical
//! in f32 (the O(1) terms fall below the ulp of the task term), so candidate 0 came out as
//! `best`. The intake refuses such a task, and the model only ever sees plausible ones.

use std::path::{Path, PathBuf};
use std::time::Duration;

use daemon::config::DaemonConfig;
use daemon::planner::backend::PlanJob;
use daemon::planner::cycle::Planner;
use daemon::planner::handoff::ComputeHandle;
use daemon::planner::outbox::{DecisionInfo, DecisionObserver, DecisionSink};
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::services::monotonic_ns;
use shm_types::wire::WireMessage;
use shm_types::{
    CandidateBatch, DecisionReason, LatentFrame, PlanDecision, TaskEmbedding, ValidationError,
};

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/assets")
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
            b.step_mut(c, k)[0] = 0.3 * c as f32;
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
    let d = sink.0.first().expect("a decision");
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
