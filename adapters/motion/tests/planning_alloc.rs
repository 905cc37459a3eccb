//! Plans that fail or fall back near a joint limit allocate nothing either: a chunk driving
//! into a limit is ordinary operation, planned on the daemon's I/O thread. rsruckig formats its
//! whole input into Strings on every calculator error (before any error handler runs), so the
//! smoother must not reach those paths. Counted on the test thread only, after a warm-up.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use shm_types::SetpointTrajectory;
use weaver_motion::adapter::ChunkView;
use weaver_motion::command::{CommandConfig, CommandModel, JointTargets};
use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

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

/// Allocations made by `f` on this thread.
fn allocations(f: impl FnOnce()) -> usize {
    let before = ALLOCS.load(Ordering::SeqCst);
    COUNTED.with(|c| c.set(true));
    f();
    COUNTED.with(|c| c.set(false));
    ALLOCS.load(Ordering::SeqCst) - before
}

#[test]
fn planning_into_a_joint_limit_allocates_nothing() {
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let lim = *gen.planned_limits();
    let mut out: Box<SetpointTrajectory> = shm_types::wire::boxed_zeroed();

    // Joint 4 moving at 1.9 rad/s 0.05 rad from its planned upper limit, targets on the limit:
    // every plan fails down to the brake, and the result is refused (as in
    // `smoothing_limits::unavoidable_limit_crossing_is_refused_and_nothing_is_emitted`).
    let mut crossing =
        CommandedState::at_rest([0.0, 0.0, 0.0, lim.q_max_rad[3] - 0.05, 0.0, 1.5, 0.0], 0.0);
    crossing.dq_rad_s[3] = 1.9;
    let mut onto_limit = JointTargets {
        n_targets: 3,
        ..Default::default()
    };
    for k in 0..3 {
        onto_limit.q_rad[k] = crossing.q_rad;
        onto_limit.q_rad[k][3] = lim.q_max_rad[3];
    }

    // A chunk of +1 commands on joint 4 from 0.3 rad below the planned upper limit: the targets
    // run into the limit and are clamped there.
    let near = CommandedState::at_rest([0.0, 0.0, 0.0, lim.q_max_rad[3] - 0.3, 0.0, 1.5, 0.0], 0.0);
    let chunk: Vec<f32> = (0..15)
        .flat_map(|_| [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
        .collect();
    let mut into_limit = JointTargets::default();
    CommandModel::new(CommandConfig::default()).from_chunk(
        &ChunkView::new(&chunk, 1, 15, 15).unwrap(),
        0,
        &near.q_rad,
        &lim,
        &mut into_limit,
    );
    assert!(into_limit.n_targets > 0);

    let run = |gen: &mut SetpointGenerator, out: &mut SetpointTrajectory| {
        gen.reset();
        let refused = gen.generate(&crossing, &onto_limit, 0, out);
        gen.reset();
        let planned = gen.generate(&near, &into_limit, 0, out);
        (refused.is_err(), planned.map(|r| r.targets_used))
    };
    // Warm-up: whatever is allocated lazily on a first call.
    let (refused, planned) = run(&mut gen, &mut out);
    assert!(refused, "the crossing is refused");
    assert!(matches!(planned, Ok(n) if n > 0), "{planned:?}");

    let mut result = (false, Ok(0));
    let n = allocations(|| result = run(&mut gen, &mut out));
    assert!(result.0);
    assert_eq!(n, 0, "allocations while planning into a joint limit");
}
