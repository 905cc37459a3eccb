//! The steady-state planning cycle allocates nothing in our code: frames in, a batch in, the
//! compute thread imagines and scores (on its worker pool), the I/O side builds the Ruckig
//! trajectory and the decision, the log observer copies the record. Counted on every thread of
//! the process (the I/O/test thread, the compute thread and the pool workers) while the test
//! holds the counter on: full 8-candidate decisions (four anytime groups, each with its own
//! training-slot tail pass), tight deadlines (fewer candidates fitted, the anytime stop), and a
//! decision cancelled at its deadline (`fallback_deadline`, then the cancelled job collected and
//! the next decision). iceoryx2's own allocation per loan is outside this in-process test (see
//! `reference/iceoryx2.md` §4.2), and the logger thread's serialisation is off the hot path.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use daemon::config::DaemonConfig;
use daemon::observer::{LogObserver, RecordSettings};
use daemon::planner::backend::{BackendError, PlanBackend, PlanJob, PlanResult};
use daemon::planner::cycle::{Planner, PlannerSettings};
use daemon::planner::handoff::ComputeHandle;
use daemon::planner::outbox::DecisionStamp;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::services::monotonic_ns;
use shm_types::wire::WireMessage;
use shm_types::{CandidateBatch, DecisionReason, LatentFrame, RobotState, TaskEmbedding};
use tests::LastDecision;
use weaver_decision::alignment::ActionAlignment;

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);
/// Process-wide: every thread's allocations count while this is on.
static COUNTING: AtomicBool = AtomicBool::new(false);
/// The thread running the test (libtest's main thread is not counted unless it is this one:
/// its "has been running for over 60 seconds" notice is not the planner's).
static TEST_TID: AtomicI32 = AtomicI32::new(0);

fn count() {
    if COUNTING.load(Ordering::SeqCst) {
        // SAFETY: gettid/getpid take no arguments and allocate nothing.
        let (tid, pid) = unsafe { (libc::gettid(), libc::getpid()) };
        if tid != pid || tid == TEST_TID.load(Ordering::SeqCst) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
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

/// The daemon's backend, which when `stall` is set keeps a job waiting until the planner
/// cancels it at its deadline and then runs it cancelled: the model stops at its first cancel
/// check and the backend returns `Cancelled`, on every run, however fast this machine is.
struct StallUntilCancelled {
    inner: Box<dyn PlanBackend>,
    stall: Arc<AtomicBool>,
}

impl PlanBackend for StallUntilCancelled {
    fn model_id(&self) -> [u8; 32] {
        self.inner.model_id()
    }
    fn default_steps(&self) -> usize {
        self.inner.default_steps()
    }
    fn plan(
        &mut self,
        job: &PlanJob,
        cancel: &AtomicBool,
        out: &mut PlanResult,
    ) -> Result<(), BackendError> {
        if self.stall.load(Ordering::Acquire) {
            while !cancel.load(Ordering::Acquire) {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        self.inner.plan(job, cancel, out)
    }
    fn on_compute_thread(&mut self) {
        self.inner.on_compute_thread()
    }
}

/// What one cycle's batch asks for.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Ask {
    /// 60 s ahead: all 8 candidates, four groups.
    Full,
    /// Due in `margin + ns`: fewer candidates fitted, or the anytime stop, or the fallback.
    Tight(u64),
    /// The compute stalls until the deadline cancel: `fallback_deadline`.
    Cancelled,
}

const CANDIDATES: usize = 8;
const MARGIN_NS: u64 = 5_000_000;

// Both action-slot conventions, one after the other (the counter is process-wide, so all of it
// is one test): the training slots run the newest frame once per candidate (a tail pass) after
// the shared prefix, in every group.
#[test]
fn a_warm_planning_cycle_allocates_nothing_on_any_thread() {
    // SAFETY: gettid takes no arguments.
    TEST_TID.store(unsafe { libc::gettid() }, Ordering::SeqCst);
    for alignment in [ActionAlignment::Reference, ActionAlignment::Training] {
        warm_cycles_allocate_nothing(alignment);
    }
}

fn warm_cycles_allocate_nothing(alignment: ActionAlignment) {
    let mut config = DaemonConfig::from_file(&assets().join("weaverd-tiny.toml")).unwrap();
    config.planner.max_candidates = CANDIDATES;
    config.planner.action_alignment = alignment;
    let mut loaded = daemon::app::load(config).unwrap();
    let layout = loaded.layout;
    daemon::app::warm_up(&mut loaded.backend, &layout).unwrap();
    let stall = Arc::new(AtomicBool::new(false));
    let backend = StallUntilCancelled {
        inner: loaded.backend,
        stall: stall.clone(),
    };
    // Counted from here: the compute thread's start (its pool respawned on it) allocates, which
    // shows the counter sees that thread.
    COUNTING.store(true, Ordering::SeqCst);
    let compute = ComputeHandle::spawn(backend, PlanJob::new(&layout), || Box::new(|| {})).unwrap();
    let settings = PlannerSettings {
        margin_ns: MARGIN_NS,
        max_frame_age_ns: u64::MAX / 4,
        max_robot_state_age_ns: u64::MAX / 4,
        max_deadline_ahead_ns: 120_000_000_000,
        advantage_threshold: None,
        // Degrading on: the tight batches take the fitted and the anytime paths.
        allow_degrade: true,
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
    // The control loop reports each cycle (tracking the last decision): its intake and the
    // robot state's age check at every decision run in the counted cycles too.
    let mut robot = RobotState::boxed_zeroed();
    robot.q = tools::sim::synth::HOME_Q_RAD;
    robot.commanded_q = robot.q;
    robot.plugin_status = 1;

    // Returns the decision's reason and how long it took from receipt to publication [ns].
    let mut cycle = |planner: &mut Planner<_>,
                     sink: &mut LastDecision,
                     observer: &mut LogObserver,
                     k: u64,
                     ask: Ask| {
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
        robot.header = MessageHeader::new(MessageKind::RobotState, k + 1, monotonic_ns());
        robot.active_decision_seq = sink.last.header.seq;
        planner.on_robot_state(&robot, 1, monotonic_ns()).unwrap();
        let now = monotonic_ns();
        let ahead_ns = match ask {
            Ask::Full => 60_000_000_000,
            Ask::Tight(ns) => MARGIN_NS + ns,
            Ask::Cancelled => 300_000_000,
        };
        stall.store(ask == Ask::Cancelled, Ordering::Release);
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
        planner.on_batch(&batch, 1, now, sink, observer).unwrap();
        while sink.published == before {
            std::thread::sleep(Duration::from_millis(1));
            planner.pump(monotonic_ns(), sink, observer);
        }
        let took_ns = monotonic_ns() - now;
        let reason = sink.last.reason().expect("a known reason");
        // A job still in flight after its fallback (the cancelled one, or one finishing late)
        // is collected before the next batch, as a late record. (A tight batch may also have
        // been answered at receipt, with no job: then nothing comes.)
        if reason == DecisionReason::FallbackDeadline {
            for _ in 0..2_000 {
                if planner.result_waiting() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            planner.pump(monotonic_ns(), sink, observer);
        }
        assert!(!planner.result_waiting(), "the job was collected");
        assert_eq!(sink.published, before + 1, "one decision per batch");
        let evaluated = sink.last.evaluated_candidates as usize;
        match ask {
            Ask::Full => {
                assert_eq!(reason, DecisionReason::Best);
                assert_eq!(evaluated, CANDIDATES);
                assert!(sink.last.trajectory.n_samples > 0);
            }
            Ask::Tight(_) => assert!(
                matches!(
                    reason,
                    DecisionReason::Best
                        | DecisionReason::BestDegraded
                        | DecisionReason::FallbackDeadline
                ),
                "{reason:?}"
            ),
            Ask::Cancelled => assert_eq!(reason, DecisionReason::FallbackDeadline),
        }
        (reason, evaluated, took_ns)
    };
    // Warm-up cycles.
    let mut full_ns = 0;
    for k in 0..3 {
        full_ns = cycle(&mut planner, &mut sink, &mut observer, k, Ask::Full).2;
    }
    COUNTING.store(false, Ordering::SeqCst);
    assert!(
        ALLOCS.load(Ordering::SeqCst) > 0,
        "the counting allocator saw the compute thread start"
    );
    // A pool worker's allocation is seen too (what the thread-local counter of before missed).
    ALLOCS.store(0, Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    std::thread::spawn(|| std::hint::black_box(vec![1u8; 64]))
        .join()
        .unwrap();
    COUNTING.store(false, Ordering::SeqCst);
    assert!(
        ALLOCS.load(Ordering::SeqCst) > 0,
        "another thread is counted"
    );

    // Tight budgets: about a quarter, a half and three quarters of a full decision.
    let asks = [
        Ask::Full,
        Ask::Full,
        Ask::Tight(full_ns / 2),
        Ask::Cancelled,
        Ask::Full,
        Ask::Tight(full_ns / 4),
        Ask::Tight(full_ns * 3 / 4),
        Ask::Cancelled,
        Ask::Full,
    ];
    let mut seen = Vec::with_capacity(asks.len());
    ALLOCS.store(0, Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    for (i, &ask) in asks.iter().enumerate() {
        let (reason, evaluated, _) =
            cycle(&mut planner, &mut sink, &mut observer, 3 + i as u64, ask);
        seen.push((ask, reason, evaluated));
    }
    COUNTING.store(false, Ordering::SeqCst);
    assert_eq!(
        ALLOCS.load(Ordering::SeqCst),
        0,
        "heap allocations in {} steady-state cycles ({alignment:?}): {seen:?}",
        asks.len()
    );
    eprintln!(
        "{alignment:?}: full decision {} ms; {seen:?}",
        full_ns / 1_000_000
    );
    assert_eq!(sink.published, 3 + asks.len());
}
