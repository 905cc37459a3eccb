//! The steady-state planning cycle allocates nothing in our code: frames in, a batch in, the
//! compute thread imagines and scores, the I/O side builds the Ruckig trajectory and the decision,
//! the log observer copies the record. Counted on the I/O (test) thread and the compute thread
//! only; iceoryx2's own allocation per loan is outside this in-process test (see
//! `reference/iceoryx2.md` §4.2), and the logger thread's serialisation is off the hot path.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use daemon::config::DaemonConfig;
use daemon::observer::{LogObserver, RecordSettings};
use daemon::planner::backend::PlanJob;
use daemon::planner::cycle::{Planner, PlannerSettings};
use daemon::planner::handoff::ComputeHandle;
use daemon::planner::outbox::DecisionStamp;
use shm_types::services::monotonic_ns;
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, DecisionReason, LatentFrame, TaskEmbedding};
use tests::LastDecision;
use weaver_decision::alignment::ActionAlignment;

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static COUNTED: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTED.try_with(|c| c.get()).unwrap_or(false) {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn assets() -> PathBuf {
    tests::assets()
}

// Both action-slot conventions, one after the other (the counter is process-wide): the
// training slots run the newest frame once per candidate (a tail pass) after the shared prefix.
#[test]
fn a_warm_planning_cycle_allocates_nothing_on_the_io_and_compute_threads() {
    for alignment in [ActionAlignment::Reference, ActionAlignment::Training] {
        warm_cycles_allocate_nothing(alignment);
    }
}

fn warm_cycles_allocate_nothing(alignment: ActionAlignment) {
    let mut config = DaemonConfig::from_file(&assets().join("weaverd-tiny.toml")).unwrap();
    config.planner.max_candidates = 2;
    config.planner.action_alignment = alignment;
    let mut loaded = daemon::app::load(config).unwrap();
    let layout = loaded.layout;
    daemon::app::warm_up(&mut loaded.backend, &layout).unwrap();
    let compute = ComputeHandle::spawn(loaded.backend, PlanJob::new(&layout), || {
        COUNTED.with(|c| c.set(true));
        Box::new(|| {})
    })
    .unwrap();
    let settings = PlannerSettings {
        margin_ns: 5_000_000,
        max_frame_age_ns: u64::MAX / 4,
        max_deadline_ahead_ns: 120_000_000_000,
        advantage_threshold: None,
        allow_degrade: false,
        action_alignment: alignment,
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

    let mut cycle =
        |planner: &mut Planner<_>, sink: &mut LastDecision, observer: &mut LogObserver, k: u64| {
            let mut q = tools::sim::synth::HOME_Q_RAD;
            q[1] += 0.01 * k as f64;
            for f in 0..3 {
                let seq = k * 3 + f + 1;
                tools::sim::synth::fill_frame(
                    &mut frame,
                    Default::default(),
                    5,
                    seq,
                    monotonic_ns(),
                    &q,
                    0.0,
                );
                planner.on_frame(&frame, 1, monotonic_ns()).unwrap();
            }
            let now = monotonic_ns();
            tools::sim::synth::fill_batch(
                &mut batch,
                k + 1,
                k * 3 + 3,
                3,
                2,
                15,
                now + 60_000_000_000,
                now,
                &q,
                9,
            );
            let before = sink.published;
            planner.on_batch(&batch, 1, now, sink, observer).unwrap();
            while sink.published == before {
                std::thread::sleep(Duration::from_millis(1));
                planner.pump(monotonic_ns(), sink, observer);
            }
            assert_eq!(sink.last.reason(), Some(DecisionReason::Best));
            assert!(sink.last.trajectory.n_samples > 0);
        };
    // Warm-up cycles: the first trajectory boxes its continuity copy — which also shows the
    // counter sees this thread.
    COUNTED.with(|c| c.set(true));
    for k in 0..3 {
        cycle(&mut planner, &mut sink, &mut observer, k);
    }
    assert!(
        ALLOCS.load(Ordering::SeqCst) > 0,
        "the counting allocator saw the warm-up"
    );
    ALLOCS.store(0, Ordering::SeqCst);
    for k in 3..8 {
        cycle(&mut planner, &mut sink, &mut observer, k);
    }
    COUNTED.with(|c| c.set(false));
    assert_eq!(
        ALLOCS.load(Ordering::SeqCst),
        0,
        "heap allocations in 5 steady-state cycles ({alignment:?})"
    );
    assert_eq!(sink.published, 8);
}
