//! Start-up recovery streams the crashed partial: a partial of a few hundred MiB (a crash late in
//! a file: `rotate_mib` allows 1 GiB) must not be read into memory on the robot PC, where the
//! daemon's own buffers already live. Live heap is measured by a global allocator.

mod log_common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use log_common::*;
use weaver_log::read::{read_log, ReadOptions};
use weaver_log::recover::recover_file;
use weaver_log::{LogCompression, LogContext, Logger, LoggerConfig};

struct Peak;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn grew(bytes: usize) {
    let live = LIVE.fetch_add(bytes, Ordering::Relaxed) + bytes;
    PEAK.fetch_max(live, Ordering::Relaxed);
}

// SAFETY: forwards to the system allocator; only keeps the live byte count.
unsafe impl GlobalAlloc for Peak {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        grew(layout.size());
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        grew(layout.size());
        System.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > layout.size() {
            grew(new_size - layout.size());
        } else {
            LIVE.fetch_sub(layout.size() - new_size, Ordering::Relaxed);
        }
        System.realloc(ptr, layout, new_size)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        System.dealloc(ptr, layout)
    }
}

#[global_allocator]
static GLOBAL: Peak = Peak;

const FRAMES: u64 = 300;

#[test]
fn recovering_a_large_partial_keeps_a_bounded_heap() {
    let dir = temp_dir("log-recover-memory");
    let mut config = LoggerConfig::new(&dir);
    config.compression = LogCompression::None;
    config.recover_on_start = false;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut record = weaver_log::boxed_zeroed::<weaver_log::DecisionRecord>();
    for seq in 1..=FRAMES {
        let frame = frame(seq);
        while !p.frames.push(&frame) {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    fill_decision(&mut record, 1);
    assert!(p.decisions.push(&record));
    let report = logger.shutdown().unwrap();
    let finished = std::fs::read(&report.files[0]).unwrap();
    // A crash before the summary: everything up to the last few records.
    let partial = dir.join("crashed.mcap.partial");
    std::fs::write(&partial, &finished[..finished.len() - 4096]).unwrap();
    let input_bytes = finished.len() - 4096;
    drop(finished);
    assert!(
        input_bytes > 30 << 20,
        "a large partial: {input_bytes} bytes"
    );

    let out = dir.join("crashed.recovered.mcap");
    let before = LIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let recovered = recover_file(&partial, &out).unwrap();
    let peak = PEAK.load(Ordering::Relaxed) - before;
    assert_eq!(recovered.input_bytes, input_bytes as u64);
    assert!(
        peak < input_bytes / 8,
        "recovery of a {input_bytes}-byte partial held {peak} bytes of heap at its peak"
    );
    let file = read_log(&out, ReadOptions::strict()).unwrap();
    let frames = file.count(weaver_log::schema::TOPIC_LATENTS);
    // All but those in the last chunk, which the cut tore.
    assert!(frames >= FRAMES - 2, "the frames are recovered: {frames}");
    assert_eq!(recovered.messages, file.topic_counts.values().sum::<u64>());
    let _ = std::fs::remove_dir_all(&dir);
}
