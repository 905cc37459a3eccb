//! After one warm-up call, `imagine_and_score` performs zero heap allocations (counting allocator).
//! One test per binary: the counter is process-wide.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use weaver_model::golden::Fixture;
use weaver_model::{imagine_and_score, NoiseSource, PlanSettings, Workspace};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_warm_planning_call_allocates_nothing() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/fixtures/weaver-tiny-pyramid");
    let fx = Fixture::load(&dir).unwrap();
    let model = &fx.model;
    // Workspace sized above the call (B 4 of 6, h 3 of 4): smaller calls must not grow anything.
    let mut ws = Workspace::new(model, 6, 4);
    let inputs = fx.plan_inputs();
    let cancel = AtomicBool::new(false);
    let settings = fx.settings(true);
    for noise in [fx.noise(), NoiseSource::Seeded(42)] {
        imagine_and_score(model, &mut ws, &inputs, &noise, &settings, &cancel).unwrap();
        let before = ALLOCS.load(Ordering::SeqCst);
        let scores =
            imagine_and_score(model, &mut ws, &inputs, &noise, &settings, &cancel).unwrap();
        let smaller = PlanSettings {
            batch: 2,
            horizon_frames: 2,
            ..settings
        };
        let small_inputs = weaver_model::PlanInputs {
            candidate_actions: &inputs.candidate_actions[..2 * 2 * model.cfg.n_actions],
            ..inputs
        };
        if let NoiseSource::Seeded(_) = noise {
            imagine_and_score(model, &mut ws, &small_inputs, &noise, &smaller, &cancel).unwrap();
        }
        let after = ALLOCS.load(Ordering::SeqCst);
        assert_eq!(after - before, 0, "heap allocations during warm calls");
        assert!(scores.best < settings.batch);
    }
    // The counter is live: a deliberate allocation registers.
    let before = ALLOCS.load(Ordering::SeqCst);
    std::hint::black_box(vec![1u8; 16]);
    assert!(ALLOCS.load(Ordering::SeqCst) > before);
    // The worker pool keeps the guarantee at any thread count (after a warm-up at that count).
    for threads in [2, 3] {
        let par = PlanSettings {
            threads,
            ..settings
        };
        imagine_and_score(model, &mut ws, &inputs, &fx.noise(), &par, &cancel).unwrap();
        let before = ALLOCS.load(Ordering::SeqCst);
        imagine_and_score(model, &mut ws, &inputs, &fx.noise(), &par, &cancel).unwrap();
        let after = ALLOCS.load(Ordering::SeqCst);
        assert_eq!(
            after - before,
            0,
            "threads = {threads}: allocations per warm call"
        );
    }
    // A pool respawned after the warm-up (the daemon does this on its compute thread) brings
    // new threads: their first call allocates nothing either, and neither does a call from a
    // thread that has never run a product (the daemon's compute thread).
    let two = PlanSettings {
        threads: 2,
        ..settings
    };
    ws.set_threads(2);
    std::thread::scope(|scope| {
        scope
            .spawn(|| {
                ws.respawn_pool();
                let before = ALLOCS.load(Ordering::SeqCst);
                imagine_and_score(model, &mut ws, &inputs, &fx.noise(), &two, &cancel).unwrap();
                assert_eq!(
                    ALLOCS.load(Ordering::SeqCst) - before,
                    0,
                    "allocations in the first call after a respawn on a new thread"
                );
            })
            .join()
            .unwrap();
    });
    // `threads = 0` (one per CPU) resolves the count without allocating on every call.
    let per_core = PlanSettings {
        threads: 0,
        ..settings
    };
    imagine_and_score(model, &mut ws, &inputs, &fx.noise(), &per_core, &cancel).unwrap();
    let before = ALLOCS.load(Ordering::SeqCst);
    imagine_and_score(model, &mut ws, &inputs, &fx.noise(), &per_core, &cancel).unwrap();
    assert_eq!(
        ALLOCS.load(Ordering::SeqCst) - before,
        0,
        "threads = 0: allocations per warm call"
    );
}
