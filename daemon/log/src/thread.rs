//! The logger thread and its handles.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Instant;

use shm_types::{LatentFrame, RobotState, Status, TaskEmbedding};

use super::record::DecisionRecord;
use super::recover::{recover_partials, RecoverError, RecoverReport};
use super::ring::{ring, RecordSink, RingConsumer};
use super::writer::FileSink;
use super::{LogContext, LogError, LoggerConfig};

/// Record kinds, indexing the counters.
const KINDS: [&str; 5] = ["decisions", "frames", "tasks", "robot_states", "statuses"];

/// The producer halves, one per record kind. Each can move to a different thread; each must
/// stay on one thread at a time (single producer per queue).
pub struct LogProducers {
    pub decisions: RecordSink<DecisionRecord>,
    pub frames: RecordSink<LatentFrame>,
    pub tasks: RecordSink<TaskEmbedding>,
    pub robot_states: RecordSink<RobotState>,
    pub statuses: RecordSink<Status>,
    /// The logger thread's counters (read-only here: its I/O losses).
    counters: Arc<Counters>,
}

impl LogProducers {
    /// Records refused by full queues, all kinds together.
    pub fn dropped(&self) -> u64 {
        self.decisions.dropped()
            + self.frames.dropped()
            + self.tasks.dropped()
            + self.robot_states.dropped()
            + self.statuses.dropped()
    }

    /// Records the logger lost so far, all kinds together: refused by full queues, or lost to
    /// I/O failures ([`LoggerStats::lost`]). For `Status::log_records_dropped`. Two relaxed
    /// loads per kind, no lock.
    pub fn lost_records(&self) -> u64 {
        let io: u64 = self
            .counters
            .lost
            .iter()
            .map(|n| n.load(Ordering::Relaxed))
            .sum();
        self.dropped() + io
    }
}

#[derive(Default)]
struct Counters {
    /// Records written per kind (into the file buffer).
    written: [AtomicU64; 5],
    /// Records per kind that were written *before the last successful flush*: what a crash
    /// right now keeps at least.
    flushed: [AtomicU64; 5],
    flushes: AtomicU64,
    write_errors: AtomicU64,
    /// Records consumed while no file was open (after a write error), or whose write failed.
    lost_io: AtomicU64,
    /// Per kind: `lost_io` plus `abandoned`.
    lost: [AtomicU64; 5],
    /// Per kind: records written into a file that was then abandoned after a write error
    /// before a flush confirmed them (they may or may not be in its `.partial`).
    abandoned: [AtomicU64; 5],
    /// Per kind: `written` at the last successful flush or abandon (logger thread only).
    settled: [AtomicU64; 5],
    files_finished: AtomicU64,
}

/// A snapshot of the logger's counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LoggerStats {
    /// Records written, per kind: decisions, frames, tasks, robot states, statuses.
    pub written: [u64; 5],
    /// Records per kind durable in the file as of the last flush.
    pub flushed: [u64; 5],
    pub flushes: u64,
    pub write_errors: u64,
    /// Records consumed while no file was open, or whose write failed (all kinds).
    pub lost_io: u64,
    /// Records lost to I/O failures, per kind: those of `lost_io`, plus those written into a file
    /// abandoned after a write error before a flush confirmed them (`abandoned`; its `.partial`
    /// may still hold some of these, so this is an upper bound of what the disk lacks).
    pub lost: [u64; 5],
    /// Per kind, the written-then-abandoned part of `lost`.
    pub abandoned: [u64; 5],
    pub files_finished: u64,
}

/// What a clean shutdown reports.
#[derive(Debug, Clone)]
pub struct LogReport {
    /// Finished (indexed) files, oldest first.
    pub files: Vec<PathBuf>,
    pub stats: LoggerStats,
    /// Records dropped by full queues, per kind.
    pub dropped: [u64; 5],
}

impl LogReport {
    /// Records the logger lost, all kinds: refused by full queues or lost to I/O failures.
    pub fn lost_records(&self) -> u64 {
        self.dropped.iter().chain(&self.stats.lost).sum()
    }
}

/// Handle of the logger thread. Dropping it shuts the logger down cleanly (drain, finish).
pub struct Logger {
    /// Crashed files recovered at start: (partial, outcome).
    recovered: Vec<(PathBuf, Result<RecoverReport, String>)>,
    stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
    thread: Option<JoinHandle<Result<LogReport, LogError>>>,
}

struct Consumers {
    decisions: RingConsumer<DecisionRecord>,
    frames: RingConsumer<LatentFrame>,
    tasks: RingConsumer<TaskEmbedding>,
    robot_states: RingConsumer<RobotState>,
    statuses: RingConsumer<Status>,
}

impl Consumers {
    fn dropped(&self) -> [u64; 5] {
        [
            self.decisions.dropped(),
            self.frames.dropped(),
            self.tasks.dropped(),
            self.robot_states.dropped(),
            self.statuses.dropped(),
        ]
    }
}

impl Logger {
    /// Validates `config`, creates the directory, opens the first file (so a bad path fails
    /// here, not later), allocates every queue and starts the thread.
    pub fn start(
        config: LoggerConfig,
        context: LogContext,
    ) -> Result<(Logger, LogProducers), LogError> {
        config.validate()?;
        std::fs::create_dir_all(&config.dir).map_err(|source| LogError::Io {
            path: config.dir.clone(),
            source,
        })?;
        let recovered = if config.recover_on_start {
            recover_partials(&config.dir)
        } else {
            Vec::new()
        };
        let recovered: Vec<_> = recovered
            .into_iter()
            .filter_map(|(path, r)| match r {
                Err(RecoverError::InUse(_)) => {
                    tracing::info!(file = %path.display(), "left alone: a running logger writes it");
                    None
                }
                r => Some((path, r.map_err(|e| e.to_string()))),
            })
            .collect();
        for (path, result) in &recovered {
            match result {
                Ok(r) if r.lost_data() => {
                    let kept = r.kept_input.as_deref().unwrap_or(path);
                    tracing::error!(
                        file = %path.display(),
                        kept = %kept.display(),
                        messages = r.messages,
                        read_bytes = r.read_bytes,
                        input_bytes = r.input_bytes,
                        skipped_records = r.skipped_records,
                        orphan_messages = r.orphan_messages,
                        "recovered part of a damaged crashed decision log, the input is kept: {}",
                        r.stopped_by.as_deref().or(r.skipped_by.as_deref()).unwrap_or("")
                    )
                }
                Ok(r) => {
                    tracing::info!(
                        file = %path.display(),
                        messages = r.messages,
                        read_bytes = r.read_bytes,
                        input_bytes = r.input_bytes,
                        "recovered a crashed decision log: {}",
                        r.stopped_by.as_deref().unwrap_or("complete")
                    )
                }
                Err(e) => {
                    tracing::error!(file = %path.display(), "could not recover a crashed decision log: {e}")
                }
            }
        }
        // Before the first file: a disk filled by old logs would refuse it.
        prune(&config, None);
        let counters = Arc::new(Counters::default());
        let mut sink = FileSink::new(config.clone(), context);
        if let Err(err) = sink.open() {
            // A full disk must not keep the daemon from serving the arm (a supervisor would
            // restart it in a loop): start without a file, count it, and let the loop's
            // once-per-interval reopen take over, as after a failed write. Anything else (a
            // directory that cannot be written, say) is a setup error.
            if !err.is_storage_full() {
                return Err(err);
            }
            counters.write_errors.fetch_add(1, Ordering::Relaxed);
            tracing::error!("decision log disk full at start: serving without a log file until one can be opened: {err}");
        }

        let q = config.queues;
        let (mut decisions, dc) = ring(q.decisions);
        let (mut frames, fc) = ring(q.frames);
        let (mut tasks, tc) = ring(q.tasks);
        let (mut robot_states, rc) = ring(q.robot_states);
        let (mut statuses, sc) = ring(q.statuses);
        let consumers = Consumers {
            decisions: dc,
            frames: fc,
            tasks: tc,
            robot_states: rc,
            statuses: sc,
        };

        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (stop, counters) = (stop.clone(), counters.clone());
            std::thread::Builder::new()
                .name("weaver-log".into())
                .spawn(move || run(config, sink, consumers, &stop, &counters))
                .map_err(LogError::Spawn)?
        };
        let wake = thread.thread().clone();
        decisions.set_wake(wake.clone());
        frames.set_wake(wake.clone());
        tasks.set_wake(wake.clone());
        robot_states.set_wake(wake.clone());
        statuses.set_wake(wake);
        let producers = LogProducers {
            decisions,
            frames,
            tasks,
            robot_states,
            statuses,
            counters: counters.clone(),
        };
        Ok((
            Logger {
                recovered,
                stop,
                counters,
                thread: Some(thread),
            },
            producers,
        ))
    }

    /// The crashed `.partial` files found at start and what their recovery kept (or why it failed).
    pub fn recovered_at_start(&self) -> &[(PathBuf, Result<RecoverReport, String>)] {
        &self.recovered
    }

    /// Current counters.
    pub fn stats(&self) -> LoggerStats {
        snapshot(&self.counters)
    }

    /// Drains the queues, writes every file's summary and joins the thread. I/O failures are
    /// counted in the report's stats (`write_errors`, `lost`), never an error here: only a
    /// panic of the logger thread is ([`LogError::ThreadPanicked`]).
    pub fn shutdown(mut self) -> Result<LogReport, LogError> {
        self.stop_and_join()
    }

    fn stop_and_join(&mut self) -> Result<LogReport, LogError> {
        self.stop.store(true, Ordering::Release);
        let Some(thread) = self.thread.take() else {
            return Err(LogError::ThreadPanicked);
        };
        thread.thread().unpark();
        thread.join().map_err(|_| LogError::ThreadPanicked)?
    }
}

impl Drop for Logger {
    fn drop(&mut self) {
        if self.thread.is_some() {
            let _ = self.stop_and_join();
        }
    }
}

fn snapshot(c: &Counters) -> LoggerStats {
    let load = |a: &[AtomicU64; 5]| std::array::from_fn(|i| a[i].load(Ordering::Relaxed));
    LoggerStats {
        written: load(&c.written),
        flushed: load(&c.flushed),
        flushes: c.flushes.load(Ordering::Relaxed),
        write_errors: c.write_errors.load(Ordering::Relaxed),
        lost_io: c.lost_io.load(Ordering::Relaxed),
        lost: load(&c.lost),
        abandoned: load(&c.abandoned),
        files_finished: c.files_finished.load(Ordering::Relaxed),
    }
}

fn stats_json(sink: &FileSink, counters: &Counters, dropped: [u64; 5]) -> Vec<u8> {
    let s = snapshot(counters);
    let map = |v: [u64; 5]| -> serde_json::Map<String, serde_json::Value> {
        KINDS
            .iter()
            .zip(v)
            .map(|(k, n)| (k.to_string(), n.into()))
            .collect()
    };
    let value = serde_json::json!({
        "file_index": sink.current_index(),
        "written": map(s.written),
        "dropped": map(dropped),
        "flushed": map(s.flushed),
        "lost": map(s.lost),
        "abandoned": map(s.abandoned),
        "lost_io": s.lost_io,
        "write_errors": s.write_errors,
    });
    value.to_string().into_bytes()
}

/// Handles a write result: counts it, and on failure abandons the file (left `.partial`).
fn account(result: Result<(), LogError>, kind: usize, sink: &mut FileSink, counters: &Counters) {
    match result {
        Ok(()) => {
            counters.written[kind].fetch_add(1, Ordering::Relaxed);
        }
        Err(LogError::NoOpenFile) => {
            counters.lost_io.fetch_add(1, Ordering::Relaxed);
            counters.lost[kind].fetch_add(1, Ordering::Relaxed);
        }
        Err(err) => {
            counters.write_errors.fetch_add(1, Ordering::Relaxed);
            counters.lost_io.fetch_add(1, Ordering::Relaxed);
            counters.lost[kind].fetch_add(1, Ordering::Relaxed);
            tracing::error!("decision log write failed, abandoning the file: {err}");
            abandon(sink, counters);
        }
    }
}

/// Marks everything written so far as settled (a flush confirmed it, or it was counted lost).
fn settle(counters: &Counters) {
    for (settled, written) in counters.settled.iter().zip(&counters.written) {
        settled.store(written.load(Ordering::Relaxed), Ordering::Relaxed);
    }
}

/// Abandons the open file after a write error, counting as lost what it held unconfirmed: the
/// records written since the last successful flush (in the writer's buffers or an open chunk).
fn abandon(sink: &mut FileSink, counters: &Counters) {
    if !sink.is_open() {
        return;
    }
    for kind in 0..KINDS.len() {
        let written = counters.written[kind].load(Ordering::Relaxed);
        let settled = counters.settled[kind].load(Ordering::Relaxed);
        let unconfirmed = written.saturating_sub(settled);
        counters.abandoned[kind].fetch_add(unconfirmed, Ordering::Relaxed);
        counters.lost[kind].fetch_add(unconfirmed, Ordering::Relaxed);
    }
    settle(counters);
    sink.abandon();
}

/// Takes at most one ring's worth of records from `ring` (bounded, so a producer that outpaces
/// the disk cannot keep the loop from flushing on time).
fn drain_one<T: shm_types::wire::PlainData>(
    ring: &mut RingConsumer<T>,
    sink: &mut FileSink,
    counters: &Counters,
    kind: Option<usize>,
    mut write: impl FnMut(&mut FileSink, &T) -> Result<(), LogError>,
) -> usize {
    let mut n = 0;
    while n < ring.slots() {
        let Some(result) = ring.pop_with(|r| write(sink, r)) else {
            break;
        };
        if let Some(kind) = kind {
            account(result, kind, sink, counters);
        }
        n += 1;
    }
    n
}

/// One bounded pass over every queue; returns how many records were taken.
fn drain(sink: &mut FileSink, c: &mut Consumers, counters: &Counters, log_frames: bool) -> usize {
    // Tasks and frames first: a decision's inputs then precede it in the file.
    drain_one(&mut c.tasks, sink, counters, Some(2), |s, t| s.task(t))
        + if log_frames {
            drain_one(&mut c.frames, sink, counters, Some(1), |s, f| s.frame(f))
        } else {
            drain_one(&mut c.frames, sink, counters, None, |_, _| Ok(()))
        }
        + drain_one(&mut c.decisions, sink, counters, Some(0), |s, d| {
            s.decision(d)
        })
        + drain_one(&mut c.robot_states, sink, counters, Some(3), |s, r| {
            s.robot_state(r)
        })
        + drain_one(&mut c.statuses, sink, counters, Some(4), |s, st| {
            s.status(st)
        })
}

/// Flushes (with a stats record first) and records what is now durable.
fn flush(sink: &mut FileSink, c: &Consumers, counters: &Counters) {
    if !sink.is_open() {
        return;
    }
    let written = snapshot(counters).written;
    let stats = stats_json(sink, counters, c.dropped());
    let result = sink.log_stats(&stats).and_then(|()| sink.flush());
    match result {
        Ok(()) => {
            for (i, n) in written.iter().enumerate() {
                counters.flushed[i].store(*n, Ordering::Relaxed);
                counters.settled[i].store(*n, Ordering::Relaxed);
            }
            counters.flushes.fetch_add(1, Ordering::Relaxed);
        }
        Err(err) => {
            counters.write_errors.fetch_add(1, Ordering::Relaxed);
            tracing::error!("decision log flush failed, abandoning the file: {err}");
            abandon(sink, counters);
        }
    }
}

fn finish(sink: &mut FileSink, c: &Consumers, counters: &Counters) -> Result<(), LogError> {
    flush(sink, c, counters);
    if !sink.is_open() {
        return Ok(());
    }
    sink.finish()?;
    counters.files_finished.fetch_add(1, Ordering::Relaxed);
    prune(sink.config(), sink.finished.last().map(PathBuf::as_path));
    Ok(())
}

/// Finishes the open file; one that cannot be finished (the summary hit a full disk, the
/// directory was renamed or removed under it) is what a failed write is: counted in
/// `write_errors`, logged, its unconfirmed records counted lost, and the file left as it is for
/// recovery. Never an error of the run: a clean stop hours later must still report.
fn finish_or_abandon(sink: &mut FileSink, c: &Consumers, counters: &Counters, when: &str) {
    if let Err(err) = finish(sink, c, counters) {
        counters.write_errors.fetch_add(1, Ordering::Relaxed);
        tracing::error!("could not finish the decision log file {when}, left for recovery: {err}");
        abandon(sink, counters);
    }
}

/// Applies the retention bound (if any) to the log directory.
fn prune(config: &LoggerConfig, keep: Option<&std::path::Path>) {
    let deleted = super::retain::prune(
        &config.dir,
        &config.file_prefix,
        config.retain_bytes,
        config.retain_age,
        keep,
    );
    if !deleted.is_empty() {
        tracing::info!(
            deleted = deleted.len(),
            newest_deleted = %deleted[deleted.len() - 1].display(),
            "deleted old decision logs (retention)"
        );
    }
}

fn run(
    config: LoggerConfig,
    mut sink: FileSink,
    mut consumers: Consumers,
    stop: &AtomicBool,
    counters: &Counters,
) -> Result<LogReport, LogError> {
    let mut last_flush = Instant::now();
    loop {
        // Read the flag before draining: whatever was pushed before shutdown() is then drained.
        let stopping = stop.load(Ordering::Acquire);
        let taken = drain(&mut sink, &mut consumers, counters, config.log_frames);
        if stopping {
            // Passes are bounded: keep going until what was queued before the stop is written.
            while drain(&mut sink, &mut consumers, counters, config.log_frames) > 0 {}
            break;
        }
        if last_flush.elapsed() >= config.flush_interval {
            last_flush = Instant::now();
            std::thread::sleep(config.simulate_write_delay);
            if sink.is_open() && sink.rotation_due() {
                finish_or_abandon(&mut sink, &consumers, counters, "at its rotation");
            } else {
                flush(&mut sink, &consumers, counters);
            }
            // Reopens after a rotation, and retries once per interval after a failed write.
            if !sink.is_open() {
                if let Err(err) = sink.open() {
                    counters.write_errors.fetch_add(1, Ordering::Relaxed);
                    tracing::error!("could not open a new decision log file: {err}");
                }
            }
        }
        if taken == 0 {
            std::thread::park_timeout(config.poll_interval);
        }
    }
    finish_or_abandon(&mut sink, &consumers, counters, "at shutdown");
    Ok(LogReport {
        files: sink.finished.clone(),
        stats: snapshot(counters),
        dropped: consumers.dropped(),
    })
}
