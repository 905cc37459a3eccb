//! Zero heap allocations per conversion and per trajectory after warm-up (counting allocator).

// One copy of the helpers (shared-folder lookup, seeded RNG), beside the motion tests.
#[path = "../../motion/tests/common/mod.rs"]
mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use common::Rng;
use shm_types::header::{MessageHeader, MessageKind};
use shm_types::{CandidateBatch, SetpointTrajectory};
use weaver_motion::adapter::{
    ActionAdapter, AdapterBounds, AdapterMlp, AdapterOutput, NormStats, RawState,
};
use weaver_motion::command::{CommandModel, JointTargets};
use weaver_motion::smoothing::{CommandedState, SetpointGenerator, SmoothingConfig};

struct Counting;
thread_local! {
    // Only the measuring thread counts: the plugin's I/O thread may allocate (iceoryx2 does).
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

fn bump() {
    let _ = COUNT.try_with(|c| c.set(c.get() + 1));
}

fn armed() -> bool {
    ARMED.try_with(|a| a.get()).unwrap_or(false)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if armed() {
            bump();
        }
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if armed() {
            bump();
        }
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<R>(f: impl FnOnce() -> R) -> (R, usize) {
    COUNT.with(|c| c.set(0));
    ARMED.with(|a| a.set(true));
    let r = f();
    ARMED.with(|a| a.set(false));
    (r, COUNT.with(|c| c.get()))
}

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
        let view = weaver_motion::adapter::ChunkView::from_batch(&batch).unwrap();
        let chosen = round % 16;
        let (r, m) = counted(|| {
            // A new trial or a plugin refusal resets the generator: the trajectory after it
            // allocates nothing either.
            if round % 10 == 5 {
                gen.reset();
            }
            model.targets(&view, &out, chosen, &commanded.q_rad, &lim, &mut targets);
            let act = gen.aligned_activation(round as u64 * 300_000_000);
            let start = gen.commanded_state_at(act).unwrap_or(commanded);
            let r = gen.generate(&start, &targets, act, &mut traj);
            commanded = start;
            r
        });
        r.unwrap();
        // Round 0 is the warm-up.
        if round > 0 {
            total_adapter += n;
            total_smoothing += m;
        }
    }
    assert_eq!(total_adapter, 0, "adapter allocations after warm-up");
    assert_eq!(total_smoothing, 0, "smoothing allocations after warm-up");
}

#[test]
fn plugin_loop_calls_do_not_allocate() {
    use adapters::{Plugin, PluginStatus};
    use iceoryx2::prelude::*;
    use shm_types::services::{monotonic_ns, Stream};
    use shm_types::{PlanDecision, WeaverIpc};

    let ipc = WeaverIpc::unique_for_test("plugin_alloc");
    let mut plugin = Plugin::open(&ipc.domain).unwrap();
    let node = ipc.node::<ipc::Service>("test-daemon").unwrap();
    let publisher = ipc
        .data_service::<_, PlanDecision>(&node, Stream::Decisions)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let q0 = [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8];
    plugin.report_state(&q0, &[0.0; 7], 0.0, monotonic_ns());
    let mut gen = SetpointGenerator::new(SmoothingConfig::default()).unwrap();
    let mut targets = JointTargets {
        n_targets: 2,
        ..Default::default()
    };
    targets.q_rad[0] = q0;
    targets.q_rad[0][0] += 0.1;
    targets.q_rad[1] = targets.q_rad[0];
    let mut d: Box<PlanDecision> = unsafe { Box::new_zeroed().assume_init() };
    d.header = MessageHeader::new(MessageKind::PlanDecision, 1, monotonic_ns());
    d.n_candidates = 1;
    let act = monotonic_ns() + 1_000_000_000;
    gen.generate(
        &CommandedState::at_rest(q0, 0.0),
        &targets,
        act,
        &mut d.trajectory,
    )
    .unwrap();
    publisher.send_copy(*d).unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while plugin.stats().trajectories_forwarded == 0 {
        assert!(
            std::time::Instant::now() < deadline,
            "decision not forwarded"
        );
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    // 1 kHz loop through activation, tracking and holding, counted on this thread only.
    let n = d.trajectory.n_samples as u64 + 100;
    let ((), count) = counted(|| {
        for k in 0..n {
            let now = act - 50_000_000 + k * 1_000_000;
            if k == 10 {
                // A glitched clock read (the time base free-runs) allocates nothing either.
                plugin.setpoint(u64::MAX);
            }
            let s = plugin.setpoint(now);
            plugin.report_state(&s.q_rad, &[0.0; 7], s.gripper, now);
        }
    });
    // The loop's next tick (a call 50 ms later would be a stall, held as one).
    assert_eq!(
        plugin.setpoint(act - 50_000_000 + n * 1_000_000).status,
        PluginStatus::HoldingEnd
    );
    assert_eq!(plugin.stats().trajectories_activated, 1);
    assert_eq!(count, 0, "allocations in setpoint/report_state");
    // A restart of the loop (reset, then report and command again) allocates nothing either.
    let now = act + n * 1_000_000;
    let (s, count) = counted(|| {
        plugin.reset();
        plugin.report_state(&q0, &[0.0; 7], 0.0, now);
        plugin.setpoint(now)
    });
    assert_eq!((s.status, s.q_rad), (PluginStatus::NoTrajectory, q0));
    assert_eq!(count, 0, "allocations in reset");
}
