//! One MCAP file at a time: channels, metadata, attachments, flushing and rotation.
//!
//! Runs only on the logger thread; it may allocate (the `mcap` writer does at chunk boundaries).
//! Files are written as `<name>.mcap.partial` and renamed to `<name>.mcap` after `finish()`, so a
//! file without the `.partial` suffix always has its summary and index; a `.partial` left behind
//! by a crash is what [`super::recover`] repairs.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Attachment, WriteOptions, Writer};

use super::disk::{DiskQuota, LogFileWriter};
use super::durable;
use super::lock::{create_locked, unlock};
use super::names::unique_session;
use super::record::{DecisionRecord, DECISION_RECORD_VERSION};
use super::schema::*;
use super::window::FrameWindow;
use super::{LogCompression, LogContext, LogError, LoggerConfig};
use shm_types::wire::bytes_of;
use shm_types::{LatentFrame, RobotState, Status, TaskEmbedding};

/// Channel ids of one file, in the order of [`Channel`].
#[derive(Default)]
struct ChannelIds([u16; CHANNEL_COUNT]);

/// The channels every file declares (also the index of the per-channel sequence counters).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Channel {
    Decision = 0,
    DecisionRecord = 1,
    Latents = 2,
    Task = 3,
    RobotState = 4,
    Status = 5,
    LogStats = 6,
}

pub(crate) const CHANNEL_COUNT: usize = 7;

/// The writer options every file of the daemon (and every recovered file) uses.
pub fn write_options(compression: LogCompression, chunk_bytes: u64) -> WriteOptions {
    WriteOptions::new()
        .compression(match compression {
            LogCompression::Lz4 => Some(mcap::Compression::Lz4),
            LogCompression::Zstd => Some(mcap::Compression::Zstd),
            LogCompression::None => None,
        })
        .chunk_size(Some(chunk_bytes))
        // zstd would otherwise spawn one worker per physical core on this real-time box.
        .compression_threads(0)
        .library(concat!("weaver-daemon ", env!("CARGO_PKG_VERSION")))
}

/// The open file and its bookkeeping.
struct OpenFile {
    writer: Writer<BufWriter<LogFileWriter>>,
    /// Second handle on the same file, only to stat its size for rotation.
    stat: File,
    partial: PathBuf,
    final_path: PathBuf,
    ids: ChannelIds,
    opened: Instant,
    /// Bytes the file's head repeats from earlier files (the frame window), at most: not counted
    /// towards `rotate_bytes`, or a window larger than it would rotate at every flush.
    head_bytes: u64,
    /// A decision, frame or task was written since the head: the file holds something of its
    /// own besides robot states and status (see [`FileSink::rotation_due`]).
    fresh: bool,
}

/// Writes records into the current file and rotates files.
pub(crate) struct FileSink {
    config: LoggerConfig,
    context: LogContext,
    session: String,
    next_index: u32,
    /// Decisions handed to [`Self::decision`] so far (the fault hook's index).
    decisions_taken: u64,
    file: Option<OpenFile>,
    sequences: [u32; CHANNEL_COUNT],
    json: Vec<u8>,
    hex: String,
    /// The simulated disk (fault injection), shared by every file of the session.
    quota: Option<DiskQuota>,
    /// Bytes until a write panics (fault injection), shared by every file of the session.
    panic_budget: Option<DiskQuota>,
    /// Finished files, oldest first.
    pub(crate) finished: Vec<PathBuf>,
    /// The newest task message, written again at the start of every later file: tasks arrive
    /// once per instruction, and a file that starts after it would otherwise hold decisions whose
    /// embedding only an earlier file has.
    last_task: Option<Box<TaskEmbedding>>,
    /// The last frames written (the memory window), written again at the start of every later
    /// file for the same reason: a decision's memory reaches frames only the previous file has.
    window: FrameWindow,
}

impl FileSink {
    pub(crate) fn new(config: LoggerConfig, context: LogContext) -> Self {
        let unix_s = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        Self {
            session: unique_session(&config.dir, &config.file_prefix, unix_s, std::process::id()),
            quota: config.simulate_disk_full_after_bytes.map(DiskQuota::new),
            panic_budget: config.simulate_panic_after_bytes.map(DiskQuota::new),
            context,
            next_index: 0,
            decisions_taken: 0,
            file: None,
            sequences: [0; CHANNEL_COUNT],
            json: Vec::with_capacity(4096),
            hex: String::with_capacity(64),
            finished: Vec::new(),
            last_task: None,
            window: FrameWindow::new(if config.log_frames {
                config.memory_window_frames
            } else {
                0
            }),
            config,
        }
    }

    pub(crate) fn config(&self) -> &LoggerConfig {
        &self.config
    }

    pub(crate) fn is_open(&self) -> bool {
        self.file.is_some()
    }

    /// Index of the file opened last (0 before the first).
    pub(crate) fn current_index(&self) -> u32 {
        self.next_index.saturating_sub(1)
    }

    /// Opens the next file of the session and writes its metadata, attachments and channels.
    /// A failed open keeps its index for the next try (a full disk is retried every flush
    /// interval: indices would run far ahead of the files), unless the name is taken.
    pub(crate) fn open(&mut self) -> Result<(), LogError> {
        let index = self.next_index;
        let opened = self.open_file(index);
        let name_taken = matches!(&opened, Err(LogError::Io { source, .. })
            if source.kind() == std::io::ErrorKind::AlreadyExists);
        // A file that was created but whose head (task, frame window) failed to write has
        // used this index (its partial stays on disk until it is abandoned and recovered): the
        // next file must not try it again.
        if opened.is_ok() || name_taken || self.file.is_some() {
            self.next_index = index + 1;
        }
        opened
    }

    fn open_file(&mut self, index: u32) -> Result<(), LogError> {
        let stem = format!("{}-{}-{index:04}", self.config.file_prefix, self.session);
        let final_path = self.config.dir.join(format!("{stem}.mcap"));
        let partial = self.config.dir.join(format!("{stem}.mcap.partial"));
        let io = |source, path: &Path| LogError::Io {
            path: path.to_path_buf(),
            source,
        };
        // The directory may have been removed under a running logger (see `file_at_its_path`).
        std::fs::create_dir_all(&self.config.dir).map_err(|e| io(e, &self.config.dir))?;
        // Never truncate a file left by another run (an unrecovered partial, say); locked while
        // open, so another logger's start-up recovery knows it is live.
        let file = create_locked(&partial).map_err(|e| io(e, &partial))?;
        let stat = file.try_clone().map_err(|e| io(e, &partial))?;
        let started = write_options(self.config.compression, self.config.chunk_bytes)
            .create(BufWriter::with_capacity(
                256 * 1024,
                LogFileWriter::new(file, self.quota.clone(), self.panic_budget.clone()),
            ))
            .map_err(LogError::from)
            .and_then(|mut writer| match self.preamble(&mut writer, index) {
                Ok(ids) => Ok((writer, ids)),
                Err(e) => {
                    // Dropping the writer would call finish() on a failed stream.
                    drop(writer.into_inner());
                    Err(e)
                }
            });
        let (writer, ids) = match started {
            Ok(started) => started,
            Err(e) => {
                // A file without its header holds nothing to recover: do not leave one per retry.
                let _ = std::fs::remove_file(&partial);
                return Err(e);
            }
        };
        self.file = Some(OpenFile {
            writer,
            stat,
            partial,
            final_path,
            ids,
            opened: Instant::now(),
            head_bytes: (self.window.len() * core::mem::size_of::<LatentFrame>()) as u64,
            fresh: false,
        });
        if let Some(task) = self.last_task.take() {
            let written = self.write_task(&task);
            self.last_task = Some(task);
            written?;
        }
        // Taken out and put back (no copy, no allocation) so the writer can borrow self.
        let window = std::mem::replace(&mut self.window, FrameWindow::new(0));
        let written = (0..window.len()).try_for_each(|i| self.write_frame(window.get(i)));
        self.window = window;
        // What the head repeats is not the file's own.
        if let Some(file) = self.file.as_mut() {
            file.fresh = false;
        }
        written
    }

    /// Whether the open file is still the one at its `.partial` path: not deleted, its directory
    /// not removed or renamed. Writes through the open descriptor succeed either way, into a
    /// file nobody can read. Only a path that is gone or names another file counts; a stat that
    /// fails otherwise is no evidence.
    pub(crate) fn file_at_its_path(&self) -> bool {
        use std::os::unix::fs::MetadataExt;
        let Some(file) = self.file.as_ref() else {
            return false;
        };
        let Ok(open) = file.stat.metadata() else {
            return true;
        };
        match std::fs::metadata(&file.partial) {
            Ok(named) => open.nlink() > 0 && open.dev() == named.dev() && open.ino() == named.ino(),
            Err(e) => e.kind() != std::io::ErrorKind::NotFound,
        }
    }

    /// Notes that the open file now holds a decision, frame or task of its own.
    fn mark_fresh(&mut self) {
        if let Some(file) = self.file.as_mut() {
            file.fresh = true;
        }
    }

    /// Writes a new file's metadata, attachments and channels and flushes them.
    fn preamble(
        &self,
        writer: &mut Writer<BufWriter<LogFileWriter>>,
        index: u32,
    ) -> Result<ChannelIds, LogError> {
        let mut info = BTreeMap::new();
        info.insert("daemon_version".into(), env!("CARGO_PKG_VERSION").into());
        info.insert(
            "decision_record_version".into(),
            DECISION_RECORD_VERSION.to_string(),
        );
        info.insert(
            "decision_record_bytes".into(),
            RAW_DECISION.size.to_string(),
        );
        info.insert("session".into(), self.session.clone());
        info.insert("file_index".into(), index.to_string());
        info.insert("log_frames".into(), self.config.log_frames.to_string());
        info.insert("clock".into(), "CLOCK_MONOTONIC ns".into());
        // One (realtime, monotonic) pair read back to back: places the file's monotonic stamps
        // in wall-clock time (to the pair's microseconds), which the stamps alone cannot.
        let realtime_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        info.insert(
            "clock_anchor_monotonic_ns".into(),
            super::monotonic_ns().to_string(),
        );
        info.insert("clock_anchor_realtime_ns".into(), realtime_ns.to_string());
        writer.write_metadata(&Metadata {
            name: "weaver.log".into(),
            metadata: info,
        })?;
        if !self.context.metadata.is_empty() {
            writer.write_metadata(&Metadata {
                name: "weaver.context".into(),
                metadata: self.context.metadata.clone(),
            })?;
        }
        let now = super::monotonic_ns();
        for a in &self.context.attachments {
            writer.attach(&Attachment {
                log_time: now,
                create_time: now,
                name: a.name.clone(),
                media_type: a.media_type.clone(),
                data: std::borrow::Cow::Borrowed(&a.data),
            })?;
        }

        let mut ids = ChannelIds::default();
        let none = BTreeMap::new();
        let json_channels = [
            (
                Channel::Decision,
                TOPIC_DECISION,
                "weaver.DecisionSummary",
                DECISION_JSON_SCHEMA,
            ),
            (
                Channel::RobotState,
                TOPIC_ROBOT_STATE,
                "weaver.RobotState",
                ROBOT_STATE_JSON_SCHEMA,
            ),
            (
                Channel::Status,
                TOPIC_STATUS,
                "weaver.Status",
                STATUS_JSON_SCHEMA,
            ),
            (
                Channel::LogStats,
                TOPIC_LOG_STATS,
                "weaver.LogStats",
                LOG_STATS_JSON_SCHEMA,
            ),
        ];
        for (channel, topic, name, schema) in json_channels {
            let schema_id = writer.add_schema(name, "jsonschema", schema.as_bytes())?;
            ids.0[channel as usize] = writer.add_channel(schema_id, topic, "json", &none)?;
        }
        let raw_channels = [
            (
                Channel::DecisionRecord,
                TOPIC_DECISION_RECORD,
                &RAW_DECISION,
            ),
            (Channel::Latents, TOPIC_LATENTS, &RAW_LATENT_FRAME),
            (Channel::Task, TOPIC_TASK, &RAW_TASK),
        ];
        for (channel, topic, schema) in raw_channels {
            let text = raw_schema_text(schema);
            let schema_id = writer.add_schema(schema.name, RAW_ENCODING, text.as_bytes())?;
            ids.0[channel as usize] = writer.add_channel(schema_id, topic, RAW_ENCODING, &none)?;
        }
        // Make the header, metadata and attachments durable before the first record.
        writer.flush()?;
        Ok(ids)
    }

    fn write(&mut self, channel: Channel, log_time: u64, data: &[u8]) -> Result<(), LogError> {
        let Some(file) = self.file.as_mut() else {
            return Err(LogError::NoOpenFile);
        };
        let sequence = &mut self.sequences[channel as usize];
        *sequence = sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id: file.ids.0[channel as usize],
            sequence: *sequence,
            log_time,
            publish_time: log_time,
        };
        file.writer.write_to_known_channel(&header, data)?;
        Ok(())
    }

    /// Writes the JSON summary and the raw record of one decision.
    pub(crate) fn decision(&mut self, record: &DecisionRecord) -> Result<(), LogError> {
        if self.config.simulate_panic_at_decision == Some(self.decisions_taken) {
            panic!("simulated decision log writer fault (simulate_panic_at_decision)");
        }
        self.decisions_taken += 1;
        let t = [
            record.published_ns,
            record.compute_end_ns,
            record.received_ns,
        ]
        .into_iter()
        .find(|&t| t != 0)
        .unwrap_or_else(super::monotonic_ns);
        let mut json = std::mem::take(&mut self.json);
        decision_json(record, &mut self.hex, &mut json);
        let result = self
            .write(Channel::Decision, t, &json)
            .and_then(|()| self.write(Channel::DecisionRecord, t, bytes_of(record)));
        self.json = json;
        self.mark_fresh();
        result
    }

    pub(crate) fn frame(&mut self, frame: &LatentFrame) -> Result<(), LogError> {
        self.write_frame(frame)?;
        self.window.keep(frame);
        self.mark_fresh();
        Ok(())
    }

    fn write_frame(&mut self, frame: &LatentFrame) -> Result<(), LogError> {
        self.write(
            Channel::Latents,
            stamp_or_now(frame.header.stamp_ns),
            bytes_of(frame),
        )
    }

    pub(crate) fn task(&mut self, task: &TaskEmbedding) -> Result<(), LogError> {
        match &mut self.last_task {
            Some(last) => **last = *task,
            None => self.last_task = Some(Box::new(*task)),
        }
        self.write_task(task)?;
        self.mark_fresh();
        Ok(())
    }

    fn write_task(&mut self, task: &TaskEmbedding) -> Result<(), LogError> {
        self.write(
            Channel::Task,
            stamp_or_now(task.header.stamp_ns),
            bytes_of(task),
        )
    }

    pub(crate) fn robot_state(&mut self, state: &RobotState) -> Result<(), LogError> {
        let mut json = std::mem::take(&mut self.json);
        robot_state_json(state, &mut json);
        let result = self.write(
            Channel::RobotState,
            stamp_or_now(state.header.stamp_ns),
            &json,
        );
        self.json = json;
        result
    }

    pub(crate) fn status(&mut self, status: &Status) -> Result<(), LogError> {
        let mut json = std::mem::take(&mut self.json);
        status_json(status, &mut json);
        let result = self.write(Channel::Status, stamp_or_now(status.header.stamp_ns), &json);
        self.json = json;
        result
    }

    pub(crate) fn log_stats(&mut self, json: &[u8]) -> Result<(), LogError> {
        self.write(Channel::LogStats, super::monotonic_ns(), json)
    }

    /// Closes the open chunk and pushes it to the OS (and to the disk with `sync_data`).
    pub(crate) fn flush(&mut self) -> Result<(), LogError> {
        let Some(file) = self.file.as_mut() else {
            return Ok(());
        };
        file.writer.flush()?;
        if self.config.sync_data {
            file.stat.sync_data().map_err(|source| LogError::Io {
                path: file.partial.clone(),
                source,
            })?;
        }
        Ok(())
    }

    /// True when the open file has reached the configured size, or its age and it holds a
    /// decision, frame or task of its own: an idle daemon (robot states and status only) would
    /// otherwise start file after file that repeats the frame window (~8 MiB at the reference
    /// layout) and the task and holds nothing new to audit. The size bound always applies.
    pub(crate) fn rotation_due(&self) -> bool {
        let Some(file) = self.file.as_ref() else {
            return false;
        };
        let size = file.stat.metadata().map_or(0, |m| m.len());
        size >= self.config.rotate_bytes.saturating_add(file.head_bytes)
            || (file.fresh && file.opened.elapsed() >= self.config.rotate_interval)
    }

    /// Writes the summary and renames `.partial` to `.mcap`.
    pub(crate) fn finish(&mut self) -> Result<(), LogError> {
        let Some(mut file) = self.file.take() else {
            return Ok(());
        };
        file.writer.finish()?;
        // into_inner hands back the BufWriter; flushing it pushes the summary to the file.
        let mut inner = file.writer.into_inner();
        std::io::Write::flush(&mut inner).map_err(|source| LogError::Io {
            path: file.partial.clone(),
            source,
        })?;
        // A `.mcap` must hold its summary whatever `sync_data` says: once per rotation, on the
        // logger thread (see `durable`).
        durable::sync_file(&file.stat, &file.partial).map_err(|source| LogError::Io {
            path: file.partial.clone(),
            source,
        })?;
        durable::rename_noreplace(&file.partial, &file.final_path).map_err(|source| {
            LogError::Io {
                path: file.final_path.clone(),
                source,
            }
        })?;
        if let Err(e) = durable::sync_dir(&file.final_path) {
            // The file is finished and named; only a power loss now could undo the rename,
            // leaving the complete file as a partial for recovery.
            tracing::warn!(file = %file.final_path.display(), "could not sync the log directory: {e}");
        }
        self.finished.push(file.final_path);
        Ok(())
    }

    /// Gives up on the open file after a write error: it stays `.partial` for recovery.
    /// Lets go of the open file without touching its writer (after a panic inside it, where
    /// even its `into_inner` or drop may panic again): the descriptor and the buffers stay
    /// allocated until the process exits; the file stays as the last flush left it. Its lock is
    /// dropped (nothing writes to it again), so a recovery need not wait for the process to exit:
    /// another daemon logging into the directory, or a logger started again, recovers it.
    pub(crate) fn leak_open_file(&mut self) {
        if let Some(file) = self.file.take() {
            unlock(&file.stat);
            std::mem::forget(file);
        }
    }

    pub(crate) fn abandon(&mut self) {
        if let Some(file) = self.file.take() {
            // Dropping the writer would call finish() on a failed stream; into_inner skips that.
            drop(file.writer.into_inner());
        }
    }
}

fn stamp_or_now(stamp_ns: u64) -> u64 {
    if stamp_ns != 0 {
        stamp_ns
    } else {
        super::monotonic_ns()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // A full disk refuses the file at its head, and the logger retries once per flush interval:
    // each failed try took an index, so an hour on a full disk left the session's files
    // numbered from 3600 on, and a gap that looked like lost files. An index is taken only by a
    // file that opened.
    #[test]
    fn a_failed_open_does_not_use_up_an_index() {
        let dir = std::env::temp_dir().join(format!("weaver-index-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut config = LoggerConfig::new(&dir);
        config.simulate_disk_full_after_bytes = Some(16);
        let mut sink = FileSink::new(config, LogContext::default());
        for _ in 0..3 {
            let err = sink.open().expect_err("the disk is full");
            assert!(err.is_storage_full(), "{err}");
        }
        // The disk has room again.
        sink.quota = None;
        for _ in 0..2 {
            sink.open().unwrap();
            sink.finish().unwrap();
        }
        let names = finished_names(&sink);
        assert!(
            names[0].ends_with("-0000.mcap") && names[1].ends_with("-0001.mcap"),
            "{names:?}"
        );
        // A name someone else took stays taken: the next try moves on.
        let taken = dir.join(names[1].replace("-0001.mcap", "-0002.mcap.partial"));
        std::fs::write(&taken, b"").unwrap();
        assert!(sink.open().is_err());
        sink.open().unwrap();
        sink.finish().unwrap();
        assert!(sink.finished[2].to_string_lossy().ends_with("-0003.mcap"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The names of the files `sink` finished, in order.
    fn finished_names(sink: &FileSink) -> Vec<String> {
        sink.finished
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect()
    }

    // A file created whose head (the frame window) failed to write has used its index: the next
    // open took the same index again and met the abandoned partial's name.
    #[test]
    fn a_file_whose_head_failed_has_used_its_index() {
        let dir = std::env::temp_dir().join(format!("weaver-head-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut config = LoggerConfig::new(&dir);
        config.log_frames = true;
        config.memory_window_frames = 16;
        let mut sink = FileSink::new(config, LogContext::default());
        sink.open().unwrap();
        let mut frame = crate::boxed_zeroed::<LatentFrame>();
        // Incompressible latents, so the head reaches the disk rather than a chunk's buffer.
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for v in frame.latents.iter_mut() {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *v = (x >> 40) as f32;
        }
        for seq in 1..=16 {
            frame.header = shm_types::header::MessageHeader::new(
                shm_types::header::MessageKind::LatentFrame,
                seq,
                seq * 1_000_000,
            );
            sink.frame(&frame).unwrap();
        }
        sink.finish().unwrap();
        // Room for a file's metadata and channels, not for its 16 frames of head.
        let disk = DiskQuota::new(256 << 10);
        sink.quota = Some(disk.clone());
        let err = sink.open().expect_err("the head does not fit");
        assert!(err.is_storage_full(), "{err}");
        assert!(sink.is_open(), "the file itself was created");
        // The logger abandons the failed file (its partial stays for recovery); space is freed:
        // the next open succeeds at once. With the index kept it met the partial's name
        // (AlreadyExists), and the records until the next try a flush interval later were lost.
        sink.abandon();
        disk.refill(u64::MAX);
        sink.open()
            .expect("the next file opens at once under the next index");
        sink.finish().unwrap();
        let names = finished_names(&sink);
        assert!(
            names.len() == 2
                && names[0].ends_with("-0000.mcap")
                && names[1].ends_with("-0002.mcap"),
            "{names:?}"
        );
        assert!(dir
            .join(names[0].replace("-0000.mcap", "-0001.mcap.partial"))
            .exists());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
