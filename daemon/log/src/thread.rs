//! The logger thread and its handles.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Instant;

use shm_types::{LatentFrame, LogState, RobotState, Status, TaskEmbedding};

use super::record::DecisionRecord;
use super::recover::crashed_partials;
use super::ring::{ring, RecordSink, RingConsumer};
use super::startup::{RecoveryState, StartupRecovery};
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

    /// What the logger is doing now (`Status::log_state`): one relaxed load, no lock.
    pub fn state(&self) -> LogState {
        LogState::from_u32(self.counters.state.load(Ordering::Relaxed)).unwrap_or(LogState::Failed)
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
    /// Files found gone from their path (directory removed or renamed, file deleted): every
    /// record written into one is counted lost.
    files_lost: AtomicU64,
    /// Per kind: `written` when the open file was opened (the records it holds of its own are
    /// `written − file_base`; logger thread only).
    file_base: [AtomicU64; 5],
    /// [`LogState`] as `u32`, set by the logger thread.
    state: AtomicU32,
    /// Set by the start-up recovery once its files are written: the logger thread applies its
    /// retention bound to them at its next flush.
    recovered_files: AtomicBool,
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
    /// Files found gone from their path while open (their directory removed or renamed, the
    /// file deleted); their records are counted in `lost` and `abandoned`.
    pub files_lost: u64,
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
    /// Recovery of the crashed files found at start, beside the logger thread.
    recovery: StartupRecovery,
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
        // Listed before the first file is opened, so that file is not among them.
        let crashed = if config.recover_on_start {
            Some(crashed_partials(&config.dir, &config.file_prefix))
        } else {
            None
        };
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
        opened(&sink, &counters);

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

        // Started only once the queues exist, so a failed spawn leaves nothing running.
        let recovery = match crashed {
            Some(partials) => {
                let counters = counters.clone();
                StartupRecovery::spawn(partials, config.simulate_recovery_delay, move || {
                    counters.recovered_files.store(true, Ordering::Release)
                })?
            }
            None => StartupRecovery::off(),
        };
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (stop, counters) = (stop.clone(), counters.clone());
            std::thread::Builder::new()
                .name("weaver-log".into())
                .spawn(move || serve(config, sink, consumers, &stop, &counters))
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
                recovery,
                stop,
                counters,
                thread: Some(thread),
            },
            producers,
        ))
    }

    /// Where the recovery of the crashed `.partial` files found at start stands (it runs beside
    /// the logger, see [`LoggerConfig::recover_on_start`]), without waiting.
    pub fn recovery(&self) -> RecoveryState<'_> {
        self.recovery.state()
    }

    /// Waits until the start-up recovery is done, then says what it kept (or why it failed).
    pub fn wait_for_recovery(&mut self) -> RecoveryState<'_> {
        self.recovery.wait()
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
        self.recovery.request_stop();
        self.stop.store(true, Ordering::Release);
        let Some(thread) = self.thread.take() else {
            return Err(LogError::ThreadPanicked);
        };
        thread.thread().unpark();
        let report = thread.join().map_err(|_| LogError::ThreadPanicked);
        // A recovery still at work finishes the file it is in (its output is renamed into place
        // only when complete, so an exit now would leave the partial for the next start too).
        self.recovery.wait();
        report?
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
        files_lost: c.files_lost.load(Ordering::Relaxed),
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
        "files_lost": s.files_lost,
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
    count_unconfirmed_lost(counters);
    sink.abandon();
    counters
        .state
        .store(LogState::NoFile as u32, Ordering::Relaxed);
}

/// Counts the records written since the last successful flush as lost, and settles them.
fn count_unconfirmed_lost(counters: &Counters) {
    count_lost_since(counters, &counters.settled);
}

/// Counts the records written since `since` (per kind) as lost with their file, and settles
/// everything written.
fn count_lost_since(counters: &Counters, since: &[AtomicU64; 5]) {
    for (kind, since) in since.iter().enumerate() {
        let written = counters.written[kind].load(Ordering::Relaxed);
        let lost = written.saturating_sub(since.load(Ordering::Relaxed));
        counters.abandoned[kind].fetch_add(lost, Ordering::Relaxed);
        counters.lost[kind].fetch_add(lost, Ordering::Relaxed);
    }
    settle(counters);
}

/// After an open attempt: a new file's own records start at `written` now; the state says
/// whether records reach a file.
fn opened(sink: &FileSink, counters: &Counters) {
    if sink.is_open() {
        for (base, written) in counters.file_base.iter().zip(&counters.written) {
            base.store(written.load(Ordering::Relaxed), Ordering::Relaxed);
        }
    }
    let state = if sink.is_open() {
        LogState::Writing
    } else {
        LogState::NoFile
    };
    counters.state.store(state as u32, Ordering::Relaxed);
}

/// [`lose_file`] when the open file is gone from its path (checked at every flush and at the
/// stop, so no finish counts a lost file's records as written); true if it was.
fn lose_if_gone(sink: &mut FileSink, counters: &Counters, config: &LoggerConfig) -> bool {
    if !sink.is_open() || sink.file_at_its_path() {
        return false;
    }
    tracing::error!(
        dir = %config.dir.display(),
        "the decision log file is gone from its directory (removed or renamed): its records are counted lost"
    );
    lose_file(sink, counters);
    true
}

/// The open file is no longer at its path (its directory was removed or renamed, or the file
/// deleted): writes into it still succeed but reach nothing anyone can read, so every record it
/// holds is lost, not only those since the last flush. Counts them and drops the file; the
/// next open recreates the directory.
fn lose_file(sink: &mut FileSink, counters: &Counters) {
    count_lost_since(counters, &counters.file_base);
    counters.files_lost.fetch_add(1, Ordering::Relaxed);
    counters.write_errors.fetch_add(1, Ordering::Relaxed);
    sink.abandon();
    counters
        .state
        .store(LogState::NoFile as u32, Ordering::Relaxed);
}

/// Takes at most one ring's worth of records from `ring` (bounded, so a producer that outpaces
/// the disk cannot keep the loop from flushing on time).
/// Takes at most `limit` records of `ring` (and never more than its slots: a pass is bounded).
fn drain_one<T: shm_types::wire::PlainData>(
    ring: &mut RingConsumer<T>,
    limit: usize,
    sink: &mut FileSink,
    counters: &Counters,
    kind: Option<usize>,
    mut write: impl FnMut(&mut FileSink, &T) -> Result<(), LogError>,
) -> usize {
    let mut n = 0;
    while n < limit.min(ring.slots()) {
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
    // Tasks and frames first, so that a decision's inputs precede it in the file (replay reads a
    // file front to back, and a rotated file must hold its decisions' frames). Only the decisions
    // queued before those passes are taken: their inputs were pushed before them, so they are in
    // the frame and task passes; a decision queued during the frame pass may reference a frame
    // pushed after it, and waits for the next pass.
    let decisions_ready = c.decisions.queued();
    let all = usize::MAX;
    drain_one(&mut c.tasks, all, sink, counters, Some(2), |s, t| s.task(t))
        + if log_frames {
            drain_one(&mut c.frames, all, sink, counters, Some(1), |s, f| {
                s.frame(f)
            })
        } else {
            drain_one(&mut c.frames, all, sink, counters, None, |_, _| Ok(()))
        }
        + drain_one(
            &mut c.decisions,
            decisions_ready,
            sink,
            counters,
            Some(0),
            |s, d| s.decision(d),
        )
        + drain_one(&mut c.robot_states, all, sink, counters, Some(3), |s, r| {
            s.robot_state(r)
        })
        + drain_one(&mut c.statuses, all, sink, counters, Some(4), |s, st| {
            s.status(st)
        })
}

/// The write of [`discard`]: none.
fn lost<T>(_: &mut FileSink, _: &T) -> Result<(), LogError> {
    Err(LogError::NoOpenFile)
}

/// [`drain`] without writing, after the writer failed: every record taken is counted lost (frames
/// only if they are logged at all).
fn discard(sink: &mut FileSink, c: &mut Consumers, counters: &Counters, log_frames: bool) -> usize {
    let all = usize::MAX;
    drain_one(&mut c.tasks, all, sink, counters, Some(2), lost)
        + drain_one(
            &mut c.frames,
            all,
            sink,
            counters,
            log_frames.then_some(1),
            lost,
        )
        + drain_one(&mut c.decisions, all, sink, counters, Some(0), lost)
        + drain_one(&mut c.robot_states, all, sink, counters, Some(3), lost)
        + drain_one(&mut c.statuses, all, sink, counters, Some(4), lost)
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

/// The logger thread's body. A panic in the writer (a bug: no input is known to cause one)
/// must neither kill the thread silently nor lose records uncounted: the state turns
/// [`LogState::Failed`] (in `Status`), the open file is left for recovery, and every record
/// queued then or later is taken off its queue and counted lost until the stop.
fn serve(
    config: LoggerConfig,
    mut sink: FileSink,
    mut consumers: Consumers,
    stop: &AtomicBool,
    counters: &Counters,
) -> Result<LogReport, LogError> {
    let served = catch_unwind(AssertUnwindSafe(|| {
        run(&config, &mut sink, &mut consumers, stop, counters)
    }));
    if let Ok(report) = served {
        return Ok(report);
    }
    counters
        .state
        .store(LogState::Failed as u32, Ordering::Relaxed);
    tracing::error!(
        "the decision log thread failed: nothing more is logged until the daemon restarts; \
         the open file is left for recovery and every record from now on is counted lost"
    );
    // The writer stopped somewhere inside a record, perhaps inside mcap with its stream taken
    // out (a chunk being opened or finished), where even dropping it would panic again: what it
    // holds unflushed is lost, and the file is left as it is for recovery (unlocked, so a
    // recovery need not wait for this process to exit; its descriptor is let go only at exit).
    if sink.is_open() {
        count_unconfirmed_lost(counters);
        sink.leak_open_file();
    }
    loop {
        let stopping = stop.load(Ordering::Acquire);
        let taken = discard(&mut sink, &mut consumers, counters, config.log_frames);
        if stopping {
            while discard(&mut sink, &mut consumers, counters, config.log_frames) > 0 {}
            break;
        }
        if taken == 0 {
            std::thread::park_timeout(config.poll_interval);
        }
    }
    Err(LogError::ThreadPanicked)
}

fn run(
    config: &LoggerConfig,
    sink: &mut FileSink,
    consumers: &mut Consumers,
    stop: &AtomicBool,
    counters: &Counters,
) -> LogReport {
    let mut last_flush = Instant::now();
    loop {
        // Read the flag before draining: whatever was pushed before shutdown() is then drained.
        let stopping = stop.load(Ordering::Acquire);
        let taken = drain(sink, consumers, counters, config.log_frames);
        if stopping {
            // Passes are bounded: keep going until what was queued before the stop is written.
            while drain(sink, consumers, counters, config.log_frames) > 0 {}
            break;
        }
        if last_flush.elapsed() >= config.flush_interval {
            last_flush = Instant::now();
            std::thread::sleep(config.simulate_write_delay);
            // A lost file is not flushed or finished: the reopen below starts a new one.
            if !lose_if_gone(sink, counters, config) {
                if sink.is_open() && sink.rotation_due() {
                    finish_or_abandon(sink, consumers, counters, "at its rotation");
                } else {
                    flush(sink, consumers, counters);
                }
            }
            if counters.recovered_files.swap(false, Ordering::AcqRel) {
                prune(config, sink.finished.last().map(PathBuf::as_path));
            }
            // Reopens after a rotation or a lost file, and retries once per interval after a
            // failed write.
            if !sink.is_open() {
                if let Err(err) = sink.open() {
                    counters.write_errors.fetch_add(1, Ordering::Relaxed);
                    tracing::error!("could not open a new decision log file: {err}");
                }
                opened(sink, counters);
            }
        }
        if taken == 0 {
            std::thread::park_timeout(config.poll_interval);
        }
    }
    // The directory may have gone since the last flush: finishing would count nothing lost.
    lose_if_gone(sink, counters, config);
    finish_or_abandon(sink, consumers, counters, "at shutdown");
    LogReport {
        files: sink.finished.clone(),
        stats: snapshot(counters),
        dropped: consumers.dropped(),
    }
}
