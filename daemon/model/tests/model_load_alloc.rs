//! A config that asks for far more than its weights file holds fails to load without
//! allocating what it asks for (counting allocator; one test per binary: the counter is
//! process-wide).

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use weaver_model::{LoadError, ModelConfig, WeaverModel};

struct Peak;

static LIVE_BYTES: AtomicUsize = AtomicUsize::new(0);
static PEAK_BYTES: AtomicUsize = AtomicUsize::new(0);

fn grew(bytes: usize) {
    let live = LIVE_BYTES.fetch_add(bytes, Ordering::SeqCst) + bytes;
    PEAK_BYTES.fetch_max(live, Ordering::SeqCst);
}

unsafe impl GlobalAlloc for Peak {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        grew(layout.size());
        unsafe { System.alloc(layout) }
    }
    // Overridden so a zeroed request is counted once and left to the system's lazy zeroing.
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        grew(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE_BYTES.fetch_sub(layout.size(), Ordering::SeqCst);
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LIVE_BYTES.fetch_sub(layout.size(), Ordering::SeqCst);
        grew(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Peak = Peak;

// The released architecture (width 1536, 16 units: 3.7 GB of f32) against the 3.5 MB tiny
// file: every block tensor is mis-shaped or missing, and reporting that needs no buffer of the
// expected size.
#[test]
fn a_config_far_larger_than_its_file_fails_without_allocating_the_difference() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/fixtures/weaver-tiny-steer");
    let text = std::fs::read_to_string(dir.join("config.yaml"))
        .unwrap()
        .replace("n_embed: 64", "n_embed: 1536")
        .replace("n_heads: 4", "n_heads: 16")
        .replace("n_layers: 10", "n_layers: 32");
    let cfg = ModelConfig::from_yaml_str(&text).unwrap();
    let file_bytes = std::fs::metadata(dir.join("model.safetensors"))
        .unwrap()
        .len() as usize;
    let before = LIVE_BYTES.load(Ordering::SeqCst);
    PEAK_BYTES.store(before, Ordering::SeqCst);
    let result = WeaverModel::load(cfg, dir.join("model.safetensors"));
    let peak_bytes = PEAK_BYTES.load(Ordering::SeqCst) - before;
    match result {
        Err(LoadError::Mismatch { mis_shaped, .. }) => assert!(!mis_shaped.is_empty()),
        other => panic!("expected Mismatch, got {other:?}"),
    }
    // The file bytes, their f32 copies and the name lists; nothing config-sized.
    assert!(
        peak_bytes < 4 * file_bytes,
        "peak {peak_bytes} bytes for a {file_bytes}-byte file"
    );
}
