//! The producer side of the logger makes no heap allocation: pushes of every record kind, full
//! queues (counted drops) included, counted by a global allocator on the pushing thread only
//! (the logger thread allocates freely and is not counted).

mod log_common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use log_common::*;
use weaver_log::{LogContext, Logger, LoggerConfig};

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    if COUNTING.with(|c| c.get()) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        System.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        System.realloc(ptr, layout, new_size)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn pushing_records_allocates_nothing() {
    let mut config = LoggerConfig::new(temp_dir("log-alloc"));
    // A tiny decision queue guarantees the drop path is exercised too.
    config.queues.decisions = 2;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    // Everything the loop pushes is built before counting starts.
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    let frames: Vec<_> = (1..=4).map(frame).collect();
    let task = task(1);
    let states: Vec<_> = (1..=400).map(robot_state).collect();
    let statuses: Vec<_> = (1..=4).map(status).collect();

    COUNTING.with(|c| c.set(true));
    let mut accepted = 0;
    for seq in 1..=200u64 {
        p.decisions.push_with(|slot| fill_decision(slot, seq));
        if p.decisions.push(&record) {
            accepted += 1;
        }
        let i = (seq % 4) as usize;
        p.frames.push(&frames[i]);
        p.robot_states.push(&states[(seq as usize * 2) % 400]);
        p.robot_states.push(&states[(seq as usize * 2 + 1) % 400]);
        if seq % 50 == 0 {
            p.statuses.push(&statuses[i]);
            p.tasks.push(&task);
        }
        let _ = p.dropped();
    }
    COUNTING.with(|c| c.set(false));

    let allocations = ALLOCATIONS.load(Ordering::Relaxed);
    fill_decision(&mut record, 0);
    let report = logger.shutdown().unwrap();
    assert_eq!(
        allocations, 0,
        "the push path allocated {allocations} times"
    );
    // Accepted plus dropped accounts for every push (2 decision pushes per iteration).
    assert_eq!(report.stats.written[0] + report.dropped[0], 400);
    eprintln!(
        "accepted {accepted} of the copied pushes, {} decision drops",
        report.dropped[0]
    );
}
