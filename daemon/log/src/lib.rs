//! The MCAP decision log: a dedicated logger thread fed by preallocated lock-free queues.
//!
//! # Threads
//! [`Logger::start`] allocates one SPSC ring per record kind ([`QueueCapacities`]) and spawns the
//! logger thread. The daemon's threads get the producer halves ([`LogProducers`]); a push copies a
//! record into a free slot (no allocation, no lock, no syscall unless the ring is over half full,
//! then one `unpark`) and a full ring counts a drop instead of waiting. The logger thread polls the
//! rings every `poll_interval`, serialises records into the current file, calls `flush()` every
//! `flush_interval` (closing the chunk, so a crash loses at most that interval), rotates files by
//! size or age and writes the summary (`finish()`) at shutdown. Files a crashed run left
//! unfinished are recovered beside it on a low-priority thread ([`Logger::recovery`]).
//!
//! # File format (one file per rotation: `<prefix>-<session>-<index>.mcap`)
//! * session = `<UTC start, YYYYmmddTHHMMSSZ>-p<pid>`, with `-1`, `-2`, … appended while files of
//!   that id exist in the directory (or the process already used it), so a run never reuses an
//!   earlier run's name; `<index>` is 4 digits, so names sort in start and rotation order;
//! * written as `.mcap.partial` (never over an existing file), renamed to `.mcap` once finished
//!   and synced to the disk (never over an existing file); chunked (`chunk_bytes`, lz4 by
//!   default, zstd with `compression_threads(0)` optional), every index and CRC on;
//! * metadata `weaver.log` (daemon version, record version and size, session, file index, clock),
//!   metadata `weaver.context` (caller's key/values) and one attachment per [`LogAttachment`]
//!   (model config, norm stats, daemon config) — repeated in every file so each is self-describing;
//! * every file after the first starts with the session's newest task and (with `log_frames`)
//!   the last `memory_window_frames` frames, so its decisions replay from it alone;
//! * channels — JSON (schema encoding `jsonschema`, message encoding `json`):
//!   `/planner/decision` (summary per decision, with the setpoint planner's `motion` report),
//!   `/robot/state`, `/planner/status`, `/log/stats`;
//!   raw (schema and message encoding `weaver.raw.v1`: the message is the little-endian `repr(C)`
//!   bytes of the struct the schema names, schema data is a text with name, size and layout source):
//!   `/planner/decision_record` = [`DecisionRecord`] v4 (v3 files still read, their
//!   [`MotionRecord`] all zero), `/camera/latents` =
//!   `shm_types::LatentFrame` v1 (only with `log_frames`), `/planner/task` = `shm_types::TaskEmbedding` v1;
//! * log time = the record's own CLOCK_MONOTONIC stamp (decision: published, else compute end,
//!   else received), so plots line up with the daemon's clock.
//!
//! A replay finds a decision's inputs by sequence number within its session and by log order
//! (seqs repeat after a publisher restart; see [`replay::InputIndex`]): memory and history frames
//! on `/camera/latents` (`memory_frame_seqs`, `history_frame_seqs`), the task on `/planner/task`
//! (`task_seq`), the actions and seed in the record, the model by `model_id`.

mod disk;
mod durable;
mod lock;
mod names;
pub mod read;
pub mod record;
pub mod recover;
pub mod replay;
pub mod retain;
mod ring;
pub mod schema;
mod startup;
mod thread;
mod window;
mod writer;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

pub use record::{DecisionRecord, MotionRecord, MAX_FRAMES, MAX_HISTORY_FRAMES, MAX_MEMORY_FRAMES};
pub use ring::RecordSink;
pub use shm_types::wire::{boxed_from_bytes, boxed_zeroed, bytes_of, PlainData};
pub use startup::{RecoveryOutcome, RecoveryState, RECOVERY_NICE, RECOVERY_THREAD_NAME};
pub use thread::{LogProducers, LogReport, Logger, LoggerStats};
pub use writer::write_options;

/// Chunk compression of the log files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LogCompression {
    Lz4,
    Zstd,
    None,
}

/// Slots per record queue (each allocated once at start; a decision slot is ~160 KiB, a frame ~120 KiB).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QueueCapacities {
    pub decisions: usize,
    pub frames: usize,
    pub tasks: usize,
    pub robot_states: usize,
    pub statuses: usize,
}

impl Default for QueueCapacities {
    fn default() -> Self {
        // Decisions and frames arrive at ≤ 15 Hz: 32 slots ride out a ~2 s disk stall. Robot
        // states arrive at up to 1 kHz.
        Self {
            decisions: 32,
            frames: 32,
            tasks: 8,
            robot_states: 2048,
            statuses: 16,
        }
    }
}

/// Logger settings.
#[derive(Debug, Clone)]
pub struct LoggerConfig {
    /// Directory of the log files (created if missing).
    pub dir: PathBuf,
    /// File name prefix (`weaver` by default). Retention and start-up recovery take only the
    /// files named `<file_prefix>-<UTC stamp>-p<pid>[-n]-<index>…` (this logger's and earlier
    /// runs' with the same prefix), so daemons sharing a directory keep apart by prefix
    /// (`weaver-<domain>`; `weaver`'s files are not `weaver-arm3`'s, nor the other way round).
    pub file_prefix: String,
    pub compression: LogCompression,
    /// Uncompressed chunk target [bytes], 64–256 KiB recommended.
    pub chunk_bytes: u64,
    /// Close the chunk and flush at least this often: the most data a crash can lose.
    pub flush_interval: Duration,
    /// Also `fdatasync` at every flush (survives power loss, costs disk latency).
    pub sync_data: bool,
    /// Start a new file once the current one reaches this size [bytes] (checked at each flush).
    pub rotate_bytes: u64,
    /// Start a new file once the current one is this old.
    pub rotate_interval: Duration,
    /// Retention (None = off): after each finished file (and at start), delete this prefix's
    /// oldest finished files (`.mcap`, recovered ones included; see `file_prefix` for the names)
    /// while its files in `dir` hold more than this many bytes; the newest finished file, its
    /// `.partial` and `.mcap.damaged` files stay but count (see [`retain::prune`]).
    pub retain_bytes: Option<u64>,
    /// Retention (None = off): delete this logger's finished files older than this (by
    /// modification time), except the newest.
    pub retain_age: Option<Duration>,
    /// Log every `LatentFrame` on `/camera/latents` (needed for replay).
    pub log_frames: bool,
    /// Frames a decision's context can reach back, `M·t_mem + n_h` (memory frames × memory
    /// stride + history frames). With `log_frames`, the last this many frames written are
    /// written again at the head of every new file, so a rotated file's first decisions replay
    /// without the earlier file. Preallocated at start (~120 KiB a frame); 0 = none.
    pub memory_window_frames: usize,
    pub queues: QueueCapacities,
    /// How often the logger thread looks at its queues when nothing woke it.
    pub poll_interval: Duration,
    /// Fault injection for stress tests (zero = off): sleep before each periodic flush, as a
    /// throttled disk would stall it, so the queues fill and drop (and count) records.
    pub simulate_write_delay: Duration,
    /// Fault injection for tests (None = off): the session's files may hold this many bytes in
    /// all, then every write fails with `ENOSPC` as on a full disk (see `disk.rs`).
    pub simulate_disk_full_after_bytes: Option<u64>,
    /// Fault injection for tests (None = off): the logger thread panics when it is handed the
    /// decision with this index (0-based), as a bug in the writer would.
    pub simulate_panic_at_decision: Option<u64>,
    /// Fault injection for tests (None = off): once the session's files were handed this many
    /// bytes, the next write into a file panics, below the MCAP writer and so in the middle of
    /// its work (a chunk being written out), as a bug in the I/O path would.
    pub simulate_panic_after_bytes: Option<u64>,
    /// At start, recover every `.mcap.partial` of `file_prefix` in `dir` (left by a crash; see
    /// `file_prefix` for the names) into `*.recovered.mcap` (synced, with the partial's
    /// modification time, before the partial is removed), on a thread of its own at nice
    /// [`RECOVERY_NICE`] while the logger already writes the new session's files
    /// ([`Logger::recovery`]); a partial with damage in the middle is kept as `*.mcap.damaged`
    /// (see [`recover::recover_partial`]). A partial another running logger still writes (it
    /// holds the file's lock) is left alone, so several daemons may share a directory.
    /// Retention applies to the recovered files once they are written.
    pub recover_on_start: bool,
    /// Fault injection for tests (zero = off): the start-up recovery waits this long before its
    /// first partial, as behind a slow disk (a shutdown ends the wait).
    pub simulate_recovery_delay: Duration,
}

impl LoggerConfig {
    /// Defaults for logging into `dir`.
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self {
            dir: dir.into(),
            file_prefix: "weaver".into(),
            compression: LogCompression::Lz4,
            chunk_bytes: 128 * 1024,
            flush_interval: Duration::from_secs(1),
            sync_data: false,
            rotate_bytes: 1 << 30,
            rotate_interval: Duration::from_secs(600),
            retain_bytes: None,
            retain_age: None,
            log_frames: true,
            // The reference layout: 6 memory frames 5 apart, 2 history frames.
            memory_window_frames: 6 * 5 + 2,
            queues: QueueCapacities::default(),
            poll_interval: Duration::from_millis(5),
            recover_on_start: true,
            simulate_write_delay: Duration::ZERO,
            simulate_disk_full_after_bytes: None,
            simulate_panic_at_decision: None,
            simulate_panic_after_bytes: None,
            simulate_recovery_delay: Duration::ZERO,
        }
    }

    /// Rejects settings the logger cannot honour.
    pub fn validate(&self) -> Result<(), LogError> {
        let q = &self.queues;
        let checks = [
            (q.decisions == 0, "queues.decisions must be ≥ 1"),
            (q.frames == 0, "queues.frames must be ≥ 1"),
            (q.tasks == 0, "queues.tasks must be ≥ 1"),
            (q.robot_states == 0, "queues.robot_states must be ≥ 1"),
            (q.statuses == 0, "queues.statuses must be ≥ 1"),
            (self.chunk_bytes < 1024, "chunk_bytes must be ≥ 1024"),
            (self.flush_interval.is_zero(), "flush_interval must be > 0"),
            (self.poll_interval.is_zero(), "poll_interval must be > 0"),
            (self.rotate_bytes == 0, "rotate_bytes must be > 0"),
            (
                self.rotate_interval.is_zero(),
                "rotate_interval must be > 0",
            ),
            (
                self.file_prefix.is_empty() || self.file_prefix.contains('/'),
                "file_prefix must be a plain name",
            ),
        ];
        match checks.iter().find(|(bad, _)| *bad) {
            Some((_, what)) => Err(LogError::Config(what)),
            None => Ok(()),
        }
    }
}

/// A file stored in every log file (model config, norm stats, daemon config).
#[derive(Debug, Clone)]
pub struct LogAttachment {
    /// Attachment name, e.g. `model/config.yaml`.
    pub name: String,
    /// Media type, e.g. `application/yaml`.
    pub media_type: String,
    pub data: Vec<u8>,
}

/// What the daemon knows at start and every file repeats.
#[derive(Debug, Clone, Default)]
pub struct LogContext {
    /// Key/values of metadata record `weaver.context` (git SHA, model path, limits, …).
    pub metadata: BTreeMap<String, String>,
    pub attachments: Vec<LogAttachment>,
}

/// Attachment names the daemon uses, so replay finds them.
pub mod attachment_names {
    pub const MODEL_CONFIG: &str = "model/config.yaml";
    pub const NORM_STATS: &str = "model/norm_stats.json";
    pub const DAEMON_CONFIG: &str = "daemon/config.toml";
    /// The configuration as the daemon applied it (its `Debug` form, paths resolved).
    pub const EFFECTIVE_CONFIG: &str = "daemon/config.effective.txt";
}

/// Logger failures.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("invalid logger config: {0}")]
    Config(&'static str),
    #[error("log file {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("no log file is open (an earlier write failed)")]
    NoOpenFile,
    #[error("could not start the logger thread: {0}")]
    Spawn(std::io::Error),
    #[error("the logger thread panicked")]
    ThreadPanicked,
}

impl LogError {
    /// The disk (or the user's quota) is full: a condition the logger rides out (it counts the
    /// loss and retries), not a configuration error.
    pub fn is_storage_full(&self) -> bool {
        let mut cause: Option<&(dyn std::error::Error + 'static)> = Some(self);
        while let Some(e) = cause {
            if let Some(io) = e.downcast_ref::<std::io::Error>() {
                if matches!(io.raw_os_error(), Some(libc::ENOSPC | libc::EDQUOT)) {
                    return true;
                }
            }
            cause = e.source();
        }
        false
    }
}

/// CLOCK_MONOTONIC [ns], the clock of every stamp in the system.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
