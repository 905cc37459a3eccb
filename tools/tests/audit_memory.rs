//! `weaver-audit summary`, `report` and `decisions` stream: each decision record (~160 KiB) is
//! digested (or written out) as it is read and dropped, so what they hold does not grow by a
//! record per decision.
//!
//! Measured by a counting allocator (live heap bytes and their high-water mark on the test
//! thread only), not by RSS or time: the assertion is on bytes the code asked for.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::Duration;

use shm_types::DecisionReason;
use tools::audit::{self, report, summary};
use weaver_log::read::ReadOptions;
use weaver_log::{boxed_zeroed, DecisionRecord, LogContext, Logger, LoggerConfig};

struct Counting;

/// Live bytes allocated on the counting thread since counting started, and their maximum.
static LIVE: AtomicI64 = AtomicI64::new(0);
static PEAK: AtomicI64 = AtomicI64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn add(bytes: i64) {
    if COUNTING.with(|c| c.get()) {
        let live = LIVE.fetch_add(bytes, Ordering::Relaxed) + bytes;
        PEAK.fetch_max(live, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        add(layout.size() as i64);
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        add(layout.size() as i64);
        System.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        add(new_size as i64 - layout.size() as i64);
        System.realloc(ptr, layout, new_size)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        add(-(layout.size() as i64));
        System.dealloc(ptr, layout)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The most live heap bytes `f` held at once on this thread, above what was live before it.
fn peak_bytes<T>(f: impl FnOnce() -> T) -> (T, i64) {
    LIVE.store(0, Ordering::Relaxed);
    PEAK.store(0, Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    let out = f();
    COUNTING.with(|c| c.set(false));
    (out, PEAK.load(Ordering::Relaxed))
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// One session of `n` published decisions in two trials, as the real logger writes it.
fn session(dir: &Path, n: u64) {
    let (logger, mut p) = Logger::start(LoggerConfig::new(dir), LogContext::default()).unwrap();
    let mut r = boxed_zeroed::<DecisionRecord>();
    for i in 1..=n {
        r.clear();
        r.batch_seq = i;
        r.trial_id = 1 + (i > n / 2) as u64;
        r.received_ns = 1_000_000_000 + i * 100_000_000;
        r.deadline_ns = r.received_ns + 95_000_000;
        r.compute_start_ns = r.received_ns + 500_000;
        r.compute_end_ns = r.received_ns + (i % 90) * 1_000_000;
        r.published_ns = r.compute_end_ns + 100_000;
        r.reason = DecisionReason::Best as u32;
        r.chosen_index = (i % 4) as u32;
        r.n_candidates = 4;
        r.evaluated_candidates = 4;
        r.advantages[..4].copy_from_slice(&[0.0, 0.25, 0.5, i as f32 * 1e-3]);
        while !p.decisions.push(&r) {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    logger.shutdown().unwrap();
}

/// Peak bytes of `weaver-audit summary` and of `report`, as the binary runs them, over `dir`.
fn summary_and_report_peaks(dir: &Path, decisions: u64) -> (i64, i64) {
    let paths = [dir.to_path_buf()];
    let (text, summary_peak) = peak_bytes(|| {
        let logs = audit::load_digests(&paths, ReadOptions::strict()).unwrap();
        summary::render(&summary::summarize(&logs))
    });
    assert!(
        text.contains(&format!(
            "decisions: {decisions} records, {decisions} published"
        )),
        "{text}"
    );
    let (html, report_peak) = peak_bytes(|| {
        let logs = audit::load_digests(&paths, ReadOptions::strict()).unwrap();
        let runs = report::sessions(logs);
        assert_eq!(runs.len(), 1);
        let (session, logs) = runs.iter().next().unwrap();
        report::render_html(session, logs).unwrap()
    });
    assert!(html.contains("id=\"trials\""), "both trials reported");
    (summary_peak, report_peak)
}

/// Peak bytes of `weaver-audit decisions` (CSV) over `dir`, its rows counted, not kept.
fn export_peak(dir: &Path, decisions: u64) -> i64 {
    struct Lines(u64);
    impl std::io::Write for Lines {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0 += buf.iter().filter(|&&b| b == b'\n').count() as u64;
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    let paths = [dir.to_path_buf()];
    let mut lines = Lines(0);
    let ((), peak) = peak_bytes(|| {
        audit::export::write_decisions(
            &paths,
            ReadOptions::strict(),
            audit::export::Format::Csv,
            &mut lines,
            Path::new("<lines>"),
        )
        .unwrap()
    });
    assert_eq!(lines.0, 1 + decisions, "a header and one row per decision");
    peak
}

#[test]
fn summary_and_report_hold_no_decision_records() {
    const RECORD: i64 = size_of::<DecisionRecord>() as i64;
    let (short, long) = (40u64, 160u64);
    let dir = temp_dir("audit-memory");
    let (a, b) = (dir.join("short"), dir.join("long"));
    session(&a, short);
    session(&b, long);
    let (summary_short, report_short) = summary_and_report_peaks(&a, short);
    let (summary_long, report_long) = summary_and_report_peaks(&b, long);
    let (export_short, export_long) = (export_peak(&a, short), export_peak(&b, long));
    assert!(
        export_long - export_short < 2 * RECORD && export_long < 16 * RECORD,
        "the export grows with the records it reads: {export_short} → {export_long} bytes"
    );
    eprintln!(
        "peak heap [KiB]: summary {} → {}, report {} → {} for {short} → {long} decisions \
         (a record is {} KiB)",
        summary_short / 1024,
        summary_long / 1024,
        report_short / 1024,
        report_long / 1024,
        RECORD / 1024
    );
    // 120 more decisions may add their digests and the charts' points, never their records
    // (120 × 160 KiB ≈ 19 MiB): allow 2 records' worth of growth.
    assert!(
        summary_long - summary_short < 2 * RECORD,
        "summary grows with the records it reads: {summary_short} → {summary_long} bytes"
    );
    assert!(
        report_long - report_short < 2 * RECORD,
        "report grows with the records it reads: {report_short} → {report_long} bytes"
    );
    // And what it holds at all is a few records' worth (the read buffer, one chunk, one record
    // being decoded), far below one record per decision.
    assert!(
        summary_long < 16 * RECORD && report_long < 16 * RECORD,
        "peaks {summary_long} / {report_long} bytes"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Echoes the record's own scores and model choice: what replay of a correct log gives, without
/// a model (the test measures what replay holds, not what the model does).
struct Echo;

impl weaver_log::replay::DecisionReplayer for Echo {
    fn model_id(&self) -> [u8; shm_types::limits::MODEL_ID_BYTES] {
        [0; shm_types::limits::MODEL_ID_BYTES]
    }
    fn replay(
        &mut self,
        inputs: &weaver_log::replay::ReplayInputs<'_>,
    ) -> Result<weaver_log::replay::ReplayOutcome, String> {
        let r = inputs.record;
        Ok(weaver_log::replay::ReplayOutcome {
            reason: r.model_reason,
            chosen_index: r.model_chosen_index,
            evaluated_candidates: r.evaluated_candidates,
            advantages: r.advantages,
        })
    }
}

// `weaver-audit replay` over a folder holds one file's frames and records at a time, not the
// whole folder's (a day of logs is many GB): a session rotated into several files replays file
// by file, each file holding its decisions' inputs.
#[test]
fn replay_holds_one_file_at_a_time() {
    use shm_types::header::{MessageHeader, MessageKind};
    let dir = temp_dir("audit-memory-replay");
    let mut config = LoggerConfig::new(&dir);
    config.compression = weaver_log::LogCompression::None;
    config.rotate_bytes = 3 << 20;
    config.flush_interval = Duration::from_millis(2);
    config.memory_window_frames = 4;
    let (logger, mut p) = Logger::start(config, LogContext::default()).unwrap();
    let mut task = boxed_zeroed::<shm_types::TaskEmbedding>();
    task.header = MessageHeader::new(MessageKind::TaskEmbedding, 1, 500);
    task.embedding_len = 4;
    assert!(p.tasks.push(&task));
    let mut r = boxed_zeroed::<DecisionRecord>();
    for seq in 1..=120u64 {
        let mut f = boxed_zeroed::<shm_types::LatentFrame>();
        f.header = MessageHeader::new(MessageKind::LatentFrame, seq, 1_000 + seq * 1_000);
        f.n_views = 1;
        f.tokens_per_view = 60;
        f.features_per_token = 256;
        while !p.frames.push(&f) {
            std::thread::sleep(Duration::from_millis(1));
        }
        if seq % 4 == 0 {
            r.clear();
            r.batch_seq = seq / 4;
            r.frame_seq = seq;
            r.received_ns = 1_000 + seq * 1_000 + 10;
            r.compute_start_ns = r.received_ns + 1;
            r.compute_end_ns = r.received_ns + 2;
            r.published_ns = r.received_ns + 3;
            r.deadline_ns = r.received_ns + 1_000_000;
            r.task_seq = 1;
            r.n_candidates = 2;
            r.evaluated_candidates = 2;
            r.n_memory = 1;
            r.n_history = 1;
            r.horizon_frames = 1;
            r.n_frames = 2;
            r.memory_frame_seqs[0] = seq - 1;
            r.history_frame_seqs[0] = seq;
            while !p.decisions.push(&r) {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        // Let the logger write (and rotate) as it goes.
        std::thread::sleep(Duration::from_millis(1));
    }
    let files = logger.shutdown().unwrap().files;
    assert!(files.len() >= 4, "rotated into {} files", files.len());
    let biggest = files
        .iter()
        .map(|f| std::fs::metadata(f).unwrap().len())
        .max()
        .unwrap() as i64;
    let total: i64 = files
        .iter()
        .map(|f| std::fs::metadata(f).unwrap().len() as i64)
        .sum();

    let paths = [dir.clone()];
    let options = ReadOptions {
        strict: true,
        frames: true,
        tasks: true,
    };
    let (replayed, peak) = peak_bytes(|| {
        audit::replay::replay_files(&paths, options, |_| Ok(Box::new(Echo))).unwrap()
    });
    assert_eq!(replayed.report.checked, 30, "{:?}", replayed.report);
    assert!(replayed.report.all_agree(), "{:?}", replayed.report);
    assert!(
        peak < 2 * biggest && peak < total / 2,
        "replay held {peak} bytes at its peak; files of {biggest} bytes at most, {total} in all"
    );
}
