//! Zero heap allocations per conversion and per trajectory after warm-up (counting allocator).

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use adapters::adapter::{
    ActionAdapter, AdapterBounds, AdapterMlp, AdapterOutput, NormStats, RawState,
};
use adapters::command::{CommandModel, JointTargets};
use adapters::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};
use common::Rng;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::{CandidateBatch, SetpointTrajectory};

struct Counting;
static COUNT: AtomicUsize = AtomicUsize::new(0);
static ARMED: AtomicBool = AtomicBool::new(false);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if ARMED.load(Ordering::Relaxed) {
            COUNT.fetch_add(1, Ordering::Relaxed);
        }
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if ARMED.load(Ordering::Relaxed) {
            COUNT.fetch_add(1, Ordering::Relaxed);
        }
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<R>(f: impl FnOnce() -> R) -> (R, usize) {
    COUNT.store(0, Ordering::SeqCst);
    ARMED.store(true, Ordering::SeqCst);
    let r = f();
    ARMED.store(false, Ordering::SeqCst);
    (r, COUNT.load(Ordering::SeqCst))
}

// One test function: the counter is process-global and the harness runs tests on threads.
#[test]
fn adapter_and_smoothing_do_not_allocate_after_warm_up() {
    // The counter sees allocations at all.
    let (v, n) = counted(|| vec![0u8; 3]);
    assert_eq!((v.len(), n), (3, 1));
    let mlp = AdapterMlp::load(&common::adapter_weights()).unwrap();
    let mut adapter =
        ActionAdapter::new(mlp, AdapterBounds::default(), NormStats::identity()).unwrap();
    let mut batch: Box<CandidateBatch> = unsafe { Box::new_zeroed().assume_init() };
    batch.header = MessageHeader::new(MessageKind::CandidateBatch, 1, 0);
    batch.n_candidates = 16;
    batch.n_steps = 15;
    let mut rng = Rng(7);
    let mut out = AdapterOutput::default();
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let lim = *gen.planned_limits();
    let model = CommandModel::default();
    let mut targets = JointTargets::default();
    let mut traj: Box<SetpointTrajectory> = unsafe { Box::new_zeroed().assume_init() };
    let state = RawState {
        q_rad: [0.1, -0.3, 0.0, -2.0, 0.1, 1.8, 0.5],
        gripper: 0.2,
    };
    let mut commanded = CommandedState::at_rest(state.q_rad, state.gripper);

    let mut total_adapter = 0;
    let mut total_smoothing = 0;
    for round in 0..40 {
        for v in batch.chunks.iter_mut() {
            *v = rng.uniform(-1.0, 1.0) as f32;
        }
        let (r, n) = counted(|| adapter.convert_batch(&batch, &state, &mut out));
        r.unwrap();
        let view = adapters::adapter::ChunkView::from_batch(&batch).unwrap();
        let chosen = round % 16;
        let (r, m) = counted(|| {
            model.targets(&view, &out, chosen, &commanded.q_rad, &lim, &mut targets);
            let act = gen.aligned_activation(round as u64 * 300_000_000);
            let start = gen.commanded_state_at(act).unwrap_or(commanded);
            let r = gen.generate(&start, &targets, act, &mut traj);
            commanded = start;
            r
        });
        r.unwrap();
        // Round 0 is the warm-up (the generator boxes its continuity copy on first use).
        if round > 0 {
            total_adapter += n;
            total_smoothing += m;
        }
    }
    assert_eq!(total_adapter, 0, "adapter allocations after warm-up");
    assert_eq!(total_smoothing, 0, "smoothing allocations after warm-up");
}
