//! What a load holds at its peak, measured by a counting allocator (this binary's only test, so
//! no other test allocates while it measures).

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use common::writer::{pickle, zip_of};
use weaver_checkpoint::tensor::{DType, StorageRef, TensorRef};
use weaver_checkpoint::{TorchArchive, Value};

struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let live = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(live, Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, p: *mut u8, layout: Layout) {
        unsafe { System.dealloc(p, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

// Each storage is read by two one-element views in a row. Kept until the end of the load, the
// sixteen 1 MiB storages all stayed in memory at once; dropped after their last view, one does.
#[test]
fn a_shared_storage_is_dropped_after_its_last_view() {
    const STORAGES: usize = 16;
    const SIZE: usize = 1 << 20;
    let entries = (0..STORAGES)
        .flat_map(|k| {
            (0..2).map(move |j| {
                let storage = StorageRef {
                    key: k.to_string().into(),
                    dtype: DType::U8,
                    numel: SIZE as u64,
                    location: "cpu".into(),
                };
                let t = TensorRef::new(storage, 0, vec![1], vec![1]).unwrap();
                (Value::Str(format!("t{k}_{j}")), Value::Tensor(t))
            })
        })
        .collect();
    let pkl = pickle(&Value::Dict(entries));
    let blob = vec![7u8; SIZE];
    let names: Vec<String> = (0..STORAGES).map(|k| format!("c/data/{k}")).collect();
    let mut members: Vec<(&str, &[u8])> = vec![("c/data.pkl", &pkl), ("c/byteorder", b"little")];
    members.extend(names.iter().map(|n| (n.as_str(), blob.as_slice())));
    let mut ar = TorchArchive::from_bytes(zip_of(&members)).unwrap();

    let before = LIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let sd = ar.state_dict(&[]).unwrap();
    let held = PEAK.load(Ordering::Relaxed) - before;
    assert_eq!(sd.len(), 2 * STORAGES);
    assert!(sd.iter().all(|(_, t)| t.data == [7]));
    assert!(
        held < 3 * SIZE,
        "the load held {held} bytes at its peak for {STORAGES} storages of {SIZE}"
    );
}
