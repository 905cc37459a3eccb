//! `allow_degrade = false` end to end (tiny model, in-process planner): a batch whose deadline
//! leaves about 60 % of a full decision's time is answered with every candidate scored or with
//! the deadline fallback, never with the best of a subset, however many anytime groups this
//! machine would have finished by then (review-rt finding 1).

use std::time::Duration;

use daemon::config::DaemonConfig;
use daemon::observer::{LogObserver, RecordSettings};
use daemon::planner::backend::PlanJob;
use daemon::planner::cycle::Planner;
use daemon::planner::handoff::ComputeHandle;
use shm_types::services::monotonic_ns;
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, DecisionReason, LatentFrame, TaskEmbedding};
use tests::LastDecision;

const CANDIDATES: usize = 8;
const MARGIN_NS: u64 = 5_000_000;

#[test]
fn without_degrade_a_tight_batch_gets_all_candidates_or_the_deadline_fallback() {
    let mut config = DaemonConfig::from_file(&tests::assets().join("weaverd-tiny.toml")).unwrap();
    config.planner.max_candidates = CANDIDATES;
    config.planner.allow_degrade = false;
    config.planner.deadline_margin_ms = MARGIN_NS as f64 / 1e6;
    config.planner.max_frame_age_ms = 86_400_000.0;
    let mut loaded = daemon::app::load(config).unwrap();
    let layout = loaded.layout;
    daemon::app::warm_up(&mut loaded.backend, &layout).unwrap();
    let settings = loaded.planner_settings();
    let alignment = settings.action_alignment;
    let compute =
        ComputeHandle::spawn(loaded.backend, PlanJob::new(&layout), || Box::new(|| {})).unwrap();
    let mut planner = Planner::new(layout, settings, compute, loaded.executor, monotonic_ns());
    let mut sink = LastDecision::new();
    let mut observer = LogObserver::new(
        None,
        RecordSettings {
            n_memory: layout.memory_frames,
            n_history: layout.history_frames,
            horizon_frames: layout.horizon_frames,
            stagger_width: 0,
            schedule: weaver_model::ScheduleKind::Linear,
            discount: 0.995,
            action_alignment: alignment,
        },
    );
    let mut frame = LatentFrame::boxed_zeroed();
    let mut batch = CandidateBatch::boxed_zeroed();
    let mut task = TaskEmbedding::boxed_zeroed();
    tools::sim::synth::fill_task(&mut task, 1, 3, "pick", layout.task_dim, monotonic_ns());
    planner.on_task(&task, monotonic_ns()).unwrap();

    // One batch due `ahead_ns` after receipt; returns (reason, evaluated, receipt to answer).
    let mut cycle = |k: u64, ahead_ns: u64| {
        let mut q = tools::sim::synth::HOME_Q_RAD;
        q[1] += 0.01 * k as f64;
        for f in 0..3 {
            let t = monotonic_ns();
            tools::sim::synth::fill_frame(
                &mut frame,
                Default::default(),
                5,
                k * 3 + f + 1,
                t,
                &q,
                0.0,
            );
            planner.on_frame(&frame, 1, t).unwrap();
        }
        let now = monotonic_ns();
        tools::sim::synth::fill_batch(
            &mut batch,
            k + 1,
            k * 3 + 3,
            3,
            CANDIDATES,
            15,
            now + ahead_ns,
            now,
            &q,
            9,
        );
        let before = sink.published;
        planner
            .on_batch(&batch, 1, now, &mut sink, &mut observer)
            .unwrap();
        while sink.published == before {
            std::thread::sleep(Duration::from_millis(1));
            planner.pump(monotonic_ns(), &mut sink, &mut observer);
        }
        let took_ns = monotonic_ns() - now;
        let reason = sink.last.reason().expect("a known reason");
        // A job cancelled at its deadline is collected before the next batch.
        if reason == DecisionReason::FallbackDeadline {
            for _ in 0..5_000 {
                if planner.result_waiting() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            planner.pump(monotonic_ns(), &mut sink, &mut observer);
        }
        (reason, sink.last.evaluated_candidates as usize, took_ns)
    };
    let mut full_ns = 0;
    for k in 0..3 {
        let (reason, evaluated, took_ns) = cycle(k, 60_000_000_000);
        assert_eq!((reason, evaluated), (DecisionReason::Best, CANDIDATES));
        full_ns = took_ns;
    }
    let mut seen = Vec::new();
    for k in 3..9 {
        let (reason, evaluated, _) = cycle(k, MARGIN_NS + full_ns * 6 / 10);
        seen.push((reason, evaluated));
    }
    eprintln!("full decision {} ms; tight: {seen:?}", full_ns / 1_000_000);
    for &(reason, evaluated) in &seen {
        assert!(
            (reason == DecisionReason::Best && evaluated == CANDIDATES)
                || reason == DecisionReason::FallbackDeadline,
            "without allow_degrade: {reason:?} with {evaluated} of {CANDIDATES} evaluated ({seen:?})"
        );
    }
}
